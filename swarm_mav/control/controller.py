"""The hierarchical controller (docs/theory.md §3, §4, §5), vectorised over vehicles.

One function serves all three laws:
- (8)  full state: pass the true velocity as ``v_hat``;
- (19) estimated velocity: pass the observer's v_hat;
- (28) partial information: a `ControlLaw` with ``pins`` set uses the distributed reference
  observer (24) in place of v_d.

Per vehicle i, with neighbours j (a_ij = 1)::

    phi_dot_i   = -k_i phi_i + c sum_j a_ij (p_ij - delta_ij - phi_ij)          (8b)
    theta_i     = vd_i + delta_dot_i - k_i phi_i                               (8a)
    theta_dot_i = vd_dot_i + delta_ddot_i - k_i phi_dot_i
    u_i         = theta_dot_i - gamma_i (v_hat_i - theta_i)                    (8c)/(19c)

where vd_i, vd_dot_i are v_d(t), v_d_dot(t) (full information) or vd_hat_i and the right-hand side
of (24) (partial information). The coupling sums are ``L @ (p - delta - phi)`` and
``L @ vd_hat``: relative positions and neighbours' phi_j, vd_hat_j only, never a neighbour's velocity.

Discrete tick (the coordinator and replay at the control rate)::

    out   = control_outputs(state, t, p, v_hat, law)     # pure, (N, n) arrays
    state = advance(state, out, dt, law)                 # pure

`advance` integrates phi and vd_hat over dt by **second-order exponential time differencing**, the
multistep ETD2 of Cox and Matthews (J. Comput. Phys. 176 (2002) 430), on the diagonal split
``x_dot = -alpha x + g``: each vehicle's own decay (alpha = k_i + c deg_i for phi,
mu (deg_i + d_i) for vd_hat) is integrated exactly, and the rest g (its neighbours' phi_j / vd_hat_j,
its measured p - delta through L, v_d at a pin) is extrapolated linearly from this tick's and the
previous tick's values (kept in the state; the first step holds g, i.e. exponential Euler, and
so does a vehicle whose decay rate times dt exceeds ETD2_MAX_STEP, where holding is the stable choice).
Holding g at every step is first order and made the 50 Hz paper formation ~15% off the law with
only u held at 10 s; the linear extrapolation brings it within 0.1%
(tests/control/test_sampled_fidelity.py, docs/theory.md). Row i needs only vehicle i's own outputs,
so each agent computes its own phi_i exactly as the centre does; O(edges) per tick, stable
self-term for any gain and rate, and elementwise numpy plus one L product: bit-for-bit reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from swarm_mav.control.formation import Formation
from swarm_mav.control.graph import Graph
from swarm_mav.control.reference import Reference
from swarm_mav.errors import GraphError, StabilityError

__all__ = ["ControlLaw", "ControllerState", "Outputs", "control_outputs", "advance", "OutputTerms", "output_terms",
           "outputs_from"]


DENSE_MAX_VEHICLES = 64  # below this a dense L @ x is cheaper than a sparse one
# Extrapolate g only where a vehicle's decay rate times dt is at most this. Beyond it the
# extrapolation can destabilise the sampled loop (k = 3, gamma = 20, c = 60 on the paper ring at
# 50 Hz: spectral radius 1.17, against 0.98 with g held); below it, 0 of 600 random gain sets,
# graphs and rates that are stable with g held became unstable.
ETD2_MAX_STEP = 1.0


@dataclass(frozen=True, eq=False)
class ControlLaw:
    """Everything the controller needs that does not change during flight.

    graph : communication graph (N vehicles); k, gamma : (N,) gains > 0; c > 0 scalar;
    formation : delta(t) provider (N, n); reference : v_d(t) provider (n,);
    pins : (N,) bool of vehicles that know v_d, or None for full information (law 19);
    mu : gain of the distributed reference observer (24), required with pins.
    """

    graph: Graph
    k: np.ndarray
    gamma: np.ndarray
    c: float
    formation: Formation
    reference: Reference
    pins: np.ndarray | None = None
    mu: float | None = None

    def __post_init__(self) -> None:
        N = self.graph.n_vehicles
        k = np.broadcast_to(np.asarray(self.k, dtype=float), (N,)).copy()
        gamma = np.broadcast_to(np.asarray(self.gamma, dtype=float), (N,)).copy()
        if np.any(k <= 0) or not np.all(np.isfinite(k)):
            raise StabilityError(f"controller gains k must be > 0, got {k.tolist()}")
        if np.any(gamma <= 0) or not np.all(np.isfinite(gamma)):
            raise StabilityError(f"controller gains gamma must be > 0, got {gamma.tolist()}")
        if not (np.isfinite(self.c) and self.c > 0):
            raise StabilityError(f"coupling c must be > 0, got {self.c}")
        if self.formation.n_vehicles != N:
            raise GraphError(f"formation has {self.formation.n_vehicles} vehicles, graph has {N}")
        if self.formation.dimension != self.reference.dimension:
            raise ValueError(f"formation is {self.formation.dimension}D, reference {self.reference.dimension}D")
        if self.pins is not None:
            pins = np.asarray(self.pins, dtype=bool)
            if pins.shape != (N,):
                raise GraphError(f"pins must be ({N},), got shape {pins.shape}")
            if not pins.any():
                raise GraphError("partial information needs at least one pinned vehicle (d_i = 1)")
            if self.mu is None or not self.mu > 0:
                raise StabilityError(f"partial information needs mu > 0, got {self.mu}")
            pins.setflags(write=False)
            object.__setattr__(self, "pins", pins)
        k.setflags(write=False)
        gamma.setflags(write=False)
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "gamma", gamma)

    @property
    def n_vehicles(self) -> int:
        return self.graph.n_vehicles

    @property
    def dimension(self) -> int:
        return self.formation.dimension

    @property
    def full_information(self) -> bool:
        return self.pins is None

    @cached_property
    def _lap(self):  # the Laplacian: dense for small fleets (a CSR product costs ~15 us of overhead)
        if self.graph.n_vehicles <= DENSE_MAX_VEHICLES:
            return np.ascontiguousarray(self.graph.laplacian, dtype=float)
        return self.graph.laplacian_csr

    @cached_property
    def phi_decay(self) -> np.ndarray:
        """(N,) self-decay rate of phi_i: k_i + c deg_i."""
        return self.k + self.c * self.graph.in_degree

    @cached_property
    def vd_hat_decay(self) -> np.ndarray:
        """(N,) self-decay rate of vd_hat_i: mu (deg_i + d_i) (zero under full information)."""
        if self.pins is None:
            return np.zeros(self.n_vehicles)
        return float(self.mu) * (self.graph.in_degree + self.pins)  # type: ignore[arg-type]

    def without(self, vehicles: list[int] | np.ndarray) -> ControlLaw:
        """The law for the remaining vehicles (0-based indices to drop). Re-certify it before use."""
        graph = self.graph.without(vehicles)
        drop = set(int(v) for v in vehicles)
        keep = np.array([i for i in range(self.n_vehicles) if i not in drop], dtype=int)
        pins = None if self.pins is None else self.pins[keep]
        if pins is not None and not pins.any():
            raise GraphError("no pinned vehicle (knowing v_d) remains")
        return ControlLaw(graph, self.k[keep], self.gamma[keep], self.c, self.formation.select(keep),
                          self.reference, pins, self.mu)


@dataclass(frozen=True, eq=False)
class ControllerState:
    """phi : (N, n) auxiliary states (8b); vd_hat : (N, n) reference estimates (24), unused
    (left at zero) under full information. phi_g, vd_g : (N, n) the non-decay part g of their
    derivatives at the last `advance`'s start, and g_dt its step (s); None before the first step."""

    phi: np.ndarray
    vd_hat: np.ndarray
    phi_g: np.ndarray | None = None
    vd_g: np.ndarray | None = None
    g_dt: float | np.ndarray | None = None

    @classmethod
    def zeros(cls, n_vehicles: int, dimension: int) -> ControllerState:
        """phi(0) = 0 and vd_hat(0) = 0, as in the paper."""
        return cls(np.zeros((n_vehicles, dimension)), np.zeros((n_vehicles, dimension)))

    def select(self, keep: np.ndarray) -> ControllerState:
        k = np.asarray(keep)
        g_dt = self.g_dt if self.g_dt is None or np.ndim(self.g_dt) == 0 else np.asarray(self.g_dt)[k]
        return ControllerState(self.phi[k], self.vd_hat[k],
                               None if self.phi_g is None else self.phi_g[k],
                               None if self.vd_g is None else self.vd_g[k], g_dt)


