"""Vehicle-to-slot assignment for shape changes, and the predicted closest approach of each change.

Pure numpy / scipy, no I/O. Positions and slots are (N, n) arrays in the mission frame.

- `assign_min_sum`: minimise the sum of squared moves (Hungarian / Jonker-Volgenant assignment,
  `scipy.optimize.linear_sum_assignment`). For straight-line moves made on one common time profile
  (every blend in a `PiecewiseFormation`) this also removes crossings: if two paths met, swapping
  their two slots would shorten the sum of squares, so an optimal assignment has none.
- `assign_bottleneck`: minimise the longest move; among the assignments that reach it, the
  smallest sum of squares. The threshold is found by bisection over the sorted distinct move
  lengths with a feasibility test (`scipy.sparse.csgraph.maximum_bipartite_matching` on the moves
  no longer than the threshold); then one min-sum assignment among the allowed moves.

Moves are compared after centring both point sets on their means: the formation law places the
formation's centre by consensus, not by the shape, so only the shape's own geometry is assigned
(the sum of squares does not depend on a common translation anyway; the bottleneck does).

`closest_approach` gives, for straight-line changes from `start` to `end` on one time profile
s(t) in [0, 1] (pair ij at r0 + s (r1 - r0)), the minimum distance of every pair in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching
from scipy.spatial.distance import cdist

__all__ = [
    "ASSIGN_METHODS",
    "Approach",
    "assign",
    "assign_bottleneck",
    "assign_min_sum",
    "assign_schedule",
    "describe_assignment",
    "closest_approach",
]

ASSIGN_METHODS = ("auto", "bottleneck", "none")


def _centred(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2:
        raise ValueError(f"expected an (N, n) array of points, got shape {pts.shape}")
    return pts - pts.mean(axis=0)


def _check_pair(start: np.ndarray, slots: np.ndarray) -> None:
    if start.shape != slots.shape:
        raise ValueError(f"start {start.shape} and slots {slots.shape} differ in shape")


def assign_min_sum(start: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """(N,) int: slot index of each vehicle, minimising the sum of squared (centred) moves."""
    a, b = _centred(start), _centred(slots)
    _check_pair(a, b)
    rows, cols = linear_sum_assignment(cdist(a, b, "sqeuclidean"))
    out = np.empty(len(a), dtype=np.intp)
    out[rows] = cols
    return out


def _perfect_within(dist: np.ndarray, limit: float) -> bool:
    allowed = csr_matrix(dist <= limit)
    match = maximum_bipartite_matching(allowed, perm_type="column")
    return bool((match >= 0).all())


def assign_bottleneck(start: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """(N,) int: slot index of each vehicle, minimising the longest (centred) move, then the sum of
    squares among the assignments whose longest move is that short."""
    a, b = _centred(start), _centred(slots)
    _check_pair(a, b)
    dist = cdist(a, b)
    levels = np.unique(dist)
    lo, hi = 0, len(levels) - 1  # levels[hi] (the longest move) always admits a perfect matching
    while lo < hi:
        mid = (lo + hi) // 2
        if _perfect_within(dist, levels[mid]):
            hi = mid
        else:
            lo = mid + 1
    cost = np.where(dist <= levels[lo], dist * dist, np.inf)  # inf: a forbidden move
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(len(a), dtype=np.intp)
    out[rows] = cols
    return out


def assign(method: str, start: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Dispatch on a mission's `assign` value: 'auto' (min sum of squares), 'bottleneck', or 'none'
    (the identity: vehicle i takes slot i)."""
    if method == "auto":
        return assign_min_sum(start, slots)
    if method == "bottleneck":
        return assign_bottleneck(start, slots)
    if method == "none":
        return np.arange(len(slots), dtype=np.intp)
    raise ValueError(f"unknown assignment {method!r}; allowed: {', '.join(ASSIGN_METHODS)}")


@dataclass(frozen=True, eq=False)
class Approach:
    """The closest approach of one straight-line change. distance_m : the smallest pair distance;
    pair : (i, j) 0-based vehicles reaching it (i < j); s : where along the change (0 start, 1 end)."""

    distance_m: float
    pair: tuple[int, int]
    s: float


def _pair_minima(r0: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum of |r0 + s d| over s in [0, 1], row-wise: (distance (M,), s (M,))."""
    dd = np.einsum("ij,ij->i", d, d)
    s = np.where(dd > 0, -np.einsum("ij,ij->i", r0, d) / np.where(dd > 0, dd, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(r0 + s[:, None] * d, axis=1), s


def closest_approach(start: np.ndarray, end: np.ndarray, chunk: int = 256) -> Approach:
    """Closest approach of the change start -> end (each (N, n), vehicle i from start[i] to end[i],
    all on one time profile). Exact (closed form per pair); rows of i are done `chunk` at a time so
    N = 1,000 needs no N^2 x n temporary at once."""
    p0, p1 = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    _check_pair(p0, p1)
    N = len(p0)
    if N < 2:
        return Approach(float("inf"), (0, 0), 0.0)
    move = p1 - p0
    best = Approach(float("inf"), (0, 1), 0.0)
    for i0 in range(0, N - 1, chunk):
        i = np.arange(i0, min(i0 + chunk, N - 1))
        ii, jj = np.nonzero(np.arange(N)[None, :] > i[:, None])
        ii = i[ii]
        dist, s = _pair_minima(p0[ii] - p0[jj], move[ii] - move[jj])
        k = int(np.argmin(dist))
        if dist[k] < best.distance_m:
            best = Approach(float(dist[k]), (int(ii[k]), int(jj[k])), float(s[k]))
    return best


def assign_schedule(start: np.ndarray, shapes: np.ndarray, methods: tuple[str, ...]) -> np.ndarray:
    """Assign every key of a shape schedule. start : (N, n) positions when the schedule begins;
    shapes : (M, N, n) the keys' slots in the user's order; methods : (M,) each key's method.
    Key 0 is assigned from `start`, key m from where key m - 1 put the vehicles (the positions
    expected when change m begins: the formation's centre moves, the shape does not).
    Returns (M, N) int: perms[m, i] is the slot of key m that vehicle i takes."""
    shapes = np.asarray(shapes, dtype=float)
    if len(methods) != len(shapes):
        raise ValueError(f"{len(shapes)} keys but {len(methods)} assignment methods")
    perms = np.empty(shapes.shape[:2], dtype=np.intp)
    here = np.asarray(start, dtype=float)
    for m, (slots, method) in enumerate(zip(shapes, methods, strict=True)):
        perms[m] = assign(method, here, slots)
        here = slots[perms[m]]
    return perms


def describe_assignment(perms: np.ndarray | None, method: str) -> list[str]:
    """One line per re-ordered key: 'assignment (auto), shape 0: vehicle->slot 1->3, 2->1, ...'
    (1-based vehicles and slots). Keys in the file's order are left out."""
    if perms is None:
        return []
    out = []
    for m, perm in enumerate(np.asarray(perms)):
        if np.array_equal(perm, np.arange(len(perm))):
            continue
        pairs = ", ".join(f"{i + 1}->{int(s) + 1}" for i, s in enumerate(perm))
        out.append(f"assignment ({method}), shape {m}: vehicle->slot {pairs}")
    return out
