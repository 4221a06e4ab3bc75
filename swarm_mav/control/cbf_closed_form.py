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

from swarm_mav.control.cbf_rows import dot_rows

__all__ = ["Ranked", "few_active", "no_command", "one_active", "rank_rows"]

FEAS_TOL = 1e-7  # the same tolerance as the solvers' check (cbf_qp.FEAS_TOL)
GRAM_MIN = 1e-9  # below this determinant the rows are (nearly) parallel: no closed form
PROOF_MARGIN = 1e-4  # a proof that no command exists holds by this much more than DAQP's 1e-6 and FEAS_TOL


Ranked = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # `rank_rows`' answer


def rank_rows(xn: np.ndarray, owner: np.ndarray, a: np.ndarray, b: np.ndarray,
              todo: np.ndarray, top: int = 4, slack: np.ndarray | None = None) -> Ranked:
    """(veh (T,), R (T, top) row indices by violation, -1 padded; rows (M,), their vehicle
    positions (M,)) for the vehicles `todo` (N,) bool. A vehicle's ranks are its own: those of the
    vehicles of a subset of todo are the same (`no_command` takes the ranking of a superset).
    slack : (len(owner),) every row's a . xn - b, where the caller has it (the same bits, row by row)."""
    rows = (todo[owner]).nonzero()[0]
    own = owner.take(rows)
    if slack is None:
        slack = dot_rows(a.take(rows, axis=0), xn.take(own, axis=0)) - b.take(rows)
    else:
        slack = slack.take(rows)
    order = np.lexsort((-slack, own))
    r_sorted, o_sorted = rows[order], own[order]
    start = _run_starts(o_sorted)
    first = start.nonzero()[0]
    veh = o_sorted.take(first)
    pos = np.cumsum(start) - 1
    rank = np.arange(len(o_sorted)) - first.take(pos)
    R = np.full((len(veh), top), -1, dtype=np.intp)
    keep = rank < top
    R[pos[keep], rank[keep]] = r_sorted[keep]
    return veh, R, rows, np.searchsorted(veh, own)


def _run_starts(sorted_ids: np.ndarray) -> np.ndarray:
    """(n,) bool: where each run of equal values of a sorted array starts (np.unique's return_index, as a
    mask, without np.unique's cost)."""
    start = np.empty(len(sorted_ids), dtype=bool)
    start[:1] = True
    np.not_equal(sorted_ids[1:], sorted_ids[:-1], out=start[1:])
    return start


def one_active(xn: np.ndarray, a: np.ndarray, b: np.ndarray, slack: np.ndarray, ranked: Ranked,
               limit: float) -> tuple[np.ndarray, np.ndarray]:
    """The closed form where one row binds, for the vehicles `ranked` (`rank_rows`, each with a row xn
    breaks): the projection of the nominal onto its most violated row (rank 0: the first of the largest
    slack), the nearest point of that half-space, which holds the whole feasible set; so where it meets
    every other row and the norm it is the QP's answer. slack : every row's a . xn - b. Returns (x (T,
    k) the projections, ok (T,))."""
    veh, R, rows, row_pos = ranked
    top = R[:, 0]
    cand = xn.take(veh, axis=0) - slack.take(top)[:, None] * a.take(top, axis=0)
    miss = dot_rows(a.take(rows, axis=0), cand.take(row_pos, axis=0)) - b.take(rows) > FEAS_TOL
    bad = np.bincount(row_pos[miss], minlength=len(veh)) > 0
    return cand, ~bad & (np.sqrt(dot_rows(cand, cand)) <= limit)


