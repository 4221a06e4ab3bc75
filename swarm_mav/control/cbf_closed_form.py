"""The safety filter's QPs in closed form where two or three rows bind, for many vehicles at once.
Pure numpy.

Each vehicle's QP is min |x - x_nominal|^2 subject to rows a . x <= b (unit a) and |x| <= limit.
If the rows S bind at the solution and the norm does not, the solution is the projection of the
nominal onto the intersection of their planes, x = x_n - A_S^T lam with (A_S A_S^T) lam =
A_S x_n - b_S, and the KKT conditions of this convex QP are: lam >= 0, x meets every row, |x| <=
limit. Those are checked, so a candidate that passes them is the QP's answer exactly (the QP is
strictly convex: its answer is unique), and one that fails any goes on to the solver. Candidates
are the pairs and triples among each vehicle's `top` most violated rows; all vehicles are done
together, one numpy pass per combination of ranks.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

__all__ = ["few_active", "no_command"]

FEAS_TOL = 1e-7  # the same tolerance as the solvers' check (cbf_qp.FEAS_TOL)
GRAM_MIN = 1e-9  # below this determinant the rows are (nearly) parallel: no closed form
PROOF_MARGIN = 1e-4  # a proof that no command exists holds by this much more than DAQP's 1e-6 and FEAS_TOL


def _ranked_rows(xn: np.ndarray, owner: np.ndarray, a: np.ndarray, b: np.ndarray,
                 todo: np.ndarray, top: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(veh (T,), R (T, top) row indices by violation, -1 padded; rows (M,), their vehicle
    positions (M,)) for the vehicles `todo` (N,) bool."""
    rows = np.flatnonzero(todo[owner])
    own = owner.take(rows)
    slack = np.einsum("ij,ij->i", a.take(rows, axis=0), xn.take(own, axis=0)) - b.take(rows)
    order = np.lexsort((-slack, own))
    r_sorted, o_sorted = rows[order], own[order]
    veh, first = np.unique(o_sorted, return_index=True)
    pos = np.searchsorted(veh, o_sorted)
    rank = np.arange(len(o_sorted)) - first[pos]
    R = np.full((len(veh), top), -1, dtype=np.intp)
    keep = rank < top
    R[pos[keep], rank[keep]] = r_sorted[keep]
    return veh, R, rows, np.searchsorted(veh, own)


