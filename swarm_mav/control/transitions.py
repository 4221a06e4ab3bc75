"""What a formation schedule asks of the vehicles, before flight: shape changes, closest approach,
slots closer than the minimum separation, and the first geofence exit. Pure numpy, no I/O.

A shape change of a `PiecewiseFormation` (key m - 1 to key m) or of a `TanhFormation` moves every
slot on a straight line with one common time profile, so its closest approach is exact (closed
form per pair, `closest_approach`). Change 0, from the vehicles' start to the first shape, is a
prediction: the controller's transient is not a straight line.

The formation's centre is predicted as mean(p0 - delta(0)) + the reference's displacement: the
consensus point of p_i - delta_i (exact for balanced graphs, a good guess otherwise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_mav.control.assignment import Approach, closest_approach
from swarm_mav.control.formation import (
    ConstantFormation,
    Formation,
    PiecewiseFormation,
    TanhFormation,
)
from swarm_mav.control.reference import Reference

__all__ = ["Change", "FenceExit", "SlotConflict", "fence_exit", "shape_changes", "slot_conflicts"]


@dataclass(frozen=True, eq=False)
class Change:
    """index : 0 from the start positions to the first shape, m >= 1 from key m - 1 to key m;
    t_start_s, t_end_s : its span; approach : its closest approach; t_closest_s : when;
    exact : False for change 0 (a prediction)."""

    index: int
    t_start_s: float
    t_end_s: float
    approach: Approach
    t_closest_s: float
    exact: bool


@dataclass(frozen=True)
class SlotConflict:
    """Two slots of a held shape closer than the minimum separation (0-based vehicles)."""

    key: int
    t_s: float
    pair: tuple[int, int]
    distance_m: float


@dataclass(frozen=True)
class FenceExit:
    """The first predicted exit: vehicle (0-based), when, and what ('geofence' | 'ceiling')."""

    vehicle: int
    t_s: float
    what: str
    value_m: float


_TAU = np.linspace(0.0, 1.0, 4001)
_S5 = _TAU**3 * (10.0 + _TAU * (-15.0 + 6.0 * _TAU))  # smoothstep5, increasing on [0, 1]


def _centred(x: np.ndarray) -> np.ndarray:
    return x - x.mean(axis=0)


def _tanh_time(f: TanhFormation, s: float, horizon_s: float) -> float:
    """When the tanh morph has gone fraction s of the way from delta(0) to its limit."""
    lo = math.tanh(-f.b)
    target = lo + s * ((1.0 if f.a > 0 else -1.0) - lo)
    if abs(target) >= 1.0:
        return horizon_s
    return min(horizon_s, (math.atanh(target) + f.b) / f.a)


def shape_changes(formation: Formation, p0: np.ndarray, horizon_s: float) -> list[Change]:
    """Every shape change of the schedule up to horizon_s (the mission's duration), with its
    closest approach. p0 : (N, n) start positions."""
    first = formation.delta(0.0)
    a0 = closest_approach(_centred(np.asarray(p0, dtype=float)), _centred(first))
    out = [Change(0, 0.0, 0.0, a0, 0.0, False)]
    if isinstance(formation, PiecewiseFormation):
        for m in range(1, len(formation.at_s)):
            t0 = float(formation.at_s[m])
            if t0 >= horizon_s:
                break
            a = closest_approach(formation.shapes[m - 1], formation.shapes[m])
            t_c = t0 + formation.blend_s * float(np.interp(a.s, _S5, _TAU))
            out.append(Change(m, t0, t0 + formation.blend_s, a, t_c, True))
    elif isinstance(formation, TanhFormation):
        end = formation.delta0 + formation.delta1 * (1.0 if formation.a > 0 else -1.0)
        a = closest_approach(first, end)
        out.append(Change(1, 0.0, _tanh_time(formation, 0.99, horizon_s), a,
                          _tanh_time(formation, a.s, horizon_s), True))
    return out


def _held_keys(formation: Formation) -> list[tuple[int, float, np.ndarray]]:
    if isinstance(formation, ConstantFormation):
        return [(0, 0.0, formation.offsets)]
    if isinstance(formation, PiecewiseFormation):
        return [(m, float(t), formation.shapes[m]) for m, t in enumerate(formation.at_s)]
    if isinstance(formation, TanhFormation):
        sign = 1.0 if formation.a > 0 else -1.0
        return [(0, 0.0, formation.delta(0.0)), (1, math.inf, formation.delta0 + sign * formation.delta1)]
    return [(0, 0.0, formation.delta(0.0))]


def slot_conflicts(formation: Formation, min_separation_m: float) -> list[SlotConflict]:
    """Held shapes (each key; a tanh morph's start and limit) with two slots closer than
    min_separation_m: such a formation keeps the filter acting forever, so it is refused."""
    out = []
    for key, t, slots in _held_keys(formation):
        a = closest_approach(slots, slots)
        if a.distance_m < min_separation_m:
            out.append(SlotConflict(key, t, a.pair, a.distance_m))
    return out


def fence_exit(formation: Formation, reference: Reference, p0: np.ndarray, duration_s: float,
               radius_m: float, max_altitude_m: float, dt_s: float = 0.05) -> FenceExit | None:
    """The first time a slot (the predicted centre plus delta(t)) leaves the geofence cylinder or
    rises above the ceiling (3D missions; planar ones fly at vehicles.altitude_m), sampled every
    dt_s and at the end."""
    p0 = np.asarray(p0, dtype=float)
    centre0 = (p0 - formation.delta(0.0)).mean(axis=0)
    times = np.append(np.arange(0.0, duration_s, dt_s), duration_s)
    for t in times:
        slots = centre0 + reference.displacement(float(t)) + formation.delta(float(t))
        r = np.hypot(slots[:, 0], slots[:, 1])
        if (r > radius_m).any():
            i = int(np.argmax(r))
            return FenceExit(i, float(t), "geofence", float(r[i]))
        if slots.shape[1] == 3 and (-slots[:, 2] > max_altitude_m).any():
            i = int(np.argmax(-slots[:, 2]))
            return FenceExit(i, float(t), "ceiling", float(-slots[i, 2]))
    return None
