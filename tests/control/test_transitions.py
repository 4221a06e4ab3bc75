"""Schedule assignment and the pre-flight analysis of shape changes (closest approach in time,
slots closer than the separation, first geofence exit), against direct sampling of delta(t)."""

from __future__ import annotations

import numpy as np

from swarm_mav.control.assignment import assign_min_sum, assign_schedule
from swarm_mav.control.formation import (
    ConstantFormation,
    PiecewiseFormation,
    TanhFormation,
    shape_offsets,
)
from swarm_mav.control.reference import ConstantReference, ZeroReference
from swarm_mav.control.transitions import fence_exit, shape_changes, slot_conflicts


def _sampled_min(formation, t0, t1, n=20001):
    best = (np.inf, 0.0)
    for t in np.linspace(t0, t1, n):
        d = formation.delta(float(t))
        D = np.linalg.norm(d[:, None] - d[None], axis=2) + np.eye(len(d)) * 1e9
        if D.min() < best[0]:
            best = (float(D.min()), float(t))
    return best


def test_schedule_assigns_each_key_from_the_previous():
    line = shape_offsets("line", 5, 2, spacing_m=4.0)
    v = shape_offsets("v", 5, 2, spacing_m=4.0)
    shapes = np.stack([v, line[::-1], v])
    perms = assign_schedule(line + 10.0, shapes, ("auto", "auto", "none"))
    np.testing.assert_array_equal(perms[0], assign_min_sum(line, v))
    np.testing.assert_array_equal(perms[1], assign_min_sum(v[perms[0]], line[::-1]))
    np.testing.assert_array_equal(perms[2], np.arange(5))


def test_piecewise_change_closest_approach_is_exact_in_time():
    ring = shape_offsets("polygon", 6, 2, radius_m=5.0)
    f = PiecewiseFormation(np.stack([ring, -ring]), np.array([0.0, 10.0]), 4.0)
    changes = shape_changes(f, ring, horizon_s=30.0)
    c = changes[1]
    assert c.exact and c.index == 1 and (c.t_start_s, c.t_end_s) == (10.0, 14.0)
    d, t = _sampled_min(f, 10.0, 14.0, 4001)
    assert abs(c.approach.distance_m - d) < 1e-2 and abs(c.t_closest_s - t) < 2e-3
    assert abs(c.t_closest_s - 12.0) < 1e-3  # antipodal: everyone meets half way, at mid-blend


def test_tanh_change_matches_sampling():
    d0 = np.array([[-2.0, 0.0], [2.0, 0.0], [0.0, 3.0]])
    d1 = np.array([[1.5, 0.2], [-1.5, 0.0], [0.0, -1.0]])
    f = TanhFormation(d0, d1, 0.5, 3.0)
    c = shape_changes(f, d0, horizon_s=30.0)[1]
    d, t = _sampled_min(f, 0.0, 30.0, 30001)
    assert abs(c.approach.distance_m - d) < 1e-3 and abs(c.t_closest_s - t) < 2e-2


def test_slot_conflicts_name_key_and_pair():
    slots = np.array([[0.0, 0.0], [0.5, 0.0], [5.0, 0.0]])
    f = PiecewiseFormation(np.stack([slots * 4, slots]), np.array([0.0, 10.0]), 2.0)
    (conf,) = slot_conflicts(f, 1.0)
    assert conf.key == 1 and conf.t_s == 10.0 and conf.pair == (0, 1) and np.isclose(conf.distance_m, 0.5)
    assert slot_conflicts(ConstantFormation(slots * 4), 1.0) == []


def test_fence_exit_when_flocking_out():
    slots = shape_offsets("polygon", 4, 2, radius_m=3.0)
    f = ConstantFormation(slots)
    ref = ConstantReference(np.array([1.0, 0.0]))
    ex = fence_exit(f, ref, slots, 60.0, radius_m=20.0, max_altitude_m=50.0, dt_s=0.01)
    assert ex is not None and ex.what == "geofence" and ex.vehicle == 0  # the slot leading north
    assert abs(ex.t_s - 17.0) < 0.02  # 3 m radius + 1 m/s: at 20 m after 17 s
    assert fence_exit(f, ZeroReference(2), slots, 60.0, 20.0, 50.0) is None
    f3 = ConstantFormation(np.column_stack([slots, np.zeros(4)]))
    up = ConstantReference(np.array([0.0, 0.0, -1.0]))  # NED: climbing
    p0 = np.column_stack([slots, np.full(4, -5.0)])
    ex3 = fence_exit(f3, up, p0, 60.0, 100.0, 20.0, dt_s=0.01)
    assert ex3 is not None and ex3.what == "ceiling" and abs(ex3.t_s - 15.0) < 0.02
