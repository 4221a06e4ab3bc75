"""FlightRecorder -> open_record round trips, schemas, mcap's own reader, drops, SIGKILL, bad input."""

from __future__ import annotations

import errno
import io
import json
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import Writer
from proto_columns import library_decode

from swarm_mav.errors import RecordError
from swarm_mav.record import schema as S
from swarm_mav.record.reader import open_record
from swarm_mav.record.writer import FlightRecorder, SetpointBatch

MISSION = "version: 1\nname: test  # comment kept verbatim\nduration_s: 1.0\n"
REPO = Path(__file__).resolve().parents[2]
MODES = pytest.mark.parametrize("mode", ["thread", "process"])


def _fly(rec: FlightRecorder, n: int, ticks: int, rng: np.random.Generator, dim: int = 2) -> dict[str, np.ndarray]:
    """Write `ticks` ticks of n vehicles; return what was written, for comparison."""
    sysids = np.arange(1, n + 1) * 3  # sysids need not be 1..N
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("pm", "p_hat", "u", "acc", "tb")}
    for k in range(ticks):
        t_ns = 1_000_000_000 + k * 20_000_000
        pm = rng.normal(size=(n, dim))
        rec.telemetry_batch(t_ns, sysids, time_boot_ms=5000 + 20 * k, position_vehicle=rng.normal(size=(n, 3)),
                            position_mission=pm, receive_ns=t_ns + 7, tick=k)
        p_hat, u = rng.normal(size=(n, dim)), rng.normal(size=(n, dim))
        acc = rng.normal(size=(n, 3))
        rec.tick(t_ns, k, sysids, p_hat=p_hat, v_hat=-p_hat, covariance=np.tile(np.eye(2 * dim), (n, 1, 1)),
                 phi=u * 2, theta=u * 3, theta_dot=u * 4, u=u, vd_hat=None,
                 setpoint=SetpointBatch.make(sysids, 0x0C3F, time_boot_ms=5000 + 20 * k, coordinate_frame=1,
                                             position=np.zeros((n, 3)), velocity=np.zeros((n, 3)), acceleration=acc),
                 position=pm)
        for key, val in (("pm", pm), ("p_hat", p_hat), ("u", u), ("acc", acc), ("tb", np.full(n, 5000 + 20 * k))):
            out[key].append(val)
    rec.event("mode", "OFFBOARD", sysid=3)
    rec.raw("in", 3, 1_000_000_000, b"\xfd\x09\x00\x00\x00\x03\x01\x00\x00\x00")
    return {k: np.stack(v) for k, v in out.items()} | {"sysids": sysids}


@MODES
@pytest.mark.parametrize("per_vehicle_max", [1000, 0], ids=["per-vehicle-topics", "swarm-columns"])
def test_round_trip_is_exact(tmp_path: Path, per_vehicle_max: int, mode: str) -> None:
    rng = np.random.default_rng(1)
    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION, source="simulate", per_vehicle_max=per_vehicle_max, mode=mode) as rec:
        ref = _fly(rec, n=4, ticks=30, rng=rng)
    stats = rec.stats
    assert stats is not None and stats.dropped == 0
    with open_record(path) as r:
        assert r.complete and r.warnings == []
        assert r.mission_text == MISSION
        assert r.source == "simulate"
        assert {"swarm_mav", "pymavlink", "numpy"} <= set(r.versions)
        assert r.versions["numpy"] == np.__version__
        assert r.sysids == ref["sysids"].tolist()
        sp = r.series("setpoint")
        est = r.series("estimate")
        ctl = r.series("controller")
        for i, s in enumerate(ref["sysids"].tolist()):
            # bit for bit: the float64 values come back unchanged
            assert np.array_equal(sp[s]["acceleration"], ref["acc"][:, i, :])
            assert np.array_equal(est[s]["p_hat"], ref["p_hat"][:, i, :])
            assert np.array_equal(ctl[s]["theta_dot"], 4 * ref["u"][:, i, :])
            assert sp[s]["type_mask"].tolist() == [0x0C3F] * 30
            assert sp[s]["tick"].tolist() == list(range(30))
        tel = r.telemetry_in_arrival_order()
        assert [row["seq"] for row in tel] == list(range(4 * 30))
        assert [row["sysid"] for row in tel[:4]] == ref["sysids"].tolist()
        assert np.array_equal(np.array([row["position_mission"] for row in tel]), ref["pm"].reshape(-1, 2))
        events = r.topic(S.EVENTS_TOPIC)
        assert ("mode", "OFFBOARD", 3) in [(e["kind"], e["text"], e["sysid"]) for e in events]
        assert events[-1]["kind"] == "recorder" and "dropped 0" in events[-1]["text"]
        frames = list(r.raw_frames())
        assert frames == [("in", 3, 1_000_000_000, b"\xfd\x09\x00\x00\x00\x03\x01\x00\x00\x00")]
        log_times = [m.log_time_ns for m in r.messages()]
        assert log_times == sorted(log_times)
        assert log_times[-1] == 1_000_000_000 + 29 * 20_000_000  # telemetry time, not wall time
    assert stats.messages == sum(r.topics.values())


