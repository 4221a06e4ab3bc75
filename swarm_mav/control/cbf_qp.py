"""The safety filter's quadratic programmes: the per-vehicle QPs (DAQP or OSQP), the norm
limit's linearised cuts, the evasive brake, and the joint QP of a jam. Pure numpy (and the solvers).

Every QP here is min |x - x_nominal|^2 over a vehicle's (or a group's) command under linear rows
G x <= h and the limit: an axis box first (the solver's simple bounds), then, where the
solution's norm is still over the limit, the linearised bound (x*/|x*|) . x <= limit added and
solved again. No solver is written here: DAQP (dual active set, exact on small dense problems)
by default, OSQP on request (see docs/theory.md, "Safety filter").
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from swarm_mav.control.cbf_rows import dot_rows
from swarm_mav.control.norms import row_norms

if TYPE_CHECKING:
    from swarm_mav.control.safety_filter import FilterParams

__all__ = ["FEAS_TOL", "Memo", "Problem", "evade", "saturate_rows", "solve_group", "solve_qps", "velocity_brake"]

FEAS_TOL = 1e-7  # a solution may miss a constraint's b by this much (normalised rows: m/s^2 or m/s)
INF = 1e30  # DAQP's "no bound"
_UNDER = 1.0 - 4 * float(np.finfo(float).eps)  # saturate_rows' hair under the limit (np.finfo: ~4 us a call)
GROUP_MAX = 16  # vehicles in one joint QP (48 variables in 3D): above it, each keeps its own brake

Problem = tuple[np.ndarray, np.ndarray, np.ndarray]  # (x_nominal (k,), A (m, k), b (m,))


def _solve_daqp(problems: list[Problem], limit: float) -> list[np.ndarray | None]:
    """Each vehicle's QP on its own (DAQP: exact, no setup cost): min |x - x_nominal|^2 with the
    rows and the box |x_k| <= limit (DAQP's simple bounds, the first k entries of the bounds)."""
    import daqp

    out: list[np.ndarray | None] = []
    if not problems:
        return out
    k = len(problems[0][0])
    H = np.eye(k)
    m_max = max(len(b) for _, _, b in problems)
    bu = np.empty(k + m_max)
    bl = np.full(k + m_max, -1e30)
    bu[:k], bl[:k] = limit, -limit
    sense = np.zeros(k + m_max, dtype=np.int32)
    for xn, A, b in problems:
        m = len(b)
        bu[k:k + m] = b
        x, _, flag, _ = daqp.solve(H, -xn, A, bu[:k + m], bl[:k + m], sense[:k + m])
        out.append(x if flag == 1 else None)
    return out


def _solve_osqp(problems: list[Problem], limit: float) -> list[np.ndarray | None]:
    """All the vehicles' QPs as one block-diagonal problem (separable: the same answers)."""
    import osqp
    from scipy import sparse

    if not problems:
        return []
    k = len(problems[0][0])
    blocks = [sparse.csc_matrix(A) for _, A, _ in problems]
    n = k * len(problems)
    A = sparse.vstack([sparse.block_diag(blocks, format="csc"), sparse.eye(n, format="csc")], format="csc")
    b = np.concatenate([pb for _, _, pb in problems])
    lower = np.concatenate([np.full(len(b), -np.inf), np.full(n, -limit)])
    upper = np.concatenate([b - FEAS_TOL, np.full(n, limit)])  # tightened: OSQP meets rows to ~eps
    solver = osqp.OSQP()
    solver.setup(sparse.eye(n, format="csc"), -np.concatenate([xn for xn, _, _ in problems]), A,
                 lower, upper, verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=20000)
    res = solver.solve(raise_error=False)
    if res.x is None or not np.all(np.isfinite(res.x)):
        return [None] * len(problems)
    xs = np.asarray(res.x, dtype=float).reshape(-1, k)
    return [xs[i] if np.all(A_i @ xs[i] <= b_i + FEAS_TOL) else None
            for i, (_, A_i, b_i) in enumerate(problems)]


def solve_qps(problems: list[Problem], params: FilterParams) -> list[np.ndarray | None]:
    """The QPs of the vehicles that need one, with the norm limit: an axis box first, then at most
    three rounds of the linearised norm bound (x*/|x*|) . x <= limit where the box was not enough."""
    solve = _solve_daqp if params.solver == "daqp" else _solve_osqp
    limit = params.limit
    results: list[np.ndarray | None] = [None] * len(problems)
    pending = list(range(len(problems)))
    work = list(problems)
    for _ in range(4):
        xs = solve([work[i] for i in pending], limit)
        again = []
        for i, x in zip(pending, xs, strict=True):
            results[i] = x
            norm = math.sqrt(float(x @ x)) if x is not None else 0.0
            if x is not None and norm > limit:
                work[i] = _with_cut(work[i], x / norm, limit)
                again.append(i)
        pending = again
        if not pending:
            break
    for i in pending:  # still over after the cuts: scale in, keep only if still feasible
        x = results[i]
        if x is not None:
            x = x * (limit / float(np.linalg.norm(x)))
            _, A, b = problems[i]
            results[i] = x if np.all(A @ x <= b + FEAS_TOL) else None
    return results


def _with_cut(problem: Problem, a: np.ndarray, limit: float) -> Problem:
    """The problem with the row a . x <= limit added (np.vstack / np.append cost twice these)."""
    xn, A, b = problem
    m = len(b)
    A2, b2 = np.empty((m + 1, A.shape[1])), np.empty(m + 1)
    A2[:m], A2[m], b2[:m], b2[m] = A, a, b, limit
    return xn, A2, b2


def velocity_brake(v: np.ndarray, params: FilterParams) -> np.ndarray:
    """Full braking against the velocity, no harder than stops it within one control period
    (velocity mode: a zero velocity setpoint)."""
    if params.mode == "velocity":
        return np.zeros_like(v)
    speed = row_norms(v, keepdims=True)
    return -v * (np.minimum(params.limit, speed / params.dt_s) / np.where(speed > 0, speed, 1.0))


def evade(problems: list[Problem], v: np.ndarray, params: FilterParams) -> np.ndarray:
    """The brake for vehicles whose QP is infeasible, each on its own: `_evade_group` of one (the
    velocity brakes computed once for all, the answers scaled into the limit together: a jam of a
    whole ring is a thousand of these in one tick)."""
    brake = velocity_brake(v, params)
    out = brake.copy()
    solved = np.zeros(len(problems), dtype=bool)
    f_brake = brake * -params.brake_weight  # f's x part, as `_evade_solve` makes it, for all at once
    kept: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}
    for r, (_, G, h) in enumerate(problems):  # `_evade_solve`'s arrays kept per size
        n, m = G.shape[1], len(h)
        arrays = kept.get((n, m))
        if arrays is None:
            arrays = kept[(n, m)] = _evade_arrays(n, m, params)
        sol = _evade_solve(G, h, f_brake[r], arrays)
        if sol is not None:
            out[r], solved[r] = sol, True
    out[solved] = saturate_rows(out[solved], params.limit)
    return out


