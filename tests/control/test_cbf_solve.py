"""The safety filter's solving of its rows (`cbf_solve`, `cbf_qp`): the passes a round keeps for the
next, the one-vehicle components of a jam solved together, the components' labels. Each is a way of
doing the same arithmetic for less: every answer is checked bit for bit against the plain one."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

import swarm_mav.control.cbf_closed_form as cbf_closed_form
import swarm_mav.control.cbf_qp as cbf_qp
import swarm_mav.control.cbf_solve as cbf_solve
import swarm_mav.control.safety_filter as safety_filter
from swarm_mav.control.filter_stage import FilterState, filter_step
from swarm_mav.control.safety_filter import FilterParams, build_constraints
from swarm_mav.safety import saturate_norm

DT = 0.02


def _crowd(n: int, seed: int, mode: str = "velocity") -> tuple[np.ndarray, ...]:
    """A crowded fleet flying through its centre (pairs inside their barriers, some jammed)."""
    rng = np.random.default_rng(seed)
    p = np.column_stack([rng.uniform(-5, 5, size=(n, 2)), np.zeros(n)])
    v = -0.8 * p + rng.normal(size=(n, 3)) * [0.3, 0.3, 0.0]
    limit = 5.0 if mode == "velocity" else 4.0
    x_nom, _ = saturate_norm(-2.0 * p + rng.normal(size=(n, 3)) * [1.0, 1.0, 0.0], limit)
    return p, v, x_nom


def _same(a: cbf_solve.Pass, b: tuple[np.ndarray, np.ndarray, np.ndarray]) -> bool:
    return all(np.array_equal(u, w) for u, w in zip((a.x, a.changed, a.braked), b, strict=True))


@pytest.mark.parametrize("brake", [False, True])
def test_a_round_re_solves_only_the_vehicles_whose_rows_changed(monkeypatch, brake):
    """The nominal split's second round adds rows about the vehicles whose deviation bound grew:
    kept_pass re-solves those vehicles alone (the spy sees their rows only), and its answers are
    bit for bit a pass of every vehicle's rows from scratch (solve_pass)."""
    n = 120
    p, v, x_nom = _crowd(n, 3)
    prm = FilterParams("velocity", 1.0, 5.0, 2.0, dt_s=DT, split="nominal")
    every = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    dev = np.zeros(n)
    kw = dict(symmetric=True, bound=np.full(n, prm.limit), nominal=x_nom)
    first = build_constraints(p, v, every, np.arange(n), prm, deviation=dev, **kw)
    dev[:10] = 3.0  # ten vehicles' bounds grew
    second = build_constraints(p, v, every, np.arange(n), prm, deviation=dev, **kw)
    before = cbf_solve.kept_pass(x_nom, v, first, prm, brake=brake)
    seen = []
    solve_pass = cbf_solve.solve_pass

    def spy(xn, vel, cons, params, brk=True):
        seen.append(np.unique(cons.owner))
        return solve_pass(xn, vel, cons, params, brk)

    monkeypatch.setattr(cbf_solve, "solve_pass", spy)
    kept = cbf_solve.kept_pass(x_nom, v, second, prm, before, brake=brake)
    monkeypatch.setattr(cbf_solve, "solve_pass", solve_pass)
    assert _same(kept, solve_pass(x_nom, v, second, prm, brake))
    changed = np.flatnonzero(cbf_solve._rows_differ(first, second, n))
    assert len(seen) == 1 and np.isin(seen[0], changed).all()
    assert 0 < len(changed) < len(np.unique(second.owner)) // 2  # the others were kept
    assert kept.changed.sum() > 20 and before.changed.sum() > 10


