"""`run` against the built-in mock over real UDP flies what `simulate` predicts."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import MISSIONS

from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario
from swarm_mav.simulate import simulate


def test_paper_formation_lockstep_matches_simulate(fly) -> None:
    """docs/theory.md §7 (the paper's 6.1) flown over UDP at 50 Hz tracks the continuous closed loop to within the
    discretisation of the control rate, and is below 1e-3 m after 10 s."""
    path = MISSIONS / "paper_formation.yaml"
    summary, _, out = fly(path, lockstep=True)
    assert summary.reason == "completed", summary.text()
    assert summary.ticks == 1001 and summary.late_ticks == 0
    m = summary.metrics
    assert m is not None and m["velocity_source"] in ("mock truth", "estimate")
    t, err = np.array(m["t"]), np.array(m["formation_error"])
    assert t[-1] == pytest.approx(20.0)

    reference = simulate(build_scenario(load_mission(path)), sample_dt=0.1, loop="continuous")
    ref = np.interp(t, reference.t, reference.metrics()["formation_error"])
    # Zero-order hold of u at 50 Hz against the continuous law: the gap peaks in the first second,
    # where accelerations reach 66 m/s^2 (a 0.02 s hold of that is ~0.1 m of travel).
    assert np.abs(err - ref).max() < 0.15
    assert np.abs(err - ref)[t >= 5].max() < 0.01
    assert err[t >= 10].max() < 1e-3
    assert err[0] == pytest.approx(6.895, abs=0.02)  # docs/theory.md §7: 6.895 at t = 0
    assert 6.4 < m["settling_time_s"]["0.01"] < 7.2  # continuous: 6.81 s
    # and it is the sampled tick of `simulate --loop sampled`, flown over UDP: the same numbers
    sampled = simulate(build_scenario(load_mission(path)), sample_dt=0.1, loop="sampled")
    e_s = np.interp(t, sampled.t, sampled.metrics()["formation_error"])
    # (measured 0.06%: LOCAL_POSITION_NED carries float32); the held-u check is in tests/control
    assert np.abs(err / e_s - 1)[t <= 10].max() < 0.01


def test_paper_flocking_kalman_converges(fly) -> None:
    """docs/theory.md §7 (the paper's 6.2) with the Kalman observer: the distributed observer and the
    formation both settle.
    Measured: formation error 2e-11 m and reference estimate error < 1e-6 at 60 s."""
    summary, _, _ = fly(MISSIONS / "paper_flocking_kalman.yaml", lockstep=True)
    assert summary.reason == "completed", summary.text()
    m = summary.metrics
    t = np.array(m["t"])
    err = np.array(m["formation_error"])
    ref_err = np.array(m["reference_estimate_error"])
    assert err[t >= 40].max() < 1e-3
    assert ref_err[0] == pytest.approx(0.6, abs=0.01)  # v_hat_d(0) = 0 against |v_d(0)| = 0.6
    assert ref_err[t >= 40].max() < 1e-3
    # the flock moved by about the integral of v_d, (32, 8), from where it started
    moved = np.array(m["final_centroid"]) - np.mean(load_mission(MISSIONS / "paper_flocking_kalman.yaml")
                                                     .vehicles.initial_positions, axis=0)
    assert moved == pytest.approx([32.0, 8.0], abs=0.5)