def saturate_rows(x: np.ndarray, limit: float) -> np.ndarray:
    """Each row scaled into the norm limit (direction kept; a hair under it where it scales, so
    that rounding never leaves a norm above the limit)."""
    norm = row_norms(x, keepdims=True)
    scale = limit * _UNDER / np.where(norm > 0, norm, 1.0)
    return np.where(norm > limit, x * scale, x)


def _daqp_box_cuts(xn: np.ndarray, G: np.ndarray, h: np.ndarray, limit: float) -> np.ndarray | None:
    """min |x - xn|^2, G x <= h, each vehicle's |x_i| <= limit (xn : (V, k), x stacked): the box,
    then up to three rounds of norm cuts. None if infeasible. The arrays are filled in place (np.r_
    costs more than DAQP on a one-vehicle component, the common one in a jam)."""
    import daqp

    V, k = xn.shape
    n, m = V * k, len(h)
    H, f = np.eye(n), -xn.ravel()
    A = np.ascontiguousarray(G)
    bu, bl = np.empty(n + m), np.empty(n + m)
    bu[:n], bu[n:], bl[:n], bl[n:] = limit, h, -limit, -INF
    for _ in range(4):
        sol, _, flag, _ = daqp.solve(H, f, A, bu, bl, np.zeros(len(bu), dtype=np.int32))
        if flag != 1:
            return None
        xs = np.asarray(sol, dtype=float).reshape(V, k)
        norm = row_norms(xs)
        over = np.flatnonzero(norm > limit * (1.0 + 1e-9))
        if not over.size:
            return saturate_rows(xs, limit)
        cut = np.zeros((len(over), n))
        cut[np.arange(len(over))[:, None], over[:, None] * k + np.arange(k)] = xs[over] / norm[over, None]
        A, bu = np.vstack([A, cut]), np.append(bu, np.full(len(over), limit))
        bl = np.append(bl, np.full(len(over), -INF))
    xs = saturate_rows(xs, limit)
    return xs if np.all(A @ xs.ravel() <= bu[n:] + FEAS_TOL) else None