@MODES
def test_every_message_validates_against_its_channel_schema(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION, per_vehicle_max=2, mode=mode) as rec:  # both layouts in one file
        _fly(rec, n=2, ticks=5, rng=np.random.default_rng(2), dim=3)
        _fly(rec, n=3, ticks=5, rng=np.random.default_rng(3), dim=3)
        rec.setpoint(9, 5, time_boot_ms=1, type_mask=0x0DC7, coordinate_frame=1, position=[0, 0, 0],
                     velocity=[1, np.nan, 0], acceleration=[0, 0, 0], yaw=0.0)
        rec.estimate(9, 5, p_hat=[0, 0], v_hat=[0, 0])
        rec.autopilot_estimate(9, 5, source="LOCAL_POSITION_NED", velocity_ned=[1, 2, 3], time_boot_ms=4)
    seen: set[str] = set()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == rec.stats.messages  # type: ignore[union-attr]
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        for ch in summary.channels.values():  # JSON, except the column form (protobuf, /swarm/<kind>)
            columns = ch.topic.startswith("/swarm/") and ch.topic != S.POSES_TOPIC
            assert ch.message_encoding == ("protobuf" if columns else "json") and ch.schema_id != 0
            assert summary.schemas[ch.schema_id].encoding == ("protobuf" if columns else "jsonschema")
        validators: dict[int, jsonschema.Draft202012Validator] = {}
        for schema, _channel, message in reader.iter_messages():
            assert schema is not None
            if schema.encoding == "protobuf":
                library_decode(schema.name, schema.data, message.data)  # parses, no unknown field, canonical
                seen.add(schema.name)
                continue
            if schema.id not in validators:
                doc = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(doc)
                validators[schema.id] = jsonschema.Draft202012Validator(doc)
            validators[schema.id].validate(json.loads(message.data))
            seen.add(schema.name)
    assert {"foxglove.PosesInFrame", "swarm_mav.SwarmSetpoint", "swarm_mav.Setpoint", "swarm_mav.Mission",
            "swarm_mav.Telemetry", "swarm_mav.RawFrames", "swarm_mav.Event",
            "swarm_mav.AutopilotEstimate"} <= seen
    # NaN became null, not the invalid JSON token NaN
    with open_record(path) as r:
        assert r.topic("/vehicle/9/setpoint")[0]["velocity"] == [1.0, None, 0.0]
    # mcap's own linear reader with every CRC (chunks and the data section) checked
    with open(path, "rb") as f:
        n = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False))
    assert n == rec.stats.messages  # type: ignore[union-attr]


