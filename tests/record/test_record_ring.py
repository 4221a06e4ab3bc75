"""The writer process's shared ring (record/child.py `_Ring`): a large fleet's arrays reach the child
through shared memory, not the socket; the record is the same bytes as without the ring; a writer
that falls behind fills the ring, then the socket and the spool, and loses nothing."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np

from swarm_mav.record.reader import open_record
from swarm_mav.record.writer import FlightRecorder, SetpointBatch

MISSION = "version: 1\nname: ring\nduration_s: 1.0\n"
N = 1000  # vehicles: each (N, 3) float array is 24 kB, past the ring's minimum


def _flight(rec: FlightRecorder, ticks: int) -> None:
    """Telemetry, raw frames and a whole tick of N vehicles per tick, each tick's values its own."""
    sysids = np.arange(1, N + 1)
    frames = [bytes([0xFD, 9, 0, 0, k % 256, k % 256, 1, 32, 0, 0]) * 3 for k in range(N)]
    for k in range(ticks):
        t = 1_000_000 + k * 20_000_000
        p = np.arange(3 * N, dtype=float).reshape(N, 3) + k
        rec.telemetry_batch(np.full(N, t), sysids, time_boot_ms=np.full(N, k), position_vehicle=p,
                            position_mission=-p, receive_ns=np.full(N, t + 5), tick=k)
        rec.raw_batch("in", t, sysids.tolist(), frames)
        sp = SetpointBatch.make(sysids, 0xFF8, position=p, velocity=p / 2, time_boot_ms=k)
        rec.tick(t, k, sysids, p_hat=p, v_hat=p * 3, phi=p[:, :2], theta=p[:, :2], theta_dot=p[:, :2],
                 u=p[:, :2], vd_hat=p[:, :2], setpoint=sp, position=p)


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
                if ch.topic != "/mission"]


def test_the_ring_writes_the_same_messages_as_the_socket_alone(tmp_path: Path) -> None:
    by_ring: dict[int, list[tuple[str, int, bytes]]] = {}
    for ring in (0, 64 << 20):
        rec = FlightRecorder(tmp_path / f"r{ring}.mcap", MISSION, mode="process", ring_bytes=ring)
        _flight(rec, 30)
        stats = rec.close()
        assert stats.dropped == 0
        by_ring[ring] = _messages(tmp_path / f"r{ring}.mcap")
    assert len(by_ring[0]) > 30 * 3 and by_ring[0] == by_ring[64 << 20]


def test_with_the_ring_a_batch_through_the_socket_is_small(tmp_path: Path, monkeypatch) -> None:
    import swarm_mav.record.child as child

    sizes: list[int] = []
    pickle = child.WriterProcess._pickle

    def noted(self: child.WriterProcess, items: list[object]) -> bytes:
        data = pickle(self, items)
        sizes.append(len(data))
        return data

    monkeypatch.setattr(child.WriterProcess, "_pickle", noted)
    rec = FlightRecorder(tmp_path / "run.mcap", MISSION, mode="process")  # (the default ring)
    _flight(rec, 40)
    rec.close()
    arrays = 40 * N * 8 * (3 * 4 + 2 * 5 + 3 * 3 + 2 + 3)  # the ticks' and telemetry's floats alone
    assert sizes and sum(sizes) < arrays / 20


def test_a_stopped_writer_fills_the_ring_then_the_spool_and_loses_nothing(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = FlightRecorder(path, MISSION, mode="process", ring_bytes=1 << 20, buffer_bytes=150_000)
    assert rec.child_pid is not None
    os.kill(rec.child_pid, signal.SIGSTOP)
    _, status = os.waitpid(rec.child_pid, os.WUNTRACED)
    assert os.WIFSTOPPED(status)
    try:
        ticks = 60  # ~600 kB of arrays a tick: the 1 MB ring holds a couple, the rest are pickled inline
        _flight(rec, ticks)
        rec._child.send_batch()
        assert rec._child.spool and rec.dropped == 0, "the ring never filled: nothing waited in the spool"
    finally:
        os.kill(rec.child_pid, signal.SIGCONT)
    stats = rec.close()
    assert stats.dropped == 0
    with open_record(path) as r:
        rows = list(r.rows("setpoint"))
    assert [row["tick"] for row in rows] == [k for k in range(ticks) for _ in range(N)]
    p = np.arange(3 * N, dtype=float).reshape(N, 3)
    assert all(row["position"] == (p[row["sysid"] - 1] + row["tick"]).tolist() for row in rows[::997])


def test_the_ring_starts_again_at_its_start_once_the_child_gave_everything_back() -> None:
    from swarm_mav.record.child import _Ring

    ring = _Ring(1 << 20)
    a = np.arange(30_000, dtype=float)  # 240 kB: four fit
    laps = []
    for _ in range(20):
        got = [ring.put(a) for _ in range(3)]
        assert None not in got, "a ring the child has emptied refused an array"
        laps.append([p % ring.size for p in got])  # type: ignore[operator]
        views = [ring.view(p, a.dtype.str, a.shape) for p in got]  # type: ignore[arg-type]
        assert all(np.array_equal(v, a) for v in views)
        ring.release()  # (the child's side, here in one process)
        assert ring.in_use == 0
    assert all(lap == laps[0] for lap in laps) and laps[0][0] == 0  # the same bytes, over and over
    assert ring.put(a) is not None and ring.put(a) is not None  # not released: the ring fills ...
    assert ring.put(a) is not None and ring.put(a) is not None and ring.put(a) is None  # ... and says so


def test_a_small_fleets_tick_stays_one_block_a_large_ones_fields_go_to_the_ring(tmp_path: Path, monkeypatch) -> None:
    import swarm_mav.record.child as child

    blocks: dict[int, object] = {}
    put = child.WriterProcess.put

    def noted(self: child.WriterProcess, item: tuple[object, ...], *a: object) -> None:
        if item[0] == "tick":
            blocks[len(item[3])] = item[5]  # type: ignore[arg-type]
        put(self, item, *a)  # type: ignore[arg-type]

    monkeypatch.setattr(child.WriterProcess, "put", noted)
    rec = FlightRecorder(tmp_path / "run.mcap", MISSION, mode="process")
    for n in (6, N):
        p = np.ones((n, 2))
        rec.tick(0, 0, np.arange(1, n + 1), p_hat=p, v_hat=p, phi=p, theta=p, theta_dot=p, u=p, vd_hat=p)
    assert rec.close().dropped == 0
    assert isinstance(blocks[6], np.ndarray)  # (each field would be pickled on its own: dearer at small N)
    assert isinstance(blocks[N], list) and len(blocks[N]) == 7
