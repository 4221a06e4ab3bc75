"""The CBF safety filter: inactive when safe (bit for bit), closed form vs QP solvers, no
separation / fence / ceiling violation in closed loop, braking when infeasible, deadlocks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_mav.control.cbf_qp import solve_qps as _solve_qps
from swarm_mav.control.filter_stage import (
    FilterState,
    deadlock_update,
    filter_step,
    perturb_nominal,
)
from swarm_mav.control.safety_filter import (
    FLAG_BRAKED,
    KIND_CEILING,
    KIND_FENCE,
    KIND_PAIR,
    FilterParams,
    build_constraints,
    filter_fleet,
    filter_vehicle,
    neighbour_radius,
)
from swarm_mav.safety import saturate_norm

DT = 0.02


def _params(mode="acceleration", **kw):
    kw.setdefault("dt_s", DT)
    limit = 4.0 if mode == "acceleration" else 5.0
    return FilterParams(mode, kw.pop("min_separation_m", 1.0), kw.pop("limit", limit), kw.pop("alpha_mps2", 2.0), **kw)


def _count_calls(monkeypatch, module, name):
    """{"n": how many times module.name has been called since}, the function still doing its work."""
    calls, fn = {"n": 0}, getattr(module, name)

    def counted(*args):
        calls["n"] += 1
        return fn(*args)

    monkeypatch.setattr(module, name, counted)
    return calls


def _fly(p0, goal, params, seconds, deadlock=True):
    """Closed loop: a PD (acceleration) or P (velocity) nominal law to the goals, the filter, and
    an exact double-integrator (or kinematic) plant. Returns the per-tick history."""
    p, v = np.array(p0, float), np.zeros_like(np.asarray(p0, float))
    state = FilterState.start(len(p))
    out = {"min_sep": [], "norm": [], "braked": 0, "active": 0}
    for k in range(int(seconds / DT)):
        if params.mode == "acceleration":
            x_nom, _ = saturate_norm(1.0 * (goal - p) - 2.0 * v, params.limit)
        else:
            x_nom, _ = saturate_norm(1.0 * (goal - p), params.limit)
        if deadlock:
            r, state = filter_step(state, k * DT, p, v, x_nom, params)
        else:
            r = filter_fleet(p, v, x_nom, params)
        x = r.command
        out["norm"].append(np.linalg.norm(x, axis=1).max())
        out["braked"] += int(r.braked.sum())
        out["active"] += int(r.active.sum())
        if params.mode == "acceleration":
            p, v = p + DT * v + 0.5 * DT * DT * x, v + DT * x
        else:
            p, v = p + DT * x, x.copy()
        out["min_sep"].append(np.min(np.linalg.norm(p[:, None] - p[None], axis=2)
                                     + np.eye(len(p)) * 1e9))
    out["p"], out["v"] = p, v
    return out


def test_inactive_when_safe_returns_the_nominal_bit_for_bit():
    rng = np.random.default_rng(0)
    p = np.column_stack([np.arange(20) * 30.0, np.zeros(20), np.full(20, -5.0)])
    v = rng.normal(size=(20, 3)) * 0.5
    x_nom, _ = saturate_norm(rng.normal(size=(20, 3)) * 3, 4.0)
    r = filter_fleet(p, v, x_nom, _params(geofence_radius_m=1000.0, max_altitude_m=50.0))
    assert r.command.tobytes() == x_nom.tobytes()
    assert not r.active.any() and not r.braked.any() and r.n_active.sum() == 0
    assert np.isclose(r.min_separation_m, 30.0)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_one_active_constraint_solvers_match_the_closed_form(solver):
    rng = np.random.default_rng(2)
    for _ in range(20):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        xn = rng.normal(size=3)
        b = float(a @ xn) - 0.5  # violated by 0.5
        closed = xn - 0.5 * a
        if np.linalg.norm(closed) > 3.0:
            continue
        (x,) = _solve_qps([(xn, a[None], np.array([b]))], _params(limit=3.0, solver=solver))
        assert x is not None
        np.testing.assert_allclose(x, closed, atol=2e-6)


def test_daqp_and_osqp_agree_on_many_constraints():
    rng = np.random.default_rng(5)
    problems = []
    for _ in range(30):
        m = int(rng.integers(2, 7))
        A = rng.normal(size=(m, 3))
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        problems.append((rng.normal(size=3) * 3, A, rng.uniform(-0.3, 1.0, size=m)))
    got = {s: _solve_qps(problems, _params(limit=4.0, solver=s)) for s in ("daqp", "osqp")}
    for xd, xo, (_, A, b) in zip(got["daqp"], got["osqp"], problems, strict=True):
        assert (xd is None) == (xo is None)
        if xd is not None:
            np.testing.assert_allclose(xd, xo, atol=1e-5)
            assert np.all(A @ xd <= b + 1e-7) and np.linalg.norm(xd) <= 4.0 + 1e-9


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_head_on_keeps_separation_and_arrives(mode):
    p0 = np.array([[-10.0, 0.0], [10.0, 0.0]])
    prm = _params(mode)
    out = _fly(p0, p0[::-1].copy(), prm, 30.0)
    assert min(out["min_sep"]) >= prm.min_separation_m
    assert max(out["norm"]) <= prm.limit * (1 + 1e-12)
    assert np.abs(out["p"] - p0[::-1]).max() < 1e-3
    assert out["active"] > 0  # the filter did act: without it they would collide


def test_without_the_filter_head_on_collides():
    p0 = np.array([[-10.0, 0.0], [10.0, 0.0]])
    p, v = p0.copy(), np.zeros_like(p0)
    closest = np.inf
    for _ in range(int(20 / DT)):
        x, _ = saturate_norm(1.0 * (p0[::-1] - p) - 2.0 * v, 4.0)
        p, v = p + DT * v + 0.5 * DT * DT * x, v + DT * x
        closest = min(closest, np.linalg.norm(p[0] - p[1]))
    assert closest < 0.1


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_antipodal_24_swap_is_safe_and_the_deadlock_rule_resolves_it(mode):
    ang = 2 * np.pi * np.arange(24) / 24
    p0 = 10.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    prm = _params(mode, max_speed_mps=3.0)
    out = _fly(p0, -p0, prm, 60.0)
    assert min(out["min_sep"]) >= prm.min_separation_m
    assert max(out["norm"]) <= prm.limit * (1 + 1e-12)
    assert np.abs(out["p"] + p0).max() < 1e-2
    if mode == "velocity":
        return
    jam = _fly(p0, -p0, prm, 60.0, deadlock=False)  # exactly symmetric: without the rule, stuck
    assert min(jam["min_sep"]) >= prm.min_separation_m
    assert np.abs(jam["p"] + p0).max() > 1.0


def test_geofence_and_ceiling_hold_a_vehicle_flying_out():
    prm = _params(geofence_radius_m=20.0, max_altitude_m=10.0)
    p, v = np.array([[0.0, 0.0, -5.0]]), np.array([[4.0, 3.0, -3.0]])
    worst_r, worst_alt, kinds = 0.0, 0.0, 0
    for _ in range(int(15 / DT)):
        x_nom, _ = saturate_norm(np.array([[3.0, 2.0, -2.0]]), prm.limit)  # pushing out and up
        r = filter_fleet(p, v, x_nom, prm)
        kinds |= int(r.kinds[0])
        x = r.command
        assert np.linalg.norm(x) <= prm.limit * (1 + 1e-12) and not r.braked.any()
        p, v = p + DT * v + 0.5 * DT * DT * x, v + DT * x
        worst_r, worst_alt = max(worst_r, np.hypot(p[0, 0], p[0, 1])), max(worst_alt, -p[0, 2])
    assert worst_r <= 20.0 and worst_alt <= 10.0
    assert kinds & KIND_FENCE and kinds & KIND_CEILING


def test_infeasible_squeeze_brakes_and_reports():
    # a vehicle between two neighbours that close on it from both sides inside the barrier
    p = np.array([[0.0, 0.0], [1.05, 0.3], [-1.05, 0.3]])
    v = np.array([[0.5, 0.0], [-1.0, 0.0], [1.0, 0.0]])
    prm = _params()
    r = filter_fleet(p, v, np.zeros((3, 2)), prm)
    assert r.braked[0] and r.kinds[0] & FLAG_BRAKED
    assert np.all(np.linalg.norm(r.command, axis=1) <= prm.limit * (1 + 1e-12))
    # the brake is the command within the limit that breaks vehicle 0's rows least
    cons = build_constraints(p, v, np.array([[0, 1], [0, 2]]), np.empty(0, int), prm)

    def breach(x):
        return float((np.maximum(cons.a @ x - cons.b, 0.0) ** 2).sum())

    g = np.linspace(-prm.limit, prm.limit, 81)
    grid = [np.array([a, b]) for a in g for b in g if np.hypot(a, b) <= prm.limit]
    # near the least breach any admissible command can reach (the brake also leans against the
    # vehicle's own velocity, weight brake_weight), and far better than doing nothing
    best = min(breach(x) for x in grid)
    assert breach(r.command[0]) <= 1.01 * best < 0.99 * breach(np.zeros(2))
    assert np.linalg.norm(r.command[0]) > 0.99 * prm.limit and r.command[0][1] < 0  # away, at the limit


def test_filter_vehicle_is_the_fleet_row():
    rng = np.random.default_rng(7)
    p = rng.uniform(-4, 4, size=(12, 3))
    v = rng.normal(size=(12, 3))
    x_nom, _ = saturate_norm(rng.normal(size=(12, 3)) * 4, 4.0)
    prm = _params(geofence_radius_m=6.0, max_altitude_m=3.0)
    fleet = filter_fleet(p, v, x_nom, prm)
    for i in range(12):
        others = np.delete(np.arange(12), i)
        one = filter_vehicle(p[i], v[i], x_nom[i], p[others], v[others], prm)
        np.testing.assert_allclose(one.command[0], fleet.command[i], atol=1e-9)
        assert one.braked[0] == fleet.braked[i] and one.kinds[0] == fleet.kinds[i]
        assert set(map(tuple, others[one.pairs[:, 1]].reshape(-1, 1).tolist())) == \
            {(j,) for o, j in fleet.pairs.tolist() if o == i}


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_pairs_beyond_the_neighbour_radius_never_bind(mode):
    prm = _params(mode)
    rng = np.random.default_rng(11)
    speed = 3.0
    radius = neighbour_radius(prm, speed)
    for _ in range(200):
        d = rng.uniform(radius, radius * 1.5)
        u = rng.normal(size=2)
        dp = d * u / np.linalg.norm(u)
        vel = rng.normal(size=(2, 2))
        vel *= speed / np.maximum(np.linalg.norm(vel, axis=1, keepdims=True), speed)
        cons = build_constraints(np.array([dp, [0.0, 0.0]]), vel, np.array([[0, 1]]), np.empty(0, int), prm)
        x = rng.normal(size=2)
        x *= prm.limit / np.linalg.norm(x)  # the worst admissible command
        assert cons.a[0] @ x <= cons.b[0]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 30), seed=st.integers(0, 2**31 - 1),
       mode=st.sampled_from(["acceleration", "velocity"]), split=st.sampled_from(["half", "nominal"]))
def test_random_starts_and_goals_never_violate(n, seed, mode, split):
    rng = np.random.default_rng(seed)
    prm = _params(mode, geofence_radius_m=40.0, max_speed_mps=3.0, split=split)

    def spread(k):  # points at least 1.2 m apart in a 30 m disc
        pts = []
        while len(pts) < k:
            c = rng.uniform(-20, 20, size=2)
            if np.hypot(*c) < 30 and all(np.linalg.norm(c - q) >= 1.2 for q in pts):
                pts.append(c)
        return np.array(pts)

    p0, goal = spread(n), spread(n)
    out = _fly(p0, goal, prm, 5.0)
    assert min(out["min_sep"]) >= prm.min_separation_m
    assert max(out["norm"]) <= prm.limit * (1 + 1e-12)
    assert np.hypot(out["p"][:, 0], out["p"][:, 1]).max() <= 40.0


def test_deadlock_clock_and_perturbation_rule():
    prm = _params()
    stuck = np.zeros(3)
    active = np.array([True, True, False])
    v = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    for _ in range(int(prm.deadlock_s / DT) + 1):
        stuck = deadlock_update(stuck, active, v, DT, prm)
    assert stuck[0] >= prm.deadlock_s and stuck[1] == 0 and stuck[2] == 0
    x = perturb_nominal(np.array([[2.0, 0.0], [2.0, 0.0], [2.0, 0.0]]), stuck, prm)
    np.testing.assert_allclose(x[0], [0.0, 2.0], atol=1e-12)  # north turned to east: right, NED
    np.testing.assert_array_equal(x[1:], [[2.0, 0.0], [2.0, 0.0]])
    for _ in range(int(prm.deadlock_s / DT) + 1):  # held for deadlock_s whatever happens, then reset
        stuck = deadlock_update(stuck, np.zeros(3, bool), v, DT, prm)
    assert stuck[0] < prm.deadlock_s


def test_kinds_name_the_binding_pair():
    p = np.array([[0.0, 0.0], [3.0, 0.0]])
    v = np.array([[3.0, 0.0], [-3.0, 0.0]])
    r = filter_fleet(p, v, np.array([[4.0, 0.0], [-4.0, 0.0]]), _params())
    assert r.active.all() and (r.kinds & KIND_PAIR).all()
    assert sorted(map(tuple, r.pairs.tolist())) == [(0, 1), (1, 0)]


def _whole_pair_excess(p, v, x, prm):
    """max over pairs of a_ij . x_i + a_ji . x_j - (b_ij + b_ji): the whole pair constraint (both
    halves summed), recomputed from build_constraints; > 0 means the pair's barrier is broken."""
    n = len(p)
    pairs = np.array([(i, j) for i in range(n) for j in range(n) if i != j])
    cons = build_constraints(p, v, pairs, np.empty(0, int), prm)
    row = {(int(o), int(t)): r for r, (o, t) in enumerate(zip(cons.owner, cons.other))}
    return max(cons.a[row[i, j]] @ x[i] + cons.a[row[j, i]] @ x[j] - cons.b[row[i, j]] - cons.b[row[j, i]]
               for i in range(n) for j in range(i + 1, n))


