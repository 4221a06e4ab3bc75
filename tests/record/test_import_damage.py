"""`swarm-mav import` reports the damage of real logs instead of importing it silently: position jumps,
backward time, NaN/Inf positions, truncation, dataflash bad headers, and the EKF velocity (or why
there is none). The logs are written here byte by byte with the formats' own encoders (pymavlink's
MAVLink 2 packer for the tlog, the ULog and dataflash layouts of PX4's and ArduPilot's docs), so the
damage and the expected numbers are known independently of the importer."""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from test_record_import import _bin, _ulog
from test_record_report import _filterpy_reference

from swarm_mav.cli import main as cli_main
from swarm_mav.record import schema
from swarm_mav.record.importers import import_log
from swarm_mav.record.reader import open_record
from swarm_mav.report.flight_report import (
    DEFAULT_ACCEL_NOISE_STD_MPS2,
    DEFAULT_POSITION_NOISE_STD_M,
    SETTLE_SAMPLES,
    make_report,
)

RADIUS_M, OMEGA = 15.0, 0.2  # a 3 m/s circle: never 5 m between two samples, so only the injected jump is one
JUMP_AT_S, JUMP_M = 30.0, 546.0
BACK_AT_S, BACK_S = 50.0, 1.2


def _circle(t: float) -> tuple[float, float, float, float]:
    return (RADIUS_M * math.cos(OMEGA * t), RADIUS_M * math.sin(OMEGA * t),
            -RADIUS_M * OMEGA * math.sin(OMEGA * t), RADIUS_M * OMEGA * math.cos(OMEGA * t))