def _evade_group(G: np.ndarray, h: np.ndarray, v: np.ndarray, params: FilterParams) -> np.ndarray:
    """The evasive brake of vehicles whose QP is infeasible (one, or a group together): within the
    limit, the commands that break their rows G x <= h least (least squares of the violations)
    and, among those, the nearest to braking against each one's velocity. A QP in (x, s), always
    feasible: min |s|^2 + w |x - x_brake|^2, G x - s <= h, s >= 0, |x_k| <= limit (w =
    brake_weight); then scaled into the norm limit. (If DAQP still fails: the velocity brake.)"""
    return _evade_qp(G, h, velocity_brake(v, params), params)


def _evade_qp(G: np.ndarray, h: np.ndarray, brake: np.ndarray, params: FilterParams) -> np.ndarray:
    """`_evade_group` with the velocity brakes given (V, k)."""
    sol = _evade_solve(G, h, brake.ravel() * -params.brake_weight, _evade_arrays(G.shape[1], len(h), params))
    return brake if sol is None else saturate_rows(sol.reshape(brake.shape), params.limit)


def _evade_solve(G: np.ndarray, h: np.ndarray, f_x: np.ndarray, arrays: tuple[np.ndarray, ...]) -> np.ndarray | None:
    """The evasive QP's x (n,) before scaling into the limit, None where DAQP fails; f_x : (n,) f's x
    part (-brake_weight x the brake). `arrays` (`_evade_arrays`) are filled in place: np.r_ and
    np.diag cost ten times DAQP's own 6 us on these small problems, and `evade` keeps them from one
    vehicle to the next of the same size (only G, f_x and h change; DAQP writes none of its arguments)."""
    import daqp

    n, m = G.shape[1], len(h)
    H, A, f, bu, bl, sense = arrays
    A[:, :n], f[:n], bu[n + m:] = G, f_x, h
    sol, _, flag, _ = daqp.solve(H, f, A, bu, bl, sense)
    return np.asarray(sol[:n], dtype=float) if flag == 1 else None


def _evade_arrays(n: int, m: int, params: FilterParams) -> tuple[np.ndarray, ...]:
    """The evasive QP's (H, A, f, bu, bl, sense) in (x, s) for n variables and m rows, all but A's G
    part, f's brake part and bu's h part filled."""
    w, lim, N = params.brake_weight, params.limit, n + m
    H = np.zeros((N, N))
    diag = H.reshape(-1)[::N + 1]
    diag[:n], diag[n:] = w, 1.0
    A = np.full((m, N), -0.0)  # [G, -I]
    A[np.arange(m), n + np.arange(m)] = -1.0
    f = np.zeros(N)
    bu, bl = np.empty(N + m), np.empty(N + m)
    bu[:n], bu[n:N] = lim, INF
    bl[:n], bl[n:N], bl[N:] = -lim, 0.0, -INF
    return H, A, f, bu, bl, np.zeros(N + m, dtype=np.int32)