def test_a_jammed_vehicle_leaves_the_rest_to_its_neighbours():
    """Vehicle 0 is pressed from both sides: its own split QP is infeasible, so it cannot meet its
    halves. Split alone, its neighbours keep to their halves and the whole pair constraints break
    (the grid-swap defect); the fleet filter has them take the rest, and every pair holds."""
    prm = _params()
    p = np.array([[0.0, 0.0], [-2.2, 0.05], [2.2, -0.05]])
    v = np.array([[0.0, 0.0], [2.0, 0.0], [-2.0, 0.0]])
    x_nom = np.array([[0.0, 0.0], [4.0, 0.0], [-4.0, 0.0]])  # both pushing in at the limit
    split = np.array([filter_vehicle(p[i], v[i], x_nom[i], np.delete(p, i, 0), np.delete(v, i, 0), prm).command[0]
                      for i in range(3)])
    assert _whole_pair_excess(p, v, split, prm) > 0.5
    r = filter_fleet(p, v, x_nom, prm)
    assert r.braked[0]  # its own QP is infeasible, reported
    assert _whole_pair_excess(p, v, r.command, prm) <= 1e-9
    assert np.all(np.linalg.norm(r.command, axis=1) <= prm.limit * (1 + 1e-12))


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_right_hand_rule_passes_a_symmetric_head_on_on_the_right(mode):
    """Exactly head-on, no deadlock rule (deadlock_s huge): without the right-hand rule the pair
    stops face to face; with it each veers to its right (east for the one flying north) and both
    arrive."""
    p0 = np.array([[-10.0, 0.0], [10.0, 0.0]])
    stuck = _fly(p0, p0[::-1].copy(), _params(mode, deadlock_s=1e9, right_hand_deg=0.0), 30.0)
    assert np.abs(stuck["p"] - p0[::-1]).max() > 5.0
    prm = _params(mode, deadlock_s=1e9, right_hand_deg=30.0)
    p, v, state, east = p0.copy(), np.zeros_like(p0), FilterState.start(2), []
    for k in range(int(30.0 / DT)):
        gain = 1.0 * (p0[::-1] - p) - (2.0 * v if mode == "acceleration" else 0.0)
        r, state = filter_step(state, k * DT, p, v, saturate_norm(gain, prm.limit)[0], prm)
        x = r.command
        p, v = (p + DT * v + 0.5 * DT * DT * x, v + DT * x) if mode == "acceleration" else (p + DT * x, x.copy())
        assert np.linalg.norm(p[0] - p[1]) >= prm.min_separation_m
        east.append(p[:, 1].copy())
    east = np.array(east)
    assert east[:, 0].max() > 0.5 and east[:, 1].min() < -0.5  # north-bound passes east, south-bound west
    assert east[:, 0].min() > -1e-9 and east[:, 1].max() < 1e-9
    assert np.abs(p - p0[::-1]).max() < 1e-3


