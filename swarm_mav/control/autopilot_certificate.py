"""The certificate with the autopilot in the loop: lag states, the delay (Padé), the velocity loop.

The paper's certificate (`swarm_mav.control.certificate`) assumes p̈ = u. A real autopilot puts its
own loop between the setpoint and the motion (`sitl_mock.vehicle_model`, linearised, limits
inactive as near the equilibrium)::

    velocity mode      c = θ̇ + P (θ - v) + I ξ,   ξ' = θ - v
    acceleration mode  c = g u                                (direct: PX4, ArduCopter GUIDED)
                       c = u + P (v_r - v),      v_r' = u    (integrate)
    delay              c_D = e^{-s D} c                       (Padé (m, m) state space)
    lag                a_a' = (c_D - a_a) / τ
    plant              p' = v,  v' = a_a - drag v

with the controller (8)/(19) linearised about the formation (δ = v_d = 0) and the observer in its
continuous form (p̂' = v̂ + ξ1 (p - p̂), v̂' = u + ξ2 (p - p̂): the ground station believes p̈ = u).
D is the model's delay plus half the control period (the zero-order hold's average delay).

Every term is I_N or a matrix of the graph, so with equal gains the loop splits exactly along the
eigenvectors of L: one small system per Laplacian eigenvalue λ (`_mode_matrix` with L = [[λ]]).
With per-vehicle gains the same builder runs on the whole fleet (N <= DENSE_MAX). The λ = 0 mode
carries the formation's free translation, an exact zero eigenvalue, which is dropped.

Outputs: the realistic decay rate (largest real part), the damping of the slowest oscillatory
mode, and the delay margin: the largest extra delay for which the loop stays Hurwitz (bisection).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm_mav.control.graph import Graph
from swarm_mav.control.spectrum import CIRCULANT_METHOD, laplacian_spectrum

__all__ = ["GainSuggestion", "suggest_with_autopilot", "Wander", "wander_rms",
    "MIN_DELAY_MARGIN_S",
    "OSCILLATORY_DAMPING",
    "AutopilotCertificate",
    "LoopModel",
    "certify_with_autopilot",
    "closed_loop_eigenvalues",
    "mode_eigenvalues",
    "pade",
]

PADE_ORDER = 3
DENSE_MAX = 120
OSCILLATORY_DAMPING = 0.4  # a mode less damped than this rings (overshoot above 25 %) ...
RELATIVE_DAMPING = 0.7  # ... and is flagged when it is also well below the double integrators' damping
MIN_DELAY_MARGIN_S = 0.1  # less extra delay than this tolerated: a link hiccup destabilises it
MAX_MARGIN_S = 3.0


@dataclass(frozen=True)
class LoopModel:
    """The linear part of a vehicle model that the certificate needs (see module docstring)."""

    name: str
    vel_p: float
    vel_i: float
    accel_mode: str  # direct | integrate
    accel_gain: float
    drag_per_s: float
    lag_s: float
    delay_s: float
    max_jerk_mps3: float = 0.0
    max_accel_mps2: float = math.inf

    @classmethod
    def from_vehicle_model(cls, m: Any) -> LoopModel:  # a sitl_mock VehicleModel (duck-typed: control stays pure)
        names = ("vel_p", "vel_i", "accel_gain", "drag_per_s", "lag_s", "delay_s", "max_jerk_mps3", "max_accel_mps2")
        vals = {n: float(getattr(m, n)) for n in names}
        return cls(str(m.name), accel_mode=str(m.accel_mode), **vals)

    @classmethod
    def ideal(cls, kv_vel: float = 4.0) -> LoopModel:
        """The mock's double integrator: acceleration applied at once, velocity mode a P loop kv_vel."""
        return cls("ideal", kv_vel, 0.0, "direct", 1.0, 0.0, 0.0, 0.0)


