"""The certificate with the autopilot: Padé delay, the paper's spectrum as its ideal limit, the
delay margin against a time-domain flight with a true delay, and the ArduCopter flag / pass."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sitl_mock.vehicle_model import load_model
from swarm_mav.control.autopilot_certificate import (
    LoopModel,
    certify_with_autopilot,
    closed_loop_eigenvalues,
    pade,
)
from swarm_mav.control.certificate import certify
from swarm_mav.control.graph import Graph
from swarm_mav.identify.closed_loop import fly
from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"


@pytest.mark.parametrize("delay", [0.05, 0.2, 0.5])
def test_pade_matches_the_delay_phase_at_low_frequency(delay):
    A, B, C, D = pade(delay)
    for w in np.linspace(0.1, 2.0 / delay, 7):
        h = (C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B) + D)[0, 0]
        assert abs(h - np.exp(-1j * w * delay)) < 2e-3  # order 3: |error| ~ (wD)^7 / 10^5


def test_ideal_acceleration_loop_without_delay_is_the_papers_spectrum():
    """With p'' = u (ideal, no delay) the loop is A_eta: its spectrum is the certificate's blocks."""
    g = Graph.complete(4)
    k, gamma, c, xi1, xi2 = 2.0, 3.0, 1.0, 6.0, 5.0
    z, common = closed_loop_eigenvalues(g, np.full(4, k), np.full(4, gamma), c, np.full(4, xi1), np.full(4, xi2),
                                        LoopModel.ideal(), "acceleration", 0.0)
    cert = certify(g, np.full(4, k), np.full(4, gamma), c, xi1=np.full(4, xi1), xi2=np.full(4, xi2))
    assert np.max(z.real) == pytest.approx(cert.decay_rate, abs=1e-9)
    ours = np.sort_complex(np.round(np.concatenate([z, common]), 8))
    disc = np.sqrt(complex(xi1 * xi1 / 4 - xi2))
    lr = np.linalg.eigvals(-c * g.laplacian)  # -c L: one 0 (the translation, dropped), three -c N
    expected = np.concatenate([np.full(4, -k), lr[np.abs(lr) > 1e-9], np.full(4, -gamma),
                               np.repeat([-xi1 / 2 + disc, -xi1 / 2 - disc], 4)])
    assert len(ours) == len(expected)
    assert np.allclose(np.sort_complex(np.round(expected, 8)), ours, atol=1e-6)


def _margin_case():
    sc = build_scenario(load_mission(MISSIONS / "arducopter_triangle_acceleration.yaml"), check=False)
    model = replace(load_model("arducopter"), max_jerk_mps3=0.0, vel_error_std_mps=0.0, wander_std_m=0.0)
    law = sc.law
    ap = certify_with_autopilot(law.graph, law.k, law.gamma, law.c, sc.xi1, sc.xi2,
                                LoopModel.from_vehicle_model(model), "acceleration", sc.dt_s,
                                sc.certificate.decay_rate)
    return sc, model, ap


def test_delay_margin_agrees_with_a_flight_with_a_true_delay():
    """Below the margin a small disturbance decays; well beyond it, it grows (exact delay line,
    sampled control: an independent check of the Padé analysis)."""
    sc, model, ap = _margin_case()
    assert ap.stable and ap.delay_margin_s is not None and 0.05 < ap.delay_margin_s < 1.0
    # start the vehicles 0.3 m off the formation: small signals, no saturation
    m = sc.mission
    p0 = np.asarray(sc.law.formation.delta(0.0)) + np.array([[0.3, 0.0], [0.0, -0.2], [-0.1, 0.1]])
    small = replace(sc, p0=p0, p_hat0=p0.copy())
    extra = ap.delay_margin_s

    def final_error(delay: float) -> float:
        f = fly(small, replace(model, delay_s=model.delay_s + delay), duration_s=25.0)
        return float(f.formation_error[-25:].max())

    assert final_error(0.6 * extra) < 0.05
    assert final_error(extra + 0.25) > 0.3
    assert m.setpoint.mode == "acceleration"


def _check(mission: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm_mav.cli", "check", str(mission)], capture_output=True,
                          text=True, timeout=120, check=False, cwd=ROOT)


def test_check_flags_the_arducopter_acceleration_triangle_and_passes_the_velocity_one():
    acc = _check(MISSIONS / "arducopter_triangle_acceleration.yaml")
    assert acc.returncode == 0, acc.stderr
    assert "with the arducopter autopilot (acceleration setpoints" in acc.stdout
    assert "warning: oscillatory with the arducopter autopilot" in acc.stdout
    assert "k = 2, gamma = 3, c = 1" in acc.stdout  # names the gains
    assert "delay margin" in acc.stdout and "ideal -2" in acc.stdout
    vel = _check(MISSIONS / "arducopter_triangle_velocity.yaml")
    assert vel.returncode == 0, vel.stderr
    assert "with the arducopter autopilot (velocity setpoints" in vel.stdout
    assert "warning" not in vel.stdout
    assert vel.stdout.strip().endswith("ok: valid and certified stable")


def test_check_refuses_an_unstable_loop_with_a_chosen_model(tmp_path):
    slow = tmp_path / "slow.yaml"
    slow.write_text("name: slow\ndelay_s: 0.6\nvel_p: 2\naccel_gain: 1\n")
    r = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "check",
                        str(MISSIONS / "arducopter_triangle_acceleration.yaml"), "--vehicle-model", str(slow)],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 1
    assert "unstable with the slow autopilot in acceleration mode" in r.stderr
