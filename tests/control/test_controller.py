"""The hierarchical law (8)/(19)/(28): closed loops of docs/theory.md §3-§5, locality, determinism, advance."""

import numpy as np
import pytest

from swarm_mav.control.controller import ControlLaw, ControllerState, advance, control_outputs
from swarm_mav.control.formation import TanhFormation
from swarm_mav.control.graph import Graph
from swarm_mav.control.reference import TanhPulseReference
from swarm_mav.errors import GraphError, StabilityError

N, n = 6, 2
RNG = np.random.default_rng(7)
D0, D1 = RNG.normal(size=(N, n)), RNG.normal(size=(N, n))
REF = TanhPulseReference(np.array([0.6, 0.0]), np.array([-0.1, 0.2]), 10.0, 30.0)
FORM = TanhFormation(D0, D1, 0.25, 6.0)
K, GAMMA = np.linspace(1, 3, N), np.linspace(2, 5, N)


def _law(pins=None, graph=None):
    return ControlLaw(graph or Graph.directed_ring(N), K, GAMMA, 2.0, FORM, REF, pins=pins,
                      mu=None if pins is None else 10.0)


def _random_state():
    return (RNG.normal(size=(N, n)), RNG.normal(size=(N, n)), RNG.normal(size=(N, n)),
            ControllerState(RNG.normal(size=(N, n)), RNG.normal(size=(N, n))))


@pytest.mark.parametrize("t", [0.0, 10.3, 25.0])
def test_full_information_closed_loop_is_spec_11(t):
    law = _law()
    L = law.graph.laplacian
    p, v, v_hat, st = _random_state()
    out = control_outputs(st, t, p, v_hat, law)
    # r = p - p_d - delta - phi;  r_dot = v - v_d - delta_dot - phi_dot
    r = p - FORM.delta(t) - st.phi  # p_d only shifts r by a common vector, which L ignores
    np.testing.assert_allclose(out.phi_dot, -K[:, None] * st.phi + 2.0 * L @ r, atol=1e-12)
    v_tilde = v - out.theta
    r_dot = v - REF.v_d(t) - FORM.delta_dot(t) - out.phi_dot
    np.testing.assert_allclose(r_dot, -2.0 * L @ r + v_tilde, atol=1e-12)
    # d v~/dt = u - theta_dot = -gamma v~ + gamma (v - v_hat)   (19) closed loop
    np.testing.assert_allclose(out.u - out.theta_dot, -GAMMA[:, None] * v_tilde + GAMMA[:, None] * (v - v_hat),
                               atol=1e-12)
    np.testing.assert_array_equal(out.vd_hat_dot, 0.0)


def test_partial_information_uses_observer_24():
    pins = np.array([1, 0, 0, 0, 1, 0], bool)
    law = _law(pins)
    p, v, v_hat, st = _random_state()
    t = 11.0
    out = control_outputs(st, t, p, v_hat, law)
    L = law.graph.laplacian
    expected = -10.0 * (L @ st.vd_hat + pins[:, None] * (st.vd_hat - REF.v_d(t)))
    np.testing.assert_allclose(out.vd_hat_dot, expected, atol=1e-12)
    np.testing.assert_allclose(out.theta, st.vd_hat + FORM.delta_dot(t) - K[:, None] * st.phi, atol=1e-12)
    np.testing.assert_allclose(out.theta_dot, out.vd_hat_dot + FORM.delta_ddot(t) - K[:, None] * out.phi_dot,
                               atol=1e-12)


def test_vehicle_uses_only_own_velocity_and_neighbour_data():
    law = _law(np.array([1, 0, 0, 0, 1, 0], bool))
    p, v, v_hat, st = _random_state()
    base = control_outputs(st, 3.0, p, v_hat, law).u
    for j in range(N):
        vh = v_hat.copy()
        vh[j] += 5.0  # a vehicle's velocity estimate touches only its own command
        changed = np.flatnonzero(np.abs(control_outputs(st, 3.0, p, vh, law).u - base).max(axis=1) > 0)
        assert changed.tolist() == [j]
        pp = p.copy()
        pp[j] += 1.0  # a position moves the commands of j and of those who listen to j
        changed = np.flatnonzero(np.abs(control_outputs(st, 3.0, pp, v_hat, law).u - base).max(axis=1) > 1e-15)
        assert set(changed.tolist()) <= {j, (j + 1) % N}
        common = control_outputs(st, 3.0, p + 7.0, v_hat, law).u  # only relative positions matter
        np.testing.assert_allclose(common, base, atol=1e-12)


def test_tick_is_deterministic():
    law = _law(np.array([1, 0, 0, 0, 1, 0], bool))
    p, v, v_hat, st = _random_state()
    a = advance(st, control_outputs(st, 1.0, p, v_hat, law), 0.02, law)
    b = advance(st, control_outputs(st, 1.0, p, v_hat, law), 0.02, law)
    assert np.array_equal(a.phi, b.phi) and np.array_equal(a.vd_hat, b.vd_hat)


def _path(t):
    """A smooth prescribed motion p(t) for the advance tests (N, n)."""
    return D0 * np.cos(0.7 * t) + D1 * t