@dataclass(frozen=True, eq=False)
class Outputs:
    """One evaluation of the law, all (N, n).

    u : commanded acceleration (8c)/(19c); theta : virtual velocity (8a); theta_dot : its
    derivative (the acceleration feed-forward in velocity mode); phi_dot : (8b);
    vd_hat_dot : (24) (zeros under full information); vd : the v_d each vehicle used.
    """

    u: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    phi_dot: np.ndarray
    vd_hat_dot: np.ndarray
    vd: np.ndarray

    @property
    def virtual_velocity(self) -> np.ndarray:
        return self.theta


def control_outputs(state: ControllerState, t: float, p: np.ndarray, v_hat: np.ndarray,
                    law: ControlLaw) -> Outputs:
    """Evaluate the hierarchical law at time t (s).

    p : (N, n) positions (mission frame); v_hat : (N, n) own velocity estimate (or the true
    velocity for law (8)). `law` may also be any object with a ``.law`` attribute (a Scenario).
    """
    return outputs_from(output_terms(state, t, law), p, v_hat)


@dataclass(frozen=True, eq=False)
class OutputTerms:
    """The terms of `control_outputs` that need only the state and the time, not p or v_hat: the
    coordinator computes them for its next tick while the vehicles step (FlightCore.prepare).
    `outputs_from` finishes them with the same floating-point operations in the same order."""

    law: Any  # the ControlLaw (or an object with its attributes: control/modal.py)
    delta: np.ndarray  # formation.delta(t)
    neg_k_phi: np.ndarray  # -k phi, the first term of (8b)
    theta: np.ndarray  # (8a)
    vd_dot_ddot: np.ndarray  # vd_dot + delta_ddot(t), theta_dot's terms before -k phi_dot
    vd_hat_dot: np.ndarray
    vd: np.ndarray
    phi: np.ndarray


