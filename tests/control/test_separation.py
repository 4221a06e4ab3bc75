"""The sampled certificate with the disturbance state (swarm_mav.control.separation): the spectrum it
computes (controller ∪ filter error) against the eigenvalues of the whole augmented sampled loop,
built here independently, tick by tick, from the controller's own functions and a hand-written filter."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import linear_sum_assignment

from swarm_mav.control.controller import ControlLaw, ControllerState, advance, control_outputs
from swarm_mav.control.formation import ConstantFormation
from swarm_mav.control.graph import Graph
from swarm_mav.control.reference import ZeroReference
from swarm_mav.control.separation import separated_spectrum
from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario


def _filter_gain(dt: float, b: float, q_a: float, r: float, q_d: float) -> np.ndarray:
    """The steady-state gain of the [p, v, d] filter, from matrices written out here."""
    F = np.array([[1.0, dt, 0.5 * dt * dt * b], [0.0, 1.0, dt * b], [0.0, 0.0, 1.0]])
    G = np.array([[0.5 * dt * dt], [dt], [0.0]])
    Q = q_a * (G @ G.T)
    # d's continuous random walk through F: integrate F(s) e_d e_d' F(s)' over the period numerically
    s = np.linspace(0.0, dt, 2001)
    col = np.stack([0.5 * s * s * b, s * b, np.ones_like(s)], axis=1)
    Q += q_d * np.trapezoid(col[:, :, None] * col[:, None, :], s, axis=0)
    H = np.array([[1.0, 0.0, 0.0]])
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, np.array([[r]]))
    return (P @ H.T / (H @ P @ H.T + r)).ravel()


def _augmented_tick(law: ControlLaw, dt: float, b: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The (8N, 8N) map of one tick on [p, v, d, p̂, v̂, d̂, phi, phi_g]: plant with the disturbance,
    the law on (p, v̂), d̂ cancelled, the filter predicting with what was sent, ETD2 for phi."""
    N = law.n_vehicles
    m = 8 * N
    lin = ControlLaw(law.graph, law.k, law.gamma, law.c, ConstantFormation(np.zeros((N, m))), ZeroReference(m))
    p, v, d, ph, vh, dh, phi, phi_g = np.eye(m).reshape(8, N, m)
    state = ControllerState(phi, np.zeros((N, m)), phi_g, None, dt)
    out = control_outputs(state, 0.0, p, vh, lin)
    bb = b[:, None]
    u_sent = out.u - bb * dh
    a_true = u_sent + bb * d
    p1, v1 = p + dt * v + 0.5 * dt * dt * a_true, v + dt * a_true
    st1 = advance(state, out, dt, lin)
    pp = ph + dt * vh + 0.5 * dt * dt * (u_sent + bb * dh)  # predict with u sent and the estimate
    vp = vh + dt * (u_sent + bb * dh)
    y = p1 - pp
    Kb = K[:, :, None]  # (N, 3, 1) per-vehicle gain
    return np.concatenate([p1, v1, d, pp + Kb[:, 0] * y, vp + Kb[:, 1] * y, dh + Kb[:, 2] * y,
                           st1.phi, st1.phi_g], axis=0)


def _law(graph: Graph, k, gamma, c) -> ControlLaw:
    N = graph.n_vehicles
    return ControlLaw(graph, k, gamma, c, ConstantFormation(np.zeros((N, 2))), ZeroReference(2))


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
@pytest.mark.parametrize("case", ["triangle", "ring_mixed_gains"])
def test_separated_spectrum_is_the_augmented_loops(mode, case):
    if case == "triangle":
        law = _law(Graph.complete(3), 2.0, 3.0, 1.0)
    else:
        law = _law(Graph.ring(5), np.array([1.0, 2.0, 1.5, 3.0, 2.5]), np.array([2.0, 3.0, 4.0, 2.5, 3.5]), 0.8)
    dt, q_a, r, walk = 0.04, 1.0, 0.05**2, 0.7
    b = law.gamma.copy() if mode == "velocity" else np.ones(law.n_vehicles)
    K = np.stack([_filter_gain(dt, float(bi), q_a, r, walk**2) for bi in b])
    z_full = np.linalg.eigvals(_augmented_tick(law, dt, b, K))
    sep = separated_spectrum(law, dt, mode, 1.0, 0.05, walk)
    # d's own eigenvalue 1 per vehicle (exogenous), and the free translation
    expected = np.concatenate([sep.eigenvalues, np.ones(law.n_vehicles + 1)])
    assert expected.size == z_full.size
    cost = np.abs(expected[:, None] - z_full[None, :])
    i, j = linear_sum_assignment(cost)
    assert cost[i, j].max() < 1e-6, cost[i, j].max()
    assert sep.controller_radius < 1.0 and sep.observer_radius < 1.0


def test_the_disturbance_state_leaves_the_controller_part_alone():
    """Separation: a faster disturbance estimate moves only the observer's eigenvalues."""
    law = _law(Graph.complete(3), 2.0, 3.0, 1.0)
    slow = separated_spectrum(law, 0.04, "acceleration", 1.0, 0.05, 0.1)
    fast = separated_spectrum(law, 0.04, "acceleration", 1.0, 0.05, 3.0)
    np.testing.assert_array_equal(slow.controller, fast.controller)
    assert fast.observer_rate > slow.observer_rate


def test_check_prints_the_separated_spectrum_and_the_disturbance_gains(tmp_path):
    """`swarm-mav check` on a mission with the disturbance state (in process, the CLI's own main)."""
    import yaml

    from swarm_mav.cli import main

    root = Path(__file__).resolve().parents[2]
    doc = yaml.safe_load((root / "missions" / "arducopter_triangle_velocity.yaml").read_text())
    doc["observer"].update(disturbance=True, disturbance_walk_std=0.3)
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(doc))
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["check", str(path)]) == 0
    text = out.getvalue()
    assert "xi3 = " in text and "separation principle" in text
    sc = build_scenario(load_mission(path), check=False)
    rho = max(sc.disturbance_spectrum.controller_radius, sc.disturbance_spectrum.observer_radius)
    assert f"sampled spectral radius {rho:.4f}" in text
    assert sc.certificate.sampled_spectral_radius == rho