@pytest.mark.parametrize("value, ok", [(0.0, True), (45.0, True), (90.0, False), (-5.0, False)])
def test_right_hand_deg_is_read_and_checked(value, ok):
    from swarm_mav.errors import MissionError
    from swarm_mav.mission import parse_mission_text

    text = ("version: 1\nname: rh\nduration_s: 5\nvehicles: {count: 2, initial_positions: [[0, 0], [5, 0]]}\n"
            "graph: {topology: complete}\nformation: {type: constant, offsets: [[0, 0], [5, 0]]}\n"
            "controller: {k: 1.0, gamma: 2.0, c: 0.5}\n"
            f"safety: {{min_separation_m: 1.0, cbf: {{right_hand_deg: {value}}}}}\n")
    if ok:
        assert parse_mission_text(text, path="m.yaml").safety.filter.right_hand_deg == value
        return
    with pytest.raises(MissionError, match=r"m\.yaml: safety\.cbf\.right_hand_deg: "):
        parse_mission_text(text, path="m.yaml")


@pytest.mark.parametrize("dim", [2, 3])
def test_closed_forms_are_the_solvers_answers(dim):
    """Random vehicle QPs of 2-6 rows: where the vectorised closed form (two or three binding rows)
    answers, it is DAQP's answer; it answers most of those DAQP finds with 2-3 binding rows; and
    the fleet filter gives the same commands with and without it."""
    from swarm_mav.control.cbf_closed_form import few_active

    rng = np.random.default_rng(3 + dim)
    n_veh = 400
    m = rng.integers(2, 7, size=n_veh)
    owner = np.repeat(np.arange(n_veh), m)
    a = rng.normal(size=(len(owner), dim))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    xn = rng.normal(size=(n_veh, dim)) * 2.0
    b = np.einsum("ij,ij->i", a, xn[owner]) - rng.uniform(-1.0, 1.5, size=len(owner))
    prm = _params(limit=6.0)
    x, ok = few_active(xn, owner, a, b, np.ones(n_veh, bool), prm.limit)
    ref = _solve_qps([(xn[i], a[owner == i], b[owner == i]) for i in range(n_veh)], prm)
    tight = np.array([r is not None and 2 <= int((a[owner == i] @ r - b[owner == i] > -1e-9).sum()) <= min(dim, 3)
                      for i, r in enumerate(ref)])
    assert ok.sum() >= 0.85 * tight.sum() and tight.sum() >= 50  # a binding row outside the top 4: the solver
    for i in np.flatnonzero(ok):
        np.testing.assert_allclose(x[i], ref[i], atol=1e-7)
    p = rng.uniform(-12, 12, size=(60, dim))
    v = rng.normal(size=(60, dim)) * 1.5
    x_nom, _ = saturate_norm(rng.normal(size=(60, dim)) * 3, 4.0)
    with_cf, without = filter_fleet(p, v, x_nom, _params()), filter_fleet(p, v, x_nom, _params(closed_form=False))
    np.testing.assert_allclose(with_cf.command, without.command, atol=1e-7)
    assert (with_cf.braked == without.braked).all() and with_cf.active.sum() > 10