def solve_group(xn: np.ndarray, v: np.ndarray, own: np.ndarray, oth: np.ndarray, a: np.ndarray,
                h: np.ndarray, params: FilterParams,
                memo: Memo | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The joint QP of a group of V vehicles (a jam): min sum_i |x_i - xn_i|^2 under rows
    a . (x_own - x_oth) <= h (oth = -1: a . x_own <= h, a one-vehicle row or a pair with an
    outsider whose command is fixed), within the limit. xn, v : (V, k); own, oth : (M,) group
    positions. Separable over the connected components of the pairs that bind, so each component is
    its own (small, dense) QP: the components start from the pairs the nominals break, each is
    solved, and the components a pair between them breaks are merged and solved again, until no
    pair is broken (a pair that holds at every answer links nothing, whether it is given or not).
    Returns (x (V, k), feasible (V,), big (V,)); an infeasible component gets its evasive brake
    (`_evade_group`). A component of more than GROUP_MAX vehicles is left out (big; x is xn there,
    for the caller to brake one vehicle at a time): a dense QP's cost grows with the cube of its
    size, and a tick must stay bounded. memo : the answers of components solved before (`Memo`), kept
    where a component's arguments are the same, every bit, and added to (None: none kept)."""
    V = len(xn)
    links = np.flatnonzero(oth >= 0)
    x = xn.copy()
    ok, big = np.zeros(V, dtype=bool), np.zeros(V, dtype=bool)
    merged = links[_broken(x, own, oth, a, h, links)]
    stale = np.ones(V, dtype=bool)
    for _ in range(V):  # each pass merges at least two components
        label = _components(own[merged], oth[merged], V)
        alone = np.bincount(label, minlength=V).take(label) == 1
        single = np.flatnonzero(stale & alone)  # components of one vehicle, solved together
        x[single], ok[single] = _solve_singles(single, xn, v, own, oth, a, h, params, memo)
        for c in np.unique(label[stale & ~alone]):
            members = np.flatnonzero(label == c)
            x[members], ok[members], big[members] = _solve_component(members, xn, v, own, oth, a, h, params, memo)
        bad = links[_broken(x, own, oth, a, h, links) & (label[own[links]] != label[oth[links]])]
        if not bad.size:
            break
        merged = np.concatenate([merged, bad])
        stale = np.isin(label, label[np.concatenate([own[bad], oth[bad]])])
    return x, ok, big


def _broken(x: np.ndarray, own: np.ndarray, oth: np.ndarray, a: np.ndarray, h: np.ndarray,
            links: np.ndarray) -> np.ndarray:
    """(len(links),) the pair rows `links` that the commands x break."""
    lhs = dot_rows(a[links], x[own[links]] - x[oth[links]])
    return lhs - h[links] > FEAS_TOL


def _components(i: np.ndarray, j: np.ndarray, V: int) -> np.ndarray:
    """(V,) a label per vehicle, alike within each connected component of the links (i, j): each
    label falls to the least of its links' ends' until none moves (the partition is what counts;
    scipy's sparse graph costs more than these few links to build)."""
    label = np.arange(V)
    while True:
        low = np.minimum(label.take(i), label.take(j))
        before = label.copy()
        np.minimum.at(label, i, low)
        np.minimum.at(label, j, low)
        label = label.take(label)
        if np.array_equal(label, before):
            return label


Memo = dict  # component key (`_key`) -> its answer (x, feasible[, big]); a jam's, across the rounds of a tick


def _key(tag: bytes, xn: np.ndarray, v: np.ndarray, G: np.ndarray, h: np.ndarray) -> bytes:
    """Every bit of a component's arguments (its nominals, velocities, rows and right-hand sides), with
    their shapes and a tag of the solving path: its answer is a function of these alone (and of the
    tick's params, alike in a memo)."""
    head = b"%d,%d;" % (len(xn), len(h))
    return b"".join((tag, head, xn.tobytes(), v.tobytes(), np.ascontiguousarray(G).tobytes(), h.tobytes()))


def _solve_singles(single: np.ndarray, xn: np.ndarray, v: np.ndarray, own: np.ndarray, oth: np.ndarray,
                   a: np.ndarray, h: np.ndarray, params: FilterParams,
                   memo: Memo | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The components of one vehicle each (`single`, sorted group positions), as `_solve_component`
    solves each (no pair inside one: its rows are its own), bit for bit, their rows gathered once and
    their QPs through `_box_cuts_each`: (x (S, k), feasible (S,)). A jam is mostly these. Each answer is
    its vehicle's own (the QPs, cuts, brakes and scalings go row by row), so a memo's are kept."""
    is_single = np.zeros(len(xn), dtype=bool)
    is_single[single] = True
    rows = np.flatnonzero((oth < 0) & is_single.take(own))
    rows = rows[np.argsort(own[rows], kind="stable")]
    start, stop = np.searchsorted(own[rows], single, "left"), np.searchsorted(own[rows], single, "right")
    G, g = a[rows], h[rows]
    problems = [(xn[i], G[s:e], g[s:e]) for i, s, e in zip(single, start, stop, strict=True)]
    x = np.empty((len(single), xn.shape[1]))
    feasible = np.zeros(len(single), dtype=bool)
    keys = [b""] * len(single) if memo is None else [
        _key(b"1", xn[i:i + 1], v[i:i + 1], A, b) for i, (_, A, b) in zip(single, problems, strict=True)]
    todo = []
    for r, key in enumerate(keys):
        if memo is not None and key in memo:
            x[r], feasible[r] = memo[key]
        else:
            todo.append(r)
    at = np.array(todo, dtype=np.intp)
    sols = _box_cuts_each([problems[r] for r in todo], params.limit)
    solved = np.array([sol is not None for sol in sols], dtype=bool)
    if solved.any():
        x[at[solved]] = saturate_rows(np.array([sol for sol in sols if sol is not None]), params.limit)
    if not solved.all():
        out = at[~solved]
        x[out] = evade([problems[r] for r in out], v[single[out]], params)
    feasible[at] = solved
    if memo is not None:
        for r in todo:
            memo[keys[r]] = (x[r].copy(), bool(feasible[r]))
    return x, feasible


def _box_cuts_each(problems: list[Problem], limit: float) -> list[np.ndarray | None]:
    """`_daqp_box_cuts` of each one-vehicle problem before its last scaling (the caller scales them
    together), bit for bit: the same arrays go to DAQP (`_solve_daqp`), and a round's norms and cuts
    are taken for all the problems at once."""
    out: list[np.ndarray | None] = [None] * len(problems)
    work, pending = list(problems), list(range(len(problems)))
    for _ in range(4):
        xs = _solve_daqp([work[i] for i in pending], limit)
        done = []
        for i, x in zip(pending, xs, strict=True):
            out[i] = x  # None: infeasible, with or without its cuts
            if x is not None:
                done.append((i, x))
        if not done:
            return out
        sol = np.array([x for _, x in done])
        norm = row_norms(sol)
        over = norm > limit * (1.0 + 1e-9)
        pending = []
        for (i, _), cut, row in zip(done, over, sol / norm[:, None], strict=True):
            if cut:
                work[i] = _with_cut(work[i], row, limit)
                pending.append(i)
        if not pending:
            return out
    for i in pending:  # still over after the cuts: scaled in, kept only if that meets every row
        _, A, b = work[i]
        x = saturate_rows(out[i][None], limit)[0]  # type: ignore[index]
        out[i] = x if np.all(A @ x <= b + FEAS_TOL) else None
    return out


def _solve_component(members: np.ndarray, xn: np.ndarray, v: np.ndarray, own: np.ndarray, oth: np.ndarray,
                     a: np.ndarray, h: np.ndarray, params: FilterParams,
                     memo: Memo | None = None) -> tuple[np.ndarray, bool, bool]:
    """One component's joint QP under its rows (one-vehicle rows, rows to outsiders, and every pair
    inside it): (x (len(members), k), feasible, big); a memo's answer where its arguments are the same."""
    V, k = xn.shape
    if len(members) > GROUP_MAX:
        return xn[members], False, True
    if len(members) == 1:  # the common one: no pair inside it, so its rows are its own as they are
        rows = np.flatnonzero((own == members[0]) & (oth < 0))
        G = a.take(rows, axis=0)
    else:
        pos = np.full(V, -1)
        pos[members] = np.arange(len(members))
        inside = oth >= 0
        rows = np.flatnonzero((pos[own] >= 0) & (~inside | (pos[np.where(inside, oth, 0)] >= 0)))
        G = np.zeros((len(rows), len(members) * k))
        cols = np.arange(k)
        r = np.arange(len(rows))[:, None]
        G[r, pos[own[rows]][:, None] * k + cols] = a[rows]
        pi = np.flatnonzero(inside[rows])
        G[pi[:, None], pos[oth[rows[pi]]][:, None] * k + cols] = -a[rows[pi]]
    g = h.take(rows)
    key = None if memo is None else _key(b"c", xn[members], v[members], G, g)
    if key is not None and memo is not None and key in memo:
        return memo[key]
    sol = _daqp_box_cuts(xn[members], G, g, params.limit)
    out = (sol, True, False) if sol is not None else (_evade_group(G, g, v[members], params), False, False)
    if key is not None and memo is not None:
        memo[key] = out
    return out
