"""`swarm-mav import`: the real ArduCopter tlog, small synthetic ULog and dataflash BIN, bad logs."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from swarm_mav.cli import main as cli_main
from swarm_mav.errors import RecordError
from swarm_mav.record.importers import import_log
from swarm_mav.record.reader import open_record

REPO = Path(__file__).resolve().parents[2]
REAL_TLOG = REPO / ".." / "shared" / "data" / "arducopter_real_flight.tlog"
needs_real_tlog = pytest.mark.skipif(
    not REAL_TLOG.is_file(), reason=f"real flight log absent: {REAL_TLOG} (see ../shared/data/README.md)")


@pytest.fixture(scope="module")
def real_import(tmp_path_factory: pytest.TempPathFactory):
    if not REAL_TLOG.is_file():
        pytest.skip(f"real flight log absent: {REAL_TLOG}")
    out = tmp_path_factory.mktemp("real") / "flight.mcap"
    report, stats = import_log(REAL_TLOG, out)
    return report, stats, out


@needs_real_tlog
def test_real_tlog_survives_its_damage_and_counts_it(real_import) -> None:
    report, stats, out = real_import
    # measured 2026-12-13: 1314 BAD_DATA packets, 1 reboot, 6 gaps (longest 65.7 s), 0 duplicates
    assert 1250 <= report.corrupt_packets <= 1380
    assert report.reboots == 1
    assert 64.0 <= report.longest_gap_s <= 68.0
    assert 4 <= len(report.gaps) <= 8
    assert report.duplicate_timestamps == 0
    assert report.position_source == "LOCAL_POSITION_NED"
    assert report.sysids == [1]
    assert 1100 <= report.position_samples <= 1200
    assert stats.dropped == 0
    with open_record(out) as r:
        assert r.complete and r.source == "import"
        tel = r.series("telemetry")[1]
        ap = r.series("autopilot_estimate")[1]
    t = tel["t_ns"]
    assert np.all(np.diff(t) > 0)  # monotonic log time across the reboot
    # log time is the boot clock: the first LOCAL_POSITION_NED is at time_boot_ms 226437 of the second
    # boot, shifted by the first boot's last time (279.4 s) minus the second boot's first (18.95 s),
    # plus the radio silence across the reboot (receive times: about 18.5 s)
    base_ns = (226_437 + 279_402 - 18_950) * 1e6
    assert 10e9 < t[0] - base_ns < 30e9
    # within a boot, log time and receive time advance together (no drift from the unwrapping)
    lag_s = (t - tel["receive_ns"]) / 1e9
    assert np.ptp(lag_s) < 3.0
    assert len(tel["t_ns"]) == report.position_samples
    assert set(ap["source"]) == {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"}
    # positions stay in a ~40 m radius (README); the autopilot's top speed is about 8 m/s
    assert np.nanmax(np.linalg.norm(tel["position_vehicle"][:, :2], axis=1)) < 60
    assert 6.0 < np.nanmax(np.linalg.norm(ap["velocity_ned"][:, :2], axis=1)) < 10.0


@needs_real_tlog
def test_import_cli_prints_the_damage(real_import, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.mcap"
    assert cli_main(["import", str(REAL_TLOG), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "1 reboots" in text and "corrupt packets" in text and "longest 65.7 s" in text
    assert out.is_file()


def test_empty_tlog_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    assert cli_main(["import", str(empty), "-o", str(tmp_path / "o.mcap")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the log is empty" in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("noise.tlog", bytes(range(256)) * 8, "holds no position messages"),
        ("flight.csv", b"a,b\n", "unknown log format"),
        ("notulog.ulg", b"this is not a ulog file at all", "pyulog cannot read it"),
    ],
)
def test_bad_logs_raise_record_errors(tmp_path: Path, name: str, content: bytes, match: str) -> None:
    src = tmp_path / name
    src.write_bytes(content)
    with pytest.raises(RecordError, match=match):
        import_log(src, tmp_path / "o.mcap")


def test_missing_log_is_a_record_error(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="no such file"):
        import_log(tmp_path / "gone.tlog", tmp_path / "o.mcap")


# ------------------------------------------------------------------ synthetic ULog (hand-built)
def _ulog(samples: list[tuple[int, float, float, float, float, float, float]]) -> bytes:
    """A minimal valid ULog (PX4 docs, "ULog File Format"): header, flag bits, one format, one
    subscription, data messages of vehicle_local_position."""
    def msg(kind: str, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), ord(kind)) + payload

    out = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0)
    out += msg("B", bytes(16) + bytes(24))
    out += msg("F", b"vehicle_local_position:uint64_t timestamp;float x;float y;float z;"
                    b"float vx;float vy;float vz;")
    out += msg("A", struct.pack("<BH", 0, 7) + b"vehicle_local_position")
    for s in samples:
        out += msg("D", struct.pack("<H", 7) + struct.pack("<Q6f", *s))
    return out


def test_ulog_import_positions_velocity_gap_and_duplicate(tmp_path: Path) -> None:
    # 10 Hz for 2 s, a 4.1 s gap (2.9 s -> 7.0 s), 10 Hz for 1 s; one duplicated timestamp; vx = 1 m/s
    ts = [1_000_000 + 100_000 * k for k in range(20)] + [7_000_000 + 100_000 * k for k in range(10)]
    samples = [(t, (t - 1e6) / 1e6, 0.5, -2.0, 1.0, 0.0, 0.0) for t in ts]
    samples.insert(5, samples[4])
    src = tmp_path / "flight.ulg"
    src.write_bytes(_ulog(samples))
    report, _ = import_log(src, tmp_path / "u.mcap")
    assert report.format == "ulg" and report.position_source == "vehicle_local_position"
    assert report.position_samples == 30 and report.duplicate_timestamps == 1
    assert report.reboots == 0 and report.corrupt_packets == 0
    assert [round(g[1], 3) for g in report.gaps] == [4.1]
    with open_record(tmp_path / "u.mcap") as r:
        tel = r.series("telemetry")[1]
        ap = r.series("autopilot_estimate")[1]
    assert tel["t_ns"][0] == 1_000_000_000 and tel["time_boot_ms"][-1] == 7900
    assert np.allclose(tel["position_vehicle"][:, 0], (np.array(ts) - 1e6) / 1e6, atol=1e-6)
    assert np.allclose(ap["velocity_ned"][:, 0], 1.0)


# ------------------------------------------------------------------ synthetic dataflash BIN
_HEAD = b"\xa3\x95"


def _bin(records: list[tuple[int, float, float, float, float, float, float]], garbage_at: int) -> bytes:
    """A dataflash log: an FMT record defining XKF1 (ArduPilot LogStructure.h field names), then
    XKF1 records, with a block of garbage inserted after record `garbage_at`."""
    fmt = _HEAD + bytes([0x80]) + struct.pack("<BB4s16s64s", 200, 3 + 8 + 1 + 24, b"XKF1", b"QBffffff",
                                              b"TimeUS,C,VN,VE,VD,PN,PE,PD")
    body = [fmt]
    for k, (t_us, vn, ve, vd, pn, pe, pd) in enumerate(records):
        body.append(_HEAD + bytes([200]) + struct.pack("<QBffffff", t_us, 0, vn, ve, vd, pn, pe, pd))
        if k == garbage_at:
            body.append(b"\x00\x11\x22\x33" * 10)
    return b"".join(body)


def test_bin_import_counts_corruption_and_a_reboot(tmp_path: Path) -> None:
    recs = [(10_000_000 + 40_000 * k, 2.0, 0.0, 0.0, 0.08 * k, 1.0, -5.0) for k in range(60)]
    recs += [(500_000 + 40_000 * k, 2.0, 0.0, 0.0, 5.0 + 0.08 * k, 1.0, -5.0) for k in range(60)]  # reboot
    src = tmp_path / "00000001.BIN"
    src.write_bytes(_bin(recs, garbage_at=10))
    report, _ = import_log(src, tmp_path / "b.mcap")
    assert report.format == "bin" and report.position_source == "XKF1"
    assert report.reboots == 1
    assert report.corrupt_packets >= 1
    assert report.position_samples == 120
    with open_record(tmp_path / "b.mcap") as r:
        t = r.series("telemetry")[1]["t_ns"]
    assert np.all(np.diff(t) > 0)  # unwrapped across the reboot


@needs_real_tlog
def test_real_tlog_is_cut_and_says_where(real_import) -> None:
    """The real tlog is 665 x 4096 bytes: it was cut at a block boundary, inside its last packet."""
    report, _, _ = real_import
    data = REAL_TLOG.read_bytes()
    assert len(data) % 4096 == 0
    # independently: the packet that starts 11 bytes before the end (MAVLink 1: 0xFE, payload length)
    start = len(data) - 11
    assert data[start] == 0xFE and 6 + data[start + 1] + 2 > 11
    missing = 6 + data[start + 1] + 2 - 11
    assert f"starts at byte {start:,} of {len(data):,} and {missing} bytes of it are missing" in report.truncated
    assert "still armed" not in report.truncated  # the flight ended disarmed: only the last packet is lost


@needs_real_tlog
def test_real_tlog_cut_in_half_says_the_flight_is_missing(tmp_path: Path) -> None:
    from pymavlink import mavutil

    data = REAL_TLOG.read_bytes()
    half = tmp_path / "half.tlog"
    half.write_bytes(data[: len(data) // 2 + 5])
    # independently of the importer: the last autopilot HEARTBEAT before the cut says armed
    conn = mavutil.mavlink_connection(str(half), robust_parsing=True, dialect="ardupilotmega")
    armed = None
    while (m := conn.recv_match(type="HEARTBEAT")) is not None:
        if m.get_srcComponent() == 1 and m.type != 6:
            armed = bool(m.base_mode & 128)
    conn.close()
    assert armed is True
    report, _ = import_log(half, tmp_path / "half.mcap")
    assert "the file ends inside a message" in report.truncated
    assert "still armed when the log ends" in report.truncated and "is not in the log" in report.truncated
    assert report.duration_s < 100  # of the 575 s of positions in the whole log