@MODES
def test_poses_are_enu_and_rate_limited(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION, poses_rate_hz=10.0, mode=mode) as rec:
        for k in range(50):  # 1 s at 50 Hz
            rec.tick(k * 20_000_000, k, [1, 2], p_hat=[[1.0, 2.0, -3.0], [4.0, 5.0, -6.0]], v_hat=np.zeros((2, 3)))
    with open_record(path) as r:
        poses = r.topic(S.POSES_TOPIC)
    assert len(poses) == 10
    assert poses[0]["frame_id"] == S.POSES_FRAME_ID
    assert poses[0]["poses"][1]["position"] == {"x": 5.0, "y": 4.0, "z": 6.0}  # NED -> ENU
    assert poses[1]["timestamp"] == {"sec": 0, "nsec": 100_000_000}


class _GatedRecorder(FlightRecorder):
    """Its writer thread blocks on the first item until released: a disk that is stuck."""

    def __init__(self, *a: object, **k: object) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        super().__init__(*a, **k)  # type: ignore[arg-type]

    def _handle(self, item: tuple[object, ...]) -> None:
        if not self.entered.is_set():
            self.entered.set()
            self.release.wait(timeout=30)
        super()._handle(item)


def test_a_full_queue_drops_counts_and_reports(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = _GatedRecorder(path, MISSION, queue_size=5)
    rec.event("phase", "first", t_ns=0)
    assert rec.entered.wait(timeout=10)
    n, sysids = 3, [1, 2, 3]
    for k in range(20):  # 5 fit in the queue, 15 are dropped
        rec.tick(k * 1_000_000, k, sysids, p_hat=np.zeros((n, 2)), v_hat=np.zeros((n, 2)))
    assert rec.dropped == 15 * 3  # 3 estimate rows per dropped tick (the poses view is not counted)
    rec.release.set()
    stats = rec.close()
    assert stats.dropped == 45 and stats.dropped_by_kind == {"tick": 45}
    assert "45 records DROPPED" in stats.summary()
    with open_record(path) as r:
        est = list(r.rows("estimate"))
        assert sorted({row["tick"] for row in est}) == [0, 1, 2, 3, 4]
        last = r.topic(S.EVENTS_TOPIC)[-1]
    assert last["kind"] == "recorder" and "dropped 45 records" in last["text"]


def test_producer_calls_never_wait_for_a_stuck_writer(tmp_path: Path) -> None:
    rec = _GatedRecorder(tmp_path / "run.mcap", MISSION, queue_size=2)
    rec.event("phase", "first")
    assert rec.entered.wait(timeout=10)
    done = threading.Event()

    def produce() -> None:
        for k in range(1000):
            rec.telemetry(1, k, time_boot_ms=k, position_vehicle=[0, 0, 0], position_mission=[0, 0])
        done.set()

    threading.Thread(target=produce, daemon=True).start()
    assert done.wait(timeout=20), "telemetry() blocked while the writer was stuck"
    assert rec.dropped == 1000 - 2
    rec.release.set()
    rec.close()


_FORK = multiprocessing.get_context("fork")


class _GatedProcessRecorder(FlightRecorder):
    """Process mode: the writer child blocks on its first item until released (events shared over fork)."""

    def __init__(self, *a: object, **k: object) -> None:
        self.entered = _FORK.Event()
        self.release = _FORK.Event()
        super().__init__(*a, mode="process", **k)  # type: ignore[arg-type, misc]

    def _handle(self, item: tuple[object, ...]) -> None:
        if not self.entered.is_set():
            self.entered.set()
            self.release.wait(timeout=30)
        super()._handle(item)


def test_process_mode_drops_past_the_spool_cap_and_reports_the_count(tmp_path: Path) -> None:
    """With no spool (spool_bytes=0) every batch a full socket refuses is dropped and counted (the
    spool itself: tests/record/test_record_spool.py)."""
    path = tmp_path / "run.mcap"
    rec = _GatedProcessRecorder(path, MISSION, buffer_bytes=200_000, spool_bytes=0)
    rec.event("phase", "first", t_ns=0)
    rec.flush()  # process mode batches items; flush() sends the batch now
    assert rec.entered.wait(timeout=10)
    n, sysids, ticks = 3, [1, 2, 3], 3000
    done = threading.Event()

    def produce() -> None:
        for k in range(ticks):
            rec.tick(k * 1_000_000, k, sysids, p_hat=np.full((n, 2), float(k)), v_hat=np.zeros((n, 2)))
        done.set()

    threading.Thread(target=produce, daemon=True).start()
    assert done.wait(timeout=30), "tick() blocked while the writer process was stuck"
    dropped = rec.dropped
    assert 0 < dropped < ticks * n and dropped % n == 0
    rec.release.set()
    stats = rec.close()
    assert stats.dropped == dropped and stats.dropped_by_kind == {"tick": dropped}
    with open_record(path) as r:
        rows = list(r.rows("estimate"))
        last = r.topic(S.EVENTS_TOPIC)[-1]
    est_ticks = sorted({row["tick"] for row in rows})
    assert all(row["p_hat"] == [float(row["tick"])] * 2 for row in rows)
    # kept: a prefix (until the socket filled while the writer was stuck) and the last partial batch,
    # sent by close(); nothing is uncounted
    assert est_ticks[0] == 0 and np.count_nonzero(np.diff(est_ticks) > 1) <= 1
    assert len(est_ticks) * n + dropped == ticks * n
    assert stats.by_kind["estimate"] == len(est_ticks) * n
    assert last["kind"] == "recorder" and f"dropped {dropped} records" in last["text"]


def test_process_mode_close_finishes_an_item_cut_by_a_full_socket(tmp_path: Path) -> None:
    """An item longer than one fragment whose first fragment went out before the socket filled is
    owed in full: close() must send its other fragments before the stop message (it used to send
    the stop right behind them, and the child, unpickling the mix, died: "writer process exited")."""
    path = tmp_path / "run.mcap"
    # (ring_bytes=0: the arrays through the socket; with the shared ring an item is a few bytes there)
    rec = _GatedProcessRecorder(path, MISSION, buffer_bytes=200_000, spool_bytes=0, ring_bytes=0)
    rec.event("phase", "first", t_ns=0)
    rec.flush()
    assert rec.entered.wait(timeout=10)
    n = 300  # an estimate with its covariance: ~90 kB, two fragments
    for k in range(200):
        rec.tick(k * 1_000_000, k, np.arange(1, n + 1), p_hat=np.full((n, 3), float(k)), v_hat=np.zeros((n, 3)),
                 covariance=np.full((n, 36), float(k)))
        rec.flush()  # each tick its own message: the batch is empty afterwards
        if rec._child.spool:  # (no spool otherwise: only the rest of a cut item waits there)
            break
    assert rec._child.spool and not rec._child.batch, "the socket never filled in the middle of an item"
    rec.release.set()
    stats = rec.close()
    with open_record(path) as r:
        ticks = sorted({row["tick"] for row in r.rows("estimate")})
    assert ticks == sorted(set(ticks)) and ticks[-1] == k  # the item cut in two arrived whole, and last
    assert len(ticks) * n + stats.dropped == (k + 1) * n


class _FailingProcessRecorder(FlightRecorder):
    def _handle(self, item: tuple[object, ...]) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")


def test_process_mode_writer_error_is_a_record_error_at_close(tmp_path: Path) -> None:
    rec = _FailingProcessRecorder(tmp_path / "run.mcap", MISSION, mode="process")
    for k in range(10):
        rec.tick(k, k, [1], p_hat=np.zeros((1, 2)), v_hat=np.zeros((1, 2)))
    with pytest.raises(RecordError, match="No space left"):
        rec.close()


def test_process_mode_dead_writer_is_a_record_error_not_a_hang(tmp_path: Path) -> None:
    rec = FlightRecorder(tmp_path / "run.mcap", MISSION, mode="process")
    rec.event("phase", "one")
    os.kill(rec._pid, signal.SIGKILL)
    for k in range(2000):  # the producer never raises or blocks; sends after the death are counted
        rec.tick(k, k, [1], p_hat=np.zeros((1, 2)), v_hat=np.zeros((1, 2)))
    with pytest.raises(RecordError, match="writer process"):
        rec.close()


_CHILD = """
import sys, time, numpy as np
from swarm_mav.record.writer import FlightRecorder, SetpointBatch
rec = FlightRecorder(sys.argv[1], "name: killed\\n", flush_interval_s=0.02, chunk_size=1 << 30, mode=sys.argv[2])
print(getattr(rec, "_pid", 0), flush=True)
k = 0
while True:  # until SIGKILL
    t = k * 20_000_000
    rec.telemetry_batch(t, [1, 2], time_boot_ms=20 * k, position_vehicle=np.zeros((2, 3)),
                        position_mission=np.full((2, 2), float(k)), tick=k)
    rec.tick(t, k, [1, 2], p_hat=np.full((2, 2), float(k)), v_hat=np.zeros((2, 2)),
             setpoint=SetpointBatch.make([1, 2], 0x0C3F, time_boot_ms=20 * k, acceleration=np.full((2, 3), float(k))))
    k += 1
    if k % 50 == 0:
        time.sleep(0.005)  # a real loop waits for telemetry; lets the writer thread run
"""


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


@MODES
def test_sigkill_mid_write_leaves_every_complete_chunk_readable(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "run.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(path), mode], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    writer_pid = int(proc.stdout.readline())
    assert (writer_pid > 0) == (mode == "process")
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # wait until several chunks are on disk
            if path.exists() and path.stat().st_size > 60_000:
                break
            time.sleep(0.02)
        else:
            pytest.fail("the child never wrote 60 kB")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    if writer_pid:  # the writer process dies with its coordinator (PR_SET_PDEATHSIG)
        deadline = time.monotonic() + 10
        while not _gone(writer_pid) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _gone(writer_pid), "the writer process outlived its killed parent"
    with open_record(path) as r:
        assert not r.complete
        assert any("incomplete" in w and "killed" in w for w in r.warnings)
        assert r.mission_text == "name: killed\n"
        tel = r.telemetry_in_arrival_order()
        sp = r.series("setpoint")
    assert len(tel) > 100
    # what survives is a prefix of what was written: no sample is missing before the last one read
    assert [row["seq"] for row in tel] == list(range(len(tel)))
    ticks = sp[1]["tick"]
    assert ticks.tolist() == list(range(len(ticks)))
    assert np.array_equal(sp[2]["acceleration"][:, 0], ticks)


def _complete_file(tmp_path: Path, mode: str = "thread") -> bytes:
    path = tmp_path / "full.mcap"
    with FlightRecorder(path, MISSION, chunk_size=4000, mode=mode) as rec:
        _fly(rec, n=3, ticks=60, rng=np.random.default_rng(4))
    return path.read_bytes()


@MODES
def test_truncated_file_reads_its_complete_chunks_with_a_warning(tmp_path: Path, mode: str) -> None:
    data = _complete_file(tmp_path, mode)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with open_record(cut) as r:
        assert not r.complete
        assert any("cut short" in w for w in r.warnings)
        n_cut = len(list(r.rows("setpoint")))
    with open_record(tmp_path / "full.mcap") as r:
        n_full = len(list(r.rows("setpoint")))
    assert 0 < n_cut < n_full


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"", "not an MCAP file: it is empty"),
        (b"HEADER,lat,lon\n1,2,3\n", "not an MCAP file"),
        (None, "truncated MCAP file with no complete chunk"),
    ],
    ids=["empty", "csv", "cut-in-header"],
)
def test_bad_files_raise_one_clear_record_error(tmp_path: Path, content: bytes | None, match: str) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(_complete_file(tmp_path)[:40] if content is None else content)
    with pytest.raises(RecordError, match=match):
        open_record(path)


