"""Certificate (docs/theory.md §6): matrices, the paper's -1, connectivity/stability errors, hypothesis."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from swarm_mav.control.certificate import build_a_sigma, certify, q_matrix, sampled_loop_matrix, with_sampled_check
from swarm_mav.control.controller import ControlLaw, ControllerState, control_outputs
from swarm_mav.control.formation import ConstantFormation, shape_offsets
from swarm_mav.control.graph import Graph
from swarm_mav.control.observers import luenberger_discrete_gains, luenberger_rhs
from swarm_mav.control.reference import ConstantReference
from swarm_mav.errors import GraphError, StabilityError

PINS = np.array([1, 0, 0, 0, 1, 0], bool)


@pytest.mark.parametrize("N", [2, 3, 6, 11])
def test_q_matrix(N):
    Q = q_matrix(N)
    np.testing.assert_allclose(Q @ np.ones(N), 0, atol=1e-12)
    np.testing.assert_allclose(Q @ Q.T, np.eye(N - 1), atol=1e-12)
    np.testing.assert_allclose(Q.T @ Q, np.eye(N) - 1.0 / N, atol=1e-12)


@pytest.mark.parametrize("observer, pins, name", [(False, None, "A_xi"), (True, None, "A_eta"),
                                                  (True, PINS, "A_sigma")])
def test_paper_gains_give_minus_one(observer, pins, name):
    g = Graph.directed_ring(6)
    xi = dict(xi1=6.0, xi2=5.0) if observer else {}
    cert = certify(g, 5.0, 5.0, 2.0, pins=pins, mu=10.0 if pins is not None else None, **xi)
    assert cert.matrix == name and cert.hurwitz and cert.ok
    assert cert.decay_rate == pytest.approx(-1.0, abs=1e-9)
    z = cert.slowest_modes[0].eigenvalue
    assert z.real == pytest.approx(-1.0, abs=1e-9) and abs(z.imag) == pytest.approx(math.sqrt(3), abs=1e-9)
    # the block spectrum equals the eigenvalues of the full matrix
    xi_arr = {k: np.full(6, v) for k, v in xi.items()}
    A = build_a_sigma(g, np.full(6, 5.0), np.full(6, 5.0), 2.0, dimension=2, pins=pins,
                      mu=10.0 if pins is not None else None, **xi_arr)
    assert np.max(np.linalg.eigvals(A).real) == pytest.approx(cert.decay_rate, abs=1e-8)


def test_full_matrix_matches_closed_loop_of_the_law():
    """A_sigma sigma must equal d sigma/dt computed from the law itself (random state, v_d const)."""
    N, n, c, mu = 5, 2, 1.5, 4.0
    g = Graph.circulant(N, [1, 2])
    k, gamma = np.linspace(1, 2, N), np.linspace(3, 4, N)
    xi1, xi2 = np.linspace(4, 6, N), np.linspace(3, 5, N)
    pins = np.array([1, 0, 1, 0, 0], bool)
    vd = np.array([0.3, -0.2])
    law = ControlLaw(g, k, gamma, c, ConstantFormation(np.zeros((N, n))), ConstantReference(vd), pins=pins, mu=mu)
    rng = np.random.default_rng(2)
    p, v, p_hat, v_hat, phi, vd_hat = (rng.normal(size=(N, n)) for _ in range(6))
    out = control_outputs(ControllerState(phi, vd_hat), 0.0, p, v_hat, law)
    dp_hat, dv_hat = luenberger_rhs(p_hat, v_hat, p, out.u, xi1, xi2)
    Q = q_matrix(N)
    r = p - phi  # p_d(0) = 0, delta = 0
    r_dot = v - vd - out.phi_dot
    x_tilde = np.concatenate([(p - p_hat)[:, None], (v - v_hat)[:, None]], axis=1)  # (N, 2, n)
    x_tilde_dot = np.concatenate([(v - dp_hat)[:, None], (out.u - dv_hat)[:, None]], axis=1)
    sigma = np.concatenate([phi.ravel(), (Q @ r).ravel(), (v - out.theta).ravel(), x_tilde.ravel(),
                            (vd_hat - vd).ravel()])
    sigma_dot = np.concatenate([out.phi_dot.ravel(), (Q @ r_dot).ravel(), (out.u - out.theta_dot).ravel(),
                                x_tilde_dot.ravel(), out.vd_hat_dot.ravel()])
    A = build_a_sigma(g, k, gamma, c, dimension=n, xi1=xi1, xi2=xi2, pins=pins, mu=mu)
    np.testing.assert_allclose(A @ sigma, sigma_dot, atol=1e-10)


def test_connectivity_and_stability_errors():
    chain = Graph.from_edges(4, [(1, 0), (2, 1), (3, 2)])
    cert = certify(chain, 1.0, 1.0, 1.0, pins=np.array([1, 0, 0, 0], bool), mu=1.0)
    assert chain.is_connected and not cert.ok
    with pytest.raises(GraphError, match="strongly connected"):
        cert.raise_for_problems()
    split = Graph.from_edges(4, [(1, 0), (0, 1), (3, 2), (2, 3)])
    with pytest.raises(GraphError, match="not connected"):
        certify(split, 1.0, 1.0, 1.0).raise_for_problems()
    with pytest.raises(GraphError, match="pinned"):
        certify(Graph.ring(4), 1.0, 1.0, 1.0, pins=np.zeros(4, bool), mu=1.0).raise_for_problems()
    with pytest.raises(StabilityError, match="k must be > 0"):
        certify(Graph.ring(4), np.array([1, 0, 1, 1.0]), 1.0, 1.0).raise_for_problems()
    with pytest.raises(StabilityError, match="observer"):
        certify(Graph.ring(4), 1.0, 1.0, 1.0, xi1=-1.0, xi2=5.0).raise_for_problems()


def test_scale_warning_on_a_large_ring():
    cert = certify(Graph.directed_ring(100), 5.0, 5.0, 2.0, xi1=6.0, xi2=5.0, initial_error_m=10.0,
                   duration_s=60.0)
    z = cert.slowest_modes[0].eigenvalue
    assert z.real == pytest.approx(-0.0039, abs=5e-5) and abs(z.imag) == pytest.approx(0.126, abs=1e-3)
    assert cert.ok and cert.warnings and "exceeds the mission duration" in cert.warnings[0]
    assert cert.settling_time_s["0.01"] == pytest.approx(math.log(1000.0) / -cert.decay_rate)


def test_sampled_check_sees_gains_too_high_for_the_rate():
    N = 6
    form = ConstantFormation(shape_offsets("polygon", N, 2, radius_m=2.0))
    ref = ConstantReference(np.zeros(2))
    g1, g2 = luenberger_discrete_gains(np.full(N, 6.0), np.full(N, 5.0), 0.02)
    good = ControlLaw(Graph.directed_ring(N), 5.0, 5.0, 2.0, form, ref)
    cert = with_sampled_check(certify(good.graph, 5.0, 5.0, 2.0, xi1=6.0, xi2=5.0), good, 0.02, g1, g2)
    assert cert.sampled_spectral_radius == pytest.approx(math.exp(-0.02), rel=1e-9)  # exp(decay dt)
    bad = ControlLaw(Graph.directed_ring(N), 5.0, 150.0, 2.0, form, ref)
    cert = with_sampled_check(certify(bad.graph, 5.0, 150.0, 2.0, xi1=6.0, xi2=5.0), bad, 0.02, g1, g2)
    assert cert.hurwitz and not cert.ok  # continuous-time fine, the 50 Hz loop is not
    with pytest.raises(StabilityError, match="sampled loop"):
        cert.raise_for_problems()
    # and the tick really diverges: iterate its matrix
    M = sampled_loop_matrix(bad, 0.02, g1, g2)
    x = np.random.default_rng(0).normal(size=M.shape[0])
    for _ in range(200):
        x = M @ x
    assert np.linalg.norm(x) > 1e6


@st.composite
def strongly_connected(draw):
    N = draw(st.integers(3, 7))
    perm = draw(st.permutations(list(range(N))))
    edges = {(perm[(i + 1) % N], perm[i]) for i in range(N)}  # a directed Hamiltonian cycle
    extra = draw(st.lists(st.tuples(st.integers(0, N - 1), st.integers(0, N - 1)), max_size=6))
    edges |= {(i, j) for i, j in extra if i != j}
    k = draw(st.lists(st.floats(0.5, 4.0), min_size=N, max_size=N))
    gamma = draw(st.lists(st.floats(0.5, 4.0), min_size=N, max_size=N))
    c = draw(st.floats(0.5, 3.0))
    return Graph.from_edges(N, sorted(edges)), np.array(k), np.array(gamma), c


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(strongly_connected(), st.integers(0, 2**31 - 1))
def test_random_strongly_connected_digraphs_certify_and_converge(case, seed):
    g, k, gamma, c = case
    N, n = g.n_vehicles, 2
    xi1, xi2 = np.full(N, 6.0), np.full(N, 5.0)
    cert = certify(g, k, gamma, c, xi1=xi1, xi2=xi2)
    assert g.is_strongly_connected and cert.ok and cert.decay_rate < 0
    rng = np.random.default_rng(seed)
    delta = rng.normal(size=(N, n))
    law = ControlLaw(g, k, gamma, c, ConstantFormation(delta), ConstantReference(np.array([0.2, -0.1])))
    blk = N * n

    def rhs(t, y):
        p, v, ph, vh, phi = (y[i * blk:(i + 1) * blk].reshape(N, n) for i in range(5))
        out = control_outputs(ControllerState(phi, np.zeros((N, n))), t, p, vh, law)
        dph, dvh = luenberger_rhs(ph, vh, p, out.u, xi1, xi2)
        return np.concatenate([v.ravel(), out.u.ravel(), dph.ravel(), dvh.ravel(), out.phi_dot.ravel()])

    p0 = rng.normal(scale=3.0, size=(N, n))
    y0 = np.concatenate([p0.ravel(), np.zeros(blk), np.zeros(blk), np.zeros(blk), np.zeros(blk)])
    e0 = np.abs(p0 - delta - (p0 - delta).mean(axis=0)).max() + 1e-3
    T = min(25.0 / -cert.decay_rate, 400.0)  # e^-25 ~ 1e-11 of the slowest mode
    sol = solve_ivp(rhs, (0, T), y0, method="DOP853", rtol=1e-9, atol=1e-11)
    pT = sol.y[:blk, -1].reshape(N, n)
    eT = pT - delta
    assert np.abs(eT - eT.mean(axis=0)).max() < 1e-4 * e0 + 1e-9
