"""`swarm-mav simulate MISSION --out DIR`: metrics.json, figures, progress and summary."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
KEYS = {"t", "formation_error", "velocity_estimate_error", "velocity_tracking_error",
        "reference_estimate_error", "settling_time_s", "decay_rate", "final_positions"}


def _run(mission, out, *extra):
    path = ROOT / "missions" / mission
    if not path.exists():
        pytest.skip(f"{path} absent")
    script = Path(sys.executable).with_name("swarm-mav")  # the installed console script
    command = [str(script)] if script.exists() else [sys.executable, "-m", "swarm_mav.cli"]
    return subprocess.run([*command, "simulate", str(path), "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=300)


def test_simulate_paper_flocking(tmp_path):
    r = _run("paper_flocking.yaml", tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(m) >= KEYS
    t = np.asarray(m["t"])
    np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-9)
    assert t[-1] == pytest.approx(60.0)
    for key in ("formation_error", "velocity_estimate_error", "velocity_tracking_error", "reference_estimate_error"):
        assert len(m[key]) == len(t)
    assert set(m["settling_time_s"]) == {"0.01", "0.001"}
    assert m["settling_time_s"]["0.01"] == pytest.approx(32.4, abs=0.1)
    assert np.asarray(m["final_positions"]).shape == (6, 2)
    for name in ("velocity_estimate_error", "formation_error", "estimated_velocities", "trajectories",
                 "reference_estimates"):
        png = tmp_path / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert "simulating" in r.stderr and "100%" in r.stderr  # progress
    assert "final centroid: (31.76, 8.00)" in r.stdout and "settled below 0.01 m" in r.stdout


def test_simulate_dt_and_kalman(tmp_path):
    r = _run("paper_flocking_kalman.yaml", tmp_path, "--dt", "0.5", "--no-figures", "--quiet")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    np.testing.assert_allclose(np.diff(m["t"]), 0.5, atol=1e-9)
    assert m["loop"] == "sampled" and m["formation_error"][-1] < 1e-3
    assert not (tmp_path / "trajectories.png").exists()


def test_simulate_rejects_bad_dt(tmp_path):
    r = _run("paper_formation.yaml", tmp_path, "--dt", "0")
    assert r.returncode == 1 and "--dt must be a number of seconds > 0" in r.stderr and "Traceback" not in r.stderr
