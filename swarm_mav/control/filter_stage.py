"""The safety filter as a stage of the tick: the right-hand rule and the deadlock rule around
`filter_fleet`. Pure.

The right-hand rule (a tie-break, as on a road): a vehicle that a pair constraint held in the
previous tick has its nominal command's horizontal part turned clockwise seen from above (to its
right, NED) before the filter, by right_hand_deg times the share of its nominal's progress the
filter took then (`progress_cut`: 1 for a vehicle it stopped, 0 for one it let go on). Two
vehicles meeting head-on, or a ring crossing its centre, slow each other down, then veer the same
way and pass instead of pressing against each other in a symmetric jam; a vehicle the filter only
trims (a fast formation flying close, where a full turn would cut into the neighbour on its right)
is turned as little. A vehicle no pair constraint holds gets its nominal unchanged, so a flight in
which the filter never acts stays bit for bit the unfiltered one.

A deadlock (for example three vehicles exactly symmetric, or a ring jammed at the centre of an
antipodal swap) is a vehicle the filter holds while it is nearly stopped. The rule, deterministic
so that replay stays bit for bit: after deadlock_s of it, the vehicle's nominal command is turned
deadlock_angle_deg clockwise seen from above (to its right, NED) for deadlock_s; every vehicle
turns the same way, so a symmetric jam becomes a roundabout. The turned command still goes
through the filter, so the rule never makes a command unsafe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_mav.control.cbf_pair_list import PairList, kept_pairs
from swarm_mav.control.cbf_rows import dot_rows
from swarm_mav.control.cbf_split_list import SplitList
from swarm_mav.control.safety_filter import (
    DEV_GROW,
    FLAG_DEADLOCK,
    FLAG_YIELD,
    KIND_PAIR,
    FilterParams,
    FilterResult,
    filter_fleet,
)

__all__ = ["FilterState", "SafetyOutput", "deadlock_update", "filter_step", "perturb_nominal", "progress_cut",
           "safety_step", "turn_right"]


@dataclass(frozen=True, eq=False)
class FilterState:
    """stuck_s : (N,) each vehicle's deadlock clock; t_s : the previous tick's time (None first);
    cut : (N,) in [0, 1], the share of the nominal's progress the filter took in the previous tick
    from the vehicles a pair constraint bound (0 elsewhere; None: none). deviation : (N,) the nominal
    split's first guess of each vehicle's deviation bound (`filter_fleet`): DEV_GROW times its
    deviation in the previous tick (None: 0). The answer does not depend on it; the rounds do. pairs :
    acceleration mode's half split, the neighbour list kept from tick to tick (`cbf_pair_list`; None:
    none yet); listed : velocity mode's nominal split's (`cbf_split_list`). Nor on those."""

    stuck_s: np.ndarray
    t_s: float | None = None
    cut: np.ndarray | None = None
    deviation: np.ndarray | None = None
    pairs: PairList | None = None
    listed: SplitList | None = None

    @staticmethod
    def start(n_vehicles: int) -> FilterState:
        return FilterState(np.zeros(n_vehicles))


def filter_step(state: FilterState, t_s: float, p: np.ndarray, v: np.ndarray, x_nominal: np.ndarray,
                params: FilterParams, mask: np.ndarray | None = None) -> tuple[FilterResult, FilterState]:
    """One tick of the filter with the deadlock rule: (result, next state). result.active also marks
    the vehicles whose nominal the rule turned (kinds has FLAG_DEADLOCK for them)."""
    turned = state.stuck_s >= params.deadlock_s
    angle = np.zeros(len(turned)) if state.cut is None else params.right_hand_deg * state.cut
    yielding = (angle > 0) & ~turned
    if mask is not None:
        turned &= mask
        yielding &= mask
    x = x_nominal
    if turned.any():
        x = perturb_nominal(x, np.where(turned, state.stuck_s, 0.0), params)
    if yielding.any():
        x = turn_right(x, yielding, angle)
    kept = None
    if (params.mode, params.split) == ("acceleration", "half"):
        idx = np.arange(len(p)) if mask is None else np.flatnonzero(mask)
        kept = kept_pairs(state.pairs, np.asarray(p, dtype=float), np.asarray(v, dtype=float), idx, params)
    r = filter_fleet(p, v, x, params, mask, state.deviation, None if kept is None else kept[:2], state.listed,
                     keep=params.split == "nominal")
    cut = np.where((r.kinds & KIND_PAIR) > 0, progress_cut(x, r.command), 0.0)
    dx = r.command - x
    deviation = DEV_GROW * np.sqrt(dot_rows(dx, dx)) if params.split == "nominal" else None
    if turned.any() or yielding.any():
        kinds = r.kinds.copy()
        kinds[turned] |= FLAG_DEADLOCK
        kinds[yielding] |= FLAG_YIELD
        r = FilterResult(r.command, r.active | turned | yielding, r.braked, r.n_active, kinds, r.pairs,
                         r.min_separation_m, r.listed)
    dt = 0.0 if state.t_s is None else max(t_s - state.t_s, 0.0)
    stuck = deadlock_update(state.stuck_s, r.active, v, dt, params)
    return r, FilterState(stuck, t_s, cut, deviation, None if kept is None else kept[2], r.listed)


def progress_cut(x_nominal: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(N,) in [0, 1]: the share of each nominal's progress that the command x takes away,
    1 - (x . x_nominal) / |x_nominal|^2, clipped (1 for a command that stops, or reverses, 0 for a
    zero nominal)."""
    n2 = dot_rows(x_nominal, x_nominal)
    along = dot_rows(x, x_nominal) / np.where(n2 > 0, n2, 1.0)
    return np.where(n2 > 0, np.clip(1.0 - along, 0.0, 1.0), 0.0)