@pytest.mark.parametrize("mode,scale", [("acceleration", 3.0), ("velocity", 3.0), ("velocity", 0.3)])
def test_the_fleet_filter_equals_every_pair_unpruned(mode, scale):
    """filter_fleet's k-d tree, its one-row-per-pair rows and its dropping of rows that cannot bind
    (velocity mode: for most vehicles, those no command as long as the nominal can break) change
    nothing: the same commands as every directed pair of the fleet, each row computed on its own,
    none dropped. Nominals of every length (scale: short ones), some vehicles inside a barrier,
    some jammed."""
    from swarm_mav.control.cbf_solve import solve_rows as _solve

    rng = np.random.default_rng(11)
    p = rng.uniform(-15, 15, size=(80, 3))
    p[:6] = [[0, 0, 0], [1.3, 0, 0], [-1.3, 0, 0], [0, 1.3, 0], [0, -1.3, 0], [0, 0, 1.1]]  # a jam
    v = rng.normal(size=(80, 3)) * 2.0
    x_nom, _ = saturate_norm(rng.normal(size=(80, 3)) * scale * rng.uniform(0, 2, size=(80, 1)), 4.0)
    x_nom[:6] = -p[:6]  # the jam presses in
    prm = _params(mode, geofence_radius_m=20.0, max_altitude_m=12.0)
    fleet = filter_fleet(p, v, x_nom, prm)
    every = np.array([(i, j) for i in range(80) for j in range(80) if i != j])
    x, changed, braked, *_ = _solve(x_nom, v, build_constraints(p, v, every, np.arange(80), prm), prm)
    np.testing.assert_allclose(fleet.command, x, atol=1e-9)
    assert (fleet.braked == braked).all() and (fleet.active == changed).all() and changed.sum() > 10
    assert braked.any()


def test_the_velocity_neighbour_radius_is_tight():
    """Velocity mode: beyond neighbour_radius no command within the reach breaks a pair's row, and
    just inside it the worst one does (the radius is the row's own, not a loose bound: it was twice
    too large before)."""
    prm = _params("velocity")
    for speed, reach in [(0.0, prm.limit), (3.0, prm.limit), (3.0, 1.0)]:
        radius = neighbour_radius(prm, speed, reach)
        for d, breaks in [(radius * 1.001, False), (radius * 0.99, True)]:
            p = np.array([[d, 0.0], [0.0, 0.0]])
            vel = np.array([[-speed, 0.0], [speed, 0.0]])  # closing at twice the speed
            cons = build_constraints(p, vel, np.array([[0, 1]]), np.empty(0, int), prm)
            worst = -reach * p[0] / d  # straight at the other vehicle
            assert (cons.a[0] @ worst > cons.b[0]) == breaks


