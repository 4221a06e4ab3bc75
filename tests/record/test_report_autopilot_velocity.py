"""`report` on a run record measures the observer's velocity against the autopilot's own EKF velocity
(the vx, vy, vz of the LOCAL_POSITION_NED frames the record kept), with the RMSE, median and 95th
percentile; where there is none it says why. Real ArduCopter and PX4 SITL flights (../shared) and a
mock flight with --no-velocity."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from swarm_mav.record.reader import open_record
from swarm_mav.report.flight_report import make_report

ROOT = Path(__file__).resolve().parents[2]
SITL = ROOT.parent / "shared" / "data" / "sitl"


def _independent_errors(path: Path, n: int) -> np.ndarray:
    """|v_hat - v_autopilot| (first n axes) at every tick of every vehicle, from the record's own tick numbers:
    the telemetry sample a tick folded is the last one tagged with that tick or an earlier one."""
    from pymavlink import mavutil

    mav = mavutil.mavlink.MAVLink(None)
    with open_record(path) as r:
        est, tel = r.series("estimate"), r.series("telemetry")
        vel: dict[tuple[int, int], np.ndarray] = {}
        for direction, _, _, data in r.raw_frames():
            if direction != "in":
                continue
            try:
                m = mav.decode(bytearray(data))
            except Exception:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                vel[(m.get_srcSystem(), int(m.time_boot_ms))] = np.array([m.vx, m.vy, m.vz])
    errs = []
    for s, e in est.items():
        tick_of_sample = tel[s]["tick"]
        for tick, v_hat in zip(e["tick"], e["v_hat"]):
            rows = np.flatnonzero((tick_of_sample >= 0) & (tick_of_sample <= tick))
            if rows.size == 0:
                continue
            v = vel.get((s, int(tel[s]["time_boot_ms"][rows[-1]])))
            if v is not None and np.isfinite(v).all():
                errs.append(float(np.linalg.norm(v_hat[:n] - v[:n])))
    return np.array(errs)


@pytest.mark.skipif(not SITL.is_dir(), reason=f"real SITL records absent: {SITL} (../shared/data/sitl)")
@pytest.mark.parametrize("name", ["px4_triangle_velocity.mcap", "arducopter_triangle_velocity.mcap"])
def test_real_sitl_observer_error_against_the_autopilot_ekf(name: str, tmp_path: Path) -> None:
    path = SITL / name
    metrics = make_report(path, tmp_path / "rep")
    ve = metrics["swarm"]["velocity_estimate_error_vs_autopilot_mps"]
    assert ve["source"].startswith("LOCAL_POSITION_NED")
    assert metrics["swarm"]["dimension"] == 2  # planar: the held z axis is not the observer's
    err = _independent_errors(path, 2)
    assert ve["samples"] == err.size
    assert ve["median"] == pytest.approx(float(np.median(err)), rel=1e-9)
    assert ve["p95"] == pytest.approx(float(np.percentile(err, 95)), rel=1e-9)
    assert ve["rmse"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-9)
    assert ve["median"] <= ve["p95"] <= ve["max"]
    # a position-only observer tracks a 1 m/s formation flight to a few tenths of a m/s
    assert 0.01 < ve["median"] < 0.5


def test_no_autopilot_velocity_says_why(fly_record, tmp_path: Path) -> None:
    metrics = make_report(fly_record, tmp_path / "rep")
    assert metrics["swarm"]["velocity_estimate_error_vs_autopilot_mps"] is None
    assert "carry NaN velocity" in metrics["swarm"]["velocity_reference_absent"]


@pytest.fixture
def fly_record(tmp_path: Path) -> Path:
    """A short lockstep flight of the built-in mock that sends NaN velocity (--no-velocity)."""
    from swarm_mav.cli import main as cli_main

    out = tmp_path / "run"
    mission = ROOT / "missions" / "paper_formation.yaml"
    import yaml

    data = yaml.safe_load(mission.read_text())
    data["duration_s"] = 2.0
    short = tmp_path / "short.yaml"
    short.write_text(yaml.safe_dump(data, sort_keys=False))
    assert cli_main(["run", str(short), "--lockstep", "--out", str(out), "--no-figures",
                     "--mock-arg=--prearm-s=0", "--mock-arg=--no-velocity"]) == 0
    return out / "run.mcap"
