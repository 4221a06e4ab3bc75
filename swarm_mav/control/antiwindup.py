"""Anti-windup for the hierarchical law: a reference governor on δ(t).

Why: with a large formation error (the start, a shape change) the law (8) asks for more than the
limits. The commands saturate, the vehicles fall behind ϑ = v_d + δ̇ - kφ, φ keeps integrating the
error they cannot close, and through an autopilot that lags (ArduCopter's jerk limit) the formation
overshoots into itself. Bounding ϑ or freezing φ (conditional integration) does not help there: the
braking the law needs comes from φ's own motion (ϑ̇ = ... - k φ̇), so a frozen φ brakes later.

What: when a command first saturates, the governor replaces δ(t) by a reachable shape trajectory

    δ_g(t) = δ_s + σ(t - t_0) (δ_T - δ_s),   δ_s = p(t_0) - c   (c: keeps the formation's centroid),

from where the vehicles are to the target shape δ_T (the constant shape, or the end of the current
blend of a piecewise formation). σ rises from 0 to 1 (`Profile`), so that the
vehicle with the longest way d moves at most ρ_v max_speed - ‖v_d‖, accelerates at most
ρ_a max_accel and, with a vehicle model, changes its acceleration no faster than ρ_j times the
autopilot's jerk limit: δ̇_g and δ̈_g, which the law feeds forward, are what the vehicles can follow. φ is set
so that ϑ is continuous at t_0. When σ reaches 1 the law has δ back, exactly.

It never engages while the commands stay within the limits: the paper's missions, and every
mission near its equilibrium, run the unmodified law, and the certificate (a statement about the
linear loop about the equilibrium) is untouched. While engaged, the law tracks a feasible
trajectory: its errors stay in the linear region the certificate describes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_mav.control.controller import ControllerState
from swarm_mav.control.formation import Formation, PiecewiseFormation

__all__ = ["ACCEL_FRACTION", "SPEED_FRACTION", "GovernedFormation", "Limits", "Profile", "engage"]

SPEED_FRACTION = 0.95  # of max_speed_mps left to the shape change (the rest: the inner loop's correction)
ACCEL_FRACTION = 0.6  # of max_accel_mps2
JERK_FRACTION = 0.6  # of the autopilot's jerk limit


@dataclass(frozen=True)
class Limits:
    max_speed_mps: float
    max_accel_mps2: float
    max_jerk_mps3: float = 0.0  # the autopilot's jerk limit if known (0: none)


PROFILE_STEP_S = 1e-3  # the profile's tabulation step


@dataclass(frozen=True, eq=False)
class Profile:
    """σ(τ) from 0 to 1 for the longest way d: the time-optimal profile within speed v and
    acceleration a (accelerate, cruise, brake), its acceleration smoothed by a moving average of
    a / j seconds (2 a / j without a cruise) so that the jerk stays within j (j = 0: no jerk bound).
    It lasts d / v + v / a (+ the average's width), and an autopilot's jerk limiter never engages. Tabulated
    every PROFILE_STEP_S and interpolated (pure, deterministic)."""

    d: float
    v: float
    a: float
    j: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "_table", self._tabulate())

    def _tabulate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self.d <= 0:
            z = np.zeros(1)
            return z, np.ones(1), z, z
        a, v, d = self.a, self.v, self.d
        ta = min(v / a, math.sqrt(d / a))
        tc = max(0.0, (d - a * ta * ta) / (a * ta))
        w = a / self.j if self.j > 0 else 0.0
        if tc < w:  # no room between the ramps: the average must turn +a into -a at j
            w *= 2.0
        total = 2 * ta + tc + w
        h = min(PROFILE_STEP_S, total / 200.0)
        tau = np.arange(0.0, total + h, h)

        def box(t: np.ndarray) -> np.ndarray:  # ∫ of the bang-coast-bang acceleration up to t
            t = np.clip(t, 0.0, 2 * ta + tc)
            return a * (np.minimum(t, ta) - np.clip(t - ta - tc, 0.0, ta))

        acc = (box(tau) - box(tau - w)) / w if w > 0 else np.where(tau < ta, a, np.where(tau < ta + tc, 0.0, -a))
        speed = np.concatenate([[0.0], np.cumsum(0.5 * (acc[1:] + acc[:-1]) * h)])
        dist = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * h)])
        scale = dist[-1] if dist[-1] > 0 else 1.0
        return tau, dist / scale, speed / scale, acc / scale

    @property
    def duration_s(self) -> float:
        return float(self._table[0][-1])  # type: ignore[attr-defined]

    def at(self, tau: float) -> tuple[float, float, float]:
        """(σ, σ̇, σ̈) at τ = t - t_0."""
        t, s, sd, sdd = self._table  # type: ignore[attr-defined]
        if self.d <= 0 or tau >= t[-1]:
            return 1.0, 0.0, 0.0
        if tau <= 0:
            return 0.0, 0.0, 0.0
        return float(np.interp(tau, t, s)), float(np.interp(tau, t, sd)), float(np.interp(tau, t, sdd))


@dataclass(frozen=True, eq=False)
class GovernedFormation:
    """δ_g(t) (module docstring), valid on [t0, t0 + profile.duration_s]; a `Formation`."""

    start: np.ndarray
    target: np.ndarray
    t0: float
    profile: Profile
    end_s: float  # when the base formation takes over again (>= t0 + duration)

    @property
    def n_vehicles(self) -> int:
        return int(self.start.shape[0])

    @property
    def dimension(self) -> int:
        return int(self.start.shape[1])

    def delta(self, t: float) -> np.ndarray:
        return self.start + self.profile.at(t - self.t0)[0] * (self.target - self.start)

    def delta_dot(self, t: float) -> np.ndarray:
        return self.profile.at(t - self.t0)[1] * (self.target - self.start)

    def delta_ddot(self, t: float) -> np.ndarray:
        return self.profile.at(t - self.t0)[2] * (self.target - self.start)

    def select(self, keep: np.ndarray) -> GovernedFormation:
        k = np.asarray(keep)
        return GovernedFormation(self.start[k], self.target[k], self.t0, self.profile, self.end_s)


def _target(base: Formation, t: float) -> tuple[np.ndarray, float]:
    """The shape δ(t) settles to without a new key, and when it is reached."""
    if isinstance(base, PiecewiseFormation):
        started = base.at_s[base.at_s <= t]
        end = float(started[-1] + base.blend_s) if started.size else t
        end = max(end, t)
        return base.delta(end), end
    return base.delta(t), t


def engage(t: float, p: np.ndarray, theta: np.ndarray, vd: np.ndarray, k: np.ndarray, base: Formation,
           limits: Limits, state: ControllerState) -> tuple[GovernedFormation, ControllerState]:
    """The governed formation from time t and the controller state with φ making ϑ continuous.

    p : (N, n) positions; theta : (N, n) the virtual velocity in use; vd : (N, n) the reference each
    vehicle uses; k : (N,) gains."""
    target, end = _target(base, t)
    start = p - (p.mean(axis=0) - target.mean(axis=0))
    d = float(np.max(np.linalg.norm(target - start, axis=1)))
    v_room = max(SPEED_FRACTION * limits.max_speed_mps - float(np.max(np.linalg.norm(vd, axis=1))),
                 0.1 * limits.max_speed_mps)
    prof = Profile(d, v_room, ACCEL_FRACTION * limits.max_accel_mps2, JERK_FRACTION * limits.max_jerk_mps3)
    gov = GovernedFormation(start, target, t, prof, max(end, t + prof.duration_s))
    # ϑ = v_d + δ̇_g - kφ, and δ̇_g(t0) = 0: φ = (v_d - ϑ) / k keeps ϑ where it was
    phi = (vd - theta) / k[:, None]
    return gov, ControllerState(phi, state.vd_hat)
