"""Observers: Luenberger (18), a Kalman bank (filterpy reference + batched numpy), and the
distributed reference observer (24). docs/theory.md §4, §5.

Shapes: N vehicles, n axes. Positions / velocities are (N, n); per-vehicle gains are (N,).

Kalman model (docs/theory.md §4), per vehicle, state ``x = [p; v]`` (filterpy ordering: all positions, then
all velocities, i.e. ``Q_discrete_white_noise(2, dt, var, block_size=n, order_by_dim=False)``)::

    F = [[I, dt I], [0, I]],  B = [[dt^2/2 I], [dt I]],  H = [I, 0],
    Q = var_a [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] per axis,  R = sigma_p^2 I

F, B, H, Q and R are block-diagonal per axis, so the covariance stays block-diagonal: the batched
path keeps one 2x2 covariance per vehicle and axis, ``P : (N, n, 2, 2)``, and updates it with
closed-form scalar algebra (no Python loop over vehicles).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg
import scipy.sparse as sp

__all__ = [
    "luenberger_rhs",
    "luenberger_discrete_gains",
    "luenberger_correct",
    "luenberger_predict",
    "luenberger_step",
    "predict",
    "update",
    "kalman_predict",
    "kalman_update",
    "KalmanState",
    "kalman_init",
    "kalman_step",
    "KalmanBank",
    "kalman_steady_state",
    "equivalent_xi",
    "reference_observer_rhs",
]


# ------------------------------------------------------------------------------ Luenberger (18)

def luenberger_rhs(p_hat: np.ndarray, v_hat: np.ndarray, p: np.ndarray, u: np.ndarray,
                   xi1: np.ndarray, xi2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Continuous observer (18). p_hat, v_hat, p, u : (N, n); xi1, xi2 : (N,). Returns the derivatives."""
    e = p - p_hat
    return v_hat + xi1[:, None] * e, u + xi2[:, None] * e


def luenberger_discrete_gains(xi1: np.ndarray, xi2: np.ndarray, dt: float | np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray]:
    """Gains (g1, g2), each (N,), of the sampled Luenberger observer `luenberger_step`.

    The step is a current estimator (predict with the held u, then correct with the newest p), whose
    error obeys ``x~+ = (I - G C) F x~``. G is chosen so that matrix has exactly the eigenvalues
    exp(s dt) of the continuous error dynamics [[-xi1, 1], [-xi2, 0]] (pole matching):
    ``det = 1 - g1 = exp(-xi1 dt)`` and ``trace = 2 - g1 - g2 dt = tr expm(A_o dt)``.
    For small dt, g1 -> xi1 dt and g2 -> xi2 dt (forward Euler of (18)).
    """
    xi1 = np.asarray(xi1, dtype=float)
    xi2 = np.asarray(xi2, dtype=float)
    dt_a = np.asarray(dt, dtype=float)
    disc = 0.25 * xi1 * xi1 - xi2  # roots s = -xi1/2 +- sqrt(disc)
    w = np.sqrt(np.abs(disc))
    h = 0.5 * xi1
    # trace = 2 exp(-h dt) cosh(w dt), written as two exponentials so that a long period cannot overflow
    # cosh into inf * 0; oscillatory roots: 2 exp(-h dt) cos(w dt)
    real = np.exp((w - h) * dt_a) + np.exp((-w - h) * dt_a)
    trace = np.where(disc >= 0.0, real, 2.0 * np.exp(-h * dt_a) * np.cos(w * dt_a))
    g1 = -np.expm1(-xi1 * dt_a)
    g2 = (2.0 - g1 - trace) / dt_a
    return g1, g2