def output_terms(state: ControllerState, t: float, law: ControlLaw) -> OutputTerms:
    """`control_outputs`' sample-independent terms at time t (see OutputTerms)."""
    law = getattr(law, "law", law)
    L = law._lap
    k = law.k[:, None]
    N, n = state.phi.shape
    v_d = law.reference.v_d(t)
    if law.pins is None:
        vd = np.broadcast_to(v_d, (N, n))
        vd_dot = np.broadcast_to(law.reference.v_d_dot(t), (N, n))
        vd_hat_dot = np.zeros((N, n))
    else:
        vd = state.vd_hat
        d = law.pins[:, None]
        # (24): neighbours' vd_hat_j via L, v_d only where pinned
        vd_hat_dot = -float(law.mu) * (L @ vd + np.where(d, vd - v_d, 0.0))  # type: ignore[arg-type]
        vd_dot = vd_hat_dot
    phi = state.phi
    theta = vd + law.formation.delta_dot(t) - k * phi  # (8a)
    return OutputTerms(law, law.formation.delta(t), -k * phi, theta, vd_dot + law.formation.delta_ddot(t),
                       vd_hat_dot, vd, phi)


def outputs_from(terms: OutputTerms, p: np.ndarray, v_hat: np.ndarray) -> Outputs:
    """`control_outputs` from its sample-independent terms and this tick's p, v_hat (N, n)."""
    law = terms.law
    phi_dot = terms.neg_k_phi + law.c * (law._lap @ (p - terms.delta - terms.phi))  # (8b)
    theta_dot = terms.vd_dot_ddot - law.k[:, None] * phi_dot
    u = theta_dot - law.gamma[:, None] * (v_hat - terms.theta)  # (8c) / (19c)
    return Outputs(u, terms.theta, theta_dot, phi_dot, terms.vd_hat_dot, np.array(terms.vd))