def test_the_rounds_kept_passes_change_no_bit_of_a_flight(monkeypatch):
    """60 ticks of a crowded fleet through its centre under the nominal split (jams, several rounds a
    tick): every tick's result is bit for bit the one of a filter whose rounds each solve every
    vehicle afresh (kept_pass told of no earlier pass), and the kept passes did save QPs."""
    n = 60
    p, v, _ = _crowd(n, 11)
    prm = FilterParams("velocity", 1.0, 5.0, 2.0, dt_s=DT, split="nominal")
    solved = {"n": 0}
    solve_pass = cbf_solve.solve_pass

    def counted(xn, vel, cons, params, brake=True):
        solved["n"] += len(np.unique(cons.owner))
        return solve_pass(xn, vel, cons, params, brake)

    monkeypatch.setattr(cbf_solve, "solve_pass", counted)
    kept_pass = cbf_solve.kept_pass
    state = fresh_state = FilterState.start(n)
    kept, fresh, rounds = 0, 0, 0
    for k in range(60):
        x_nom, _ = saturate_norm(-1.5 * p, prm.limit)
        n0 = solved["n"]
        r, state = filter_step(state, k * DT, p, v, x_nom, prm)
        n1 = solved["n"]
        monkeypatch.setattr(cbf_solve, "kept_pass", lambda xn, vel, cons, params, before=None, brake=True:
                            kept_pass(xn, vel, cons, params, None, brake))
        f, fresh_state = filter_step(fresh_state, k * DT, p, v, x_nom, prm)
        monkeypatch.setattr(cbf_solve, "kept_pass", kept_pass)
        kept, fresh = kept + n1 - n0, fresh + solved["n"] - n1
        assert np.array_equal(r.command, f.command) and np.array_equal(r.kinds, f.kinds)
        assert np.array_equal(r.braked, f.braked) and np.array_equal(r.pairs, f.pairs)
        rounds += int(r.active.any())
        p, v = p + DT * r.command, r.command.copy()
    assert rounds > 30 and kept < fresh