def test_missing_file_is_a_record_error(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="cannot open"):
        open_record(tmp_path / "nope.mcap")


def test_mcap_from_another_tool_is_rejected_clearly(tmp_path: Path) -> None:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="other-tool 1.0")
    sid = w.register_schema("acme.Temperature", "jsonschema", b'{"type":"object"}')
    cid = w.register_channel("/thermo", "json", sid)
    w.add_message(cid, log_time=1, publish_time=1, data=b'{"celsius": 21.5}')
    w.finish()
    path = tmp_path / "other.mcap"
    path.write_bytes(buf.getvalue())
    with pytest.raises(RecordError, match=r"not a swarm-mav flight record.*other-tool 1\.0.*/thermo"):
        open_record(path)
    with open_record(path, require_swarm_mav=False) as r:  # still readable on request
        assert [m.data for m in r.messages()] == [{"celsius": 21.5}]


@MODES
def test_bad_arguments_are_record_errors(tmp_path: Path, mode: str) -> None:
    with pytest.raises(RecordError, match="compression"):
        FlightRecorder(tmp_path / "a.mcap", MISSION, compression="gzip", mode=mode)
    with pytest.raises(RecordError, match="mode must be thread or process"):
        FlightRecorder(tmp_path / "a.mcap", MISSION, mode="fiber")
    with FlightRecorder(tmp_path / "b.mcap", MISSION, compression="lz4", mode=mode) as rec:
        with pytest.raises(RecordError, match=">= 0 ns"):
            rec.telemetry(1, -5, time_boot_ms=0, position_vehicle=[0, 0, 0], position_mission=[0, 0])
        with pytest.raises(RecordError, match="direction"):
            rec.raw("sideways", 1, 0, b"")
    with pytest.raises(RecordError, match="closed"):
        rec.event("warning", "late")