def _tlog(duration_s: float = 80.0) -> tuple[bytes, list[int]]:
    """A tlog of one armed copter on a circle at 10 Hz, disarmed at the end. At JUMP_AT_S its position
    steps JUMP_M north (an estimator reset: it stays there, the velocity does not change; one sample is
    missing, so the step takes 0.2 s); at BACK_AT_S its time_boot_ms steps back BACK_S while the
    receive time goes on. Returns the bytes and the byte offsets of the LOCAL_POSITION_NED packets."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    mav = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    out, starts = bytearray(), []

    def put(t_rx: float, msg: object) -> None:
        out.extend(struct.pack(">Q", int(round((1.7e9 + t_rx) * 1e6))))
        if msg.get_type() == "LOCAL_POSITION_NED":  # type: ignore[attr-defined]
            starts.append(len(out))
        out.extend(msg.pack(mav))  # type: ignore[attr-defined]

    for k in range(int(duration_s * 10) + 1):
        t = k / 10
        if abs(t - (JUMP_AT_S - 0.1)) < 1e-9:
            continue
        if k % 10 == 0:
            armed = 128 if t < duration_s else 0
            put(t, mav.heartbeat_encode(2, 3, 1 | armed, 4, 4))
        # after BACK_AT_S the stamps run 1.3 s behind, so the sample after BACK_AT_S is stamped BACK_S before it
        boot_ms = int(round(t * 1000)) - (int(round((BACK_S + 0.1) * 1000)) if t > BACK_AT_S + 1e-9 else 0)
        x, y, vx, vy = _circle(t)
        if t >= JUMP_AT_S:
            x += JUMP_M
        put(t, mav.local_position_ned_encode(boot_ms, x, y, -10.0, vx, vy, 0.0))
    return bytes(out), starts


@pytest.fixture(scope="module")
def damaged_tlog(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[int]]:
    path = tmp_path_factory.mktemp("tlog") / "quadplane.tlog"
    data, starts = _tlog()
    path.write_bytes(data)
    return path, starts


def test_jump_and_backward_time_are_counted_and_reported(damaged_tlog, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    src, _ = damaged_tlog
    out = tmp_path / "q.mcap"
    assert cli_main(["import", str(src), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "1 position jumps (largest 546 m in 0.20 s at 30.0 s, vehicle 1)" in text
    # the clock goes back 1.2 s after 50.0 s: the 12 samples stamped 48.8 .. 49.9 s are dropped, and the
    # one stamped 50.0 s again is a duplicate
    assert ("1 backward time steps (largest 1.20 s at 50.0 s, vehicle 1; 12 samples older than the newest "
            "dropped)") in text
    assert "1 duplicate timestamps" in text and "truncated" not in text
    with open_record(out) as r:
        tel = r.series("telemetry")[1]
        before, after = np.array(_circle(JUMP_AT_S - 0.2)[:2]), np.array(_circle(JUMP_AT_S)[:2]) + [JUMP_M, 0]
        step_m = float(np.linalg.norm(after - before))  # the step and 0.2 s of the circle
        assert r.mission["extra"]["import"]["position_jumps"] == [[1, 30.0, pytest.approx(step_m, abs=2e-3), 0.2]]
        events = [str(e.get("text", "")) for e in r.topic(schema.EVENTS_TOPIC)]
    assert np.all(np.diff(tel["t_ns"]) > 0)
    assert len(tel["t_ns"]) == 801 - 1 - 12 - 1
    assert any(f"position jump of {step_m:.1f} m in 0.20 s" in e for e in events)
    assert any("time went back 1.20 s; 12 older samples dropped" in e for e in events)


def test_report_restarts_the_observer_at_the_jump(damaged_tlog, tmp_path: Path) -> None:
    src, _ = damaged_tlog
    rec = tmp_path / "q.mcap"
    import_log(src, rec)
    metrics = make_report(rec, tmp_path / "rep")
    (comp,) = metrics["kalman_vs_autopilot"]
    # at the jump, and at the first sample after the step back (stamped 50.1 s, 1.3 s after 50.0 s in truth)
    assert comp["observer_restarts_s"] == [pytest.approx(JUMP_AT_S, abs=1e-6), pytest.approx(BACK_AT_S + 0.1, abs=1e-6)]
    with open_record(rec) as r:
        tel = r.series("telemetry")[1]
        ap = r.series("autopilot_estimate")[1]
    t_s, z = tel["t_ns"] / 1e9, tel["position_vehicle"]
    k_jump = int(np.flatnonzero(np.isclose(t_s, JUMP_AT_S))[0])
    k_back = int(np.flatnonzero(np.isclose(t_s, BACK_AT_S + 0.1))[0])
    _, first = np.unique(ap["t_ns"], return_index=True)  # the stamp repeated after the back step: its first
    assert np.array_equal(ap["t_ns"][first], tel["t_ns"])
    v_true = ap["velocity_ned"][first, :2]  # the circle's velocity at each sample, as the autopilot logged it
    used = np.ones(t_s.size, dtype=bool)
    for k in (0, k_jump, k_back):
        used[k:k + SETTLE_SAMPLES] = False
    q, r_ = DEFAULT_ACCEL_NOISE_STD_MPS2 ** 2, DEFAULT_POSITION_NOISE_STD_M ** 2
    v_restart = _filterpy_reference(t_s, z, q, r_, {k_jump: True, k_back: True})
    v_smeared = _filterpy_reference(t_s, z, q, r_)
    err_h = np.linalg.norm(v_restart[used, :2] - v_true[used], axis=1)
    smeared_h = np.linalg.norm(v_smeared[used, :2] - v_true[used], axis=1)
    h = comp["horizontal_error_mps"]
    assert h["rmse"] == pytest.approx(float(np.sqrt(np.mean(err_h ** 2))), rel=1e-5)
    assert h["median"] == pytest.approx(float(np.median(err_h)), rel=1e-5)
    assert h["p95"] == pytest.approx(float(np.percentile(err_h, 95)), rel=1e-5)
    # not smeared: through the jump, an observer that is not restarted sees over 100 m/s
    assert smeared_h.max() > 100 and float(np.sqrt(np.mean(smeared_h ** 2))) > 10 * h["rmse"]
    assert h["rmse"] < 0.3 and h["p95"] < 0.5
    assert comp["median_abs_error_mps"]["north"] <= comp["p95_abs_error_mps"]["north"]
    page = (tmp_path / "rep" / "report.html").read_text()  # the verdict leads with the damage
    assert "Imported tlog: 1 position jump, 1 step back in time; 0 corrupt packets." in page
    assert f"median {h['median']:.3f}" in page and "2 observer restarts" in page


def test_a_cut_tlog_says_where_and_how_much(damaged_tlog, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src, starts = damaged_tlog
    data = src.read_bytes()
    packet = starts[400]  # a MAVLink 2 LOCAL_POSITION_NED packet: 10 header + payload + 2 CRC bytes
    assert data[packet] == 0xFD
    whole = 10 + data[packet + 1] + 2  # MAVLink 2 trims the payload's trailing zeros; byte 1 is its length
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[:packet + 11])
    assert cli_main(["import", str(cut), "-o", str(tmp_path / "c.mcap")]) == 0
    text = capsys.readouterr().out
    assert f"starts at byte {packet:,} of {packet + 11:,} and {whole - 11} bytes of it are missing" in text
    assert "still armed when the log ends" in text and "the rest of the flight" in text


def test_nan_and_inf_ulog_positions_are_dropped_and_the_report_runs(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    nan, inf = float("nan"), float("inf")
    samples = [(1_000_000 + 100_000 * k, 0.1 * k, 0.0, -2.0, 1.0, 0.0, 0.0) for k in range(40)]
    samples[3] = (samples[3][0], nan, nan, nan, nan, nan, nan)  # PX4 before the estimator has a position
    samples[10] = (samples[10][0], inf, 0.0, -2.0, 1.0, 0.0, 0.0)
    samples[20] = (samples[20][0], 2.0, 0.0, -inf, 1.0, nan, 0.0)
    src = tmp_path / "nan.ulg"
    src.write_bytes(_ulog(samples))
    rec = tmp_path / "nan.mcap"
    assert cli_main(["import", str(src), "-o", str(rec)]) == 0
    assert "3 NaN/Inf positions and 2 NaN/Inf velocities dropped" in capsys.readouterr().out
    with open_record(rec) as r:
        p = r.series("telemetry")[1]["position_vehicle"]
    assert p.shape[0] == 37 and np.isfinite(p).all()
    assert cli_main(["report", str(rec), "--out", str(tmp_path / "rep")]) == 0
    metrics = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert metrics["import"]["nonfinite_positions"] == 3


def test_all_nan_ulog_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    nan = float("nan")
    src = tmp_path / "allnan.ulg"
    src.write_bytes(_ulog([(1_000_000 + 100_000 * k, nan, nan, nan, nan, nan, nan) for k in range(10)]))
    assert cli_main(["import", str(src), "-o", str(tmp_path / "o.mcap")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "10 position messages, 10 of them NaN or Inf" in err


def _cut_import(tmp_path: Path, capsys: pytest.CaptureFixture[str], data: bytes, name: str,
                message: int, keep: int) -> None:
    """Cut `data` `keep` bytes into its last message (`message` bytes long); the import says so exactly."""
    last = len(data) - message
    src = tmp_path / name
    src.write_bytes(data[:last + keep])
    assert cli_main(["import", str(src), "-o", str(tmp_path / "o.mcap")]) == 0
    text = capsys.readouterr().out
    assert f"starts at byte {last:,} of {last + keep:,} and {message - keep} bytes of it are missing" in text


def test_a_cut_ulog_says_where_and_how_much(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _ulog([(1_000_000 + 100_000 * k, 0.1 * k, 0.0, -2.0, 1.0, 0.0, 0.0) for k in range(40)])
    _cut_import(tmp_path, capsys, data, "cut.ulg", 3 + 2 + 8 + 6 * 4, 20)  # header, msg_id, timestamp, 6 floats
    whole = tmp_path / "whole.ulg"
    whole.write_bytes(data)
    assert cli_main(["import", str(whole), "-o", str(tmp_path / "w.mcap")]) == 0
    assert "truncated" not in capsys.readouterr().out


# ------------------------------------------------------------------ dataflash
_HEAD = b"\xa3\x95"


def _fmt(type_id: int, name: bytes, fmt: bytes, labels: bytes) -> bytes:
    sizes = {"Q": 8, "I": 4, "B": 1, "c": 2, "C": 2, "f": 4, "i": 4, "L": 4}
    length = 3 + sum(sizes[ch] for ch in fmt.decode())
    return _HEAD + bytes([0x80]) + struct.pack("<BB4s16s64s", type_id, length, name, fmt, labels)


def _ekf1_bin(n: int) -> bytes:
    """Copter 3.3's EKF1 layout (LogStructure: QccCffffffccc, TimeUS,Roll,Pitch,Yaw,VN,VE,VD,PN,PE,PD,GX,GY,GZ)."""
    body = [_fmt(150, b"EKF1", b"QccCffffffccc", b"TimeUS,Roll,Pitch,Yaw,VN,VE,VD,PN,PE,PD,GX,GY,GZ")]
    for k in range(n):
        t = 0.1 * k
        body.append(_HEAD + bytes([150]) + struct.pack("<QhhHffffffhhh", 5_000_000 + 100_000 * k, 0, 0, 0,
                                                       1.5, -0.5, 0.0, 1.5 * t, -0.5 * t, -10.0, 0, 0, 0))
    return b"".join(body)