def pade(delay_s: float, order: int = PADE_ORDER) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State space (A, B, C, D) of the (order, order) Padé approximant of exp(-s delay), in the
    controllable canonical form (scipy.signal.tf2ss's, whose import alone costs about 2 s)."""
    if delay_s <= 0 or order == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
    m = order
    c = [math.factorial(2 * m - k) * math.factorial(m) / (math.factorial(2 * m) * math.factorial(k)
                                                         * math.factorial(m - k)) for k in range(m + 1)]
    num = np.array([c[k] * (-delay_s) ** k for k in range(m + 1)][::-1])  # highest power first
    den = np.array([c[k] * delay_s ** k for k in range(m + 1)][::-1])
    num, den = num / den[0], den / den[0]
    D = num[0]
    A = np.zeros((m, m))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(m - 1)
    B = np.zeros((m, 1))
    B[0, 0] = 1.0
    C = (num[1:] - D * den[1:]).reshape(1, m)
    return A, B, C, np.array([[D]])


@dataclass(frozen=True)
class Wander:
    """The autopilot's disturbances of a vehicle model (`sitl_mock.vehicle_model`), per vehicle and
    axis: the EKF velocity error e_v = -ẇ of a critically damped drift w (std wander_std_m, ω =
    vel_error_std / wander_std), and the reported-position error e_p (Ornstein-Uhlenbeck, or second
    order with ω = 1 / pos_error_tau_s). Both enter the linear loop as white noise through shaping states."""

    vel_error_std_mps: float
    wander_std_m: float
    pos_error_std_m: float
    pos_error_tau_s: float
    pos_error_order: float = 1.0

    @classmethod
    def from_vehicle_model(cls, m: Any) -> Wander:  # a sitl_mock VehicleModel (duck-typed)
        return cls(float(m.vel_error_std_mps), float(m.wander_std_m), float(m.pos_error_std_m),
                   float(m.pos_error_tau_s), float(getattr(m, "pos_error_order", 1.0)))

    @property
    def drift(self) -> bool:
        return self.vel_error_std_mps > 0 and self.wander_std_m > 0

    def names(self) -> list[str]:
        return (["w", "wd"] if self.drift else []) + (["ep"] if self.pos_error_std_m > 0 else []) + \
            (["epd"] if self.pos_error_std_m > 0 and self.pos_error_order == 2.0 else [])


def _state_names(model: LoopModel, mode: str, md: int, xi3: object, wander: Wander | None) -> list[str]:
    names = ["phi", "p", "v", "ph", "vh"] + (["dh"] if xi3 is not None else [])
    if mode == "velocity" and model.vel_i > 0:
        names.append("xi")
    if mode == "acceleration" and model.accel_mode == "integrate":
        names.append("vr")
    names += [f"d{j}" for j in range(md)]
    if model.lag_s > 0:
        names.append("aa")
    return names + (wander.names() if wander is not None else [])


class _Signals:
    """Rows of the loop: ``sig(p=blk, ...)`` is the (M, S M) map from the state to a signal."""

    def __init__(self, names: list[str], M: int, dtype: Any) -> None:
        self.at = {nm: j for j, nm in enumerate(names)}
        self.M = M
        self.zero = np.zeros((M, len(names) * M), dtype=dtype)

    def __call__(self, **parts: np.ndarray) -> np.ndarray:
        out = self.zero.copy()
        for nm, blk in parts.items():
            j = self.at[nm]
            out[:, j * self.M:(j + 1) * self.M] = blk
        return out

    def has(self, name: str) -> bool:
        return name in self.at


def _wander_rows(sig: _Signals, wander: Wander, I: np.ndarray) -> dict[str, np.ndarray]:
    rows: dict[str, np.ndarray] = {}
    if sig.has("w"):
        om = wander.vel_error_std_mps / wander.wander_std_m
        rows["w"], rows["wd"] = sig(wd=I), sig(w=-om * om * I, wd=-2.0 * om * I)
    if sig.has("epd"):
        om = 1.0 / wander.pos_error_tau_s
        rows["ep"], rows["epd"] = sig(epd=I), sig(ep=-om * om * I, epd=-2.0 * om * I)
    elif sig.has("ep"):
        rows["ep"] = sig(ep=-I / wander.pos_error_tau_s)
    return rows


def _mode_matrix(L: np.ndarray, k: np.ndarray, gamma: np.ndarray, c: float, xi1: np.ndarray, xi2: np.ndarray,
                 model: LoopModel, mode: str, delay_s: float, xi3: np.ndarray | None = None,
                 wander: Wander | None = None) -> np.ndarray:
    """The closed loop (module docstring) for M vehicles coupled by the (M, M) matrix L. xi3: the
    disturbance state's gain (d̂' = xi3 (p - p̂)), cancelled in the commands; None: no such state.
    wander: add the autopilot's disturbance states (`Wander`), driven by `_noise_input`."""
    M = L.shape[0]
    I = np.eye(M)
    K, G = np.diag(k), np.diag(gamma)
    Ad, Bd, Cd, Dd = pade(delay_s)
    md = Ad.shape[0]
    names = _state_names(model, mode, md, xi3, wander)
    sig = _Signals(names, M, L.dtype)
    p_meas = sig(p=I) + (sig(ep=I) if sig.has("ep") else 0.0)  # what the ground station is told
    v_est = sig(v=I) - (sig(wd=I) if sig.has("w") else 0.0)  # what the autopilot's loop closes on
    phi_dot = sig(phi=-K - c * L) + c * L @ p_meas
    theta = sig(phi=-K)
    theta_dot = -K @ phi_dot
    u = theta_dot - G @ (sig(vh=I) - theta)
    innov = p_meas - sig(ph=I)
    v = sig(v=I)
    # the cancelled disturbance estimate: theta - d̂ sent in velocity mode, u - d̂ in acceleration mode;
    # the observer predicts with u - b d̂ + b d̂ = u, so its rows keep their form
    d_hat = sig(dh=I) if xi3 is not None else 0.0 * v
    theta_sent = theta - d_hat if mode == "velocity" else theta
    u_sent = u if mode == "velocity" else u - d_hat
    if mode == "velocity":
        cmd = theta_dot + model.vel_p * (theta_sent - v_est) + (model.vel_i * sig(xi=I) if sig.has("xi") else 0.0)
    elif model.accel_mode == "integrate":
        cmd = u_sent + model.vel_p * (sig(vr=I) - v_est)
    else:
        cmd = model.accel_gain * u_sent
    delayed = cmd * float(Dd[0, 0])
    for j in range(md):
        delayed = delayed + float(Cd[0, j]) * sig(**{f"d{j}": I})
    a_ach = sig(aa=I) if model.lag_s > 0 else delayed
    rows = {"phi": phi_dot, "p": v, "v": a_ach - model.drag_per_s * v, "ph": sig(vh=I) + np.diag(xi1) @ innov,
            "vh": u + np.diag(xi2) @ innov, "xi": theta_sent - v_est, "vr": u_sent,
            "aa": (delayed - sig(aa=I)) / model.lag_s if model.lag_s > 0 else v}
    if xi3 is not None:
        rows["dh"] = np.diag(xi3) @ innov
    for j in range(md):
        r = float(Bd[j, 0]) * cmd
        for i in range(md):
            r = r + float(Ad[j, i]) * sig(**{f"d{i}": I})
        rows[f"d{j}"] = r
    if wander is not None:
        rows.update(_wander_rows(sig, wander, I))
    return np.vstack([rows[nm] for nm in names])


def _noise_input(names: list[str], wander: Wander) -> np.ndarray:
    """(S, 2) the white noise of one vehicle's drift and position error into its shaping states."""
    at = {nm: j for j, nm in enumerate(names)}
    B = np.zeros((len(names), 2))
    if "wd" in at:
        om = wander.vel_error_std_mps / wander.wander_std_m
        B[at["wd"], 0] = math.sqrt(4.0 * om ** 3) * wander.wander_std_m
    if "epd" in at:
        om = 1.0 / wander.pos_error_tau_s
        B[at["epd"], 1] = math.sqrt(4.0 * om ** 3) * wander.pos_error_std_m
    elif "ep" in at:
        B[at["ep"], 1] = wander.pos_error_std_m * math.sqrt(2.0 / wander.pos_error_tau_s)
    return B


def wander_rms(graph: Graph, k: float, gamma: float, c: float, xi1: float, xi2: float, model: LoopModel, mode: str,
               delay_s: float, wander: Wander, xi3: float | None = None) -> float | None:
    """The predicted steady RMS (m) of the worst pair's horizontal formation error, as the ground station
    measures it (reported positions), under the autopilot's disturbances: the stationary covariance
    of the linear loop (continuous Lyapunov equation) per Laplacian mode, with equal gains on an
    undirected graph (None otherwise); inf when the loop is unstable. Vehicles' disturbances are
    independent, so each mode of the orthonormal eigenbasis U gets unit white noise and the pair
    (i, j) sees, per axis, sum_m (U_im - U_jm)² var_m; two horizontal axes."""
    import scipy.linalg

    L = np.asarray(graph.laplacian, dtype=float)
    if not np.allclose(L, L.T):
        return None
    lams, U = np.linalg.eigh(L)
    one = np.ones(1)
    var = np.zeros(lams.size)
    names = _state_names(model, mode, pade(delay_s)[0].shape[0], xi3, wander)
    at = {nm: j for j, nm in enumerate(names)}
    B = _noise_input(names, wander)
    C = np.zeros(len(names))
    C[at["p"]] = 1.0
    if "ep" in at:
        C[at["ep"]] = 1.0
    solved: dict[float, float] = {}  # per distinct eigenvalue (a complete graph has one)
    for m, lam in enumerate(lams):
        if abs(lam) < 1e-9:
            continue
        key = round(float(lam), 9)
        if key not in solved:
            A = _mode_matrix(np.array([[lam]]), one * k, one * gamma, c, one * xi1, one * xi2, model, mode, delay_s,
                             None if xi3 is None else one * xi3, wander)
            if np.max(np.linalg.eigvals(A).real) >= -1e-9:
                return math.inf
            solved[key] = float(C @ scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T) @ C)
        var[m] = solved[key]
    diff = U[:, None, :] - U[None, :, :]  # (N, N, modes)
    pair = np.einsum("ijm,m->ij", diff * diff, var)
    return float(np.sqrt(2.0 * pair.max()))


