"""The safety filter's neighbour list kept from tick to tick (a Verlet, or skin, list). Pure numpy / scipy.

`cbf_neighbours.candidate_pairs` builds a k-d tree and searches it every tick. In acceleration mode
under the half split every vehicle's reach is the limit, and which pairs can have a row that binds
(d < pair_radius(|dv|), `cbf_neighbours.pair_radius`) changes slowly. So the list is built with skins
and kept while the fleet has moved since, in positions and in velocities, by an affine map plus
small residuals (the least-squares fits of `_drift`, on the build's positions p^b):

- p_i - p_i^b = (p_i^b - mean p^b) H + c + rho_i with ||H|| <= h_max = ETA / (1 + ETA) and |rho_i| <= SKIN_P_M;
- v_i - v_i^b = (p_i^b - mean p^b) K + c' + kappa_i with ||K|| <= K_MAX and |kappa_i| <= SKIN_V_MPS.

Then for every pair d >= (1 - h) d^b - 2 SKIN_P_M and |dv| <= |dv^b| + K_MAX d^b + 2 SKIN_V_MPS, so a pair
that can have a binding row now had, at the build,

    d^b < (1 + ETA) (pair_radius(|dv^b| + K_MAX d^b + 2 SKIN_V_MPS) + 2 SKIN_P_M):

those pairs are the list. An affine map is what a formation does (a ring closing on its centre
scales, a fleet flying together translates), so a list lasts while the motion's residuals stay
within the skins, not while each vehicle stays within them. The closest pair is in it too: the
build's closest pair is now at most (1 + h) d_c + 2 SKIN_P_M apart, so the closest one now had d^b <=
(1 + ETA) ((1 + ETA) d_c + 4 SKIN_P_M), and those pairs are added. Each tick keeps the list's pairs within
their own radius, as the search does. Every pair with a row that can bind is among them, the others'
rows are dropped as the search's are, and the pairs stay in their sorted order: the rows, and so
every bit of the answer, are the ones of the search from scratch (a test flies many ticks against it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from swarm_mav.control.cbf_neighbours import (
    _canonical,
    _contracting_radius,
    _join_max,
    _linear_fit,
    _rows,
    _tree_pairs,
    pair_radius,
)
from swarm_mav.control.cbf_rows import dot_rows

if TYPE_CHECKING:
    from swarm_mav.control.safety_filter import FilterParams

__all__ = ["ETA", "K_MAX", "SKIN_P_M", "SKIN_V_MPS", "PairList", "kept_pairs"]

SKIN_P_M = 0.3  # each vehicle's residual displacement from the fleet's affine motion since the build
SKIN_V_MPS = 0.3  # ... and of its velocity change
ETA = 0.05  # the affine map's stretch of distances: ||H|| <= ETA / (1 + ETA)
K_MAX = 0.05  # 1/s: the velocity change's affine part, ||K||


@dataclass(frozen=True, eq=False)
class PairList:
    """A neighbour list: idx, the vehicles it is for; params, the filter's; p, v : (n, k) their positions
    and velocities at the build; centred : p - mean p; proj : (k, n) the least-squares fit's map
    (centred^T centred)^+ centred^T; pairs : (P, 2) fleet indices, sorted (`cbf_neighbours._canonical`)."""

    idx: np.ndarray
    params: FilterParams
    p: np.ndarray
    v: np.ndarray
    centred: np.ndarray
    proj: np.ndarray
    pairs: np.ndarray


def kept_pairs(kept: PairList | None, p: np.ndarray, v: np.ndarray, idx: np.ndarray,
               params: FilterParams) -> tuple[np.ndarray, float, PairList | None] | None:
    """(the pairs that may have a row that binds, sorted; the closest distance of the vehicles idx; the
    list for the next tick), from the list kept where it still holds, else from a new one; None where
    no list can be built (too few vehicles for the fit, or a contraction too fast for its radius): the
    caller searches from scratch. Acceleration mode with every reach on the limit only."""
    if kept is None or not _holds(kept, p, v, idx, params):
        kept = _build(p, v, idx, params)
        if kept is None:
            return None
    pairs, closest = _in_radius(kept.pairs, p, v, params)
    return pairs, closest, kept


def _holds(kept: PairList, p: np.ndarray, v: np.ndarray, idx: np.ndarray, params: FilterParams) -> bool:
    if kept.params != params or len(kept.idx) != len(idx) or not np.array_equal(kept.idx, idx):
        return False
    h, rho = _drift(kept.centred, kept.proj, p[idx] - kept.p)
    if not (h <= ETA / (1.0 + ETA) and rho <= SKIN_P_M):  # (a NaN never passes)
        return False
    k, kappa = _drift(kept.centred, kept.proj, v[idx] - kept.v)
    return bool(k <= K_MAX and kappa <= SKIN_V_MPS)


def _drift(centred: np.ndarray, proj: np.ndarray, dx: np.ndarray) -> tuple[float, float]:
    """(||H|| (Frobenius: at least the spectral norm), max_i |r_i|) of the fit dx = centred H + c + r
    (proj: the fit's map, `PairList`)."""
    dc = dx - np.add.reduce(dx, axis=0) / len(dx)
    H = proj @ dc
    r = dc - centred @ H
    return float(np.sqrt(np.einsum("ij,ij->", H, H))), float(np.sqrt(dot_rows(r, r).max()))


def _build(p: np.ndarray, v: np.ndarray, idx: np.ndarray, params: FilterParams) -> PairList | None:
    """A new list: the k-d tree searched for every pair that the list's criterion (module docstring) can
    hold, with |dv^b| <= g d + |r_i| + |r_j| from the velocities' fit (g = ||G||) and the closest pair's
    distance bounded by the consecutive vehicles' (at least the closest)."""
    pi, vi = p[idx], v[idx]
    fit = _linear_fit(pi, vi)
    if fit is None:
        return None
    G, res, pc = fit
    g = float(np.linalg.norm(G, 2)) + K_MAX
    extent = 2.0 * float(np.sqrt(dot_rows(pc, pc).max()))
    s = np.sqrt(dot_rows(res, res)) + SKIN_V_MPS
    pad, stretch = 2.0 * SKIN_P_M, 1.0 + ETA

    def radius(c: np.ndarray | float, reach: np.ndarray | float) -> np.ndarray:
        return _contracting_radius(params, c, reach, g, extent, pad, stretch)

    if not np.isfinite(radius(2.0 * s.max(), params.limit)):
        return None
    step = pi[1:] - pi[:-1]
    d_up = float(np.sqrt(dot_rows(step, step).min()))
    floor = stretch * (stretch * d_up + 4.0 * SKIN_P_M) * (1.0 + 1e-9)
    reach = np.full(len(idx), params.limit)
    both, diff, d, closest = _tree_pairs(cKDTree(pi), p, v, None, idx, s, reach, _join_max, radius, floor)
    assert diff is not None
    k = p.shape[1]
    w = np.sqrt(dot_rows(diff[:, k:2 * k], diff[:, k:2 * k]))
    near = d < stretch * (pair_radius(params, w + K_MAX * d + 2.0 * SKIN_V_MPS, params.limit) + pad) * (1.0 + 1e-9)
    near |= d <= stretch * (stretch * closest + 4.0 * SKIN_P_M) * (1.0 + 1e-9)
    w_, V = np.linalg.eigh(pc.T @ pc)
    proj = (V / np.where(w_ > 1e-12 * w_[-1], w_, np.inf)) @ V.T @ pc.T
    return PairList(idx.copy(), params, pi, vi, pc, proj, _canonical(_rows(both, near), len(p)))


def _in_radius(pairs: np.ndarray, p: np.ndarray, v: np.ndarray, params: FilterParams) -> tuple[np.ndarray, float]:
    """The list's pairs within their own radius now (`cbf_neighbours.candidate_pairs`'s last step: d <
    pair_radius(|dv|, limit)), in the list's order, and the closest distance among them."""
    k = p.shape[1]
    pv = np.hstack([p, v])
    diff = pv.take(pairs[:, 0], axis=0) - pv.take(pairs[:, 1], axis=0)
    d = np.sqrt(dot_rows(diff[:, :k], diff[:, :k]))
    w = np.sqrt(dot_rows(diff[:, k:], diff[:, k:]))
    closest = float(d.min()) if len(d) else float("inf")
    return _rows(pairs, d < pair_radius(params, w, params.limit)), closest