def test_old_copter_ekf1_velocity_is_the_reference(tmp_path: Path) -> None:
    src = tmp_path / "copter33.BIN"
    src.write_bytes(_ekf1_bin(100))
    rep, _ = import_log(src, tmp_path / "e.mcap")
    assert rep.position_source == "EKF1" and rep.velocity_source == "EKF1" and rep.autopilot_estimates == 100
    metrics = make_report(tmp_path / "e.mcap", tmp_path / "rep")
    (comp,) = metrics["kalman_vs_autopilot"]
    assert comp["autopilot_source"] == "EKF1"
    # a straight line at (1.5, -0.5) m/s: the position-only observer converges on the EKF's velocity
    assert comp["horizontal_error_mps"]["median"] < 0.05


def test_no_ekf_velocity_says_why(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    body = [_fmt(170, b"POS", b"QLLf", b"TimeUS,Lat,Lng,Alt")]
    for k in range(50):
        body.append(_HEAD + bytes([170]) + struct.pack("<QLLf", 1_000_000 + 200_000 * k,
                                                       int(-35.36e7) & 0xFFFFFFFF, int(149.16e7), 584.0 + 0.1 * k))
    src = tmp_path / "pos_only.bin"
    src.write_bytes(b"".join(body))
    rec = tmp_path / "p.mcap"
    assert cli_main(["import", str(src), "-o", str(rec)]) == 0
    assert "0 autopilot velocity estimates (the log has no EKF1, NKF1 or XKF1 records" in capsys.readouterr().out
    metrics = make_report(rec, tmp_path / "rep")
    assert metrics["kalman_vs_autopilot"] == []
    assert "no EKF1, NKF1 or XKF1" in metrics["velocity_reference_absent"]["1"]
    assert any("no autopilot velocity to measure the observer against" in w for w in metrics["warnings"])


def test_ekf2_and_ekf3_in_one_log_import_one_stream(tmp_path: Path) -> None:
    """ArduPilot logs both EKFs when both run; interleaving them would zig-zag the positions."""
    labels = b"TimeUS,C,VN,VE,VD,PN,PE,PD"
    body = [_fmt(200, b"XKF1", b"QBffffff", labels), _fmt(201, b"NKF1", b"QBffffff", labels)]
    for k in range(60):
        t_us = 1_000_000 + 100_000 * k
        body.append(_HEAD + bytes([200]) + struct.pack("<QBffffff", t_us, 0, 1.0, 0, 0, 0.1 * k, 0, -5))
        body.append(_HEAD + bytes([201]) + struct.pack("<QBffffff", t_us + 500, 0, 1.0, 0, 0, 0.1 * k + 3, 0, -5))
    src = tmp_path / "both.bin"
    src.write_bytes(b"".join(body))
    rep, _ = import_log(src, tmp_path / "b.mcap")
    assert rep.position_source == "XKF1" and rep.position_samples == 60 and rep.position_jumps == []


def test_dataflash_bad_headers_are_counted_not_printed(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    recs = [(10_000_000 + 40_000 * k, 2.0, 0.0, 0.0, 0.08 * k, 1.0, -5.0) for k in range(60)]
    src = tmp_path / "garbage.bin"
    src.write_bytes(_bin(recs, garbage_at=10))  # 40 bytes of garbage after record 10
    capfd.readouterr()
    assert cli_main(["import", str(src), "-o", str(tmp_path / "g.mcap")]) == 0
    out, err = capfd.readouterr()
    assert "bad header" not in err and err == ""
    # DFReader reports each byte of the garbage block that does not start a header: 40 of them
    assert "DFReader found 40 bad headers (counted above, not printed)" in out


def test_a_cut_dataflash_log_says_where_and_how_much(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    recs = [(10_000_000 + 40_000 * k, 2.0, 0.0, 0.0, 0.08 * k, 1.0, -5.0) for k in range(60)]
    _cut_import(tmp_path, capsys, _bin(recs, garbage_at=-1), "cut.bin", 3 + 8 + 1 + 24, 7)


def test_a_log_too_short_for_the_observer_to_settle_still_reports(tmp_path: Path) -> None:
    """Found by the fuzz test: 4 samples leave nothing to compare after the observer's settling
    samples; the report said NaN and then failed writing metrics.json."""
    src = tmp_path / "short.ulg"
    src.write_bytes(_ulog([(1_000_000 + 100_000 * k, 0.1 * k, 0.0, -2.0, 1.0, 0.0, 0.0) for k in range(4)]))
    import_log(src, tmp_path / "s.mcap")
    metrics = make_report(tmp_path / "s.mcap", tmp_path / "rep")
    assert metrics["kalman_vs_autopilot"] == []
    assert f"once the observer has settled ({SETTLE_SAMPLES} samples" in metrics["velocity_reference_absent"]["1"]