def test_public_api_is_pinned() -> None:
    import swarm_mav.record.reader as reader
    import swarm_mav.record.writer as writer

    assert writer.__all__ == ["FlightRecorder", "RecordStats", "SetpointBatch", "software_versions"]
    assert reader.__all__ == ["open_record", "FlightRecordReader", "Record"]
    assert textwrap.dedent(FlightRecorder.tick.__doc__ or "").strip()


def test_process_mode_writes_with_fds_past_1024(tmp_path: Path) -> None:
    """A coordinator of 1,000 vehicles on their own ports holds more than 1,024 descriptors: the
    writer child must not wait on select.select (which refuses them) and die with the record."""
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = 1200
    if hard != resource.RLIM_INFINITY and hard < want:
        pytest.skip(f"RLIMIT_NOFILE hard limit {hard} < {want}: cannot hold descriptors past 1,024")
    if soft != resource.RLIM_INFINITY and soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
    held = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(1100)]
    try:
        assert max(s.fileno() for s in held) > 1024
        rec = FlightRecorder(tmp_path / "run.mcap", MISSION, mode="process")
        for k in range(50):
            rec.tick(k * 20_000_000, k, [1], p_hat=np.full((1, 2), float(k)), v_hat=np.zeros((1, 2)))
        stats = rec.close()
    finally:
        for s in held:
            s.close()
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    assert stats.by_kind["estimate"] == 50
    with open_record(tmp_path / "run.mcap") as r:
        assert sorted(row["tick"] for row in r.rows("estimate")) == list(range(50))


def test_process_mode_dead_writer_error_names_how_it_died(tmp_path: Path) -> None:
    rec = FlightRecorder(tmp_path / "run.mcap", MISSION, mode="process")
    rec.event("phase", "one")
    os.kill(rec._pid, signal.SIGKILL)
    with pytest.raises(RecordError, match="killed by signal 9"):
        rec.close()