def _jam_rows(seed: int, V: int, k: int = 3) -> tuple[np.ndarray, ...]:
    """A group's rows for solve_group: one-vehicle rows (some pressing from all sides: infeasible),
    rows to outsiders, and pairs inside the group."""
    rng = np.random.default_rng(seed)
    xn = rng.normal(size=(V, k)) * 3.0
    rows: list[tuple[int, int, np.ndarray, float]] = []  # (own, oth, a, h)
    for i in range(V):
        for _ in range(rng.integers(1, 6)):
            d = rng.normal(size=k)
            rows.append((i, -1, d / np.linalg.norm(d), rng.normal() - 0.5))
        if i % 7 == 3:  # pressed from both sides along one axis: no command meets both
            rows += [(i, -1, np.eye(k)[0], -0.5), (i, -1, -np.eye(k)[0], -0.5)]
    for _ in range(V // 3):
        i, j = rng.choice(V, 2, replace=False)
        d = rng.normal(size=k)
        rows.append((int(i), int(j), d / np.linalg.norm(d), rng.normal() + 1.0))
    rows.sort(key=lambda r: r[0])  # owner-sorted, stable
    own, oth = (np.array([r[c] for r in rows]) for c in (0, 1))
    return xn, rng.normal(size=(V, k)), own, oth, np.array([r[2] for r in rows]), np.array([r[3] for r in rows])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_vehicle_components_are_solved_together_bit_for_bit(monkeypatch, seed):
    """The jam's components of one vehicle (most of a jam) go through `_solve_singles` together, not
    `_solve_component` one at a time; each answer (solved, cut to the norm limit, or an evasive brake)
    is bit for bit `_solve_component`'s, and solve_group calls `_solve_component` for none of them."""
    V = 40
    xn, v, own, oth, a, h = _jam_rows(seed, V)
    prm = FilterParams("acceleration", 1.0, 4.0, 2.0, dt_s=DT)
    single = np.setdiff1d(np.arange(V), np.concatenate([own[oth >= 0], oth[oth >= 0]]))
    x, ok = cbf_qp._solve_singles(single, xn, v, own, oth, a, h, prm)
    for r, i in enumerate(single):
        xi, oki, big = cbf_qp._solve_component(np.array([i]), xn, v, own, oth, a, h, prm)
        assert np.array_equal(cbf_qp.saturate_rows(xi, prm.limit)[0], x[r]) and oki == ok[r] and not big
    assert ok.sum() >= 5 and (~ok).sum() >= 3  # both kinds
    assert (np.linalg.norm(xn[single], axis=1) > prm.limit).sum() >= 5  # and some that need the norm cut
    sizes = []
    component = cbf_qp._solve_component
    monkeypatch.setattr(cbf_qp, "_solve_component", lambda m, *args: sizes.append(len(m)) or component(m, *args))
    cbf_qp.solve_group(xn, v, own, oth, a, h, prm)
    assert sizes and min(sizes) >= 2


def test_the_components_labels_are_the_connected_parts():
    """`_components` (labels falling to the least end of their links) gives the partition of scipy's
    connected_components, on random sparse graphs, a chain (the longest way for a label to fall) and
    none."""
    rng = np.random.default_rng(7)
    graphs = [(rng.integers(0, 200, 120), rng.integers(0, 200, 120), 200) for _ in range(20)]
    graphs += [(np.arange(99)[::-1], np.arange(1, 100)[::-1], 100), (np.empty(0, int), np.empty(0, int), 5)]
    for i, j, V in graphs:
        label = cbf_qp._components(i, j, V)
        ref = connected_components(coo_matrix((np.ones(len(i)), (i, j)), shape=(V, V)), directed=False)[1]
        assert len(np.unique(label)) == len(np.unique(ref))
        assert all(len(np.unique(ref[label == c])) == 1 for c in np.unique(label))


def test_the_solver_modules_names_stay_where_the_filter_gives_them():
    """The rows' kinds and flags, and Constraints, are the filter's public names (filter_stage, the
    report and the tests read them from safety_filter) though they now live beside the solving."""
    for name in ("KIND_PAIR", "KIND_FENCE", "KIND_CEILING", "KIND_SPEED", "FLAG_BRAKED", "Constraints"):
        assert getattr(safety_filter, name) is getattr(cbf_solve, name) and name in safety_filter.__all__


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_a_vehicle_proved_to_have_no_command_has_an_infeasible_qp(solver):
    """`no_command`'s proofs (one row under -limit, or two rows whose sum no command within the limit
    meets): each such vehicle's QP is infeasible for the solver too, on problems at the proof's edge
    (pressed from both sides, a little askew, with a third row that does not matter)."""
    rng = np.random.default_rng(3)
    prm = FilterParams("acceleration", 1.0, 4.0, 2.0, dt_s=DT, solver=solver)
    n = 400
    xn = rng.normal(size=(n, 3)) * 3.0
    e = rng.normal(size=(n, 3))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    tilt = rng.normal(size=(n, 3)) * 0.2
    a2 = -e + tilt
    a2 /= np.linalg.norm(a2, axis=1, keepdims=True)
    third = rng.normal(size=(n, 3))
    a = np.stack([e, a2, third / np.linalg.norm(third, axis=1, keepdims=True)], axis=1).reshape(-1, 3)
    gap = np.linalg.norm(e + a2, axis=1) * prm.limit
    b1 = rng.uniform(-3, 1, size=n)
    b = np.column_stack([b1, -gap - b1 + rng.uniform(-0.05, 0.05, size=n), np.full(n, 5.0)]).ravel()
    b[::3][:10] = -prm.limit - 0.01  # ten with one row no command meets
    owner = np.repeat(np.arange(n), 3)
    todo = np.ones(n, dtype=bool)
    proved = cbf_closed_form.no_command(xn, owner, a, b, todo, prm.limit)
    sols = cbf_qp.solve_qps([(xn[i], a[owner == i], b[owner == i]) for i in range(n)], prm)
    assert proved[:10].all() and 100 < proved.sum() < n - 50  # both sides of the edge
    assert all(sols[i] is None for i in np.flatnonzero(proved))
    assert sum(s is None for s in sols) >= proved.sum()


def test_a_ring_pressed_from_both_sides_asks_the_solver_nothing(monkeypatch):
    """A whole-ring jam (every vehicle's neighbours closing on it from both sides, as the antipodal
    swap's ring meets at its centre): no split QP reaches the solver (each is proved to have no
    command), and the tick is bit for bit the one that asks the solver every QP."""
    n = 60
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([np.cos(th), np.sin(th), np.zeros(n)])
    p = 1.4 * n / (2 * np.pi) * ring
    tangent = np.column_stack([-np.sin(th), np.cos(th), np.zeros(n)])
    v = 2.0 * tangent * np.where(np.arange(n) % 2, 1.0, -1.0)[:, None]  # neighbours fly at each other
    x_nom = 3.0 * tangent * np.where(np.arange(n) % 2, 1.0, -1.0)[:, None]
    prm = FilterParams("acceleration", 1.0, 4.0, 2.0, dt_s=DT)
    asked = {"n": 0}
    solve_qps = cbf_solve.solve_qps

    def counted(problems, params):
        asked["n"] += len(problems)
        return solve_qps(problems, params)

    monkeypatch.setattr(cbf_solve, "solve_qps", counted)
    r = safety_filter.filter_fleet(p, v, x_nom, prm)
    proved = asked["n"]
    monkeypatch.setattr(cbf_solve, "no_command", lambda xn, *args, **kw: np.zeros(len(xn), dtype=bool))
    f = safety_filter.filter_fleet(p, v, x_nom, prm)
    assert r.braked.all() and proved == 0 and asked["n"] >= n
    assert np.array_equal(r.command, f.command) and np.array_equal(r.kinds, f.kinds)



def test_three_level_rows_are_not_tried_as_a_corner(monkeypatch):
    """In 3D a vehicle whose top rows are all level (a_z = 0: pairs at one altitude) has no point where
    three of them meet (their determinant is exactly 0), so few_active tries no triple for it; a vehicle
    with the ceiling among its rows still gets its triples. The answers found are the QP's (DAQP's)."""
    rng = np.random.default_rng(9)
    n = 50
    xn = rng.normal(size=(n, 3)) * 2.0
    a = rng.normal(size=(4 * n, 3))
    a[:, 2] = 0.0
    a[4 * (n - 1)] = [0.0, 0.0, -1.0]  # the last vehicle's first row: the ceiling
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    owner = np.repeat(np.arange(n), 4)
    b = np.einsum("ij,ij->i", a, xn[owner]) - rng.uniform(0.1, 1.0, size=4 * n)  # all four broken
    tried: list[np.ndarray] = []
    project3 = cbf_closed_form._project3

    def spy(x0, A, bb):
        tried.append(x0.copy())
        return project3(x0, A, bb)

    monkeypatch.setattr(cbf_closed_form, "_project3", spy)
    x, ok = cbf_closed_form.few_active(xn, owner, a, b, np.ones(n, dtype=bool), 10.0)
    assert tried and all((x0 == xn[n - 1]).all() for x0 in tried)  # only the ceiling's vehicle tries triples
    prm = FilterParams("acceleration", 1.0, 10.0, 2.0, dt_s=DT)
    found = np.flatnonzero(ok)
    sols = cbf_qp.solve_qps([(xn[i], a[owner == i], b[owner == i]) for i in found], prm)
    assert len(found) >= 10 and all(np.allclose(x[i], sol, atol=1e-9) for i, sol in zip(found, sols, strict=True))


def _one_at_a_time(xn, owner, a, b, limit, top=4):
    """few_active's answer the plain way: each vehicle alone, its rank combinations one by one in
    order (pairs, then triples in 3D), the first whose projection meets the KKT conditions."""
    from itertools import combinations

    N, k = xn.shape
    x, ok = xn.copy(), np.zeros(N, dtype=bool)
    for i in range(N):
        rows = np.flatnonzero(owner == i)
        if not len(rows):
            continue
        slack = a[rows] @ xn[i] - b[rows]
        ranked = rows[np.argsort(-slack, kind="stable")][:top]
        level = k == 3 and bool((a[ranked, 2] == 0.0).all())
        for m in (2, 3) if k == 3 else (2,):
            for combo in combinations(range(len(ranked)), m):
                if m == 3 and level:
                    continue
                S = ranked[list(combo)]
                project = cbf_closed_form._project2 if m == 2 else cbf_closed_form._project3
                cand, valid = project(xn[i][None], a[S][None], b[S][None])
                if valid[0] and cand[0] @ cand[0] <= limit * limit and not (a[rows] @ cand[0] - b[rows] > 1e-7).any():
                    x[i], ok[i] = cand[0], True
                    break
            if ok[i]:
                break
    return x, ok


@pytest.mark.parametrize("dim", [2, 3])
def test_few_active_is_each_vehicles_first_combination_that_holds(dim):
    """few_active tries every pair of ranks for all vehicles in one pass (then the triples) where it
    used to loop over the combinations: its answers are bit for bit those of each vehicle taking its
    combinations one at a time in rank order (the first that meets the KKT conditions), on fleets
    of 1-8 rows a vehicle, shuffled rows, level rows, most vehicles served."""
    rng = np.random.default_rng(20 + dim)
    served = 0
    for trial in range(12):
        n = int(rng.integers(5, 40))
        m = rng.integers(1, 9, size=n)
        owner = np.repeat(np.arange(n), m)
        a = rng.normal(size=(len(owner), dim))
        if trial % 3 == 0:
            a[: len(owner) // 2, -1] = 0.0
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        xn = rng.normal(size=(n, dim)) * 2.0
        b = np.einsum("ij,ij->i", a, xn[owner]) - rng.uniform(-1.0, 1.5, size=len(owner))
        if trial % 4 == 1:
            shuffle = rng.permutation(len(owner))
            owner, a, b = owner[shuffle], a[shuffle], b[shuffle]
        x, ok = cbf_closed_form.few_active(xn, owner, a, b, np.ones(n, dtype=bool), 6.0)
        x_ref, ok_ref = _one_at_a_time(xn, owner, a, b, 6.0)
        assert np.array_equal(ok, ok_ref) and np.array_equal(x, x_ref)
        served += int(ok.sum())
    assert served >= 40


def test_no_command_takes_the_ranking_of_more_vehicles():
    """solve_pass ranks the rows once (`rank_rows`, for the vehicles the closed forms try) and gives
    that ranking to no_command for the fewer vehicles left: the same proofs as ranking them anew."""
    rng = np.random.default_rng(4)
    n = 300
    m = rng.integers(1, 6, size=n)
    owner = np.repeat(np.arange(n), m)
    a = rng.normal(size=(len(owner), 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    xn = rng.normal(size=(n, 3)) * 3.0
    b = np.einsum("ij,ij->i", a, xn[owner]) - rng.uniform(0.0, 9.0, size=len(owner))
    more, fewer = rng.random(n) < 0.9, np.zeros(n, dtype=bool)
    fewer[::2] = True
    fewer &= more
    ranked = cbf_closed_form.rank_rows(xn, owner, a, b, more)
    proved = cbf_closed_form.no_command(xn, owner, a, b, fewer, 4.0, ranked=ranked)
    assert np.array_equal(proved, cbf_closed_form.no_command(xn, owner, a, b, fewer, 4.0))
    assert 20 < proved.sum() < fewer.sum() and not proved[~fewer].any()


def test_the_rounds_of_a_tick_share_one_set_of_fence_rows(monkeypatch):
    """The nominal split's rounds keep the limit as every vehicle's reach, so their geofence, ceiling
    and speed rows are alike: built once a tick (`_fence_rows`), and the constraints built from them
    are every bit those built anew."""
    p, v, x_nom = _crowd(60, 3)
    prm = FilterParams("velocity", 1.0, 5.0, 2.0, dt_s=DT, split="nominal", geofence_radius_m=6.0,
                       max_altitude_m=20.0)
    calls = {"fence": 0, "rounds": 0}
    fence_rows, solve_rows = safety_filter._fence_rows, safety_filter.solve_rows

    def fences(*args, **kw):
        calls["fence"] += 1
        return fence_rows(*args, **kw)

    def rounds(*args, **kw):
        calls["rounds"] += 1
        return solve_rows(*args, **kw)

    monkeypatch.setattr(safety_filter, "_fence_rows", fences)
    monkeypatch.setattr(safety_filter, "solve_rows", rounds)
    safety_filter.filter_fleet(p, v, x_nom, prm)
    assert calls["rounds"] >= 2 and calls["fence"] == 1
    idx, reach = np.arange(60), np.full(60, prm.limit)
    pairs = np.array([(i, j) for i in range(60) for j in range(i + 1, 60)])
    dev = np.linspace(0.0, 2.0 * prm.limit, 60)
    kw = dict(symmetric=True, bound=reach, nominal=x_nom, deviation=dev)
    shared = build_constraints(p, v, pairs, idx, prm, fences=fence_rows(p, v, idx, prm, reach), **kw)
    anew = build_constraints(p, v, pairs, idx, prm, **kw)
    assert all(np.array_equal(getattr(shared, f), getattr(anew, f)) for f in ("owner", "other", "kind", "a", "b"))
    assert (anew.kind == cbf_solve.KIND_FENCE).sum() > 5


def test_a_round_keeps_the_jams_answer_only_where_the_jam_is_as_it_was():
    """solve_rows keeps the last round's joint answer of the jam (`_solved_group`) where its arguments
    are the same, every bit, and solves it again where they are not (another round's rows for the
    jammed vehicles): both answers bit for bit those of solve_rows told of no earlier round."""
    n = 120
    p, v, x_nom = _crowd(n, 3)
    prm = FilterParams("velocity", 1.0, 5.0, 2.0, dt_s=DT, split="nominal")
    every = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    kw = dict(symmetric=True, bound=np.full(n, prm.limit), nominal=x_nom)
    first = build_constraints(p, v, every, np.arange(n), prm, deviation=np.zeros(n), **kw)
    *_, before = cbf_solve.solve_rows(x_nom, v, first, prm)
    assert before[2] is not None and len(before[2].args[0]) >= 2  # a jam
    same = cbf_solve.solve_rows(x_nom, v, first, prm, before)
    assert same[4][2] is before[2]
    dev = np.zeros(n)
    dev[np.unique(first.owner[first.b < 0])] = 2.0 * prm.limit  # the jammed vehicles' bounds among them
    second = build_constraints(p, v, every, np.arange(n), prm, deviation=dev, **kw)
    again = cbf_solve.solve_rows(x_nom, v, second, prm, before)
    assert again[4][2] is not before[2]
    for cons, got in ((first, same), (second, again)):
        fresh = cbf_solve.solve_rows(x_nom, v, cons, prm)
        assert all(np.array_equal(u, w) for u, w in zip(got[:4], fresh[:4], strict=True))
    assert not np.array_equal(same[0], again[0])


def test_a_round_that_leaves_the_jam_as_it_was_keeps_its_answer(monkeypatch):
    """A later round of a tick often leaves the jam (the vehicles whose split QPs are infeasible, and
    their rows) as it was: solve_rows then keeps the last round's joint answer (`_solved_group`)
    instead of solving it again. 60 ticks of a crowded fleet: bit for bit the filter that solves every
    round's jam afresh, and some rounds did keep it."""
    n = 60
    p, v, _ = _crowd(n, 11)
    prm = FilterParams("velocity", 1.0, 5.0, 2.0, dt_s=DT, split="nominal")
    solved_group, calls = cbf_solve._solved_group, {"asked": 0, "kept": 0}

    def counted(args, params, before):
        jam = solved_group(args, params, before)
        calls["asked"] += 1
        calls["kept"] += jam is before
        return jam

    state = fresh_state = FilterState.start(n)
    for k in range(60):
        x_nom, _ = saturate_norm(-1.5 * p, prm.limit)
        monkeypatch.setattr(cbf_solve, "_solved_group", counted)
        r, state = filter_step(state, k * DT, p, v, x_nom, prm)
        monkeypatch.setattr(cbf_solve, "_solved_group", lambda args, params, before: solved_group(args, params, None))
        f, fresh_state = filter_step(fresh_state, k * DT, p, v, x_nom, prm)
        assert np.array_equal(r.command, f.command) and np.array_equal(r.kinds, f.kinds)
        assert np.array_equal(r.braked, f.braked) and np.array_equal(r.pairs, f.pairs)
        p, v = p + DT * r.command, r.command.copy()
    assert calls["asked"] > 20 and 0 < calls["kept"] < calls["asked"]


@pytest.mark.parametrize("brake", [False, True])
def test_a_pass_of_a_few_vehicles_is_solved_as_a_fleet_of_their_own(monkeypatch, brake):
    """solve_pass of the rows of a few vehicles (a later round's, a jam's neighbours') solves them as a
    fleet of those vehicles alone (`_held_pass` sees their nominals only), and every bit of x, changed
    and braked is the pass over the whole fleet's arrays: answers, closed forms, QPs and brakes alike."""
    n = 120
    p, v, x_nom = _crowd(n, 5)
    prm = FilterParams("velocity", 1.0, 5.0, 2.0, dt_s=DT, split="nominal")
    every = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    cons = build_constraints(p, v, every, np.arange(n), prm, symmetric=True, bound=np.full(n, prm.limit),
                             nominal=x_nom, deviation=np.full(n, 2.0 * prm.limit))
    held_pass, sizes = cbf_solve._held_pass, []
    monkeypatch.setattr(cbf_solve, "_held_pass", lambda xn, *args: sizes.append(len(xn)) or held_pass(xn, *args))
    owners = np.unique(cons.owner)
    for few in (owners[::9], owners[3::4], owners[:1]):
        sub = cons.select(np.isin(cons.owner, few))
        got = cbf_solve.solve_pass(x_nom, v, sub, prm, brake)
        assert sizes[-1] == len(few) < n // 2
        whole = held_pass(x_nom, v, sub, prm, brake)
        assert all(np.array_equal(u, w) for u, w in zip(got, whole, strict=True))
    sub = cons.select(np.isin(cons.owner, owners[::9]))
    x, changed, braked = cbf_solve.solve_pass(x_nom, v, sub, prm, brake)
    assert changed.sum() >= 5 and braked.sum() >= 1  # some that the closed forms, the solver and the brake served
    assert not changed[~np.isin(np.arange(n), owners[::9])].any()


def _random_rows(rng: np.random.Generator, n: int, max_rows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n vehicles owning 1..max_rows-1 unit rows each: (owner, a, nominal positions xn), drawn in this order."""
    owner = np.repeat(np.arange(n), rng.integers(1, max_rows, size=n))
    a = rng.normal(size=(len(owner), 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return owner, a, rng.normal(size=(n, 3)) * 3.0


def test_rank_rows_with_the_passs_slack_ranks_as_it_does_alone():
    """solve_pass gives rank_rows the slack of every row it has computed: the same ranking, bit for bit."""
    rng = np.random.default_rng(6)
    n = 200
    owner, a, xn = _random_rows(rng, n, 7)
    b = rng.normal(size=len(owner)) * 2.0
    b[::17] = np.einsum("ij,ij->i", a[::17], xn[owner[::17]])  # ties at zero slack
    todo = rng.random(n) < 0.7
    slack = np.einsum("ij,ij->i", a, xn.take(owner, axis=0)) - b
    given = cbf_closed_form.rank_rows(xn, owner, a, b, todo, slack=slack)
    alone = cbf_closed_form.rank_rows(xn, owner, a, b, todo)
    assert all(np.array_equal(u, w) for u, w in zip(given, alone, strict=True))
    assert (given[1] >= 0).sum() > 300


@pytest.mark.parametrize("seed", [0, 1])
def test_a_jams_components_are_kept_only_where_every_bit_of_them_is_the_same(monkeypatch, seed):
    """solve_group with a memo (`cbf_qp.Memo`, the rounds' jams of a tick) keeps a component's answer
    where its nominals, velocities, rows and right-hand sides are the same, every bit, and solves it
    again where one is not: each answer bit for bit solve_group's without a memo."""
    V = 40
    xn, v, own, oth, a, h = _jam_rows(seed, V)
    prm = FilterParams("acceleration", 1.0, 4.0, 2.0, dt_s=DT)
    solved = {"singles": 0, "components": 0}
    each, one = cbf_qp._box_cuts_each, cbf_qp._daqp_box_cuts

    def singles(problems, limit):
        solved["singles"] += len(problems)
        return each(problems, limit)

    def component(*args):
        solved["components"] += 1
        return one(*args)

    monkeypatch.setattr(cbf_qp, "_box_cuts_each", singles)
    monkeypatch.setattr(cbf_qp, "_daqp_box_cuts", component)
    memo: cbf_qp.Memo = {}
    plain = cbf_qp.solve_group(xn, v, own, oth, a, h, prm)
    first = cbf_qp.solve_group(xn, v, own, oth, a, h, prm, memo=memo)
    assert all(np.array_equal(u, w) for u, w in zip(first, plain, strict=True))
    before = dict(solved)
    again = cbf_qp.solve_group(xn, v, own, oth, a, h, prm, memo=memo)
    assert all(np.array_equal(u, w) for u, w in zip(again, plain, strict=True))
    assert solved == before  # every component kept
    moved = h.copy()
    lone = np.flatnonzero(oth < 0)
    moved[lone[::5]] = np.nextafter(moved[lone[::5]], np.inf)  # one bit of a few vehicles' rows
    xv = xn.copy()
    xv[3] = np.nextafter(xv[3], -np.inf)  # and of one nominal
    for args in ((xn, v, own, oth, a, moved), (xv, v, own, oth, a, h)):
        got = cbf_qp.solve_group(*args, prm, memo=memo)
        fresh = cbf_qp.solve_group(*args, prm)
        assert all(np.array_equal(u, w) for u, w in zip(got, fresh, strict=True))
    assert solved["singles"] > before["singles"] and len(memo) > V // 2


@pytest.mark.parametrize("split", ["half", "nominal"])
def test_the_rows_reverse_from_the_build_is_the_one_looked_up(split):
    """build_constraints gives each pair row (i, j) the index of its row (j, i) from the order it sorts
    the rows in (`Constraints.rev`): the same as looking every pair up (`_reverse_rows`), fence rows
    their own; a selection keeps none (its indices would be stale)."""
    n = 90
    p, v, x_nom = _crowd(n, 8)
    prm = FilterParams("velocity", 1.0, 5.0, 2.0, dt_s=DT, split=split, geofence_radius_m=4.0)
    every = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    extra = dict(nominal=x_nom, deviation=np.full(n, 3.0)) if split == "nominal" else {}
    cons = build_constraints(p, v, every, np.arange(n), prm, symmetric=True, bound=np.full(n, prm.limit), **extra)
    rev = cons.rev()
    assert rev is not None and np.array_equal(rev, cbf_solve._reverse_rows(cons, n))
    pair = cons.kind == cbf_solve.KIND_PAIR
    assert pair.sum() > 50 and (~pair).sum() >= 1
    assert np.array_equal(cons.owner[rev[pair]], cons.other[pair])
    assert cons.select(cons.b < 1.0).rev() is None


def test_one_active_from_the_ranking_is_the_projection_on_each_vehicles_most_violated_row():
    """solve_pass ranks the rows of every vehicle that breaks one once, and takes the one-row closed form
    from rank 0 (`one_active`): the same candidates and verdicts, bit for bit, as `_one_active`'s own
    search of each vehicle's largest slack (the first such row on a tie)."""
    rng = np.random.default_rng(9)
    n = 300
    owner, a, xn = _random_rows(rng, n, 6)
    b = np.einsum("ij,ij->i", a, xn[owner]) - rng.normal(size=len(owner)) * 2.0
    b[1::9] = b[::9][:len(b[1::9])]  # some tied rows
    a[1::9] = a[::9][:len(a[1::9])]
    kind = np.full(len(owner), cbf_solve.KIND_FENCE, np.uint8)
    cons = cbf_solve.Constraints(owner, np.full(len(owner), -1), kind, a, b)
    slack = np.einsum("ij,ij->i", a, xn.take(owner, axis=0)) - b
    n_viol, cand, ok = cbf_solve._one_active(xn, cons, slack, 4.0)
    ranked = cbf_closed_form.rank_rows(xn, owner, a, b, n_viol > 0, slack=slack)
    got, ok_one = cbf_closed_form.one_active(xn, a, b, slack, ranked, 4.0)
    assert np.array_equal(ranked[0], np.flatnonzero(n_viol > 0))
    assert np.array_equal(got, cand[ranked[0]]) and np.array_equal(ok_one, ok[ranked[0]])
    assert 10 < ok_one.sum() < len(ok_one) - 10


@pytest.mark.parametrize("mode", ["velocity", "acceleration"])
def test_ranking_before_or_after_the_one_row_form_gives_the_same_bits(monkeypatch, mode):
    """solve_pass ranks every violating vehicle's rows first (velocity mode) or only those the one-row
    closed form leaves (acceleration mode, `_rank_first`): x, changed and braked alike, bit for bit,
    either way, with vehicles of each closed form, the solver's and braked ones."""
    n = 120
    p, v, x_nom = _crowd(n, 12, mode)
    prm = FilterParams(mode, 1.0, 5.0 if mode == "velocity" else 4.0, 2.0, dt_s=DT)
    every = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    cons = build_constraints(p, v, every, np.arange(n), prm, symmetric=True, bound=np.full(n, prm.limit))
    got = {}
    for first in (True, False):
        monkeypatch.setattr(cbf_solve, "_rank_first", lambda params, first=first: first)
        got[first] = cbf_solve.solve_pass(x_nom, v, cons, prm)
    assert all(np.array_equal(u, w) for u, w in zip(got[True], got[False], strict=True))
    assert got[True][1].sum() > 30 and got[True][2].sum() >= 1