def mode_eigenvalues(lams: np.ndarray, k: float, gamma: float, c: float, xi1: float, xi2: float,
                     model: LoopModel, mode: str, delay_s: float, mirror: bool = False,
                     xi3: float | None = None) -> np.ndarray:
    """(len(lams), S) eigenvalues of the per-mode loops of equal gains, one row per Laplacian eigenvalue.

    L enters the loop only through φ' (linearly), so the mode matrix is A(λ) = A0 + λ A1: two
    builds, then one batched LAPACK call over the (len(lams), S, S) stack. mirror: lams are a
    circulant's λ_m in the order m = 0..N-1, so λ_{N-m} is the conjugate of λ_m; A0 and A1 are
    real, so the loop of λ_{N-m} has the conjugate eigenvalues, and only m <= N/2 are solved."""
    lams = np.asarray(lams)
    one = np.ones(1)
    args = (one * k, one * gamma, c, one * xi1, one * xi2, model, mode, delay_s, None if xi3 is None else one * xi3)
    A0 = _mode_matrix(np.zeros((1, 1)), *args)
    A1 = _mode_matrix(np.ones((1, 1)), *args) - A0
    N = lams.size
    half = N // 2 + 1 if mirror and N > 2 else N
    zs = np.linalg.eigvals(A0[None, :, :] + lams[:half, None, None] * A1[None, :, :])
    if half == N:
        return zs
    return np.concatenate([zs, np.conj(zs[1:N - half + 1][::-1])])  # rows m > N/2: conj of rows N - m