# ------------------------------------------------------------------ the nominal split


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_the_nominal_split_does_not_hold_vehicles_flying_together(mode):
    """A line of vehicles 1.26 m apart (inside 1.2 m of separation and margin by 6 cm) flying along
    itself with one nominal: the half split holds every vehicle with a neighbour ahead (its half
    ignores that the neighbour moves away as fast), the nominal split none (the whole pair constraint
    holds at the nominals), and gives the nominals back bit for bit."""
    p = np.column_stack([np.arange(6) * 1.26, np.zeros(6)])
    v = np.tile([2.0, 0.0], (6, 1))
    x_nom = np.tile([3.0, 0.0], (6, 1)) if mode == "acceleration" else v.copy()
    half = filter_fleet(p, v, x_nom, _params(mode))
    assert half.active[:-1].all() and not half.active[-1]
    nominal = filter_fleet(p, v, x_nom, _params(mode, split="nominal"))
    assert not nominal.active.any()
    assert nominal.command.tobytes() == x_nom.tobytes()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 40), seed=st.integers(0, 2**31 - 1), mode=st.sampled_from(["acceleration", "velocity"]))
def test_the_nominal_split_meets_every_whole_pair_constraint(n, seed, mode):
    """Both vehicles' shares of a pair's constraint sum to the whole one: wherever neither vehicle is
    braked, a_ij . x_i + a_ji . x_j <= b_ij + b_ji for every pair (recomputed from the half split's
    rows, all pairs). Crowded random fleets, nominals pointing anywhere."""
    rng = np.random.default_rng(seed)
    prm = _params(mode, split="nominal")
    p = rng.uniform(-3, 3, size=(n, 2)) * np.sqrt(n)
    v = rng.normal(size=(n, 2)) * 1.5
    x_nom, _ = saturate_norm(rng.normal(size=(n, 2)) * 3.0, prm.limit)
    r = filter_fleet(p, v, x_nom, prm)
    assert np.all(np.linalg.norm(r.command, axis=1) <= prm.limit * (1 + 1e-12))
    ok = ~r.braked
    if ok.sum() >= 2:
        sub = np.flatnonzero(ok)
        pairs = np.array([(i, j) for i in sub for j in range(n) if i != j])
        cons = build_constraints(p, v, pairs, np.empty(0, int), prm)  # half rows: b_ij = b_ji, whole = 2 b
        row = {(int(o), int(t)): k for k, (o, t) in enumerate(zip(cons.owner, cons.other))}
        for i in sub:
            for j in sub[sub > i]:
                whole = cons.a[row[i, j]] @ (r.command[i] - r.command[j]) - 2.0 * cons.b[row[i, j]]
                assert whole <= 1e-7


@pytest.mark.parametrize("mode,scale,seed", [("acceleration", 3.0, 11), ("velocity", 3.0, 11), ("velocity", 0.3, 11),
                                             ("acceleration", 1.0, 7)])
def test_the_nominal_split_equals_every_pair_unpruned(mode, scale, seed):
    """The nominal split's pruning (rows no command within the limit, or within the vehicle's
    deviation bound, can break; the bound grown and the fleet solved again wherever a command
    deviated more) changes nothing: the same commands as every directed pair, none dropped."""
    from swarm_mav.control.cbf_solve import solve_rows as _solve

    rng = np.random.default_rng(seed)
    p = rng.uniform(-15, 15, size=(80, 3))
    p[:6] = [[0, 0, 0], [1.3, 0, 0], [-1.3, 0, 0], [0, 1.3, 0], [0, -1.3, 0], [0, 0, 1.1]]  # a jam
    v = rng.normal(size=(80, 3)) * 2.0
    x_nom, _ = saturate_norm(rng.normal(size=(80, 3)) * scale * rng.uniform(0, 2, size=(80, 1)), 4.0)
    x_nom[:6] = -p[:6]
    prm = _params(mode, geofence_radius_m=20.0, max_altitude_m=12.0, split="nominal")
    fleet = filter_fleet(p, v, x_nom, prm)
    every = np.array([(i, j) for i in range(80) for j in range(80) if i != j])
    x, changed, braked, *_ = _solve(x_nom, v, build_constraints(p, v, every, np.arange(80), prm, nominal=x_nom), prm)
    np.testing.assert_allclose(fleet.command, x, atol=1e-9)
    assert (fleet.braked == braked).all() and (fleet.active == changed).all() and changed.sum() > 10
    assert braked.any()


def test_the_nominal_split_solves_a_jam_with_whole_pair_constraints():
    """The squeeze of `test_a_jammed_vehicle_leaves_the_rest_to_its_neighbours` under the nominal
    split: vehicle 0 is still jammed (reported), and every whole pair constraint holds."""
    prm = _params(split="nominal")
    p = np.array([[0.0, 0.0], [-2.2, 0.05], [2.2, -0.05]])
    v = np.array([[0.0, 0.0], [2.0, 0.0], [-2.0, 0.0]])
    x_nom = np.array([[0.0, 0.0], [4.0, 0.0], [-4.0, 0.0]])
    r = filter_fleet(p, v, x_nom, prm)
    assert r.braked[0]
    assert _whole_pair_excess(p, v, r.command, prm) <= 1e-9


@pytest.mark.parametrize("value, ok", [("auto", True), ("nominal", True), ("half", True), ("both", False)])
def test_split_is_read_and_checked(value, ok):
    from swarm_mav.errors import MissionError
    from swarm_mav.mission import parse_mission_text

    text = ("version: 1\nname: sp\nduration_s: 5\nvehicles: {count: 2, initial_positions: [[0, 0], [5, 0]]}\n"
            "graph: {topology: complete}\nformation: {type: constant, offsets: [[0, 0], [5, 0]]}\n"
            "controller: {k: 1.0, gamma: 2.0, c: 0.5}\n"
            f"safety: {{min_separation_m: 1.0, cbf: {{split: {value}}}}}\n")
    if ok:
        assert parse_mission_text(text, path="m.yaml").safety.filter.split == value
        return
    with pytest.raises(MissionError, match=r"m\.yaml: safety\.cbf\.split: "):
        parse_mission_text(text, path="m.yaml")


