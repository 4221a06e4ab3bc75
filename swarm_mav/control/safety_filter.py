"""Collision-avoidance safety filter: control barrier functions, split per vehicle. Pure numpy.

After Wang, Ames and Egerstedt, "Safety barrier certificates for collisions-free multirobot
systems", IEEE T-RO 33(3), 2017. Each vehicle's command (acceleration, or velocity) is changed
as little as possible (least squares) subject to linear barrier constraints ``a . x <= b``:

Acceleration mode (double integrator, braking distance under the braking limit alpha).
For a pair, dp = p_i - p_j, dv = v_i - v_j, d = |dp|, A = 2 alpha (both vehicles brake), and
Ds = min_separation_m + margin_m::

    h_ij = sqrt(2 A (d - Ds)) + dp . dv / d                   # >= 0: braking still avoids contact
    -dp . (u_i - u_j) <= b_ij = gamma h^3 d + |dv|^2 - (dp . dv / d)^2 + A (dp . dv) / sqrt(2 A (d - Ds))

Velocity mode (single integrator, h = d^2 - Ds^2, dh/dt >= -gamma h), with Ds widened by
lag_s times the closing speed w (the autopilot's velocity loop lags the setpoint, so for about lag_s
the vehicles keep closing at their present speed) and by the braking distance w^2 / (4 alpha) (the
loop cannot stop the pair faster than both braking at alpha).

Split, not centralised: vehicle i takes a share of each pairwise constraint, the two shares summing
to the whole, so if every vehicle meets its own share the pair meets the whole. split='half': half
each (-dp . u_i <= b_ij / 2, the paper's alpha_i / (alpha_i + alpha_j) share with equal limits);
split='nominal': half of the pair's slack at the two nominals each (`_split_rows`), which holds no
vehicle whose pairs are all safe at the nominals. Each vehicle then has a 2- or 3-variable QP of its
own: the fleet's N small QPs are solved together (`cbf_solve`), and `filter_vehicle` is the half split's QP
for one vehicle with its neighbours' positions and velocities, which is what an onboard agent runs.

The geofence (a cylinder of geofence_radius_m about the mission origin) and the ceiling
(max_altitude_m) are one-vehicle barriers of the same kind (alpha, not 2 alpha; the radial one
carries the centripetal term |v_t|^2 / r). Saturation stays a hard limit: the QP bounds each axis
by the limit and, if the solution's norm is still over it, adds the linearised bound
(x* / |x*|) . x <= limit and solves again.

Solving (`cbf_solve`): the closed form where one constraint is active at the solution (the
projection onto the most violated row, kept when it meets every other row and the norm), then where
two or three are (`cbf_closed_form`, checked by the KKT conditions), all vehicles at once; a vehicle
whose rows no command within the limit can meet is proved so (`cbf_closed_form.no_command`);
otherwise its QP goes to DAQP (dual active set, exact on these small dense problems) or OSQP,
selected by ``solver`` (see docs/theory.md, "Safety filter", for the measurements; the QPs live in
`cbf_qp`). Where a vehicle's own QP is infeasible (a jam), the split form's trust that each neighbour
meets its half fails: the fleet filter solves those vehicles together, one QP under the whole pair
constraints, and has their neighbours take what is left (`cbf_solve.solve_rows`). Where that is
infeasible too, the vehicles take the least violation, leaning to braking (velocity mode: towards a
zero velocity setpoint), and `FilterResult.braked` reports it: never an unsafe or unsaturated setpoint.

The filter is inactive when safe: a vehicle whose nominal command meets every constraint gets it
back unchanged, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from scipy.spatial import cKDTree

from swarm_mav.control.cbf_neighbours import Spreads, alike, candidate_pairs, grown_pairs, pair_radius, vehicle_spreads
from swarm_mav.control.cbf_qp import FEAS_TOL
from swarm_mav.control.cbf_rows import dot_rows
from swarm_mav.control.cbf_solve import (
    FLAG_BRAKED,
    FLAG_DEADLOCK,
    FLAG_YIELD,
    KIND_CEILING,
    KIND_FENCE,
    KIND_PAIR,
    KIND_SPEED,
    Constraints,
    binding,
    solve_pass,
    solve_rows,
)
from swarm_mav.control.cbf_split_list import SplitList, split_pairs
from swarm_mav.control.norms import row_norms

__all__ = [
    "FLAG_BRAKED",
    "FLAG_DEADLOCK",
    "FLAG_YIELD",
    "KIND_CEILING",
    "KIND_FENCE",
    "KIND_PAIR",
    "KIND_SPEED",
    "Constraints",
    "FilterParams",
    "FilterResult",
    "build_constraints",
    "filter_fleet",
    "filter_vehicle",
    "neighbour_radius",
]

SPEED_GAMMA = 2.0  # 1/s: class-K gain of the speed barrier v_max^2 - |v|^2
GAP_FLOOR_M = 1e-4  # d - Ds is floored here: inside the barrier the constraint is very demanding, not NaN
SOLVERS = ("daqp", "osqp")
SPLITS = ("half", "nominal")
DEV_GROW = 2.0  # nominal split: a vehicle that deviated past its bound gets this multiple of its deviation
DEV_ROUNDS = 3  # ... this many times, then the a-priori bound 2 limit
GROWN_BALLS = 0.2  # ... the next round's pairs from balls about them, where they are at most this share


@dataclass(frozen=True)
class FilterParams:
    """mode : 'acceleration' (x = acceleration, double-integrator barriers) | 'velocity'
    (x = velocity setpoint, single-integrator barriers). limit : the norm limit of x
    (max_accel_mps2 or max_speed_mps). alpha_mps2 : the braking acceleration the barriers assume
    (<= max_accel_mps2). gamma : class-K gain (h^3 in acceleration mode, h in velocity mode).
    margin_m : added to min_separation_m and taken off the fence and ceiling (latency, noise).
    geofence_radius_m / max_altitude_m : None to leave out. lag_s : velocity mode's lag margin.
    max_speed_mps : acceleration mode only, a speed barrier (|v| <= max_speed_mps), or None.
    dt_s : the control period (a brake never reverses a velocity within one period).
    right_hand_deg : the right-hand rule's turn (filter_stage; 0: off). closed_form : where two or
    three rows bind, the closed form (`cbf_closed_form`) before the solver (False: the solver alone).
    split : how a pair's constraint is shared (`filter_fleet`): 'half' (b_ij / 2 each, the paper's; what
    `filter_vehicle` always runs) or 'nominal' (the slack at the two nominals, half each)."""

    mode: str
    min_separation_m: float
    limit: float
    alpha_mps2: float
    gamma: float = 1.0
    margin_m: float = 0.2
    geofence_radius_m: float | None = None
    max_altitude_m: float | None = None
    lag_s: float = 0.3
    max_speed_mps: float | None = None
    dt_s: float = 0.02
    solver: str = "daqp"
    deadlock_s: float = 1.0
    deadlock_speed_mps: float = 0.3
    deadlock_angle_deg: float = 90.0
    right_hand_deg: float = 30.0
    closed_form: bool = True
    brake_weight: float = 0.1
    split: str = "half"

    def __post_init__(self) -> None:
        if self.mode not in ("acceleration", "velocity"):
            raise ValueError(f"mode must be 'acceleration' or 'velocity', got {self.mode!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        for name in ("limit", "alpha_mps2", "gamma", "dt_s"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    @property
    def separation_m(self) -> float:
        return self.min_separation_m + self.margin_m


@dataclass(frozen=True, eq=False)
class FilterResult:
    """command : (N, k) filtered; active : (N,) the filter changed the command; braked : (N,)
    infeasible, braking; n_active : (N,) binding constraints; kinds : (N,) uint8 bits of KIND_* /
    FLAG_*; pairs : (M, 2) binding pairs (owner, other); min_separation_m over the fleet."""

    command: np.ndarray
    active: np.ndarray
    braked: np.ndarray
    n_active: np.ndarray
    kinds: np.ndarray
    pairs: np.ndarray
    min_separation_m: float
    listed: SplitList | None = None  # the neighbour list for the next tick (`filter_fleet`'s keep)


# ------------------------------------------------------------------ constraints


def neighbour_radius(params: FilterParams, max_speed_mps: float, reach: float | None = None) -> float:
    """A distance beyond which no pair constraint can bind for any command of norm <= reach (default:
    the limit, every admissible command), when no vehicle moves faster than max_speed_mps (so a pair
    closes at most at twice that). Derivation: `cbf_neighbours`."""
    return float(pair_radius(params, 2.0 * max_speed_mps, params.limit if reach is None else reach))


def _pair_rows(p: np.ndarray, v: np.ndarray, own: np.ndarray, oth: np.ndarray,
               params: FilterParams) -> tuple[np.ndarray, np.ndarray]:
    dp = p.take(own, axis=0) - p.take(oth, axis=0)
    dv = v.take(own, axis=0) - v.take(oth, axis=0)
    d = np.maximum(row_norms(dp), GAP_FLOOR_M)  # (np.linalg.norm's arithmetic)
    a = -dp / d[:, None]
    pv = dot_rows(dp, dv) / d  # range rate: < 0 when closing
    if params.mode == "velocity":
        w = np.maximum(-pv, 0.0)
        Ds = params.separation_m + params.lag_s * w + w * w / (4.0 * params.alpha_mps2)
        h = d * d - Ds * Ds
        return a, params.gamma * h / (4.0 * d)
    A = 2.0 * params.alpha_mps2
    # the command is held for a control period: keep the distance the pair closes in one period
    Ds = params.separation_m + params.dt_s * np.maximum(-pv, 0.0)
    root = np.sqrt(2.0 * A * np.maximum(d - Ds, GAP_FLOOR_M))
    h = root + pv
    b = params.gamma * h**3 * d + dot_rows(dv, dv) - pv * pv + A * pv * d / root
    return a, b / (2.0 * d)


def _wall_rows(n_out: np.ndarray, gap: np.ndarray, w: np.ndarray, params: FilterParams,
               curvature: np.ndarray | float = 0.0) -> np.ndarray:
    """b of the rows n_out . x <= b keeping gap (distance to the wall) >= 0; w = n_out . v."""
    if params.mode == "velocity":
        return params.gamma * gap
    al = params.alpha_mps2
    root = np.sqrt(2.0 * al * np.maximum(gap, GAP_FLOOR_M))
    h = root - w
    return params.gamma * h**3 - al * w / root - curvature


def _fence_floor(gap: np.ndarray, r: np.ndarray, s: np.ndarray, params: FilterParams) -> np.ndarray:
    """A lower bound of the fence row's b from the gap, the radius and the speed s alone (|w| <= s,
    |v_t| <= s): velocity mode gamma gap; acceleration mode, where root = sqrt(2 alpha gap) >= s,
    h >= root - s and alpha w / root <= alpha, so b >= gamma (root - s)^3 - alpha - s^2 / r (else -inf)."""
    if params.mode == "velocity":
        return params.gamma * gap
    root = np.sqrt(2.0 * params.alpha_mps2 * np.maximum(gap, 0.0))
    floor = params.gamma * (root - s) ** 3 - params.alpha_mps2 - s * s / np.maximum(r, 1e-6)
    return np.where(root >= s, floor, -np.inf)


_Block: TypeAlias = "tuple[np.ndarray, np.ndarray, np.ndarray, int]"  # one-vehicle rows: (owners, a, b, kind)


def _fence_rows(p: np.ndarray, v: np.ndarray, idx: np.ndarray, params: FilterParams,
                bound: np.ndarray | None = None) -> list[_Block]:
    """(owners, a, b, kind) blocks for the geofence cylinder, the ceiling and the speed limit.
    bound : (len(idx),) the rows are only needed where b < bound (None: everywhere)."""
    out = []
    k = p.shape[1]
    R = params.geofence_radius_m
    if R is not None and idx.size:
        xy, vxy = p[idx, :2], v[idx, :2]
        r = np.sqrt(dot_rows(xy, xy))
        far = r > 1e-6  # at the centre there is no outward direction (and no fence nearby)
        if bound is not None:  # and only where b can be under the bound (`_fence_floor`)
            far &= _fence_floor(R - params.margin_m - r, r, np.sqrt(dot_rows(vxy, vxy)), params) < bound
        i, xy, vxy, r = idx[far], xy[far], vxy[far], r[far]
        n = np.zeros((len(i), k))
        n[:, :2] = xy / r[:, None]
        w = dot_rows(n[:, :2], vxy)
        vt2 = np.maximum(dot_rows(vxy, vxy) - w * w, 0.0)
        out.append((i, n, _wall_rows(n, R - params.margin_m - r, w, params, vt2 / r), KIND_FENCE))
    H = params.max_altitude_m
    if H is not None and k == 3 and idx.size:
        n = np.zeros((len(idx), 3))
        n[:, 2] = -1.0  # altitude is -z (NED)
        alt, w = -p[idx, 2], -v[idx, 2]
        out.append((idx, n, _wall_rows(n, H - params.margin_m - alt, w, params), KIND_CEILING))
    vmax = params.max_speed_mps
    if vmax is not None and params.mode == "acceleration" and idx.size:
        # h = vmax^2 - |v|^2, dh/dt = -2 v . u >= -SPEED_GAMMA h; only rows that could bind
        speed = row_norms(v[idx])
        b = SPEED_GAMMA * (vmax * vmax - speed * speed) / (2.0 * np.maximum(speed, 1e-9))
        near = b < params.limit
        i = idx[near]
        out.append((i, v[i] / speed[near, None], b[near], KIND_SPEED))
    return out


def build_constraints(p: np.ndarray, v: np.ndarray, pairs: np.ndarray, owners: np.ndarray,
                      params: FilterParams, symmetric: bool = False,
                      bound: float | np.ndarray | None = None, nominal: np.ndarray | None = None,
                      deviation: np.ndarray | None = None, fences: list[_Block] | None = None) -> Constraints:
    """Every vehicle's rows. p, v : (N, k) mission-frame positions and velocity estimates;
    pairs : (P, 2) directed (owner, other) pairs to constrain; owners : vehicles to fence.
    symmetric : pairs are unordered instead, each pair's row computed once and given to both
    vehicles (b is the same for both, a flips). bound : drop the rows with b >= bound, which no
    command of norm <= bound can break (|a . x| <= |x|; a pair's two rows go together, held to the
    larger of their vehicles' bounds); a float, or (N,) one per vehicle. nominal : (N, k) the nominal
    split (`_split_rows`: each row's b shifted by the pair's mean nominal), with deviation : (N,) each
    vehicle's bound on |x - x_nominal| (rows it cannot break within it are dropped too; None: no such bound).
    fences : `_fence_rows` of (p, v, owners, params, bound), where the caller has them (the rounds of a tick)."""
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    own, oth = pairs[:, 0], pairs[:, 1]
    a_pair, b_pair = _pair_rows(p, v, own, oth, params)
    per = bound if isinstance(bound, np.ndarray) and bound.shape == (len(p),) and bound.dtype == float else (
        None if bound is None else np.broadcast_to(np.asarray(bound, dtype=float), (len(p),)))  # (a reach: as it is)
    if nominal is not None:
        own, oth, a_pair, b_pair, b_back = _split_rows(own, oth, a_pair, b_pair, nominal, per, deviation)
    elif per is not None:
        keep = (b_pair < np.maximum(per.take(own), per.take(oth))).nonzero()[0]  # (take: a mask's rows cost 2-5x)
        own, oth, a_pair, b_pair = own.take(keep), oth.take(keep), a_pair.take(keep, axis=0), b_pair.take(keep)
    if symmetric:
        own, oth = np.concatenate([own, oth]), np.concatenate([oth, own])
        a_pair, b_pair = np.vstack([a_pair, -a_pair]), np.concatenate([b_pair, b_pair if nominal is None else b_back])
    blocks = [(own, oth, np.full(len(own), KIND_PAIR), a_pair, b_pair)]
    owners = np.asarray(owners, dtype=np.intp)
    if fences is None:
        fences = _fence_rows(p, v, owners, params, None if per is None else per.take(owners))
    for i, a, b, bit in fences:
        if per is not None:
            keep = b < per.take(i)
            if nominal is not None and deviation is not None:  # and only where it can bind within the deviation
                keep &= b - dot_rows(a, nominal.take(i, axis=0)) < deviation.take(i)
            at = keep.nonzero()[0]
            i, a, b = i.take(at), a.take(at, axis=0), b.take(at)
        blocks.append((i, np.full(len(i), -1), np.full(len(i), bit), a, b))
    own, oth, kinds, a, b = (np.concatenate([blk[c] for blk in blocks]) for c in range(5))
    order = np.argsort(own, kind="stable")  # take: fancy indexing of rows costs several times as much
    return Constraints(own.take(order).astype(np.intp, copy=False), oth.take(order).astype(np.intp, copy=False),
                       kinds.take(order).astype(np.uint8), a.take(order, axis=0), b.take(order),
                       (order, len(blocks[0][0]) // 2) if symmetric else None)


def _split_rows(own: np.ndarray, oth: np.ndarray, a: np.ndarray, b: np.ndarray, xn: np.ndarray,
                per: np.ndarray | None, dev: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The nominal split of the pair rows (own's row a . x <= b, b the half): own's row becomes
    a . x_own <= b + a . m and oth's -a . x_oth <= b - a . m, m the two nominals' mean. They sum to the
    whole pair constraint, and each is a . (x - xn) <= b - a . (xn_own - xn_oth) / 2: half the pair's
    slack at the nominals. A pair is kept where either row can bind: its b under per (a command no
    longer than that breaks none) and its half slack under dev (nor one that deviates no more).
    Returns (own, oth, a, b of own's rows, b of oth's rows)."""
    x_own, x_oth = xn.take(own, axis=0), xn.take(oth, axis=0)
    am = 0.5 * dot_rows(a, x_own + x_oth)
    b_own, b_oth = b + am, b - am
    if per is not None:
        keep_own, keep_oth = b_own < per.take(own), b_oth < per.take(oth)
        if dev is not None:
            half_slack = b - 0.5 * dot_rows(a, x_own - x_oth)
            keep_own &= half_slack < dev.take(own)
            keep_oth &= half_slack < dev.take(oth)
        keep = (keep_own | keep_oth).nonzero()[0]  # (take: a mask's rows cost 2-5x as much)
        own, oth, a = own.take(keep), oth.take(keep), a.take(keep, axis=0)
        b_own, b_oth = b_own.take(keep), b_oth.take(keep)
    return own, oth, a, b_own, b_oth



# ------------------------------------------------------------------ entry points


def filter_fleet(p: np.ndarray, v: np.ndarray, x_nominal: np.ndarray, params: FilterParams,
                 mask: np.ndarray | None = None, deviation: np.ndarray | None = None,
                 found: tuple[np.ndarray, float] | None = None, kept: SplitList | None = None,
                 keep: bool = False) -> FilterResult:
    """Filter every vehicle's command. p, v : (N, k) mission-frame positions and velocity
    estimates (k = 2 or 3; the ceiling needs k = 3); x_nominal : (N, k) the saturated nominal
    command; mask : (N,) vehicles in the formation (the others are neither filtered nor obstacles).
    Neighbours come from a k-d tree, never all N^2 pairs: each pair within the radius where its rows
    could bind (`cbf_neighbours`), so the answer is the one with every row of every pair.
    params.split 'half' (`_fleet_half`) or 'nominal' (`_fleet_nominal`; deviation : (N,) its first
    guess of each vehicle's bound on |x - x_nominal|, None: 0; the answer does not depend on it).
    found : the pairs and closest distance of a kept neighbour list (`cbf_pair_list`, acceleration mode
    under the half split, where every reach is the limit) instead of the k-d tree's. keep : velocity
    mode's nominal split keeps its neighbour list from tick to tick (`cbf_split_list`): kept, the last
    tick's (None: a new one), and the result's `listed` the next's. Neither changes the answer."""
    p, v, xn = (np.asarray(a, dtype=float) for a in (p, v, x_nominal))
    idx = np.arange(len(p)) if mask is None else np.flatnonzero(mask)
    if found is not None and (params.mode, params.split) != ("acceleration", "half"):
        raise ValueError(f"a kept neighbour list is for acceleration mode's half split, not {params.mode}, "
                         f"{params.split}")
    if params.split == "nominal":
        tree_of = _lazy_tree(p.take(idx, axis=0)) if idx.size >= 2 else None
        listing = keep and params.mode == "velocity"
        x, changed, braked, cons, min_sep, listed = _fleet_nominal(tree_of, p, v, xn, idx, params, deviation,
                                                                   listing, kept)
    else:
        tree = cKDTree(p[idx]) if idx.size >= 2 and found is None else None
        (x, changed, braked, cons, min_sep), listed = _fleet_half(found or tree, p, v, xn, idx, params), None
    n_active, kinds, bind = binding(x, cons, changed, braked)
    return FilterResult(x, changed, braked, n_active, kinds, bind, min_sep, listed)


def _lazy_tree(points: np.ndarray) -> Callable[[], cKDTree]:
    """The k-d tree of the points, built the first time it is asked for (a kept list may need none)."""
    built: list[cKDTree] = []

    def tree() -> cKDTree:
        if not built:
            built.append(cKDTree(points))
        return built[0]

    return tree


_Fleet = tuple[np.ndarray, np.ndarray, np.ndarray, Constraints, float]
_Search: TypeAlias = "cKDTree | tuple[np.ndarray, float] | None"  # the k-d tree, or a kept list's (pairs, closest)


def _pairs(tree: _Search, p: np.ndarray, v: np.ndarray, idx: np.ndarray, reach: np.ndarray,
           params: FilterParams, xn: np.ndarray | None = None, dev: np.ndarray | None = None,
           spreads: Spreads | None = None) -> tuple[np.ndarray, float]:
    if tree is None:
        return np.empty((0, 2), dtype=np.intp), float("inf")
    if isinstance(tree, tuple):
        return tree
    return candidate_pairs(tree, p, v, idx, reach, params, xn, dev, spreads)


def _fleet_half(tree: _Search, p: np.ndarray, v: np.ndarray, xn: np.ndarray, idx: np.ndarray,
                params: FilterParams, _: np.ndarray | None = None) -> _Fleet:
    """The half split. Each vehicle's reach (a bound of |x|, `cbf_neighbours`) starts at its nominal's
    norm in velocity mode (the filtered command is no longer while 0 is admissible) and at the limit
    in acceleration mode; a vehicle whose command came out longer at any stage is given the limit and
    the fleet solved again."""
    reach = np.full(len(p), params.limit)
    if params.mode == "velocity":  # acceleration mode: near a conflict the nominal is mostly saturated
        reach = np.minimum(np.sqrt(dot_rows(xn, xn)), params.limit)
    solved = None  # the last round's passes (`cbf_solve.kept_pass`)
    while True:
        pairs, min_sep = _pairs(tree, p, v, idx, reach, params)
        cons = build_constraints(p, v, pairs, idx, params, symmetric=True, bound=reach)
        inside = np.zeros(len(p), dtype=bool)  # 0 breaks a row: no projection bound, the limit's reach
        inside[cons.owner[cons.b < 0]] = True
        inside &= reach < params.limit
        if inside.any():
            reach[inside] = params.limit
            continue
        x, changed, braked, first, solved = solve_rows(xn, v, cons, params, solved)
        longest = np.sqrt(np.maximum(dot_rows(x, x), dot_rows(first, first)))
        over = (longest > reach + FEAS_TOL) & (reach < params.limit)
        if not over.any():
            return x, changed, braked, cons, min_sep
        reach[over] = params.limit


def _fleet_nominal(tree_of: Callable[[], cKDTree] | None, p: np.ndarray, v: np.ndarray, xn: np.ndarray,
                   idx: np.ndarray, params: FilterParams, guess: np.ndarray | None = None, listing: bool = False,
                   kept: SplitList | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, Constraints, float,
                                                           SplitList | None]:
    """The nominal split. Each vehicle's deviation bound (of |x - x_nominal|) starts at 0: only the
    pairs whose whole constraint the nominals break, and the one-vehicle rows they break, are in the
    first pass. A vehicle whose command deviated more at any stage gets DEV_GROW times its deviation
    (after DEV_ROUNDS rounds, the a-priori 2 limit) and the fleet is solved again, until no vehicle
    deviates past its bound: then every dropped row holds, and the answer is the one with every row.
    A round after the first searches only about the vehicles whose bound grew (`grown_pairs`); with
    listing, the first from the neighbour list kept (`cbf_split_list`), returned for the next tick."""
    full = 2.0 * params.limit
    dev = np.zeros(len(p)) if guess is None else np.clip(guess, 0.0, full)
    reach = np.full(len(p), params.limit)
    rounds, grown, pairs = 0, np.empty(0, dtype=np.intp), np.empty((0, 2), dtype=np.intp)
    spreads = vehicle_spreads(p, v, idx, params, xn) if tree_of is not None else None  # alike every round
    tick = alike(p, v, xn, idx, params) if spreads is not None else None  # and these
    solved = None  # the last round's passes (`cbf_solve.kept_pass`)
    listed = None
    fences = _fence_rows(p, v, idx, params, reach.take(idx))  # alike every round (reach stays the limit)
    while True:
        if tree_of is not None and 0 < len(grown) <= GROWN_BALLS * len(idx):  # balls about the grown ones
            pairs = grown_pairs(tree_of(), p, v, idx, reach, params, xn, dev, grown, pairs, spreads, tick)
        elif tree_of is not None and listing and spreads is not None and not rounds:
            pairs, min_sep, listed = split_pairs(kept, tree_of, p, v, xn, idx, reach, params, dev, spreads, tick)
        else:
            pairs, min_sep = _pairs(None if tree_of is None else tree_of(), p, v, idx, reach, params, xn, dev, spreads)
        cons = build_constraints(p, v, pairs, idx, params, symmetric=True, bound=reach, nominal=xn, deviation=dev,
                                 fences=fences)
        x, changed, braked, first, solved = solve_rows(xn, v, cons, params, solved)
        dx, d1 = x - xn, first - xn
        moved = np.sqrt(np.maximum(dot_rows(dx, dx), dot_rows(d1, d1)))
        over = (moved > dev + FEAS_TOL) & (dev < full)
        if not over.any():
            return x, changed, braked, cons, min_sep, listed
        rounds, grown = rounds + 1, over.nonzero()[0]
        dev[over] = full if rounds >= DEV_ROUNDS else np.minimum(DEV_GROW * moved[over], full)


def filter_vehicle(p_own: np.ndarray, v_own: np.ndarray, x_nominal: np.ndarray,
                   p_neighbours: np.ndarray, v_neighbours: np.ndarray,
                   params: FilterParams) -> FilterResult:
    """One vehicle's filter, as an onboard agent runs it: its own position, velocity estimate and
    nominal command (k,), and its neighbours' positions and velocities (K, k) (the ones it hears;
    give every vehicle within `neighbour_radius`). Returns a one-row FilterResult: command[0] is
    the filtered command; pairs' "other" indexes the neighbour arrays. The split form alone: an
    agent does not know its neighbours' commands, so there is no joint QP of a jam (`cbf_solve.solve_rows`);
    where its own QP is infeasible it brakes."""
    p = np.vstack([np.asarray(p_own, dtype=float)[None], np.asarray(p_neighbours, dtype=float)])
    v = np.vstack([np.asarray(v_own, dtype=float)[None], np.asarray(v_neighbours, dtype=float)])
    K = len(p) - 1
    pairs = np.column_stack([np.zeros(K, dtype=np.intp), np.arange(1, K + 1)])
    cons = build_constraints(p, v, pairs, np.array([0]), params)
    xn = np.asarray(x_nominal, dtype=float)[None]
    x, changed, braked = solve_pass(xn, v[:1], cons, params)  # the split form alone: no neighbour's command
    n_active, kinds, bind = binding(x, cons, changed, braked)
    bind[:, 1] -= 1
    d = np.linalg.norm(p[1:] - p[0], axis=1)
    return FilterResult(x, changed, braked, n_active, kinds, bind, float(d.min(initial=np.inf)))
