"""Kalman bank: batched numpy == filterpy (1e-9), convergence, NEES consistency, steady state."""

import numpy as np
import pytest

from swarm_mav.control.observers import (
    KalmanBank,
    equivalent_xi,
    kalman_init,
    kalman_predict,
    kalman_steady_state,
    kalman_update,
    predict,
    update,
)


def _irregular_run(bank_kwargs, N=7, n=3, steps=400, seed=3):
    """Drive two banks with identical irregular, masked samples; return them."""
    rng = np.random.default_rng(seed)
    p0 = rng.normal(size=(N, n))
    banks = [KalmanBank(p0, np.zeros((N, n)), backend=b, **bank_kwargs) for b in ("batched", "filterpy")]
    t_last = np.zeros(N)
    for _ in range(steps):
        mask = rng.random(N) < 0.6  # vehicles report at different times
        t_s = t_last + np.where(mask, rng.uniform(0.005, 0.08, N), 0.0)  # late, bunched, jittered
        z = rng.normal(scale=3.0, size=(N, n))
        u = rng.normal(size=(N, n))
        for b in banks:
            b.step(z, t_s, mask, u)
        t_last = np.where(mask, t_s, t_last)
    return banks


def test_batched_equals_filterpy():
    batched, ref = _irregular_run(dict(accel_noise_std_mps2=0.7, position_noise_std_m=0.05,
                                       initial_position_std_m=2.0, initial_velocity_std_mps=1.5))
    np.testing.assert_allclose(batched.p_hat, ref.p_hat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(batched.v_hat, ref.v_hat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(batched.full_covariance(), ref.full_covariance(), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(batched.state.t_s, ref.state.t_s)


def test_general_functional_form_equals_block_form():
    rng = np.random.default_rng(0)
    M, n, dt = 5, 2, 0.03
    st = kalman_init(rng.normal(size=(M, n)), rng.normal(size=(M, n)), 1.0, 0.5)
    u, z = rng.normal(size=(M, n)), rng.normal(size=(M, n))
    p, v, P = kalman_predict(st.p, st.v, st.P, np.full(M, dt), u, 0.4)
    p, v, P = kalman_update(p, v, P, z, 0.01)
    # the same with explicit 2x2 matrices per vehicle and axis: state (M, n, 2)
    F = np.array([[1, dt], [0, 1.0]])
    B = np.array([[dt * dt / 2], [dt]])
    Q = 0.4 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    x = np.stack([st.p, st.v], axis=-1)
    x2, P2 = predict(x, st.P, F, Q, B, u[..., None])
    x2, P2 = update(x2, P2, z[..., None], np.array([[1.0, 0.0]]), np.array([[0.01]]))
    np.testing.assert_allclose(np.stack([p, v], axis=-1), x2, atol=1e-12)
    np.testing.assert_allclose(P, P2, atol=1e-12)


def _trajectory(T=2000, dt=0.02, seed=5, N=4, n=2):
    rng = np.random.default_rng(seed)
    p, v = rng.normal(size=(N, n)), rng.normal(size=(N, n))
    out = []
    for k in range(T):
        u = np.column_stack([np.sin(0.3 * k * dt + i) for i in range(n)]) * np.ones((N, 1))
        out.append((k * dt, p.copy(), v.copy(), u))
        p, v = p + dt * v + 0.5 * dt * dt * u, v + dt * u
    return out


def test_converges_on_noiseless_trajectory():
    traj = _trajectory()
    N, n = traj[0][1].shape
    bank = KalmanBank(np.zeros((N, n)), np.zeros((N, n)), accel_noise_std_mps2=0.5,
                      position_noise_std_m=0.05, initial_position_std_m=3.0, initial_velocity_std_mps=3.0)
    u_prev = np.zeros((N, n))
    errs = []
    for t, p, v, u in traj:
        bank.step(p, np.full(N, t), np.ones(N, bool), u_prev)
        errs.append(np.abs(bank.v_hat - v).max())
        u_prev = u
    assert errs[0] > 0.1  # it started wrong
    assert max(errs[-100:]) < 1e-6  # and the exact model with known input drives the error to zero


def test_nees_consistent_under_noise():
    """With the model's own noise (white accelerations, R), the NEES averages to dim x = 2n."""
    rng = np.random.default_rng(11)
    N, n, dt, q_std, r_std = 200, 2, 0.02, 0.8, 0.05
    p, v = np.zeros((N, n)), np.zeros((N, n))
    bank = KalmanBank(p + rng.normal(scale=1.0, size=(N, n)), v + rng.normal(scale=1.0, size=(N, n)),
                      accel_noise_std_mps2=q_std, position_noise_std_m=r_std,
                      initial_position_std_m=1.0, initial_velocity_std_mps=1.0)
    nees = []
    for k in range(1, 301):
        w = rng.normal(scale=q_std, size=(N, n))  # discrete white acceleration: Q_discrete_white_noise
        p, v = p + dt * v + 0.5 * dt * dt * w, v + dt * w
        z = p + rng.normal(scale=r_std, size=(N, n))
        bank.step(z, np.full(N, k * dt), np.ones(N, bool), np.zeros((N, n)))
        if k > 50:
            e = np.concatenate([p - bank.p_hat, v - bank.v_hat], axis=1)[..., None]
            P = bank.full_covariance()
            nees.append((np.swapaxes(e, 1, 2) @ np.linalg.solve(P, e)).ravel())
    mean = np.mean(nees)
    # mean of 250 x 200 chi2(4) draws (correlated in time): generous but failing for a 2x mis-scaled P
    assert 3.6 < mean < 4.4, mean


def test_steady_state_gain_and_equivalent_xi():
    dt = 0.02
    K, P = kalman_steady_state(dt, 1.0, 0.02)
    st = kalman_init(np.zeros((1, 1)), np.zeros((1, 1)), 1.0, 1.0)
    Pk = st.P
    for _ in range(3000):  # iterate the Riccati recursion: predict then update
        _, _, Pk = kalman_predict(np.zeros((1, 1)), np.zeros((1, 1)), Pk, np.array([dt]), np.zeros((1, 1)), 1.0)
        prior = Pk.copy()
        _, _, Pk = kalman_update(np.zeros((1, 1)), np.zeros((1, 1)), Pk, np.zeros((1, 1)), 0.02**2)
    np.testing.assert_allclose(prior[0, 0], P, rtol=1e-9)
    xi1, xi2 = equivalent_xi(K, dt)
    # the continuous poles exp(s dt) must equal the discrete error poles
    s = np.roots([1.0, xi1, xi2])
    F = np.array([[1, dt], [0, 1.0]])
    z = np.linalg.eigvals((np.eye(2) - np.outer(K, [1, 0])) @ F)
    np.testing.assert_allclose(np.sort_complex(np.exp(s * dt)), np.sort_complex(z.astype(complex)), atol=1e-12)
    assert xi1 > 0 and xi2 > 0


def test_bad_backend():
    with pytest.raises(ValueError, match="backend"):
        KalmanBank(np.zeros((2, 2)), np.zeros((2, 2)), accel_noise_std_mps2=1, position_noise_std_m=1,
                   backend="cuda")