@pytest.mark.parametrize("mode, split, expected", [
    ("velocity", None, "nominal"), ("acceleration", None, "half"), ("acceleration", "nominal", "nominal"),
    ("velocity", "half", "half")])
def test_the_missions_split_reaches_the_filter(mode, split, expected):
    from swarm_mav.mission import parse_mission_text
    from swarm_mav.scenario import build_scenario

    cbf = "" if split is None else f", cbf: {{split: {split}}}"
    text = ("version: 1\nname: sp\nduration_s: 5\nvehicles: {count: 2, initial_positions: [[0, 0], [5, 0]]}\n"
            "graph: {topology: complete}\nformation: {type: constant, offsets: [[0, 0], [5, 0]]}\n"
            "controller: {k: 1.0, gamma: 2.0, c: 0.5}\n"
            f"setpoint: {{mode: {mode}}}\nsafety: {{min_separation_m: 1.0{cbf}}}\n")
    prm = build_scenario(parse_mission_text(text, path="m.yaml"), check=False).filter_params()
    assert prm is not None and prm.split == expected


def test_the_deviation_kept_between_ticks_changes_nothing(monkeypatch):
    """The nominal split's deviation bounds carried from tick to tick (FilterState.deviation, a first
    guess that saves solving rounds) give every tick the answer of a filter started from scratch:
    60 ticks of a crowded fleet closing on itself, compared tick by tick; and the guess is used
    (fewer rounds in all)."""
    import swarm_mav.control.safety_filter as sf

    rounds = _count_calls(monkeypatch, sf, "solve_rows")
    rng = np.random.default_rng(5)
    prm = _params("velocity", split="nominal", right_hand_deg=0.0, deadlock_s=1e9)
    p = rng.uniform(-6, 6, size=(40, 2))
    v = np.zeros_like(p)
    goal = -p
    state, kept, scratch = FilterState.start(40), 0, 0
    for k in range(60):
        x_nom, _ = saturate_norm(1.0 * (goal - p), prm.limit)
        n0 = rounds["n"]
        r, state = filter_step(state, k * DT, p, v, x_nom, prm)
        n1 = rounds["n"]
        fresh = filter_fleet(p, v, x_nom, prm)
        kept, scratch = kept + n1 - n0, scratch + rounds["n"] - n1
        np.testing.assert_allclose(r.command, fresh.command, atol=1e-9)
        assert (r.braked == fresh.braked).all() and (r.active == fresh.active).all()
        p, v = p + DT * r.command, r.command.copy()
    assert kept < scratch


@pytest.mark.parametrize("kind", ["expanding", "contracting", "random"])
def test_the_closing_spread_bounds_every_pairs_closing_speed(kind):
    """closing_spread's terms bound how fast any pair closes under a field: -(dp . df) / |dp| <=
    e_i + e_j for every pair, whether the field opens (then from a linear fit's residuals, far
    tighter than the distance from the mean) or not (the distance from the mean)."""
    from swarm_mav.control.cbf_neighbours import closing_spread

    rng = np.random.default_rng({"expanding": 1, "contracting": 2, "random": 3}[kind])
    p = rng.uniform(-100, 100, size=(300, 3))
    rot = np.array([[0.0, -0.02, 0.0], [0.02, 0.0, 0.0], [0.0, 0.0, 0.0]])
    fields = {"expanding": 0.05 * np.eye(3) + rot, "contracting": -0.05 * np.eye(3) + rot}
    G = fields[kind] if kind in fields else rng.normal(size=(3, 3))
    f = p @ G + rng.normal(size=(300, 3)) * 0.3 + [1.5, 1.5, 0.0]
    e = closing_spread(p, f)
    i, j = np.triu_indices(300, 1)
    dp, df = p[i] - p[j], f[i] - f[j]
    closing = -np.einsum("ij,ij->i", dp, df) / np.linalg.norm(dp, axis=1)
    assert (closing <= e[i] + e[j] + 1e-9).all()
    mean_spread = np.linalg.norm(f - f.mean(axis=0), axis=1)
    if kind == "expanding":
        assert e.max() < 0.2 * mean_spread.max()
    else:
        np.testing.assert_allclose(e, mean_spread)


def test_an_opening_fleet_equals_every_pair_unpruned():
    """A fleet opening outwards at up to 9 m/s (the radius comes from the fit's residuals, not from
    twice the top speed) with a few pairs in conflict: the same commands as every directed pair."""
    from swarm_mav.control.cbf_solve import solve_rows as _solve

    rng = np.random.default_rng(4)
    p = np.column_stack([rng.uniform(-30, 30, size=(120, 2)), np.zeros(120)])
    p[:4, :2] = [[0, 0], [1.25, 0], [0, 1.3], [20, 20]]
    v = 0.3 * p + rng.normal(size=(120, 3)) * [0.2, 0.2, 0.0]
    x_nom, _ = saturate_norm(v + rng.normal(size=(120, 3)) * [0.5, 0.5, 0.0], 10.0)
    x_nom[1] = [-3.0, 0.0, 0.0]  # flies at vehicle 0
    for split in ("half", "nominal"):
        prm = _params("velocity", limit=10.0, split=split)
        fleet = filter_fleet(p, v, x_nom, prm)
        every = np.array([(i, j) for i in range(120) for j in range(120) if i != j])
        cons = build_constraints(p, v, every, np.arange(120), prm, nominal=x_nom if split == "nominal" else None)
        x, changed, braked, *_ = _solve(x_nom, v, cons, prm)
        np.testing.assert_allclose(fleet.command, x, atol=1e-9)
        assert (fleet.active == changed).all() and changed.any()