def luenberger_step(p_hat: np.ndarray, v_hat: np.ndarray, z: np.ndarray, u: np.ndarray,
                    dt: float | np.ndarray, g1: np.ndarray, g2: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """One sampled Luenberger step. z : (N, n) position measured dt after the estimate's time;
    u : (N, n) acceleration held over that interval; g1, g2 from `luenberger_discrete_gains`."""
    return luenberger_correct(*luenberger_predict(p_hat, v_hat, u, dt), z, g1, g2)


def luenberger_predict(p_hat: np.ndarray, v_hat: np.ndarray, u: np.ndarray, dt: float | np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """`luenberger_step`'s prediction over dt, u held: (p_pred, v_pred), x- = F x + B u."""
    dt_c = np.asarray(dt, dtype=float)
    dt_c = dt_c[:, None] if dt_c.ndim == 1 else dt_c
    return p_hat + dt_c * v_hat + (0.5 * dt_c * dt_c) * u, v_hat + dt_c * u


def luenberger_correct(p_pred: np.ndarray, v_pred: np.ndarray, z: np.ndarray, g1: np.ndarray, g2: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """`luenberger_step`'s correction of a prediction by the sample z."""
    y = z - p_pred
    return p_pred + g1[:, None] * y, v_pred + g2[:, None] * y


# ------------------------------------------------------------------------- Kalman: general form

def predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray,
            B: np.ndarray | None = None, u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Kalman predict, batched on leading axes. x : (..., d); P, F, Q : (..., d, d); B : (..., d, m); u : (..., m)."""
    x = np.einsum("...ij,...j->...i", F, x)  # x = F x + B u
    if B is not None and u is not None:
        x = x + np.einsum("...ij,...j->...i", B, u)
    P = F @ P @ np.swapaxes(F, -1, -2) + Q  # P = F P F' + Q
    return x, P


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update (Joseph form, as filterpy), batched on leading axes.
    z : (..., m); H : (..., m, d); R : (..., m, m)."""
    y = z - np.einsum("...ij,...j->...i", H, x)  # y = z - H x
    PHt = P @ np.swapaxes(H, -1, -2)
    S = H @ PHt + R  # S = H P H' + R
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, -1, -2)), -1, -2)  # K = P H' S^-1 (S symmetric)
    x = x + np.einsum("...ij,...j->...i", K, y)
    I_KH = np.eye(P.shape[-1]) - K @ H
    P = I_KH @ P @ np.swapaxes(I_KH, -1, -2) + K @ R @ np.swapaxes(K, -1, -2)
    return x, P


# ------------------------------------------------------------------- Kalman: per-axis 2x2 blocks

