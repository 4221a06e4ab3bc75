"""The disturbance observer: the Kalman bank with a per-vehicle input-disturbance state (docs/theory.md).

A real autopilot does not follow the commands exactly: PX4 holds its *estimated* velocity while the
vehicle drifts, wind pushes, the velocity loop's integrator lags. Seen from the ground station that
is a slowly varying input the position samples reveal (commanded against observed motion). The
bank's model gains a third state per vehicle and axis, ``x = [p, v, d]``::

    p+ = p + dt v + dt²/2 (u + b d),   v+ = v + dt (u + b d),   d+ = d + w,   w ~ random walk q_d
    z  = p + noise (R = sigma_p²)

- acceleration mode: b = 1, d is an input acceleration bias (m/s²): the vehicle's acceleration is
  u_sent + d; the controller sends u - d̂.
- velocity mode: the autopilot tracks the velocity sent, which the ground station models as the
  answer u = θ̇ + γ (θ_sent - v) (law 19c with θ_sent in place of θ); a velocity-tracking bias d
  (the vehicle settles at θ_sent + d: PX4's EKF velocity error, wind against a weak loop) enters
  that answer as γ d: b = γ_i (m/s per m/s² of d, d in m/s); the controller sends θ - d̂, so the
  answer it predicts is u - γ d̂.

Q is the bank's white-acceleration block on (p, v) plus d's continuous random walk of intensity
q_d = walk_std² carried through the same F (`disturbance_matrices`). With the estimate cancelled,
the law keeps its structure and its certificate splits (separation principle): the sampled loop's
spectrum is the controller's with d̂ = d, v̂ = v, together with the filter's error dynamics
(I - K H) F (`error_eigenvalues`); `swarm_mav.control.certificate.disturbance_spectrum`.

Shapes: (M, n) states per vehicle and axis, P : (M, n, 3, 3), b : (M, n). Pure numpy.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from swarm_mav.control.observers import KalmanState, kalman_init, predict, update

__all__ = ["INITIAL_DISTURBANCE_STD", "disturbance_init", "disturbance_matrices", "disturbance_step",
           "disturbance_steady_state", "equivalent_gains", "error_eigenvalues"]

INITIAL_DISTURBANCE_STD = 0.5  # the prior on d at the first sample (m/s² or m/s): nothing known yet


def disturbance_matrices(dt: np.ndarray, b: np.ndarray, q_var: float, qd_var: float
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, B, Q) of the [p, v, d] model, broadcast over the leading axes of dt and b: (..., 3, 3),
    (..., 3), (..., 3, 3). q_var: white-acceleration variance (the bank's); qd_var: d's walk intensity."""
    dt, b = np.broadcast_arrays(np.asarray(dt, dtype=float), np.asarray(b, dtype=float))
    d2 = dt * dt
    F = np.zeros(dt.shape + (3, 3))
    F[..., 0, 0] = F[..., 1, 1] = F[..., 2, 2] = 1.0
    F[..., 0, 1] = dt
    F[..., 0, 2] = 0.5 * d2 * b
    F[..., 1, 2] = dt * b
    B = np.zeros(dt.shape + (3,))
    B[..., 0], B[..., 1] = 0.5 * d2, dt
    Q = np.zeros_like(F)
    # white acceleration on (p, v): filterpy's Q_discrete_white_noise(2, dt, q_var)
    Q[..., 0, 0] = q_var * 0.25 * d2 * d2
    Q[..., 0, 1] = Q[..., 1, 0] = q_var * 0.5 * d2 * dt
    Q[..., 1, 1] = q_var * d2
    # d's random walk through F: int_0^dt F(s) e_d q_d e_d' F(s)' ds (filterpy's Q_continuous_white_noise(3)
    # with the input scaled by b)
    Q[..., 0, 0] += qd_var * b * b * d2 * d2 * dt / 20.0
    Q[..., 0, 1] += qd_var * b * b * d2 * d2 / 8.0
    Q[..., 1, 0] = Q[..., 0, 1]
    Q[..., 0, 2] = Q[..., 2, 0] = qd_var * b * d2 * dt / 6.0
    Q[..., 1, 1] += qd_var * b * b * d2 * dt / 3.0
    Q[..., 1, 2] = Q[..., 2, 1] = qd_var * b * d2 / 2.0
    Q[..., 2, 2] = qd_var * dt
    return F, B, Q