@pytest.mark.parametrize("kind", ["contracting", "ring", "random"])
def test_the_contracting_radius_leaves_out_no_row_that_can_bind(kind):
    """Acceleration mode's fit of the velocities (`_speed_terms`): every pair at least the radius of its
    two speed terms apart has rows with b >= the limit (no admissible command breaks them), in fields
    that contract (where the pair's closing speed grows with its distance); and the radius is far
    under the one from the distance to the mean speed (these fields are near linear)."""
    from swarm_mav.control.cbf_neighbours import _mean_spread, _speed_terms, pair_radius

    rng = np.random.default_rng({"contracting": 7, "ring": 8, "random": 9}[kind])
    n = 300
    if kind == "ring":
        th = np.linspace(0, 2 * np.pi, n, endpoint=False)
        p = 60.0 * np.column_stack([np.cos(th), np.sin(th), np.zeros(n)])
        v = -0.07 * p + rng.normal(size=(n, 3)) * [0.05, 0.05, 0.0]
    elif kind == "contracting":  # fast (0.3 m/s per metre apart), nearly linear: lam, not the residuals, counts
        p = np.column_stack([rng.uniform(-25, 25, size=(n, 2)), np.zeros(n)])
        v = p @ (-0.3 * np.eye(3) + [[0, 0.05, 0], [-0.05, 0, 0], [0, 0, 0]]) + rng.normal(size=(n, 3)) * 0.02
    else:
        p = rng.uniform(-40, 40, size=(n, 3))
        v = p @ (rng.normal(size=(3, 3)) * 0.05) + rng.normal(size=(n, 3)) * 0.4 + [1.0, -0.5, 0.0]
    prm = _params()
    s, radius = _speed_terms(prm, p, v, prm.limit)
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(p[i] - p[j], axis=1)
    beyond = d >= radius(s[i] + s[j], prm.limit)
    closing = np.maximum(-np.einsum("ij,ij->i", p[i] - p[j], v[i] - v[j]) / d, 0.0)
    assert (d[beyond] >= pair_radius(prm, closing[beyond], prm.limit)).all()  # beyond its own closing speed's radius
    cons = build_constraints(p, v, np.column_stack([i[beyond], j[beyond]]), np.empty(0, int), prm)
    assert beyond.sum() > 1000 and (cons.b >= prm.limit).all()
    mean_radius = pair_radius(prm, 2.0 * _mean_spread(p, v).max(), prm.limit)
    assert float(radius(2.0 * s.max(), prm.limit)) < 0.5 * mean_radius


def test_a_contracting_ring_equals_every_pair_unpruned():
    """A ring closing on its centre at 4 m/s, its neighbours inside their barriers and a jam where a
    vehicle is pushed in: the fit's radius (a few metres, not twice the top speed's 20) gives the same
    commands, flags and bits of every row as every directed pair of the fleet."""
    from swarm_mav.control.cbf_solve import solve_rows as _solve

    n = 90
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([np.cos(th), np.sin(th), np.zeros(n)])
    p = 1.25 * n / (2 * np.pi) * ring
    v = -4.0 * ring
    p[0] *= 0.985  # pushed in: a jam with its two neighbours
    x_nom, _ = saturate_norm(-3.0 * ring + np.roll(ring, 1, axis=0), 4.0)
    prm = _params(geofence_radius_m=40.0, max_altitude_m=12.0)
    fleet = filter_fleet(p, v, x_nom, prm)
    every = np.array([(i, j) for i in range(n) for j in range(n) if i != j])
    x, changed, braked, *_ = _solve(x_nom, v, build_constraints(p, v, every, np.arange(n), prm), prm)
    np.testing.assert_allclose(fleet.command, x, atol=1e-9)
    assert (fleet.braked == braked).all() and (fleet.active == changed).all() and changed.sum() > 30


def test_the_evasive_brakes_of_many_vehicles_are_each_ones_own():
    """evade builds the brakes of many vehicles in one call (a ring's jam: a thousand a tick): each is
    bit for bit the one-vehicle evasive QP's answer, solved or not, in both modes."""
    from swarm_mav.control.cbf_qp import _evade_qp, evade, velocity_brake

    rng = np.random.default_rng(12)
    for mode in ("acceleration", "velocity"):
        prm = _params(mode)
        problems = []
        for _ in range(300):
            m = int(rng.integers(1, 8))
            a = rng.normal(size=(m, 3))
            problems.append((np.zeros(3), a / np.linalg.norm(a, axis=1, keepdims=True), rng.normal(size=m) * 3 - 2))
        v = rng.normal(size=(300, 3)) * 3
        one = [_evade_qp(a, b, velocity_brake(v[r:r + 1], prm), prm)[0] for r, (_, a, b) in enumerate(problems)]
        assert np.array_equal(evade(problems, v, prm), np.array(one))


