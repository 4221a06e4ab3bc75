"""A tick's raw MAVLink frames go to the writer as one packed item (sysids, times, lengths and the
frames' bytes, FlightRecorder.raw_batch) and come out as the /mavlink/raw message they always were:
each frame's vehicle, time and bytes (base64), in order, in both recorder modes."""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from swarm_mav.errors import RecordError
from swarm_mav.record.writer import FlightRecorder


def _raw_messages(path: Path) -> list[dict]:
    with open(path, "rb") as f:
        return [orjson.loads(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic == "/mavlink/raw"]


@pytest.mark.parametrize("mode", ["thread", "process"])
def test_raw_frames_are_recorded_frame_by_frame(tmp_path: Path, mode: str) -> None:
    rng = np.random.default_rng(1)
    frames = [bytes(rng.integers(0, 256, size=n, dtype=np.uint8)) for n in (40, 0, 65, 1, 280)]
    keys = [3, 2 * 256 + 7, 5, 3, 1 * 256 + 255]
    with FlightRecorder(tmp_path / "r.mcap", "name: x\n", mode=mode, drop_when_full=False) as rec:
        rec.raw_batch("in", 1_000, keys, [frames[0], bytearray(frames[1]), memoryview(frames[2]), *frames[3:]])
        rec.raw_batch("out", 2_000, keys[:2], frames[:2], frame_t_ns=[1_500, 1_900])
        rec.raw_batch("out", 3_000, [], [])
        rec.raw("in", 9, 4_000, frames[4])
    got = _raw_messages(tmp_path / "r.mcap")

    def want(t, direction, ks, fs, ts=None):
        ts = ts or [t] * len(fs)
        return {"t_ns": t, "direction": direction,
                "frames": [{"network": k // 256, "sysid": k % 256, "t_ns": ti, "data": base64.b64encode(f).decode()}
                           for k, ti, f in zip(ks, ts, fs)]}

    assert got == [want(1_000, "in", keys, frames), want(2_000, "out", keys[:2], frames[:2], [1_500, 1_900]),
                   want(3_000, "out", [], []), want(4_000, "in", [9], frames[4:])]


def test_raw_batch_refuses_frames_without_their_vehicles(tmp_path: Path) -> None:
    with FlightRecorder(tmp_path / "r.mcap", "name: x\n") as rec:
        with pytest.raises(RecordError, match="3 frames but 2 sysids"):
            rec.raw_batch("in", 1, [1, 2], [b"a", b"b", b"c"])
        with pytest.raises(RecordError, match="and 1 times"):
            rec.raw_batch("in", 1, [1, 2], [b"a", b"b"], frame_t_ns=[5])