def kalman_predict(p: np.ndarray, v: np.ndarray, P: np.ndarray, dt: np.ndarray, u: np.ndarray,
                   q_var: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form predict of the [p; v] model. p, v, u : (M, n); P : (M, n, 2, 2); dt : (M,);
    q_var : acceleration-noise variance, scalar or (n,). Returns new (p, v, P)."""
    d = np.asarray(dt, dtype=float)[:, None]
    q = np.asarray(q_var, dtype=float)
    d2 = d * d
    p_new = p + d * v + (0.5 * d2) * u  # x = F x + B u
    v_new = v + d * u
    pp, pv, vv = P[..., 0, 0], P[..., 0, 1], P[..., 1, 1]
    P_new = np.empty_like(P)
    # P = F P F' + Q, written out for F = [[1, dt], [0, 1]]
    P_new[..., 0, 0] = pp + d * (2.0 * pv + d * vv) + q * (0.25 * d2 * d2)
    P_new[..., 0, 1] = pv + d * vv + q * (0.5 * d2 * d)
    P_new[..., 1, 0] = P_new[..., 0, 1]
    P_new[..., 1, 1] = vv + q * d2
    return p_new, v_new, P_new


def kalman_update(p: np.ndarray, v: np.ndarray, P: np.ndarray, z: np.ndarray,
                  r_var: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form update with a position measurement z : (M, n); r_var scalar or (n,)."""
    r = np.asarray(r_var, dtype=float)
    pp, pv, vv = P[..., 0, 0], P[..., 0, 1], P[..., 1, 1]
    s = pp + r  # S = H P H' + R
    kp, kv = pp / s, pv / s  # K = P H' / S
    y = z - p
    P_new = np.empty_like(P)
    # P = (I - K H) P, symmetric by construction (equal to the Joseph form for the optimal K)
    P_new[..., 0, 0] = pp * (r / s)
    P_new[..., 0, 1] = pv * (r / s)
    P_new[..., 1, 0] = P_new[..., 0, 1]
    P_new[..., 1, 1] = vv - pv * kv
    return p + kp * y, v + kv * y, P_new


@dataclass(frozen=True, eq=False)
class KalmanState:
    """The batched bank's state. p, v : (N, n) estimates at times t_s : (N,) (each vehicle's last
    sample timestamp, seconds); P : (N, n, 2, 2) per-axis covariance of (p, v). With the
    disturbance state (`swarm_mav.control.disturbance`), d : (N, n) and P : (N, n, 3, 3) of (p, v, d)."""

    p: np.ndarray
    v: np.ndarray
    P: np.ndarray
    t_s: np.ndarray
    d: np.ndarray | None = None

    def full_covariance(self) -> np.ndarray:
        """(N, 2n, 2n) covariance in filterpy's [p; v] ordering ((N, 3n, 3n), [p; v; d], with d)."""
        N, n = self.p.shape
        m = self.P.shape[-1]
        out = np.zeros((N, m * n, m * n))
        ax = np.arange(n)
        for a in range(m):
            for b in range(m):
                out[:, a * n + ax, b * n + ax] = self.P[:, :, a, b]
        return out

    def extrapolate(self, t: float, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p, v) at time t with acceleration u : (N, n) held since each t_s (no measurement)."""
        d = (t - self.t_s)[:, None]
        return self.p + d * self.v + 0.5 * d * d * u, self.v + d * u

    def select(self, keep: np.ndarray) -> KalmanState:
        k = np.asarray(keep)
        return KalmanState(self.p[k], self.v[k], self.P[k], self.t_s[k], None if self.d is None else self.d[k])


def kalman_init(p0: np.ndarray, v0: np.ndarray, position_std_m: float, velocity_std_mps: float,
                t0_s: float | np.ndarray = 0.0, disturbance_std: float | None = None) -> KalmanState:
    """A bank state on [p, v], or on [p, v, d] with d = 0 and the prior disturbance_std on it."""
    N, n = p0.shape
    k = 2 if disturbance_std is None else 3
    P = np.zeros((N, n, k, k))
    P[..., 0, 0] = position_std_m**2
    P[..., 1, 1] = velocity_std_mps**2
    d = None
    if disturbance_std is not None:
        P[..., 2, 2] = disturbance_std**2
        d = np.zeros((N, n))
    return KalmanState(np.array(p0, dtype=float), np.array(v0, dtype=float), P,
                       np.broadcast_to(np.asarray(t0_s, dtype=float), (N,)).copy(), d)


def kalman_step(state: KalmanState, z: np.ndarray, t_s: np.ndarray, mask: np.ndarray, u: np.ndarray,
                q_var: np.ndarray | float, r_var: np.ndarray | float) -> KalmanState:
    """Pure bank step. For each vehicle i with mask[i]: predict over dt_i = t_s[i] - state.t_s[i]
    with its held acceleration u[i], then update with z[i]. Others are returned unchanged.

    z, u : (N, n); t_s : (N,) sample timestamps (s; ignored where mask is False); mask : (N,) bool.
    """
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return state
    dt = t_s[idx] - state.t_s[idx]
    p, v, P = kalman_predict(state.p[idx], state.v[idx], state.P[idx], dt, u[idx], q_var)
    p, v, P = kalman_update(p, v, P, z[idx], r_var)
    p_all, v_all, P_all, t_all = state.p.copy(), state.v.copy(), state.P.copy(), state.t_s.copy()
    p_all[idx], v_all[idx], P_all[idx], t_all[idx] = p, v, P, t_s[idx]
    return KalmanState(p_all, v_all, P_all, t_all)


def _filterpy_matrices(dt: float, n: int, q_var: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from filterpy.common import Q_discrete_white_noise

    I = np.eye(n)
    F = np.block([[I, dt * I], [np.zeros((n, n)), I]])
    B = np.vstack([0.5 * dt * dt * I, dt * I])
    Q = Q_discrete_white_noise(dim=2, dt=dt, var=q_var, block_size=n, order_by_dim=False)
    return F, B, Q


class KalmanBank:
    """One Kalman filter per vehicle (docs/theory.md §4). ``backend='batched'`` (default) runs `kalman_step`;
    ``backend='filterpy'`` runs one filterpy ``KalmanFilter`` per vehicle and is the reference.

    Parameters
    ----------
    p0, v0 : (N, n) initial estimates; t0_s : initial timestamp(s), scalar or (N,).
    accel_noise_std_mps2 : Q = Q_discrete_white_noise(var = std^2) per axis.
    position_noise_std_m : R = std^2 I.
    """

    def __init__(self, p0: np.ndarray, v0: np.ndarray, *, accel_noise_std_mps2: float,
                 position_noise_std_m: float, initial_position_std_m: float = 1.0,
                 initial_velocity_std_mps: float = 1.0, t0_s: float | np.ndarray = 0.0,
                 backend: Literal["batched", "filterpy"] = "batched") -> None:
        if backend not in ("batched", "filterpy"):
            raise ValueError(f"backend must be 'batched' or 'filterpy', got {backend!r}")
        self.backend = backend
        self.q_var = float(accel_noise_std_mps2) ** 2
        self.r_var = float(position_noise_std_m) ** 2
        self.state = kalman_init(np.asarray(p0, float), np.asarray(v0, float),
                                 initial_position_std_m, initial_velocity_std_mps, t0_s)
        N, n = self.state.p.shape
        self.n_vehicles, self.dimension = N, n
        self._filters: list = []
        if backend == "filterpy":
            from filterpy.kalman import KalmanFilter

            for i in range(N):
                kf = KalmanFilter(dim_x=2 * n, dim_z=n, dim_u=n)
                kf.x = np.concatenate([self.state.p[i], self.state.v[i]])[:, None]
                kf.P = self.state.full_covariance()[i]
                kf.H = np.hstack([np.eye(n), np.zeros((n, n))])
                kf.R = self.r_var * np.eye(n)
                self._filters.append(kf)

    def step(self, z: np.ndarray, t_s: np.ndarray, mask: np.ndarray, u: np.ndarray) -> None:
        """Fold in new samples (see `kalman_step`): z, u : (N, n); t_s : (N,); mask : (N,) bool."""
        if self.backend == "batched":
            self.state = kalman_step(self.state, z, t_s, mask, u, self.q_var, self.r_var)
            return
        n = self.dimension
        p, v, t_all = self.state.p.copy(), self.state.v.copy(), self.state.t_s.copy()
        for i in np.flatnonzero(mask):
            kf = self._filters[i]
            F, B, Q = _filterpy_matrices(float(t_s[i] - t_all[i]), n, self.q_var)
            kf.predict(u=u[i][:, None], B=B, F=F, Q=Q)
            kf.update(z[i])
            p[i], v[i], t_all[i] = kf.x[:n, 0], kf.x[n:, 0], t_s[i]
        P = self.state.P.copy()
        ax = np.arange(n)
        for i in np.flatnonzero(mask):
            full = self._filters[i].P
            for a in range(2):
                for b in range(2):
                    P[i, :, a, b] = full[a * n + ax, b * n + ax]
        self.state = KalmanState(p, v, P, t_all)

    @property
    def p_hat(self) -> np.ndarray:
        return self.state.p

    @property
    def v_hat(self) -> np.ndarray:
        return self.state.v

    def full_covariance(self) -> np.ndarray:
        """(N, 2n, 2n); for the filterpy backend, filterpy's own P matrices."""
        if self.backend == "filterpy":
            return np.stack([kf.P for kf in self._filters])
        return self.state.full_covariance()


def kalman_steady_state(dt: float, accel_noise_std_mps2: float, position_noise_std_m: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis steady-state gain K : (2,) and prior covariance P : (2, 2) at a nominal dt (DARE)."""
    F = np.array([[1.0, dt], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    q = accel_noise_std_mps2**2
    Q = q * np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
    R = np.array([[position_noise_std_m**2]])
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)  # prior covariance
    K = (P @ H.T / (H @ P @ H.T + R)).ravel()
    return K, P


def equivalent_xi(K: np.ndarray, dt: float) -> tuple[float, float]:
    """Continuous Luenberger gains (xi1, xi2) with the same error poles as the steady-state filter.

    The filter's error obeys x~+ = (I - K H) F x~, with eigenvalues z; s = ln(z) / dt are the
    equivalent continuous poles, and s^2 + xi1 s + xi2 = (s - s1)(s - s2).
    """
    F = np.array([[1.0, dt], [0.0, 1.0]])
    M = (np.eye(2) - np.outer(K, [1.0, 0.0])) @ F
    z = np.linalg.eigvals(M).astype(complex)
    s = np.log(z) / dt
    return float(-(s[0] + s[1]).real), float((s[0] * s[1]).real)


# --------------------------------------------------------------- distributed reference observer

def reference_observer_rhs(vd_hat: np.ndarray, v_d: np.ndarray, laplacian: sp.spmatrix | np.ndarray,
                           pins: np.ndarray, mu: float) -> np.ndarray:
    """(24): vd_hat_dot_i = -mu [ sum_j a_ij (vd_hat_i - vd_hat_j) + d_i (vd_hat_i - v_d) ].

    vd_hat : (N, n); v_d : (n,) (read only where pins is True); pins : (N,) bool or 0/1.
    """
    d = np.asarray(pins, dtype=float)[:, None]
    return -mu * (laplacian @ vd_hat + d * (vd_hat - v_d))
