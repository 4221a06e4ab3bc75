"""The nominal split's neighbour list kept from tick to tick (velocity mode). Pure numpy / scipy.

`cbf_neighbours.candidate_pairs` finds every pair that may have a row that can bind: a pair closer than
radius(s_i + s_j, join(q_i, q_j)), from each vehicle's speed term s (how fast it can close a pair,
`closing_spread` of the velocities) and reach term q (its deviation bound plus half the nominals'
closing spread), with radius = `pair_radius` and join(a, b) = min(a + b, limit + max |x_n|). It
builds a k-d tree and searches it every tick. Here the search is kept: the list holds every pair with

    d^b < (1 + ETA) (radius(s'_i + s'_j, min(q'_i + q'_j, 2 limit)) + 2 SKIN_P_M)

at the build (d^b, p^b: the build's distances and positions; s' = s + SKIN_S_MPS, q' = q + SKIN_Q_MPS:
the build's terms with skins). While the positions have moved since by an affine map plus residuals
(`cbf_pair_list._drift`: ||H|| <= ETA / (1 + ETA), |rho_i| <= SKIN_P_M) and the nominals stay within
the limit (join's cap is then at most 2 limit), a pair (i, j) with s_i <= s'_i, q_i <= q'_i, s_j <=
s'_j, q_j <= q'_j that is closer now than its radius had d^b <= (1 + ETA)(d + 2 SKIN_P_M) < the list's
bound (radius grows with both arguments): it is in the list. The vehicles over their terms (a deviation
bound that grew, a vehicle turning out of the fleet's motion) get balls of their own about them on a
tree of the present positions (`grown_pairs`, as a later round does), while they are at most
GROWN_BALLS of the fleet; else the list is built again. The closest pair is in it too (the rule of
`cbf_pair_list`). The pairs found are held to their own radius (`cbf_neighbours._within`) and sorted:
every pair with a row that can bind is among them, so the rows, and every bit of the answer, are those
of the search from scratch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

from swarm_mav.control.cbf_neighbours import (
    Alike,
    Spreads,
    _canonical,
    _row_norm,
    _rows,
    _terms,
    _tree_pairs,
    _within,
    grown_pairs,
    pair_radius,
)
from swarm_mav.control.cbf_pair_list import ETA, _drift
from swarm_mav.control.cbf_rows import dot_rows

if TYPE_CHECKING:
    from swarm_mav.control.safety_filter import FilterParams

__all__ = ["SKIN_P_M", "SKIN_Q_MPS", "SKIN_S_MPS", "SplitList", "split_pairs"]

SKIN_P_M = 0.6  # each vehicle's residual displacement from the fleet's affine motion since the build
SKIN_S_MPS = 0.5  # each vehicle's speed term may grow by this much since the build
SKIN_Q_MPS = 0.5  # ... and its reach term
GROWN_SHARE = 0.2  # at most this share of the fleet over its terms, with balls about them; else build again


@dataclass(frozen=True, eq=False)
class SplitList:
    """A neighbour list of the nominal split: idx, the vehicles it is for; params, the filter's; p : (n,
    k) their positions at the build; centred, proj : the drift fit's (`cbf_pair_list.PairList`); s, q :
    (n,) the terms it holds for (the build's plus the skins); pairs : (P, 2) fleet indices, sorted; pos :
    (N,) each fleet index's position in idx (-1: none); ends : (2, P) the pairs' two positions in idx."""

    idx: np.ndarray
    params: FilterParams
    p: np.ndarray
    centred: np.ndarray
    proj: np.ndarray
    s: np.ndarray
    q: np.ndarray
    pairs: np.ndarray
    pos: np.ndarray
    ends: np.ndarray


def split_pairs(kept: SplitList | None, tree_of: Callable[[], cKDTree], p: np.ndarray, v: np.ndarray,
                xn: np.ndarray, idx: np.ndarray, reach: np.ndarray, params: FilterParams, dev: np.ndarray,
                spreads: Spreads, tick: Alike | None = None) -> tuple[np.ndarray, float, SplitList]:
    """(the pairs that may have a row that binds, sorted; the closest distance of the vehicles idx; the
    list for the next tick): `candidate_pairs`' for the nominal split in velocity mode, from the list kept
    where it holds (module docstring), else from a new one. tree_of : the k-d tree of p[idx] (built
    when asked: a kept list needs none unless some vehicle outgrew its terms)."""
    s, q, join, radius, dev = _terms(p, v, idx, reach, params, xn, dev, spreads, None if tick is None else tick.cap)
    over = None if kept is None else _outgrown(kept, p, xn, idx, params, s, q, None if tick is None else tick.longest)
    if kept is None or over is None or over.sum() > GROWN_SHARE * len(idx):
        kept, over = _build(tree_of(), p, v, xn, idx, params, s, q), np.zeros(len(idx), dtype=bool)
    d = _row_norm(p.take(kept.pairs[:, 0], axis=0) - p.take(kept.pairs[:, 1], axis=0))
    closest = float(d.min()) if len(d) else float("inf")
    near = _in_search(kept.ends, d, s, q, join, radius)  # the radius of the pair's terms (the search's), then its own
    pairs, d = kept.pairs.take(near, axis=0), d.take(near)
    pv = np.hstack([p, v, xn]) if tick is None else tick.pv
    diff = pv.take(pairs[:, 0], axis=0) - pv.take(pairs[:, 1], axis=0)
    pairs = _rows(pairs, _within(pairs, diff, d, reach, idx, params, xn, dev))
    if over.any():  # (the list's pairs are canonical, and so are a subset of them and grown_pairs')
        pairs = grown_pairs(tree_of(), p, v, idx, reach, params, xn, dev, idx[over], pairs, spreads, tick)
    return pairs, closest, kept


def _in_search(ends: np.ndarray, d: np.ndarray, s: np.ndarray, q: np.ndarray, join: Callable[[Any, Any], Any],
               radius: Callable[[Any, Any], Any]) -> np.ndarray:
    """The pairs (ends (2, P) positions, d (P,) apart) within the search's radius of their terms, d <
    radius(s_a + s_b, join(q_a, q_b)), in order: first against each vehicle's radius with the fleet's
    largest terms, radius(s_a + max s, join(q_a, max q)), on the vehicles, then the pair's own on the few
    left. Every step of radius and join (+, *, /, sqrt, min, max of terms >= 0) rounds monotonely, so the
    vehicle's radius is no smaller than any of its pairs', bit for bit: the same pairs, at a few whole-list
    operations instead of some twenty."""
    if not len(d):
        return np.empty(0, dtype=np.intp)
    top = radius(s + s.max(), join(q, q.max()))
    a, b = ends
    near = (d < np.minimum(top.take(a), top.take(b))).nonzero()[0]
    a, b = a.take(near), b.take(near)
    return near.take((d.take(near) < radius(s.take(a) + s.take(b), join(q.take(a), q.take(b)))).nonzero()[0])


def _outgrown(kept: SplitList, p: np.ndarray, xn: np.ndarray, idx: np.ndarray, params: FilterParams,
              s: np.ndarray, q: np.ndarray, longest: float | None = None) -> np.ndarray | None:
    """(n,) the vehicles over the terms the list holds for, or None where the list no longer holds at all
    (another fleet or filter, the positions' drift past the skins, or a nominal over the limit; longest :
    the longest nominal's norm of the vehicles idx, `Alike.longest`, where the caller has it)."""
    if kept.params != params or len(kept.idx) != len(idx) or not np.array_equal(kept.idx, idx):
        return None
    if longest is None:
        longest = float(_row_norm(xn.take(idx, axis=0)).max(initial=0.0))
    if longest > params.limit:
        return None
    h, rho = _drift(kept.centred, kept.proj, p.take(idx, axis=0) - kept.p)
    if not (h <= ETA / (1.0 + ETA) and rho <= SKIN_P_M):  # (a NaN never passes)
        return None
    return ~((s <= kept.s) & (q <= kept.q))


def _build(tree: cKDTree, p: np.ndarray, v: np.ndarray, xn: np.ndarray, idx: np.ndarray,
           params: FilterParams, s: np.ndarray, q: np.ndarray) -> SplitList:
    """A new list: the k-d tree searched (`_tree_pairs`, with the list's radius and the terms with their
    skins) for every pair the list's criterion holds, and every pair near enough to be the closest one
    while the list lasts (`cbf_pair_list`)."""
    pi = p[idx]
    s_top, q_top = s + SKIN_S_MPS, q + SKIN_Q_MPS
    cap, pad, stretch = 2.0 * params.limit, 2.0 * SKIN_P_M, 1.0 + ETA

    def join(a: Any, b: Any) -> Any:
        return np.minimum(a + b, cap)

    def radius(w: Any, reach: Any) -> Any:
        return stretch * (pair_radius(params, w, reach) + pad) * (1.0 + 1e-9)

    step = pi[1:] - pi[:-1]
    d_up = float(np.sqrt(dot_rows(step, step).min())) if len(pi) > 1 else 0.0
    floor = stretch * (stretch * d_up + 4.0 * SKIN_P_M) * (1.0 + 1e-9)
    both, _, d, closest = _tree_pairs(tree, p, v, xn, idx, s_top, q_top, join, radius, floor, differences=False)
    pos = np.full(len(p), -1)
    pos[idx] = np.arange(len(idx))
    i, j = pos.take(both[:, 0]), pos.take(both[:, 1])
    near = d < radius(s_top.take(i) + s_top.take(j), join(q_top.take(i), q_top.take(j)))
    near |= d <= stretch * (stretch * closest + 4.0 * SKIN_P_M) * (1.0 + 1e-9)
    pc = pi - np.add.reduce(pi, axis=0) / len(pi)
    w_, V = np.linalg.eigh(pc.T @ pc)
    proj = (V / np.where(w_ > 1e-12 * w_[-1], w_, np.inf)) @ V.T @ pc.T
    pairs = _canonical(_rows(both, near), len(p))
    return SplitList(idx.copy(), params, pi, pc, proj, s_top, q_top, pairs, pos, pos.take(pairs.T))