def _etd_weights(rate: np.ndarray, dt: float | np.ndarray) -> np.ndarray:
    """(3, N): exp(-x), (1 - exp(-x)) / rate and (x - 1 + exp(-x)) / (rate x), x = rate dt.

    For x' = -rate x + g0 + (g1 - g0) s / dt over s in [0, dt]:
    x(dt) = w0 x(0) + w1 g0 + w2 (g1 - g0). Series below x = 1e-3, where the closed forms cancel.
    w2 is zero (g held: exponential Euler) where x > ETD2_MAX_STEP."""
    x = np.asarray(rate * dt, dtype=float)
    small = x < 1e-3
    safe = np.where(small, 1.0, x)
    em1 = np.expm1(-safe)
    w1 = np.where(small, 1.0 - x / 2.0 + x * x / 6.0, -em1 / safe)
    w2 = np.where(small, 0.5 - x / 6.0 + x * x / 24.0, (safe + em1) / (safe * safe))
    w2 = np.where(x <= ETD2_MAX_STEP, w2, 0.0)
    return np.stack([np.exp(-x), w1 * dt, w2 * dt])


class _WeightCache:
    """The loop runs at one nominal dt: remember the weights per (rate, dt). A dict, not the last
    value: dt = t_k - t_(k-1) of millisecond timestamps takes about a dozen float values one ulp
    or so apart (0.019999999999999574, 0.020000000000003126, ...), so a one-entry cache missed
    six ticks in ten. Bounded: cleared when it grows past MAX_ENTRIES (a clock that drifts)."""

    MAX_ENTRIES = 64

    def __init__(self) -> None:
        self._values: dict[tuple[bytes, float], np.ndarray] = {}

    def __call__(self, rate: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """(3, N, 1): the weights of `_etd_weights`."""
        if dt.ndim == 0:
            key = (rate.tobytes(), float(dt))
            value = self._values.get(key)
            if value is None:
                if len(self._values) >= self.MAX_ENTRIES:
                    self._values.clear()
                value = self._values[key] = _etd_weights(rate, dt)[:, :, None]
            return value
        return _etd_weights(rate, dt)[:, :, None]


_phi_weights, _vd_weights = _WeightCache(), _WeightCache()


def _etd2(x: np.ndarray, x_dot: np.ndarray, rate: np.ndarray, g_prev: np.ndarray | None,
          dt: np.ndarray, dt_prev: float | np.ndarray | None, w: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """One multistep ETD2 step of x' = -rate x + g; returns (x(dt), g now)."""
    g = x_dot + rate[:, None] * x
    x_new = w[0] * x + w[1] * g
    if g_prev is not None and dt_prev is not None:
        ratio = dt / np.asarray(dt_prev, dtype=float)
        x_new = x_new + w[2] * ((g - g_prev) * (ratio if ratio.ndim == 0 else ratio[:, None]))
    return x_new, g


def advance(state: ControllerState, outputs: Outputs, dt: float | np.ndarray,
            law: ControlLaw) -> ControllerState:
    """Integrate phi and vd_hat over dt (s, scalar or (N,)) by multistep ETD2 (module docstring).
    `outputs` : `control_outputs` for `state` at the step's start."""
    law = getattr(law, "law", law)
    dt_a = np.asarray(dt, dtype=float)
    phi, phi_g = _etd2(state.phi, outputs.phi_dot, law.phi_decay, state.phi_g, dt_a, state.g_dt,
                       _phi_weights(law.phi_decay, dt_a))
    g_dt = float(dt_a) if dt_a.ndim == 0 else dt_a.copy()
    if law.pins is None:
        return ControllerState(phi, state.vd_hat, phi_g, None, g_dt)
    vd_hat, vd_g = _etd2(state.vd_hat, outputs.vd_hat_dot, law.vd_hat_decay, state.vd_g, dt_a,
                         state.g_dt, _vd_weights(law.vd_hat_decay, dt_a))
    return ControllerState(phi, vd_hat, phi_g, vd_g, g_dt)
