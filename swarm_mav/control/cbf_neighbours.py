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

- velocity mode, b = gamma (d^2 - Ds^2) / (4 d) with Ds = separation + lag w: b >= L when
  d >= 2 L / gamma + sqrt(4 L^2 / gamma^2 + Ds^2);
- acceleration mode (h_f^3 = (2 L + A) / gamma): d >= Ds + dt w + (w + h_f)^2 / (2 A) (derivation
  in `pair_radius`).

The k-d tree is asked once (`query_pairs`) for the radius at the fleet's TIER quantiles of speed and
reach, plus a ball (`query_ball_point`) of its own radius around each vehicle above either; each
pair found is then held to its own radius from its own |v_i - v_j| and reach.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from swarm_mav.control.safety_filter import FilterParams

__all__ = ["TIER", "TIER_GAIN", "candidate_pairs", "pair_radius"]

TIER = 0.9  # the quantile of speed and of reach above which a vehicle gets a ball of its own
TIER_GAIN = 0.8  # ... when the others' radius is under this share of the fleet's


def pair_radius(params: FilterParams, w: np.ndarray | float, reach: np.ndarray | float) -> np.ndarray:
    """The distance beyond which a pair closing at no more than w (m/s) has rows with b >= reach
    (no command of norm <= reach breaks them). Acceleration mode: with the period's separation
    Ds + dt w and sqrt(2A(d - Ds - dt w)) >= w + h_f, h >= h_f; the term A pv d / root >= -A d (root
    >= w >= -pv) and |dv|^2 - pv^2 >= 0, so b = (gamma h^3 d + ...) / (2 d) >= (gamma h_f^3 - A) / 2,
    which is >= reach when gamma h_f^3 >= 2 reach + A."""
    g = params.gamma
    if params.mode == "velocity":
        Ds = params.separation_m + params.lag_s * w
        return 2.0 * reach / g + np.sqrt(4.0 * reach * reach / (g * g) + Ds * Ds)
    A = 2.0 * params.alpha_mps2
    h_f = np.cbrt((2.0 * np.asarray(reach) + A) / g)
    return params.separation_m + params.dt_s * w + (w + h_f) ** 2 / (2.0 * A)


def candidate_pairs(tree: cKDTree, p: np.ndarray, v: np.ndarray, idx: np.ndarray, reach: np.ndarray,
                    params: FilterParams) -> tuple[np.ndarray, float]:
    """(pairs (P, 2) fleet indices, each unordered pair once, that may have a row with b < max(reach_i,
    reach_j); the closest distance of the vehicles idx). tree : the k-d tree of p[idx]; reach : (N,)
    each vehicle's reach (<= params.limit). A pair closes at most at |v_i| + |v_j|: the vehicles
    over the TIER quantile of speed or reach are the few far-reaching ones, each with a ball of its
    own radius (its speed plus the top speed, the larger reach); the others' pairs come from one
    query_pairs at the radius of the quantiles."""
    s = np.sqrt(np.einsum("ij,ij->i", v[idx], v[idx]))
    r_idx = reach.take(idx)
    at = int(TIER * (len(s) - 1))
    s_cut, L_cut = (float(np.partition(x, at)[at]) if len(x) else 0.0 for x in (s, r_idx))
    far = (s > s_cut) | (r_idx > L_cut)
    r_pairs = float(pair_radius(params, 2.0 * s_cut, L_cut))
    if r_pairs > TIER_GAIN * float(pair_radius(params, 2.0 * s.max(initial=0.0), r_idx.max(initial=0.0))):
        far[:] = False  # the balls would not save their cost: one query at the fleet's radius
        r_pairs = float(pair_radius(params, 2.0 * s.max(initial=0.0), r_idx.max(initial=0.0)))
    local = tree.query_pairs(r=r_pairs, output_type="ndarray")
    both = idx.take(local.reshape(-1, 2))
    k = p.shape[1]
    pv = np.hstack([p, v])  # one gather per end for both differences
    diff = pv.take(both[:, 0], axis=0) - pv.take(both[:, 1], axis=0)
    d = _row_norm(diff[:, :k])
    closest = float(d.min()) if len(d) else _nearest(tree, p[idx])
    if far.any():
        radii = pair_radius(params, s[far] + s.max(), r_idx.max())
        extra, d_extra = _ball_pairs(tree, p, idx, np.flatnonzero(far), radii, r_pairs)
        both, d = np.vstack([both, extra]), np.concatenate([d, d_extra])
        diff = np.vstack([diff, pv.take(extra[:, 0], axis=0) - pv.take(extra[:, 1], axis=0)])
    i, j = both[:, 0], both[:, 1]
    w = _row_norm(diff[:, k:])
    uniform = r_idx.min(initial=0.0) == r_idx.max(initial=0.0)  # acceleration mode: all on the limit
    pair_reach = r_idx.max(initial=0.0) if uniform else np.maximum(reach.take(i), reach.take(j))
    return both[d < pair_radius(params, w, pair_reach)], closest


def _ball_pairs(tree: cKDTree, p: np.ndarray, idx: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                r_pairs: float) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (fleet indices) of the vehicles idx[centres] with every vehicle within their radii
    that query_pairs(r_pairs) did not find (not nearer than r_pairs), each pair once (a pair of two
    centres from the one with the larger radius), and their distances."""
    near = tree.query_ball_point(p[idx[centres]], radii, return_sorted=False)
    counts = np.fromiter((len(n) for n in near), dtype=np.intp, count=len(near))
    if not counts.sum():
        return np.empty((0, 2), dtype=np.intp), np.empty(0)
    other = np.concatenate([np.asarray(n, dtype=np.intp) for n in near])
    own = np.repeat(centres, counts)
    r_own = np.repeat(radii, counts)
    r_of = np.full(len(idx), -np.inf)  # not a centre: -inf
    r_of[centres] = radii
    r_other = r_of.take(other)
    once = (r_own > r_other) | ((r_own == r_other) & (own < other))
    own, other = idx.take(own[once]), idx.take(other[once])
    d = _row_norm(p.take(own, axis=0) - p.take(other, axis=0))
    new = d >= r_pairs
    return np.column_stack([own[new], other[new]]), d[new]


def _nearest(tree: cKDTree, p: np.ndarray) -> float:
    """The closest pair's distance where the tree's query found no pair (the closest pair is among
    any pairs it finds: it is no farther than any of them): from each point's nearest neighbour."""
    return float(tree.query(p, k=2)[0][:, 1].min()) if len(p) >= 2 else float("inf")


def _row_norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", x, x))