def _march(law, st, t0, T, h):
    """phi, vd_hat at t0 + T by repeated control_outputs + advance along `_path`."""
    for k in range(round(T / h)):
        t = t0 + k * h
        st = advance(st, control_outputs(st, t, _path(t), _path(t), law), h, law)
    return st


def test_advance_is_second_order():
    """Multistep ETD2: the error after 1 s halves ~4x per halving of h (exponential Euler: ~2x);
    a tiny first step is forward Euler."""
    from scipy.integrate import solve_ivp

    law = _law(np.array([1, 0, 0, 0, 1, 0], bool))
    p, _, v_hat, st = _random_state()
    out = control_outputs(st, 9.5, p, v_hat, law)
    dt = 1e-6
    small = advance(st, out, dt, law)
    np.testing.assert_allclose(small.phi, st.phi + dt * out.phi_dot, rtol=1e-9, atol=1e-9)  # O(dt^2)
    np.testing.assert_allclose(small.vd_hat, st.vd_hat + dt * out.vd_hat_dot, rtol=1e-9, atol=1e-9)

    def rhs(t, y):
        o = control_outputs(ControllerState(*y.reshape(2, N, n)), t, _path(t), _path(t), law)
        return np.concatenate([o.phi_dot.ravel(), o.vd_hat_dot.ravel()])

    y0 = np.concatenate([st.phi.ravel(), st.vd_hat.ravel()])
    exact = solve_ivp(rhs, (9.5, 10.5), y0, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1].reshape(2, N, n)
    errors = []
    for h in (0.02, 0.01, 0.005):
        end = _march(law, st, 9.5, 1.0, h)
        errors.append([np.abs(end.phi - exact[0]).max(), np.abs(end.vd_hat - exact[1]).max()])
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert (ratios > 3.5).all(), ratios  # exponential Euler: ~2


def test_advance_holds_g_where_the_step_is_stiff():
    """Where a vehicle's decay rate times dt exceeds ETD2_MAX_STEP, the step is exponential Euler."""
    from swarm_mav.control.controller import ETD2_MAX_STEP

    law = ControlLaw(Graph.directed_ring(N), K, GAMMA, 60.0, FORM, REF)
    h = 0.02
    stiff = law.phi_decay * h > ETD2_MAX_STEP
    assert stiff.all()
    p, _, v_hat, st = _random_state()
    st1 = advance(st, control_outputs(st, 1.0, p, v_hat, law), h, law)  # now carries g
    out = control_outputs(st1, 1.0 + h, p, v_hat, law)
    alpha = law.phi_decay[:, None]
    g = out.phi_dot + alpha * st1.phi
    euler = np.exp(-alpha * h) * st1.phi + (1 - np.exp(-alpha * h)) / alpha * g
    np.testing.assert_allclose(advance(st1, out, h, law).phi, euler, rtol=1e-12, atol=1e-14)


def test_advance_per_vehicle_dt_matches_scalar_dt_row_by_row():
    law = _law(np.array([1, 0, 0, 0, 1, 0], bool))
    p, _, v_hat, st = _random_state()
    a = advance(st, control_outputs(st, 3.0, p, v_hat, law), 0.02, law)
    b = advance(st, control_outputs(st, 3.0, p, v_hat, law), np.full(N, 0.02), law)
    out_a = control_outputs(a, 3.02, p + 0.01, v_hat, law)
    out_b = control_outputs(b, 3.02, p + 0.01, v_hat, law)
    scalar, vector = advance(a, out_a, 0.02, law), advance(b, out_b, np.full(N, 0.02), law)
    np.testing.assert_allclose(vector.phi, scalar.phi, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(vector.vd_hat, scalar.vd_hat, rtol=1e-14, atol=1e-15)
    kept = scalar.select(np.array([0, 2, 3]))
    assert kept.phi_g.shape == (3, n) and np.array_equal(kept.phi_g, scalar.phi_g[[0, 2, 3]])


def test_without_lost_vehicles():
    law = _law(np.array([1, 0, 0, 0, 1, 0], bool))
    smaller = law.without([2])
    assert smaller.n_vehicles == 5 and smaller.pins.tolist() == [True, False, False, True, False]
    np.testing.assert_allclose(smaller.formation.delta(0.0), np.delete(FORM.delta(0.0), 2, axis=0))
    with pytest.raises(GraphError, match="pinned"):
        law.without([0, 4])


@pytest.mark.parametrize("kw, err", [
    (dict(k=np.zeros(N)), StabilityError), (dict(gamma=-np.ones(N)), StabilityError),
    (dict(c=0.0), StabilityError),
])
def test_bad_gains(kw, err):
    args = dict(graph=Graph.directed_ring(N), k=K, gamma=GAMMA, c=2.0, formation=FORM, reference=REF)
    args.update(kw)
    with pytest.raises(err):
        ControlLaw(**args)
    with pytest.raises(GraphError, match="pinned"):
        ControlLaw(Graph.directed_ring(N), K, GAMMA, 2.0, FORM, REF, pins=np.zeros(N, bool), mu=1.0)
