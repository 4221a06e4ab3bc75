"""The safety filter's neighbour search: which pairs can have a row that binds. Pure numpy / scipy.

A pair's row a . x <= b (unit a, `safety_filter._pair_rows`) can only bind for a command x with
|x| > b. So a vehicle whose filtered command is known to stay within a norm ``reach`` needs no row
with b >= reach, and a pair needs none with b >= max(reach_i, reach_j). Two bounds give the reach:
the limit (every filtered command is saturated), and the nominal's own norm |x_n| for a vehicle
that 0 satisfies (every row b >= 0: outside every barrier): its QP is the projection of x_n onto a
convex set that holds 0, and a projection is non-expansive, |P(x_n) - P(0)| <= |x_n - 0|, so the
answer has |x| <= |x_n|. `safety_filter.filter_fleet` starts velocity-mode vehicles on the
nominal's norm, gives the limit to any with a row b < 0 (0 is then not admissible), and after
solving goes back with the limit for any whose command came out longer (a jam, or a neighbour of
one); acceleration mode keeps the limit for all.

b grows with the distance d, so each reach is a radius (`pair_radius`), from the pair's closing
speed w (at most |v_i - v_j|, at most twice the fastest vehicle's speed):

- velocity mode, b = gamma (d^2 - Ds^2) / (4 d) with Ds = separation + lag w + w^2 / (4 alpha): b >= L when
  d >= 2 L / gamma + sqrt(4 L^2 / gamma^2 + Ds^2);
- acceleration mode (h_f^3 = (2 L + A) / gamma): d >= Ds + dt w + (w + h_f)^2 / (2 A) (derivation
  in `pair_radius`).

The nominal split (`safety_filter._split_rows`) shifts each share's b by a . m (m the pair's mean
nominal), so the limit bounds a pair by b < L + |a . m|; and a deviation bound dev_i of |x_i - xn_i|
by b < max(dev_i, dev_j) + a . (xn_i - xn_j) / 2 (`split_bound`; `safety_filter._fleet_nominal`
grows the bounds until no command deviates past its own).

The k-d tree is asked once (`query_pairs`) for the radius at the fleet's TIER quantiles of speed and
reach, plus a ball (`query_ball_point`) of its own radius around each vehicle above either (to the
others, whose terms are under the quantiles, and among those few on a k-d tree of their own); each
pair found is then held to its own radius from its own |v_i - v_j| and reach. Speeds are taken from
the fleet's mean velocity (a pair closes at most at |v_i - c| + |v_j - c| for any c), or from a
linear fit of the velocities: v_i - v_j = (p_i - p_j) G + r_i - r_j, so a pair closes at most at
lam d + |r_i| + |r_j| with lam the fit's fastest contraction (acceleration mode, where the mean's
radius is large: a ring closing on its centre, 18 m from the mean speed, 2 m from the fit), and
the radius solves d = pair_radius(lam d + |r_i| + |r_j|) (`_contracting_radius`). Which search
found a pair does not matter: every pair with a row that can bind is found by each, the rest are
dropped with their rows, and the pairs come out sorted (`_canonical`), so the rows are the same.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import chain
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from swarm_mav.control.cbf_rows import dot_rows, pair_columns

if TYPE_CHECKING:
    from swarm_mav.control.safety_filter import FilterParams

Radius = Callable[[Any, Any], Any]  # (closing speed term, reach) -> a radius beyond which no row binds

__all__ = ["TIER", "TIER_GAIN", "Alike", "alike", "candidate_pairs", "closing_spread", "grown_pairs", "pair_radius",
           "split_bound", "vehicle_spreads"]

TIER = 0.9  # the quantile of speed and of reach above which a vehicle gets a ball of its own
TIER_GAIN = 0.8  # ... when the others' radius is under this share of the fleet's
FIT_GAIN = 1.5  # acceleration mode fits the velocities where the mean speed's radius is over this multiple of the least


def pair_radius(params: FilterParams, w: np.ndarray | float, reach: np.ndarray | float) -> np.ndarray:
    """The distance beyond which a pair closing at no more than w (m/s) has rows with b >= reach
    (no command of norm <= reach breaks them). Acceleration mode: with the period's separation
    Ds + dt w and sqrt(2A(d - Ds - dt w)) >= w + h_f, h >= h_f; the term A pv d / root >= -A d (root
    >= w >= -pv) and |dv|^2 - pv^2 >= 0, so b = (gamma h^3 d + ...) / (2 d) >= (gamma h_f^3 - A) / 2,
    which is >= reach when gamma h_f^3 >= 2 reach + A."""
    g = params.gamma
    if params.mode == "velocity":
        Ds = params.separation_m + params.lag_s * w + w * w / (4.0 * params.alpha_mps2)
        return 2.0 * reach / g + np.sqrt(4.0 * reach * reach / (g * g) + Ds * Ds)
    A = 2.0 * params.alpha_mps2
    h_f = np.cbrt((2.0 * np.asarray(reach) + A) / g)
    return params.separation_m + params.dt_s * w + (w + h_f) ** 2 / (2.0 * A)


def candidate_pairs(tree: cKDTree, p: np.ndarray, v: np.ndarray, idx: np.ndarray, reach: np.ndarray,
                    params: FilterParams, nominal: np.ndarray | None = None,
                    deviation: np.ndarray | None = None, spreads: Spreads | None = None) -> tuple[np.ndarray, float]:
    """(pairs (P, 2) fleet indices, each unordered pair once, that may have a row that binds; the
    closest distance of the vehicles idx). tree : the k-d tree of p[idx]; reach : (N,) each vehicle's
    reach (<= params.limit). Half split: a pair's rows can bind only if b < max(reach_i, reach_j).
    Nominal split (nominal given, with deviation (N,), None: 0; `split_bound`): only if b < min(L +
    |a.m|, max(dev_i, dev_j) + a.(xn_i - xn_j) / 2), a = (p_j - p_i) / d. A pair closes at most at
    |v_i - c| + |v_j - c| for any c (the fleet's mean velocity: vehicles flying together close
    slowly; velocity mode: `closing_spread`; acceleration mode: lam d + |r_i| + |r_j| where that
    gives a radius, `_contracting_bound`): the vehicles over the TIER quantile of that speed or of
    their reach term are the few far-reaching ones, each with a ball of its own radius; the others'
    pairs come from one query_pairs at the radius of the quantiles. The pairs come out in one order
    whatever the search (`_canonical`). spreads : `vehicle_spreads`, where the caller has them."""
    s, q, join, radius, dev = _terms(p, v, idx, reach, params, nominal, deviation, spreads)
    both, diff, d, closest = _tree_pairs(tree, p, v, nominal, idx, s, q, join, radius)
    assert diff is not None
    return _canonical(_rows(both, _within(both, diff, d, reach, idx, params, nominal, dev)), len(p)), closest


def grown_pairs(tree: cKDTree, p: np.ndarray, v: np.ndarray, idx: np.ndarray, reach: np.ndarray,
                params: FilterParams, nominal: np.ndarray, deviation: np.ndarray, grown: np.ndarray,
                before: np.ndarray, spreads: Spreads | None = None, tick: Alike | None = None) -> np.ndarray:
    """candidate_pairs' pairs for the nominal split after the deviation bounds of the vehicles `grown`
    (fleet indices) grew, from its pairs `before` them: a pair of two other vehicles has the bounds it
    had (kept or not as before), and the pairs of a grown one come from a ball about it. The rows
    that can bind are the same as from a new search (the pairs sorted: `_canonical`). tick : `alike`
    of these p, v, nominal and idx, where the caller has it."""
    s, q, join, radius, dev = _terms(p, v, idx, reach, params, nominal, deviation, spreads,
                                     None if tick is None else tick.cap)
    if tick is None:
        pos = np.full(len(p), -1)
        pos[idx] = np.arange(len(idx))
    else:
        pos = tick.pos
    centres = pos.take(grown)
    centres = centres[centres >= 0]
    is_centre = np.zeros(len(idx), dtype=bool)
    is_centre[centres] = True
    radii = radius(s[centres] + s.max(initial=0.0), join(q[centres], q.max(initial=0.0)))
    counts, other = _flat(tree.query_ball_point(p[idx[centres]], radii, return_sorted=False))
    own = np.repeat(centres, counts)
    once = (own != other) & (~is_centre.take(other) | (own < other))  # a pair of two grown ones once
    both = pair_columns(idx.take(own[once]), idx.take(other[once]))
    pv = np.hstack([p, v, nominal]) if tick is None else tick.pv
    diff = pv.take(both[:, 0], axis=0) - pv.take(both[:, 1], axis=0)
    d = _row_norm(diff[:, :p.shape[1]])
    hit = np.zeros(len(p), dtype=bool)
    hit[grown] = True
    kept = _rows(before, ~(hit.take(before[:, 0]) | hit.take(before[:, 1])))
    return _merged(kept, _canonical(_rows(both, _within(both, diff, d, reach, idx, params, nominal, dev)), len(p)),
                   len(p))


def _rows(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """x[mask] (bool (M,) over x's rows), through its indices: the same array (a mask's rows cost 2-5x as much)."""
    return x.take(mask.nonzero()[0], axis=0)


def _merged(kept: np.ndarray, new: np.ndarray, n: int) -> np.ndarray:
    """`_canonical` of the pairs kept and new, each canonical already and none in both (every new pair
    has a grown vehicle, no kept one has): the new ones put in their places, not all sorted again."""
    key = kept[:, 0] * n + kept[:, 1]
    if len(key) > 1 and not (key[1:] > key[:-1]).all():  # (a list of before's not sorted: sort them all)
        return _canonical(np.vstack([kept, new]), n)
    at = np.searchsorted(key, new[:, 0] * n + new[:, 1]) + np.arange(len(new))  # np.insert's places, without its cost
    out = np.empty((len(kept) + len(new), 2), dtype=np.result_type(kept, new))
    old = np.ones(len(out), dtype=bool)
    old[at] = False
    out[at], out[old.nonzero()[0]] = new, kept  # (a mask's rows cost 2-5x as much)
    return out


Spreads = tuple[np.ndarray, np.ndarray]  # `vehicle_spreads`


class Alike(NamedTuple):
    """What every deviation round of a tick's neighbour search (velocity mode's nominal split) uses
    alike, computed once (`alike`): pv : (N, 3k) the rows [p, v, nominal] (one gather per end of a pair
    for all its differences); cap : the limit plus the longest nominal of the vehicles idx (`_terms`);
    longest : that nominal's norm; pos : (N,) each fleet index's position in idx (-1: none)."""

    pv: np.ndarray
    cap: float
    longest: float
    pos: np.ndarray


def alike(p: np.ndarray, v: np.ndarray, nominal: np.ndarray, idx: np.ndarray, params: FilterParams) -> Alike:
    longest = float(_row_norm(nominal.take(idx, axis=0)).max(initial=0.0))
    pos = np.full(len(p), -1)
    pos[idx] = np.arange(len(idx))
    return Alike(np.hstack([p, v, nominal]), params.limit + longest, longest, pos)


def vehicle_spreads(p: np.ndarray, v: np.ndarray, idx: np.ndarray, params: FilterParams,
                    nominal: np.ndarray | None) -> Spreads | None:
    """Velocity mode's nominal split: (`closing_spread` of the velocities, of the nominals) of the vehicles
    idx, which every deviation round of a tick uses alike (two fits); None elsewhere."""
    if params.mode != "velocity" or nominal is None:
        return None
    pi = p.take(idx, axis=0)
    basis = _fit_basis(pi) if len(pi) else None  # the positions' part of both fits
    return closing_spread(pi, v.take(idx, axis=0), basis), closing_spread(pi, nominal.take(idx, axis=0), basis)


def _terms(p: np.ndarray, v: np.ndarray, idx: np.ndarray, reach: np.ndarray, params: FilterParams,
           nominal: np.ndarray | None, deviation: np.ndarray | None, spreads: Spreads | None = None,
           cap: float | None = None) -> tuple[np.ndarray, np.ndarray, Callable[[Any, Any], Any], Radius, np.ndarray]:
    """candidate_pairs' per-vehicle terms of the vehicles idx: speed s and reach q (a pair's reach is at
    most join(q_i, q_j)), the radius function, and the deviation bounds (N,); spreads: `vehicle_spreads`,
    cap: `Alike.cap`, where the caller has them."""
    dev = np.zeros(len(p)) if deviation is None else deviation
    if spreads is not None and nominal is not None and cap is not None:  # all of it computed once a tick
        top = cap
        return (spreads[0], dev.take(idx) + 0.5 * spreads[1], lambda a, b: np.minimum(a + b, top),
                lambda w, r: pair_radius(params, w, r), dev)
    pi = p.take(idx, axis=0)  # (take: fancy indexing costs several times as much)
    spread = closing_spread if params.mode == "velocity" else _mean_spread
    if nominal is None:
        q, join = reach.take(idx), _join_max
    else:
        xi = nominal.take(idx, axis=0)
        q = dev.take(idx) + 0.5 * (spread(pi, xi) if spreads is None else spreads[1])
        cap_ = params.limit + float(_row_norm(xi).max(initial=0.0))
        join = lambda a, b: np.minimum(a + b, cap_)  # noqa: E731
    if spreads is not None:  # velocity mode: `_speed_terms`' closing_spread, computed once
        return spreads[0], q, join, lambda w, r: pair_radius(params, w, r), dev
    s, radius = _speed_terms(params, pi, v[idx], float(join(q.max(initial=0.0), q.max(initial=0.0))))
    return s, q, join, radius, dev


def _within(both: np.ndarray, diff: np.ndarray, d: np.ndarray, reach: np.ndarray, idx: np.ndarray,
            params: FilterParams, nominal: np.ndarray | None, dev: np.ndarray) -> np.ndarray:
    """(P,) the pairs found that are within their own radius, from their own |v_i - v_j| and reach."""
    k = diff.shape[1] // (2 if nominal is None else 3)
    w = _row_norm(diff[:, k:2 * k])
    if nominal is not None:
        pair_reach = split_bound(diff, d, nominal.take(both[:, 1], axis=0), dev.take(both[:, 0]), dev.take(both[:, 1]),
                                 params.limit)
    elif reach.take(idx).min(initial=0.0) == reach.take(idx).max(initial=0.0):  # acceleration mode: all on the limit
        pair_reach = reach.take(idx).max(initial=0.0)
    else:
        pair_reach = np.maximum(reach.take(both[:, 0]), reach.take(both[:, 1]))
    return d < pair_radius(params, w, pair_reach)


def _speed_terms(params: FilterParams, p: np.ndarray, v: np.ndarray, q_top: float) -> tuple[np.ndarray, Radius]:
    """Each vehicle's speed term s (a pair closes at most at s_i + s_j, or with the fit's contraction at
    lam d + s_i + s_j) and the radius function of (s_i + s_j, reach) that goes with it. Velocity mode:
    its radius grows with the square of the closing speed (the braking term), and an opening fleet is
    its common case (swarm1000): `closing_spread`. Acceleration mode: |v_i - mean v|, or, where that
    radius is over FIT_GAIN times the radius at no closing speed, the fit (`_contracting_bound`)
    where it holds for the largest terms (and so for all: the roots close in as c and reach grow)."""
    if params.mode == "velocity":
        return closing_spread(p, v), lambda w, reach: pair_radius(params, w, reach)
    s = _mean_spread(p, v)
    top = 2.0 * s.max(initial=0.0)
    if pair_radius(params, top, q_top) > FIT_GAIN * pair_radius(params, 0.0, q_top):
        fit = _contracting_bound(params, p, v)
        if fit is not None and np.isfinite(fit[1](2.0 * fit[0].max(initial=0.0), q_top)):
            return fit
    return s, lambda w, reach: pair_radius(params, w, reach)


def _canonical(pairs: np.ndarray, n: int) -> np.ndarray:
    """The pairs (P, 2) each as (lower, higher) index, sorted: the rows kept from them (those that can
    bind), and so every bit of the answer, then depend on which pairs can bind alone, not on the search
    (its radius, its tiers, the order query_pairs walks the tree in)."""
    lo, hi = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    order = np.argsort(lo * n + hi)
    return pair_columns(lo.take(order), hi.take(order))


def split_bound(diff: np.ndarray, d: np.ndarray, xn_j: np.ndarray, dev_i: np.ndarray, dev_j: np.ndarray,
                limit: float) -> np.ndarray:
    """The nominal split's bound on a pair's half b (`safety_filter._pair_rows`) under which one of its
    rows can bind; >= 0. diff : (P, 3k) rows [p_i - p_j, v_i - v_j, xn_i - xn_j]; d : |p_i - p_j|;
    xn_j : (P, k). Vehicle i's row is a . x_i <= b + a . m (a = -dp / d, m the nominals' mean), that
    is a . (x_i - xn_i) <= b - a . (xn_i - xn_j) / 2 (half the pair's slack at the nominals): it binds
    only for a command longer than its b (at most the limit L) and only for one that deviates from the
    nominal by more than its right-hand side (at most dev_i, the deviation bound); j's row is the same
    with -a."""
    k = xn_j.shape[1]
    dp, dxn = diff[:, :k], diff[:, 2 * k:]
    m = xn_j + 0.5 * dxn
    am = np.abs(dot_rows(dp, m)) / d
    adx = -dot_rows(dp, dxn) / d
    return np.maximum(np.minimum(limit + am, np.maximum(dev_i, dev_j) + 0.5 * adx), 0.0)


def closing_spread(p: np.ndarray, f: np.ndarray, basis: Basis | None = None) -> np.ndarray:
    """(n,) terms e_i with -(p_i - p_j) . (f_i - f_j) / |p_i - p_j| <= e_i + e_j for every pair: how
    fast a field f (velocities, nominal commands) can close a pair. Any linear map G and offset c give
    f_i - f_j = G^T (p_i - p_j) + (r_i - r_j) with residuals r = f - (p G + c); where G's symmetric part
    is positive semi-definite (the field expands, rotates or translates, but nowhere contracts) the
    first term never closes, so e_i = |r_i| (G: the least-squares fit). Otherwise e_i = |f_i - mean f|
    (G = 0). An opening fleet (swarm1000's grid to circle at up to 9.5 m/s) then closes no faster than
    its residuals, where the distance from the mean speed bounds it by twice the top speed. basis :
    `_fit_basis(p)`, where the caller has it."""
    if not len(p):
        return np.empty(0)
    fit = _linear_fit(p, f, basis)
    if fit is not None and np.linalg.eigvalsh(0.5 * (fit[0] + fit[0].T))[0] >= 0.0:
        return _row_norm(fit[1])
    return _row_norm(f - f.mean(axis=0))


Basis = tuple[np.ndarray, np.ndarray, np.ndarray]  # `_fit_basis`: (p - mean p, V / w, V)


def _fit_basis(p: np.ndarray) -> Basis:
    """The positions' part of `_linear_fit`, alike for every field fitted over them: p - mean p and
    the normal equations' eigenvectors V, over their eigenvalues (a flat fleet: a zero axis, left out)."""
    pc = p - np.add.reduce(p, axis=0) / len(p)
    w, V = np.linalg.eigh(pc.T @ pc)
    return pc, V / np.where(w > 1e-12 * w[-1], w, np.inf), V


def _linear_fit(p: np.ndarray, f: np.ndarray,
                basis: Basis | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(G (k, k), residuals r (n, k), p - mean p) of the least-squares fit f = (p - mean p) G + mean f + r,
    so that f_i - f_j = (p_i - p_j) G + r_i - r_j (for any G: the fit only makes r small); None for a
    fleet too small for the fit to say anything. basis : `_fit_basis(p)`, where the caller has it."""
    n, k = p.shape
    if n <= 2 * (k + 1):
        return None
    centred = f - np.add.reduce(f, axis=0) / n
    pc, scaled, V = _fit_basis(p) if basis is None else basis
    G = scaled @ (V.T @ (pc.T @ centred))
    return G, centred - pc @ G, pc


def _contracting_bound(params: FilterParams, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, Radius] | None:
    """Acceleration mode's speed terms and radius from the velocities' linear fit (`_linear_fit`):
    a pair closes at most at lam d + |r_i| + |r_j|, lam = max(0, -min eig((G + G^T) / 2)) the field's
    fastest contraction (a ring closing on its centre: lam = speed / radius, residuals ~0, where the
    distance from the mean speed says 4.7 m/s each). The radius is then the smaller root of
    d = pair_radius(lam d + c) (`_contracting_radius`). None (use |v_i - mean v|) for a fleet too small to
    fit."""
    fit = _linear_fit(p, v)
    if fit is None:
        return None
    G, res, pc = fit
    lam = max(0.0, -float(np.linalg.eigvalsh(0.5 * (G + G.T))[0]))
    extent = 2.0 * float(np.sqrt(dot_rows(pc, pc).max()))
    return _row_norm(res), lambda w, reach: _contracting_radius(params, w, reach, lam, extent)


def _contracting_radius(params: FilterParams, c: np.ndarray | float, reach: np.ndarray | float, lam: float,
                        extent: float, pad_m: float = 0.0, stretch: float = 1.0) -> np.ndarray:
    """The distance beyond which (up to extent) a pair closing at no more than lam d + c has rows with b
    >= reach (inf where there is none). d >= pair_radius(lam d + c) reads q(d) = lam^2 d^2 - B d + C <= 0
    with u = c + h_f, B = 2A - 2 lam (u + A dt), C = u^2 + 2A (dt c + Ds) (`pair_radius`), between the
    roots d1 <= d2: rows cannot bind for d in [d1, d2], and d1 is pair_radius(c) at lam = 0. With pad_m
    and stretch (`cbf_pair_list`): the same for d / stretch >= pair_radius(lam d + c) + pad_m."""
    A, dt = 2.0 * params.alpha_mps2, params.dt_s
    lam *= stretch  # in d' = d / stretch
    u = np.asarray(c) + np.cbrt((2.0 * np.asarray(reach) + A) / params.gamma)
    B = 2.0 * A - 2.0 * lam * (u + A * dt)
    C = u * u + 2.0 * A * (dt * np.asarray(c) + params.separation_m + pad_m)
    root = np.sqrt(np.maximum(B * B - 4.0 * lam * lam * C, 0.0))
    ok = (B > 0) & (B * B - 4.0 * lam * lam * C >= 0) & (stretch * (B + root) >= 2.0 * lam * lam * extent)
    d1 = 2.0 * C / np.where(B + root > 0, B + root, 1.0)
    return np.where(ok, stretch * d1 * (1.0 + 1e-9), np.inf)  # a hair out: rounding never drops a pair at the root


def _mean_spread(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """closing_spread's fallback alone: |f_i - mean f| (cheaper where the fit rarely helps)."""
    return _row_norm(f - f.mean(axis=0)) if len(f) else np.empty(0)


def _join_max(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    return np.maximum(a, b)


def _tree_pairs(tree: cKDTree, p: np.ndarray, v: np.ndarray, nominal: np.ndarray | None, idx: np.ndarray,
                s: np.ndarray, q: np.ndarray, join: Callable[[Any, Any], Any],
                radius: Radius, floor: float = 0.0,
                differences: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, float]:
    """The k-d tree's pairs (P, 2), their differences [dp, dv(, dxn)] (P, 2k or 3k), distances, and
    the closest distance. s, q : (len(idx),) each vehicle's speed term (a pair closes at most at
    s_i + s_j) and reach term (a pair's reach is at most join(q_i, q_j)). floor : every pair at most
    this far apart is among them too. differences=False: no differences (None), the distances from
    the positions alone (a list's build, which uses no more: its tens of thousands of pairs)."""
    at = int(TIER * (len(s) - 1))
    s_cut, q_cut = (float(np.partition(x, at)[at]) if len(x) else 0.0 for x in (s, q))
    s_max, q_max = s.max(initial=0.0), q.max(initial=0.0)
    far = (s > s_cut) | (q > q_cut)
    r_pairs = float(radius(2.0 * s_cut, join(q_cut, q_cut)))
    if r_pairs > TIER_GAIN * float(radius(2.0 * s_max, join(q_max, q_max))):
        far[:] = False  # the balls would not save their cost: one query at the fleet's radius
        r_pairs = float(radius(2.0 * s_max, join(q_max, q_max)))
    r_pairs = _finding(p[idx], max(r_pairs, floor))
    local = tree.query_pairs(r=r_pairs, output_type="ndarray")
    both = idx.take(local.reshape(-1, 2))
    k = p.shape[1]
    if not differences:
        d = _row_norm(p.take(both[:, 0], axis=0) - p.take(both[:, 1], axis=0))
        diff, pv = None, p
    else:
        pv = np.hstack([p, v] if nominal is None else [p, v, nominal])  # one gather per end for all differences
        diff = pv.take(both[:, 0], axis=0) - pv.take(both[:, 1], axis=0)
        d = _row_norm(diff[:, :k])
    closest = float(d.min()) if len(d) else _nearest(tree, p[idx])
    if far.any():  # balls: to the others (s_j <= s_cut, q_j <= q_cut), and among the few on a tree of their own
        centres = far.nonzero()[0]
        rest = _ball_pairs(tree, p, idx, centres, radius(s[far] + s_cut, join(q[far], q_cut)), r_pairs, False)
        few = _ball_pairs(cKDTree(p[idx[centres]]), p, idx[centres], np.arange(len(centres)),
                          radius(s[far] + s_max, join(q[far], q_max)), r_pairs)
        both, d = np.vstack([both, rest[0], few[0]]), np.concatenate([d, rest[1], few[1]])
        if diff is not None:
            extra = np.vstack([rest[0], few[0]])
            diff = np.vstack([diff, pv.take(extra[:, 0], axis=0) - pv.take(extra[:, 1], axis=0)])
    return both, diff, d, closest


def _ball_pairs(tree: cKDTree, p: np.ndarray, idx: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                r_pairs: float, among: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (fleet indices) of the vehicles idx[centres] with every vehicle within their radii
    that query_pairs(r_pairs) did not find (not nearer than r_pairs), each pair once (a pair of two
    centres from the one with the larger radius; among=False: none, only pairs with the others), and
    their distances."""
    near = tree.query_ball_point(p[idx[centres]], radii, return_sorted=False)
    counts, other = _flat(near)
    if not counts.sum():
        return np.empty((0, 2), dtype=np.intp), np.empty(0)
    own = np.repeat(centres, counts)
    r_own = np.repeat(radii, counts)
    r_of = np.full(len(idx), -np.inf)  # not a centre: -inf
    r_of[centres] = radii
    r_other = r_of.take(other)
    once = (r_own > r_other) | ((r_own == r_other) & (own < other)) if among else r_other == -np.inf
    own, other = idx.take(own[once]), idx.take(other[once])
    d = _row_norm(p.take(own, axis=0) - p.take(other, axis=0))
    new = d >= r_pairs
    return pair_columns(own[new], other[new]), d[new]


def _flat(near: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """query_ball_point's lists as (counts, their indices one after another): one pass over the ints
    (an array per list costs twice as much at a fleet's 100-200 balls)."""
    counts = np.fromiter(map(len, near), dtype=np.intp, count=len(near))
    return counts, np.fromiter(chain.from_iterable(near), dtype=np.intp, count=int(counts.sum()))


def _finding(p: np.ndarray, r: float) -> float:
    """The query radius r, or up to twice it where that finds a pair (the closest is then among the pairs
    found: `_nearest`'s query of every point costs more). Any pair's distance bounds the closest one's:
    the consecutive vehicles' (neighbours, in most formations)."""
    if len(p) < 2:
        return r
    step = p[1:] - p[:-1]
    r_pair = float(np.sqrt(dot_rows(step, step).min())) * (1.0 + 1e-9)
    return r_pair if r < r_pair <= 2.0 * r else r


def _nearest(tree: cKDTree, p: np.ndarray) -> float:
    """The closest pair's distance where the tree's query found no pair (the closest pair is among
    any pairs it finds: it is no farther than any of them): from each point's nearest neighbour, the
    distance then computed as every other pair's is (so that it does not depend on the search)."""
    if len(p) < 2:
        return float("inf")
    dist, near = tree.query(p, k=2)
    i = int(np.argmin(dist[:, 1]))
    return float(_row_norm(p[i:i + 1] - p[near[i, 1]:near[i, 1] + 1])[0])


def _row_norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(dot_rows(x, x))