def few_active(xn: np.ndarray, owner: np.ndarray, a: np.ndarray, b: np.ndarray, todo: np.ndarray,
               limit: float, top: int = 4, ranked: Ranked | None = None,
               skip: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The QP's answer for each vehicle in `todo` (N,) bool where two or three of its `top` most
    violated rows bind (three only in 3D). xn : (N, k); owner, a, b : the rows (owner-sorted or
    not). Returns (x (N, k), ok (N,)): ok marks the vehicles whose answer was found (the others'
    rows of x are xn's). The QP is strictly convex, so a candidate that meets the KKT conditions is
    its answer: each vehicle takes its first (the combinations in order of rank). Every pair of
    ranks is tried at once (`_stages`: the top two rows, then the others), then every triple: three
    numpy passes, not one per combination (numpy's cost per call was most of a tick's closed forms).
    ranked : `rank_rows` of these vehicles, where the caller has it; with skip : (T,) bool, the ones of
    its vehicles not to try (`one_active` served them: todo is the others)."""
    N, k = xn.shape
    x, ok = xn.copy(), np.zeros(N, dtype=bool)
    if not todo.any():
        return x, ok
    veh, R, rows, row_pos = rank_rows(xn, owner, a, b, todo, top) if ranked is None else ranked
    T = len(veh)
    done = np.zeros(T, dtype=bool) if skip is None else skip
    x0 = xn.take(veh, axis=0)
    if len(row_pos) > 1 and not (row_pos[1:] >= row_pos[:-1]).all():  # (owner-sorted rows are so already)
        order = np.argsort(row_pos, kind="stable")  # each vehicle's rows together, for the KKT checks
        rows, row_pos = rows.take(order), row_pos.take(order)
    a_rows, b_rows = a.take(rows, axis=0), b.take(rows)
    found = done.copy()
    flat = np.zeros(T, dtype=bool)  # 3D, top rows all level (a_z = 0): three of them never meet in a point
    if k == 3:
        flat = ((a.take(np.where(R >= 0, R, 0), axis=0)[:, :, 2] == 0.0) | (R < 0)).all(axis=1)
    for combos in _STAGES[top] if k == 3 else _STAGES[top][:2]:
        can = R[:, combos[:, -1]] >= 0  # (T, C): the vehicles with that many rows
        can &= ~(found if combos.shape[1] == 2 else found | flat)[:, None]
        use, c = np.nonzero(can)  # vehicle by vehicle, each one's combinations in order of rank
        if not use.size:
            continue
        S = R[use[:, None], combos[c]]
        project = _project2 if combos.shape[1] == 2 else _project3
        cand, valid = project(x0.take(use, axis=0), a.take(S, axis=0), b.take(S))
        valid &= dot_rows(cand, cand) <= limit * limit
        valid &= ~_misses(a_rows, b_rows, row_pos, use, cand, T)
        at = valid.nonzero()[0]
        first = at.take((_run_starts(use.take(at))).nonzero()[0])  # each vehicle's first valid candidate
        served = use.take(first)
        x[veh.take(served)] = cand.take(first, axis=0)
        found[served] = True
    ok[veh[found & ~done]] = True
    return x, ok


def _stages(top: int) -> tuple[np.ndarray, ...]:
    """few_active's rank combinations (C, m) in order, in three passes: the top two rows (the usual
    answer, tried by every vehicle), the other pairs, the triples (each by the vehicles still unserved)."""
    pairs = np.array(list(combinations(range(top), 2)), dtype=np.intp).reshape(-1, 2)
    return pairs[:1], pairs[1:], np.array(list(combinations(range(top), 3)), dtype=np.intp).reshape(-1, 3)


_STAGES = {top: _stages(top) for top in range(2, 7)}


def _misses(a_rows: np.ndarray, b_rows: np.ndarray, row_pos: np.ndarray, use: np.ndarray, cand: np.ndarray,
            T: int) -> np.ndarray:
    """(P,) the candidates cand (P, k) of vehicles use (P,) (sorted, < T) that break one of their
    vehicle's rows (a_rows, b_rows of vehicles row_pos, sorted) by more than FEAS_TOL: each row
    against each candidate of its vehicle."""
    per = np.bincount(use, minlength=T)  # candidates per vehicle
    reps = per.take(row_pos)
    row = np.repeat(np.arange(len(row_pos)), reps)
    skip = np.repeat(np.cumsum(reps) - reps, reps)  # where each row's run of candidates starts
    which = (np.cumsum(per) - per).take(row_pos.take(row)) + np.arange(len(row)) - skip
    miss = dot_rows(a_rows.take(row, axis=0), cand.take(which, axis=0)) - b_rows.take(row) > FEAS_TOL
    return np.bincount(which[miss], minlength=len(use)) > 0


def no_command(xn: np.ndarray, owner: np.ndarray, a: np.ndarray, b: np.ndarray, todo: np.ndarray,
               limit: float, top: int = 4, ranked: Ranked | None = None) -> np.ndarray:
    """(N,) the vehicles in `todo` (N,) bool (each with a row xn breaks) that no command within the
    limit can serve, proved from their `top` most violated rows: a row with b < -limit (|a . x| <=
    |x|), or two rows a1 . x <= b1, a2 . x <= b2, whose sum (a1 + a2) . x <= b1 + b2 no x with |x| <=
    limit meets where b1 + b2 < -|a1 + a2| limit (Farkas, with the norm ball): a vehicle pressed from
    both sides in a jam. Each holds by PROOF_MARGIN, so the solver, within its tolerances, finds
    these QPs infeasible too: its answer, known without asking it. ranked : `rank_rows` of these
    vehicles or more (with the same top), where the caller has it."""
    out = np.zeros(len(xn), dtype=bool)
    if not todo.any():
        return out
    if ranked is None:
        veh, R = rank_rows(xn, owner, a, b, todo, top)[:2]
    else:
        mine = todo.take(ranked[0])
        veh, R = ranked[0][mine], ranked[1][mine]
    has = R >= 0
    rows = np.where(has, R, 0)
    bound = limit + PROOF_MARGIN
    hit = (has & (b.take(rows) < -bound)).any(axis=1)
    pairs = _STAGES[top][0].tolist() + _STAGES[top][1].tolist()  # every pair of ranks, for all vehicles at once
    i, j = rows[:, [c[0] for c in pairs]].ravel(), rows[:, [c[1] for c in pairs]].ravel()
    s = a.take(i, axis=0) + a.take(j, axis=0)
    both = b.take(i) + b.take(j)
    proved = both < -np.sqrt(dot_rows(s, s)) * limit - PROOF_MARGIN
    hit |= (has[:, [c[1] for c in pairs]] & proved.reshape(len(veh), len(pairs))).any(axis=1)
    out[veh[hit]] = True
    return out


def _project2(x0: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projection of x0 (T, k) onto the line (plane) where rows A (T, 2, k), b (T, 2) both bind:
    the 2 x 2 Gram system [[1, c], [c, 1]] lam = A x0 - b in closed form. (x, lam >= 0 and the
    rows not parallel)."""
    a1, a2 = A[:, 0], A[:, 1]
    c = dot_rows(a1, a2)
    det = 1.0 - c * c
    good = det > GRAM_MIN
    det = np.where(good, det, 1.0)
    s1 = dot_rows(a1, x0) - b[:, 0]
    s2 = dot_rows(a2, x0) - b[:, 1]
    l1, l2 = (s1 - c * s2) / det, (s2 - c * s1) / det
    return x0 - l1[:, None] * a1 - l2[:, None] * a2, good & (l1 >= -1e-12) & (l2 >= -1e-12)


def _project3(x0: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point where three rows A (T, 3, 3), b (T, 3) bind (3D): x* = sum_i b_i (a_j x a_k) /
    det, and the multipliers of x0 - x* = A^T lam, lam_i = (x0 - x*) . (a_j x a_k) / det (the
    rows of A^-T are the cross products over det). (x, lam >= 0 and det not ~0)."""
    a1, a2, a3 = A[:, 0], A[:, 1], A[:, 2]
    c23, c31, c12 = _cross(a2, a3), _cross(a3, a1), _cross(a1, a2)
    det = dot_rows(a1, c23)
    good = np.abs(det) > GRAM_MIN
    det = np.where(good, det, 1.0)[:, None]
    x = (b[:, 0, None] * c23 + b[:, 1, None] * c31 + b[:, 2, None] * c12) / det
    y = (x0 - x) / det
    lam = np.column_stack([dot_rows(y, c23), dot_rows(y, c31),
                           dot_rows(y, c12)])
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