def closed_loop_eigenvalues(graph: Graph, k: np.ndarray, gamma: np.ndarray, c: float, xi1: np.ndarray,
                            xi2: np.ndarray, model: LoopModel, mode: str, delay_s: float,
                            xi3: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(formation modes, common modes): eigenvalues of the loop, the λ = 0 modes apart (they move the
    whole formation together: its velocity, the autopilot integrators' common part) and the
    free translation removed. With per-vehicle gains every mode counts as a formation mode."""
    N = graph.n_vehicles
    k, gamma = np.broadcast_to(k, (N,)).astype(float), np.broadcast_to(gamma, (N,)).astype(float)
    xi1, xi2 = np.broadcast_to(xi1, (N,)).astype(float), np.broadcast_to(xi2, (N,)).astype(float)
    x3 = None if xi3 is None else np.broadcast_to(xi3, (N,)).astype(float)
    uniform = all(np.ptp(x) == 0 for x in (k, gamma, xi1, xi2) + (() if x3 is None else (x3,)))
    L = np.asarray(graph.laplacian, dtype=float)
    if uniform:
        spec = laplacian_spectrum(graph)  # cached per graph; closed form for circulants
        lams = spec.values if spec.complete else np.linalg.eigvals(L)
        j0 = int(np.argmin(np.abs(lams)))
        zs = mode_eigenvalues(lams, float(k[0]), float(gamma[0]), c, float(xi1[0]), float(xi2[0]), model, mode,
                              delay_s, mirror=spec.complete and spec.method == CIRCULANT_METHOD,
                              xi3=None if x3 is None else float(x3[0]))
        formation = np.delete(zs, j0, axis=0).ravel() if N > 1 else np.zeros(0)
        common = zs[j0]
    elif N <= DENSE_MAX:
        formation = np.linalg.eigvals(_mode_matrix(L, k, gamma, c, xi1, xi2, model, mode, delay_s, x3))
        common = np.zeros(0, dtype=complex)
    else:
        raise ValueError(f"the autopilot certificate needs equal gains above {DENSE_MAX} vehicles")
    both = formation if common.size == 0 else common
    j = int(np.argmin(np.abs(both)))  # the free translation (p of the λ = 0 mode)
    if abs(both[j]) < 1e-7:
        both = np.delete(both, j)
    return (both, common) if common.size == 0 else (formation, both)


@dataclass(frozen=True)
class AutopilotCertificate:
    model: str
    mode: str
    delay_s: float  # model delay + half the control period
    ideal_decay_rate: float
    decay_rate: float  # realistic: largest real part with the autopilot (< 0: stable)
    damping: float  # of the slowest oscillatory mode (1.0 when none)
    frequency_hz: float  # its frequency
    delay_margin_s: float | None  # largest extra delay still stable (None: beyond MAX_MARGIN_S)
    warnings: tuple[str, ...]

    @property
    def stable(self) -> bool:
        return self.decay_rate < -1e-9

    def lines(self) -> list[str]:
        margin = (f"{self.delay_margin_s:.3f} s" if self.delay_margin_s is not None else f"> {MAX_MARGIN_S:g} s")
        head = (f"with the {self.model} autopilot ({self.mode} setpoints, delay {self.delay_s:.3f} s incl. "
                f"half the control period): decay rate {self.decay_rate:.4g} 1/s (ideal {self.ideal_decay_rate:.4g})")
        modes = (f"  slowest oscillatory mode: damping {self.damping:.3f} at {self.frequency_hz:.3f} Hz; "
                 f"delay margin (extra delay still stable): {margin}")
        out = [head + ("" if self.stable else " UNSTABLE"), modes]
        return out + [f"warning: {w}" for w in self.warnings]


def _damping(z: np.ndarray) -> tuple[float, float]:
    """Damping ratio and frequency of the least damped oscillatory eigenvalue among the slow ones."""
    osc = z[np.abs(z.imag) > 1e-6]
    if osc.size == 0:
        return 1.0, 0.0
    zeta = -osc.real / np.abs(osc)
    j = int(np.argmin(zeta))
    return float(zeta[j]), float(abs(osc[j].imag) / (2 * math.pi))


def _margin(stable_at) -> float | None:
    if stable_at(MAX_MARGIN_S):
        return None
    if not stable_at(0.0):
        return 0.0
    lo, hi = 0.0, MAX_MARGIN_S
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable_at(mid) else (lo, mid)
        if hi - lo < 1e-3:
            break
    return lo


def certify_with_autopilot(graph: Graph, k: np.ndarray, gamma: np.ndarray, c: float, xi1: np.ndarray,
                           xi2: np.ndarray, model: LoopModel, mode: str, control_period_s: float,
                           ideal_decay_rate: float, max_accel_mps2: float = 0.0,
                           xi3: np.ndarray | None = None) -> AutopilotCertificate:
    """The realistic certificate; never raises for an unstable loop (it reports and warns).

    Large signals: a jerk limit J turns a swing of the commands between ±max_accel into ramps
    that lag by max_accel / J on average; in acceleration mode that lag sits in the ground
    station's loop, so it is compared with the delay margin."""
    swing = min(max_accel_mps2, model.max_accel_mps2)  # the autopilot clips the commands first
    jerk_delay_s = swing / model.max_jerk_mps3 if model.max_jerk_mps3 > 0 else 0.0
    ideal_z, _ = closed_loop_eigenvalues(graph, k, gamma, c, xi1, xi2, LoopModel.ideal(), mode,
                                         0.5 * control_period_s, xi3)
    ideal_damping = _damping(ideal_z)[0]
    delay = model.delay_s + 0.5 * control_period_s
    z, common = closed_loop_eigenvalues(graph, k, gamma, c, xi1, xi2, model, mode, delay, xi3)
    decay = float(np.max(z.real))
    if common.size and np.max(common.real) >= -1e-9:
        decay = max(decay, float(np.max(common.real)))  # the whole formation diverges together
    zeta, f_hz = _damping(z)

    def stable_at(extra: float) -> bool:
        zf, zc = closed_loop_eigenvalues(graph, k, gamma, c, xi1, xi2, model, mode, delay + extra, xi3)
        return bool(np.max(np.concatenate([zf.real, zc.real, [-1.0]])) < -1e-9)

    margin = _margin(stable_at)
    gains = f"k = {np.asarray(k).ravel()[0]:g}, gamma = {np.asarray(gamma).ravel()[0]:g}, c = {c:g}"
    remedy = " or use velocity setpoints" if mode == "acceleration" else ""
    warnings: list[str] = []
    if decay >= -1e-9:
        warnings.append(f"stable for double integrators but UNSTABLE with the {model.name} autopilot in {mode} "
                        f"mode (decay rate {decay:+.3g} 1/s): lower the gains ({gains}){remedy}")
    elif zeta < min(OSCILLATORY_DAMPING, RELATIVE_DAMPING * ideal_damping):
        overshoot = 100.0 * math.exp(-math.pi * zeta / math.sqrt(max(1e-12, 1.0 - zeta * zeta)))
        warnings.append(f"oscillatory with the {model.name} autopilot in {mode} mode (damping {zeta:.2f} at "
                        f"{f_hz:.2f} Hz, about {overshoot:.0f}% overshoot, against {ideal_damping:.2f} for double "
                        f"integrators): lower the gains ({gains}){remedy}")
    if margin is not None and margin < MIN_DELAY_MARGIN_S and decay < -1e-9:
        warnings.append(f"delay margin {margin * 1000:.0f} ms with the {model.name} autopilot: a little more "
                        f"link latency destabilises the loop ({gains})")
    if mode == "acceleration" and jerk_delay_s > 0 and margin is not None and margin < jerk_delay_s:
        warnings.append(f"saturated commands ({swing:g} m/s²) through the {model.name} autopilot's jerk "
                        f"limit lag {jerk_delay_s:.2f} s, beyond the delay margin {margin:.2f} s: large "
                        f"formation changes will overshoot (the ArduCopter triangle); use velocity setpoints "
                        f"or lower the gains ({gains})")
    return AutopilotCertificate(model.name, mode, delay, ideal_decay_rate, decay, zeta, f_hz, margin,
                                tuple(warnings))


@dataclass(frozen=True)
class GainSuggestion:
    k: float
    gamma: float
    c: float
    certificate: AutopilotCertificate
    required_rate: float  # 1/s the settling time asks for (with its margin)
    walk_std: float | None = None  # the disturbance state's random walk (None: without it)
    wander_rms_m: float | None = None  # predicted steady error of the worst pair under the model's disturbances


GAIN_GRID = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
ObserverGains = Callable[[float, "float | None"], "tuple[float, float, float | None]"]


def suggest_with_autopilot(graph: Graph, xi1: np.ndarray, xi2: np.ndarray, model: LoopModel, mode: str,
                           control_period_s: float, required_rate: float, max_accel_mps2: float = 0.0,
                           grid: tuple[float, ...] = GAIN_GRID, wander: Wander | None = None,
                           observer_gains: ObserverGains | None = None,
                           walks: tuple[float | None, ...] = (None,)) -> GainSuggestion | None:
    """Uniform gains (k, γ, c) on a grid whose loop with the autopilot decays at required_rate or
    faster, without a warning (damping, delay margin, jerk lag); of those, the largest delay
    margin, then the smallest gains. None if no grid point qualifies.

    With wander (the model's disturbances) the choice is the smallest predicted steady formation
    error (`wander_rms`), trying each disturbance-state strength in walks (None: without the state);
    observer_gains(gamma, walk) gives the filter's continuous gains (xi1, xi2, xi3) (in velocity mode
    they depend on gamma, the disturbance's input gain)."""
    N = graph.n_vehicles
    best: tuple[tuple[float, float], GainSuggestion] | None = None
    delay = model.delay_s + 0.5 * control_period_s
    for walk in walks:
        for k, gamma, c in itertools.product(grid, grid, grid):
            x1, x2, x3 = observer_gains(gamma, walk) if observer_gains else (float(xi1[0]), float(xi2[0]), None)
            ks, gs, arr3 = np.full(N, k), np.full(N, gamma), None if x3 is None else np.full(N, x3)
            z, _ = closed_loop_eigenvalues(graph, ks, gs, c, np.full(N, x1), np.full(N, x2), model, mode, delay, arr3)
            if np.max(z.real) > -required_rate or _damping(z)[0] < OSCILLATORY_DAMPING:
                continue
            rms = wander_rms(graph, k, gamma, c, x1, x2, model, mode, delay, wander, x3) if wander else None
            if wander is not None and (rms is None or not math.isfinite(rms)):
                continue
            cert = None
            if best is None or wander is None or rms < -best[0][0]:  # type: ignore[operator]
                cert = certify_with_autopilot(graph, ks, gs, c, np.full(N, x1), np.full(N, x2), model, mode,
                                              control_period_s, float("nan"), max_accel_mps2, xi3=arr3)
            if cert is None or cert.warnings:
                continue
            margin = cert.delay_margin_s if cert.delay_margin_s is not None else MAX_MARGIN_S
            key = (-rms, -(k + gamma + c)) if rms is not None else (margin, -(k + gamma + c))
            if best is None or key > best[0]:
                best = (key, GainSuggestion(k, gamma, c, cert, required_rate, walk, rms))
    return None if best is None else best[1]
