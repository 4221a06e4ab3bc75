"""`swarm-mav report`: simulate records (paper numbers), imported real flight (Kalman vs autopilot), HTML."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from swarm_mav.cli import main as cli_main
from swarm_mav.record.importers import import_log
from swarm_mav.record.reader import open_record
from swarm_mav.record.writer import FlightRecorder
from swarm_mav.report.flight_report import (
    DEFAULT_ACCEL_NOISE_STD_MPS2,
    DEFAULT_POSITION_NOISE_STD_M,
    GAP_S,
    SETTLE_SAMPLES,
    make_report,
)

REPO = Path(__file__).resolve().parents[2]
REAL_TLOG = REPO / ".." / "shared" / "data" / "arducopter_real_flight.tlog"


def _html_is_self_contained(html: str, n_figures: int) -> None:
    assert html.count("src='data:image/png;base64,") == n_figures
    assert not re.search(r"""(src|href)=['"]?(https?:|//|file:)""", html)


@pytest.fixture(scope="module")
def simulated_record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from swarm_mav.commands.check import load_scenario
    from swarm_mav.record.sim import record_simulation
    from swarm_mav.simulate import simulate

    mission = REPO / "missions" / "paper_formation.yaml"
    result = simulate(load_scenario(str(mission), check=True), sample_dt=0.1, loop="auto")
    path = tmp_path_factory.mktemp("sim") / "run.mcap"
    record_simulation(path, mission.read_text(), result)
    return path


def test_report_on_a_simulate_record_matches_the_papers_numbers(simulated_record: Path, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    assert cli_main(["report", str(simulated_record), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    fe = metrics["swarm"]["formation_error_m"]
    # docs/theory.md §7 (Luenberger, paper gains): max_ij ||p_ij - delta_ij|| is 6.895 at t = 0 and 1.61e-8 at 20 s.
    # The report recomputes it from the recorded positions and the recorded mission's delta(t).
    assert fe["start"] == pytest.approx(6.895, abs=1e-3)
    assert fe["end"] == pytest.approx(1.61e-8, rel=0.05)
    assert metrics["swarm"]["vehicles"] == 6 and metrics["swarm"]["mission_rebuilt"] is True
    assert metrics["source"] == "simulate" and metrics["warnings"] == []
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["estimated_velocities.png", "formation_error.png", "separation.png", "trajectories.png",
                    "velocity_estimate_error.png"]
    html = (out / "report.html").read_text()
    _html_is_self_contained(html, len(pngs))
    assert "paper_formation" in html and "recorder dropped 0 records" in html


def test_report_on_an_interrupted_record_shows_the_warning(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = FlightRecorder(path, "name: cut\n", chunk_size=2000)
    for k in range(200):
        rec.telemetry_batch(k * 20_000_000, [1, 2], time_boot_ms=20 * k, position_vehicle=np.zeros((2, 3)),
                            position_mission=np.array([[k * 0.01, 0.0], [0.0, k * 0.01]]), tick=k)
        rec.tick(k * 20_000_000, k, [1, 2], p_hat=np.zeros((2, 2)), v_hat=np.zeros((2, 2)))
    rec.close()
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.7)])
    metrics = make_report(path, tmp_path / "rep")
    assert metrics["complete"] is False
    assert any("incomplete" in w for w in metrics["warnings"])
    assert "warning: " in (tmp_path / "rep" / "report.html").read_text()


def test_report_on_a_foreign_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_text("not mcap")
    assert cli_main(["report", str(bad), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not an MCAP file" in err


def _filterpy_reference(t_s: np.ndarray, z: np.ndarray, q_var: float, r_var: float,
                        restarts: dict[int, bool] | None = None) -> np.ndarray:
    """filterpy's KalmanFilter, written out independently of swarm_mav.control.observers. restarts:
    sample index -> keep the velocity (a jump) or start from rest (a gap); a new filter starts there."""
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter

    n = z.shape[1]
    out = np.zeros_like(z)
    restarts = {0: False, **(restarts or {})}
    kf = KalmanFilter(dim_x=2 * n, dim_z=n)
    for k in range(len(t_s)):
        if k in restarts:
            kf = KalmanFilter(dim_x=2 * n, dim_z=n)
            v0 = out[k - 1] if restarts[k] else np.zeros(n)
            kf.x = np.concatenate([z[k], v0])[:, None]
            kf.P = np.diag([r_var] * n + [25.0] * n)
            kf.H = np.hstack([np.eye(n), np.zeros((n, n))])
            kf.R = r_var * np.eye(n)
            out[k] = v0
            continue
        dt = t_s[k] - t_s[k - 1]
        kf.F = np.block([[np.eye(n), dt * np.eye(n)], [np.zeros((n, n)), np.eye(n)]])
        kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=q_var, block_size=n, order_by_dim=False)
        kf.predict()
        kf.update(z[k][:, None])
        out[k] = kf.x[n:, 0]
    return out


@pytest.mark.skipif(not REAL_TLOG.is_file(), reason=f"real flight log absent: {REAL_TLOG}")
def test_report_on_the_real_flight_compares_kalman_with_the_autopilot(tmp_path: Path) -> None:
    rec_path = tmp_path / "flight.mcap"
    import_log(REAL_TLOG, rec_path)
    out = tmp_path / "rep"
    metrics = make_report(rec_path, out)
    (comp,) = metrics["kalman_vs_autopilot"]
    rmse = comp["rmse_mps"]
    # measured 2026-12-13 with accel std 2.0 m/s^2, position std 0.1 m, u = 0:
    # north 0.360, east 0.319, down 0.286 m/s over 1126 samples
    assert rmse["north"] == pytest.approx(0.360, abs=0.03)
    assert rmse["east"] == pytest.approx(0.319, abs=0.03)
    assert rmse["down"] == pytest.approx(0.286, abs=0.03)
    assert comp["autopilot_source"] == "LOCAL_POSITION_NED" and 1100 <= comp["samples_in_rmse"] <= 1161
    assert metrics["import"]["reboots"] == 1
    # the same RMSE from filterpy directly, on the recorded samples
    with open_record(rec_path) as r:
        tel = r.series("telemetry")[1]
        ap = r.series("autopilot_estimate")[1]
    t_s, z = tel["t_ns"] / 1e9, tel["position_vehicle"]
    gaps = np.nonzero(np.diff(t_s) > GAP_S)[0] + 1
    assert metrics["import"]["position_jumps"] == []  # this log has gaps only: the observer restarts at each
    assert comp["observer_restarts_s"] == pytest.approx(list(t_s[gaps]), abs=1e-3)
    v_ref = _filterpy_reference(t_s, z, DEFAULT_ACCEL_NOISE_STD_MPS2**2, DEFAULT_POSITION_NOISE_STD_M**2,
                                {int(k): False for k in gaps})
    lpn = np.array([s == "LOCAL_POSITION_NED" for s in ap["source"]])
    assert np.array_equal(ap["t_ns"][lpn], tel["t_ns"])  # same messages, same times
    used = np.ones(len(t_s), dtype=bool)
    for s0 in np.concatenate([[0], np.nonzero(np.diff(t_s) > GAP_S)[0] + 1]):
        used[s0:s0 + SETTLE_SAMPLES] = False
    err = v_ref[used] - ap["velocity_ned"][lpn][used]
    ref_rmse = np.sqrt(np.mean(err**2, axis=0))
    assert np.allclose([rmse["north"], rmse["east"], rmse["down"]], ref_rmse, rtol=1e-6)
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["kalman_vs_autopilot_1.png", "trajectories.png"]
    html = (out / "report.html").read_text()
    _html_is_self_contained(html, 2)
    assert "boot clock reset" in html  # the import's damage report is among the events