@dataclass(frozen=True, eq=False)
class SafetyOutput:
    """One tick of the filter on the tick's setpoints. acceleration, velocity : (N, 3) what is
    sent; nominal : (N, 3) the command the filter saw (acceleration or velocity, by mode);
    result : the filter's report (result.command is the filtered command)."""

    acceleration: np.ndarray
    velocity: np.ndarray
    nominal: np.ndarray
    result: FilterResult


def safety_step(state: FilterState, t_s: float, p: np.ndarray, v: np.ndarray, acceleration: np.ndarray,
                velocity: np.ndarray, params: FilterParams,
                mask: np.ndarray | None = None) -> tuple[SafetyOutput, FilterState]:
    """The filter between the controller's saturated setpoints and the link. p, v : (N, 3)
    mission-frame positions and velocity estimates. Acceleration mode filters the acceleration;
    velocity mode filters the velocity setpoint and drops the acceleration feed-forward of every
    vehicle whose velocity it changed (the feed-forward would push along the old command).
    Vehicles the filter leaves alone keep both setpoints bit for bit."""
    nominal = acceleration if params.mode == "acceleration" else velocity
    r, nxt = filter_step(state, t_s, p, v, nominal, params, mask)
    if not r.active.any():
        return SafetyOutput(acceleration, velocity, nominal, r), nxt
    if params.mode == "acceleration":
        acc = np.where(r.active[:, None], r.command, acceleration)
        return SafetyOutput(acc, velocity, nominal, r), nxt
    vel = np.where(r.active[:, None], r.command, velocity)
    acc = np.where(r.active[:, None], 0.0, acceleration)
    return SafetyOutput(acc, vel, nominal, r), nxt


def deadlock_update(stuck_s: np.ndarray, active: np.ndarray, v: np.ndarray, dt_s: float,
                    params: FilterParams) -> np.ndarray:
    """(N,) each vehicle's deadlock clock. It counts up while the filter changes the vehicle's
    command and the vehicle is (nearly) stopped (speed under deadlock_speed_mps), and down (to 0)
    otherwise: a jam in which the filter lets a vehicle go for one tick now and then still counts.
    Past deadlock_s the vehicle is deadlocked: the clock then runs up regardless for another
    deadlock_s (the perturbation is held that long, whatever the filter does meanwhile) and
    restarts from 0."""
    slow = np.linalg.norm(v, axis=1) < params.deadlock_speed_mps
    held = stuck_s >= params.deadlock_s
    out = np.where(held | (active & slow), stuck_s + dt_s, np.maximum(stuck_s - dt_s, 0.0))
    return np.where(out >= 2.0 * params.deadlock_s, 0.0, out)


def perturb_nominal(x_nominal: np.ndarray, stuck_s: np.ndarray, params: FilterParams) -> np.ndarray:
    """The deadlock rule: a vehicle held for deadlock_s or longer has its nominal command's
    horizontal part turned by deadlock_angle_deg clockwise seen from above (to the right of where
    it wants to go, NED). Every vehicle turns the same way, so a symmetric jam becomes a
    roundabout; the result still goes through the filter."""
    return turn_right(x_nominal, stuck_s >= params.deadlock_s, params.deadlock_angle_deg)


def turn_right(x: np.ndarray, hit: np.ndarray, angle_deg: float | np.ndarray) -> np.ndarray:
    """x (N, k) with the horizontal part of the rows `hit` turned angle_deg (a float, or (N,) one
    per vehicle) clockwise seen from above (north to east: to the right, NED). A copy; the other
    rows bit for bit."""
    x = np.array(x, dtype=float, copy=True)
    if not hit.any():
        return x
    th = np.radians(angle_deg if np.ndim(angle_deg) == 0 else np.asarray(angle_deg)[hit])
    n, e = x[hit, 0].copy(), x[hit, 1].copy()
    x[hit, 0] = np.cos(th) * n - np.sin(th) * e
    x[hit, 1] = np.sin(th) * n + np.cos(th) * e
    return x