def test_the_neighbour_list_kept_between_ticks_changes_nothing(monkeypatch):
    """Acceleration mode's neighbour list kept from tick to tick (`cbf_pair_list`, FilterState.pairs)
    gives every tick the bits of the filter that searches from scratch: a ring of 120 closing on its
    centre at up to 4.8 m/s until its neighbours are held at their barriers, kicks to some velocities and
    a vehicle that leaves the formation half way; compared tick by tick over 250 ticks. The list is
    kept most ticks and rebuilt where the fleet outgrows it."""
    import swarm_mav.control.cbf_pair_list as pl
    import swarm_mav.control.filter_stage as fs
    from swarm_mav.control.cbf_neighbours import pair_radius

    builds = _count_calls(monkeypatch, pl, "_build")
    n = 120
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([np.cos(th), np.sin(th), np.zeros(n)]) * 2.5 * n / (2 * np.pi)
    rng = np.random.default_rng(13)
    p, v, goal = ring + rng.normal(size=(n, 3)) * [0.05, 0.05, 0.0], np.zeros((n, 3)), -ring
    prm = _params(geofence_radius_m=60.0, max_altitude_m=12.0)
    kept, scratch = FilterState.start(n), FilterState.start(n)
    mask, listed, active = np.ones(n, dtype=bool), 0, 0
    for k in range(250):
        if k == 120:
            mask[7] = False
        if k % 40 == 39:
            v[rng.integers(0, n, size=3)] += rng.normal(size=(3, 3)) * [1.5, 1.5, 0.0]
        x_nom, _ = saturate_norm(0.05 * (goal - p) - 1.0 * v, prm.limit)
        r, kept = filter_step(kept, k * DT, p, v, x_nom, prm, mask)
        with monkeypatch.context() as m:
            m.setattr(fs, "kept_pairs", lambda *a: None)
            fresh, scratch = filter_step(scratch, k * DT, p, v, x_nom, prm, mask)
        listed += kept.pairs is not None  # (none where a fleet contracts too fast for the list's radius)
        if kept.pairs is not None:  # the list holds every pair within its own radius now, and the closest
            idx = np.flatnonzero(mask)
            i, j = (idx[t] for t in np.triu_indices(len(idx), 1))
            d, w = np.linalg.norm(p[i] - p[j], axis=1), np.linalg.norm(v[i] - v[j], axis=1)
            need = (d < pair_radius(prm, w, prm.limit)) | (d == d.min())
            have = set(map(tuple, kept.pairs.pairs.tolist()))
            assert all((a, b) in have for a, b in zip(i[need].tolist(), j[need].tolist(), strict=True))
        assert scratch.pairs is None and np.array_equal(r.command, fresh.command)
        assert np.array_equal(r.kinds, fresh.kinds) and np.array_equal(r.braked, fresh.braked)
        assert np.array_equal(r.pairs, fresh.pairs) and r.min_separation_m == fresh.min_separation_m
        active += int(r.active.sum())
        p, v = p + DT * v + 0.5 * DT * DT * r.command, v + DT * r.command
    assert listed > 200 and 3 <= builds["n"] <= 60 and active > 500


def test_the_kept_list_keeps_the_closest_pair_of_a_sparse_fleet():
    """A grid 5 m apart (no pair near its barrier) turning and drifting for 40 ticks: the kept list is
    reused, and its closest distance is the search's from scratch, bit for bit, every tick."""
    from scipy.spatial import cKDTree

    from swarm_mav.control.cbf_neighbours import candidate_pairs
    from swarm_mav.control.cbf_pair_list import kept_pairs

    rng = np.random.default_rng(14)
    g = np.arange(8) * 5.0
    p = np.column_stack([np.repeat(g, 8), np.tile(g, 8), np.zeros(64)]) + rng.normal(size=(64, 3)) * [0.3, 0.3, 0.0]
    spin = np.array([[0.0, 0.03, 0.0], [-0.03, 0.0, 0.0], [0.0, 0.0, 0.0]])
    prm, idx, kept, lists = _params(), np.arange(64), None, set()
    for _ in range(40):
        v = (p - p.mean(axis=0)) @ spin + [2.0, 1.0, 0.0] + rng.normal(size=(64, 3)) * [0.02, 0.02, 0.0]
        out = kept_pairs(kept, p, v, idx, prm)
        assert out is not None
        pairs, closest, kept = out
        lists.add(id(kept))
        assert closest == candidate_pairs(cKDTree(p), p, v, idx, np.full(64, prm.limit), prm)[1]
        p = p + DT * v
    assert len(lists) <= 4


@pytest.mark.parametrize("mode", ["velocity", "acceleration"])
def test_a_round_after_the_first_searches_only_about_the_grown_bounds(mode):
    """The nominal split's next round (`grown_pairs`: the pairs of vehicles whose deviation bound did not
    grow as they were, balls about the others) gives the rows of a new search, bit for bit."""
    from scipy.spatial import cKDTree

    from swarm_mav.control.cbf_neighbours import candidate_pairs, grown_pairs

    rng = np.random.default_rng(15)
    n = 150
    side = 20.0 if mode == "velocity" else 9.0  # (acceleration mode's radii are a few metres)
    p = np.column_stack([rng.uniform(-side, side, size=(n, 2)), np.zeros(n)])
    v = rng.normal(size=(n, 3)) * [1.0, 1.0, 0.0]
    x_nom, _ = saturate_norm(rng.normal(size=(n, 3)) * [3.0, 3.0, 0.0], 4.0)
    prm = _params(mode, split="nominal", limit=4.0)
    idx, reach, tree = np.arange(n), np.full(n, prm.limit), cKDTree(p)
    dev = np.where(rng.random(n) < 0.3, rng.uniform(0, 1, size=n), 0.0)
    before, _ = candidate_pairs(tree, p, v, idx, reach, prm, x_nom, dev)
    grown = rng.choice(n, size=15, replace=False)
    dev[grown] += rng.uniform(0.5, 6.0, size=15)
    fresh, _ = candidate_pairs(tree, p, v, idx, reach, prm, x_nom, dev)
    rows = [build_constraints(p, v, pairs, idx, prm, symmetric=True, bound=reach, nominal=x_nom, deviation=dev)
            for pairs in (grown_pairs(tree, p, v, idx, reach, prm, x_nom, dev, grown, before), fresh)]
    assert len(rows[0]) > len(build_constraints(p, v, before, idx, prm, symmetric=True, bound=reach, nominal=x_nom,
                                                deviation=dev)) > 20
    for field in ("owner", "other", "kind", "a", "b"):
        assert np.array_equal(getattr(rows[0], field), getattr(rows[1], field))