def few_active(xn: np.ndarray, owner: np.ndarray, a: np.ndarray, b: np.ndarray, todo: np.ndarray,
               limit: float, top: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The QP's answer for each vehicle in `todo` (N,) bool where two or three of its `top` most
    violated rows bind (three only in 3D). xn : (N, k); owner, a, b : the rows (owner-sorted or
    not). Returns (x (N, k), ok (N,)): ok marks the vehicles whose answer was found (the others'
    rows of x are xn's). The QP is strictly convex, so a candidate that meets the KKT conditions is
    its answer: each vehicle leaves the search at its first (the combinations in order of rank)."""
    N, k = xn.shape
    x, ok = xn.copy(), np.zeros(N, dtype=bool)
    if not todo.any():
        return x, ok
    veh, R, rows, row_pos = _ranked_rows(xn, owner, a, b, todo, top)
    T = len(veh)
    x0 = xn.take(veh, axis=0)
    a_rows, b_rows = a.take(rows, axis=0), b.take(rows)
    best_x = np.zeros((T, k))
    found = np.zeros(T, dtype=bool)
    alive = np.arange(T)
    pos_of = np.full(T, -1)
    combos = [c for m in ((2, 3) if k == 3 else (2,)) for c in combinations(range(top), m)]
    flat = np.zeros(T, dtype=bool)  # 3D, top rows all level (a_z = 0): three of them never meet in a point
    if k == 3:
        flat = ((a.take(np.where(R >= 0, R, 0), axis=0)[:, :, 2] == 0.0) | (R < 0)).all(axis=1)
    for ranks in combos:
        can = R.take(alive, axis=0)[:, max(ranks)] >= 0  # the vehicles with that many rows
        if len(ranks) == 3:  # (their determinant is exactly 0: the closed form would refuse them)
            can &= ~flat.take(alive)
        use = alive[can]
        if not use.size:
            continue
        S = R.take(use, axis=0)[:, ranks]
        cand, valid = (_project2 if len(ranks) == 2 else _project3)(x0.take(use, axis=0), a.take(S, axis=0), b.take(S))
        valid &= np.einsum("ij,ij->i", cand, cand) <= limit * limit
        pos_of[use] = np.arange(len(use))
        rp = pos_of.take(row_pos)
        sel = np.flatnonzero(rp >= 0)
        rp = rp.take(sel)
        miss = np.einsum("ij,ij->i", a_rows.take(sel, axis=0), cand.take(rp, axis=0)) - b_rows.take(sel) > FEAS_TOL
        valid &= np.bincount(rp[miss], minlength=len(use)) == 0
        pos_of[use] = -1
        best_x[use[valid]] = cand[valid]
        found[use[valid]] = True
        alive = alive[~found[alive]]
    x[veh[found]] = best_x[found]
    ok[veh[found]] = True
    return x, ok


def no_command(xn: np.ndarray, owner: np.ndarray, a: np.ndarray, b: np.ndarray, todo: np.ndarray,
               limit: float, top: int = 4) -> np.ndarray:
    """(N,) the vehicles in `todo` (N,) bool (each with a row xn breaks) that no command within the
    limit can serve, proved from their `top` most violated rows: a row with b < -limit (|a . x| <=
    |x|), or two rows a1 . x <= b1, a2 . x <= b2, whose sum (a1 + a2) . x <= b1 + b2 no x with |x| <=
    limit meets where b1 + b2 < -|a1 + a2| limit (Farkas, with the norm ball): a vehicle pressed from
    both sides in a jam. Each holds by PROOF_MARGIN, so the solver, within its tolerances, finds
    these QPs infeasible too: its answer, known without asking it."""
    out = np.zeros(len(xn), dtype=bool)
    if not todo.any():
        return out
    veh, R, _, _ = _ranked_rows(xn, owner, a, b, todo, top)
    has = R >= 0
    rows = np.where(has, R, 0)
    bound = limit + PROOF_MARGIN
    hit = (has & (b.take(rows) < -bound)).any(axis=1)
    for i, j in combinations(range(top), 2):
        s = a.take(rows[:, i], axis=0) + a.take(rows[:, j], axis=0)
        both = b.take(rows[:, i]) + b.take(rows[:, j])
        hit |= has[:, j] & (both < -np.sqrt(np.einsum("ij,ij->i", s, s)) * limit - PROOF_MARGIN)
    out[veh[hit]] = True
    return out


def _project2(x0: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projection of x0 (T, k) onto the line (plane) where rows A (T, 2, k), b (T, 2) both bind:
    the 2 x 2 Gram system [[1, c], [c, 1]] lam = A x0 - b in closed form. (x, lam >= 0 and the
    rows not parallel)."""
    a1, a2 = A[:, 0], A[:, 1]
    c = np.einsum("ij,ij->i", a1, a2)
    det = 1.0 - c * c
    good = det > GRAM_MIN
    det = np.where(good, det, 1.0)
    s1 = np.einsum("ij,ij->i", a1, x0) - b[:, 0]
    s2 = np.einsum("ij,ij->i", a2, x0) - b[:, 1]
    l1, l2 = (s1 - c * s2) / det, (s2 - c * s1) / det
    return x0 - l1[:, None] * a1 - l2[:, None] * a2, good & (l1 >= -1e-12) & (l2 >= -1e-12)


def _project3(x0: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point where three rows A (T, 3, 3), b (T, 3) bind (3D): x* = sum_i b_i (a_j x a_k) /
    det, and the multipliers of x0 - x* = A^T lam, lam_i = (x0 - x*) . (a_j x a_k) / det (the
    rows of A^-T are the cross products over det). (x, lam >= 0 and det not ~0)."""
    a1, a2, a3 = A[:, 0], A[:, 1], A[:, 2]
    c23, c31, c12 = _cross(a2, a3), _cross(a3, a1), _cross(a1, a2)
    det = np.einsum("ij,ij->i", a1, c23)
    good = np.abs(det) > GRAM_MIN
    det = np.where(good, det, 1.0)[:, None]
    x = (b[:, 0, None] * c23 + b[:, 1, None] * c31 + b[:, 2, None] * c12) / det
    y = (x0 - x) / det
    lam = np.column_stack([np.einsum("ij,ij->i", y, c23), np.einsum("ij,ij->i", y, c31),
                           np.einsum("ij,ij->i", y, c12)])
    return x, good & (lam >= -1e-12).all(axis=1)


def _cross(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (T, 3) arrays, the same arithmetic as np.cross without its axis
    handling (which cost more than the products on these short rows)."""
    out = np.empty_like(u)
    u0, u1, u2 = u[:, 0], u[:, 1], u[:, 2]
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    np.subtract(u1 * w2, u2 * w1, out=out[:, 0])
    np.subtract(u2 * w0, u0 * w2, out=out[:, 1])
    np.subtract(u0 * w1, u1 * w0, out=out[:, 2])
    return out