def disturbance_init(p0: np.ndarray, v0: np.ndarray, position_std_m: float, velocity_std_mps: float,
                     t0_s: float | np.ndarray = 0.0) -> KalmanState:
    """A bank state with d = 0 and the prior INITIAL_DISTURBANCE_STD on it."""
    return kalman_init(p0, v0, position_std_m, velocity_std_mps, t0_s, disturbance_std=INITIAL_DISTURBANCE_STD)


def disturbance_step(state: KalmanState, z: np.ndarray, t_s: np.ndarray, mask: np.ndarray, u: np.ndarray,
                     b: np.ndarray, q_var: float, r_var: float, qd_var: float) -> KalmanState:
    """`swarm_mav.control.observers.kalman_step` for the [p, v, d] model: vehicles in mask predict
    over their own dt with their held u (the acceleration the ground station predicts, d̂ already
    cancelled in it) and update with z. b : (N, n) the input gain of d (module docstring)."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return state
    assert state.d is not None
    dt = (t_s[idx] - state.t_s[idx])[:, None]
    F, B, Q = disturbance_matrices(dt, b[idx], q_var, qd_var)
    x = np.stack([state.p[idx], state.v[idx], state.d[idx]], axis=-1)  # (M, n, 3)
    x, P = predict(x, state.P[idx], F, Q, B[..., None], u[idx][..., None])
    H = np.zeros(x.shape[:-1] + (1, 3))
    H[..., 0, 0] = 1.0
    x, P = update(x, P, z[idx][..., None], H, np.full(x.shape[:-1] + (1, 1), r_var))
    p_all, v_all, d_all = state.p.copy(), state.v.copy(), state.d.copy()
    P_all, t_all = state.P.copy(), state.t_s.copy()
    p_all[idx], v_all[idx], d_all[idx] = x[..., 0], x[..., 1], x[..., 2]
    P_all[idx], t_all[idx] = P, t_s[idx]
    return KalmanState(p_all, v_all, P_all, t_all, d_all)


def disturbance_steady_state(dt: float, b: float, accel_noise_std_mps2: float, position_noise_std_m: float,
                             walk_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis steady-state gain K : (3,) and prior covariance P : (3, 3) at a nominal dt (DARE)."""
    F, _, Q = disturbance_matrices(np.array(dt), np.array(b), accel_noise_std_mps2**2, walk_std**2)
    H = np.array([[1.0, 0.0, 0.0]])
    R = np.array([[position_noise_std_m**2]])
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    K = (P @ H.T / (H @ P @ H.T + R)).ravel()
    return K, P


def error_eigenvalues(K: np.ndarray, dt: float, b: float) -> np.ndarray:
    """(3,) eigenvalues of the steady-state filter's error map x~+ = (I - K H) F x~."""
    F, _, _ = disturbance_matrices(np.array(dt), np.array(b), 0.0, 0.0)
    return np.linalg.eigvals((np.eye(3) - np.outer(K, [1.0, 0.0, 0.0])) @ F)


def equivalent_gains(K: np.ndarray, dt: float, b: float) -> tuple[float, float, float]:
    """Continuous gains (xi1, xi2, xi3) of p̂' = v̂ + xi1 e, v̂' = u + b d̂ + xi2 e, d̂' = xi3 e
    (e = p - p̂) with the same error poles s = ln(z) / dt as the steady-state filter: the error's
    characteristic polynomial s³ + xi1 s² + xi2 s + b xi3 = (s - s1)(s - s2)(s - s3)."""
    s = np.log(error_eigenvalues(K, dt, b).astype(complex)) / dt
    c = np.poly(s).real  # [1, -(s1+s2+s3), s1 s2 + s1 s3 + s2 s3, -s1 s2 s3]
    return float(c[1]), float(c[2]), float(c[3] / b)
