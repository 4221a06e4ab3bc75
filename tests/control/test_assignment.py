"""Slot assignment: optimality against independent computations, no crossings, closest approach."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from swarm_mav.control.assignment import (
    assign,
    assign_bottleneck,
    assign_min_sum,
    closest_approach,
)
from swarm_mav.control.formation import shape_offsets


def _segments_cross(a0, a1, b0, b1) -> bool:
    """2D proper intersection of segments a0-a1 and b0-b1 (orientation test)."""
    def orient(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))
    return (orient(a0, a1, b0) * orient(a0, a1, b1) < 0) and (orient(b0, b1, a0) * orient(b0, b1, a1) < 0)


def _centred(x):
    return x - x.mean(axis=0)


def test_line_to_triangle_has_no_crossing_with_auto_and_crosses_by_index():
    line = np.array([[0.0, 0.0], [0.0, 10.0], [0.0, 20.0]])  # a line of homes 10 m apart (east)
    tri = shape_offsets("polygon", 3, 2, radius_m=5.0)
    perm = assign_min_sum(line, tri)
    start, end = _centred(line), tri[perm]
    for i, j in itertools.combinations(range(3), 2):
        assert not _segments_cross(start[i], end[i], start[j], end[j])
    # by index the same change crosses (the vehicles 2 and 3 swap sides)
    ident = tri
    assert any(_segments_cross(start[i], ident[i], start[j], ident[j])
               for i, j in itertools.combinations(range(3), 2))
    assert closest_approach(start, end).distance_m > closest_approach(start, ident).distance_m


def test_grid_to_circle_24_is_optimal_against_linear_sum_assignment():
    grid = shape_offsets("grid", 24, 2, spacing_m=3.0, columns=6)
    circle = shape_offsets("polygon", 24, 2, radius_m=12.0, rotation_deg=7.0)
    perm = assign_min_sum(grid + [40.0, -7.0], circle)  # a translation changes nothing
    cost = ((grid[:, None, :] - circle[None, :, :]) ** 2).sum(axis=2)
    r, c = linear_sum_assignment(cost)
    assert np.isclose(cost[np.arange(24), perm].sum(), cost[r, c].sum(), rtol=1e-12)
    assert sorted(perm) == list(range(24))
    rng = np.random.default_rng(0)
    worse = [cost[np.arange(24), rng.permutation(24)].sum() for _ in range(200)]
    assert min(worse) > cost[np.arange(24), perm].sum()


def test_bottleneck_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(5):
        a, b = rng.normal(size=(6, 2)) * 4, rng.normal(size=(6, 2)) * 4
        ac, bc = _centred(a), _centred(b)
        best = min(itertools.permutations(range(6)),
                   key=lambda q: (round(max(np.linalg.norm(ac - bc[list(q)], axis=1)), 12),
                                  ((ac - bc[list(q)]) ** 2).sum()))
        perm = assign_bottleneck(a, b)
        longest = np.linalg.norm(ac - bc[perm], axis=1).max()
        assert np.isclose(longest, np.linalg.norm(ac - bc[list(best)], axis=1).max())
        assert np.isclose(((ac - bc[perm]) ** 2).sum(), ((ac - bc[list(best)]) ** 2).sum())
        assert longest <= np.linalg.norm(ac - bc[assign_min_sum(a, b)], axis=1).max() + 1e-12


def test_assign_dispatch_and_errors():
    pts = shape_offsets("line", 4, 2, spacing_m=2.0)
    assert assign("none", pts, pts[::-1]).tolist() == [0, 1, 2, 3]
    assert assign("auto", pts, pts[::-1]).tolist() == [3, 2, 1, 0]
    with pytest.raises(ValueError, match="unknown assignment 'best'"):
        assign("best", pts, pts)
    with pytest.raises(ValueError, match="differ in shape"):
        assign_min_sum(pts, pts[:3])


def test_closest_approach_matches_dense_sampling():
    rng = np.random.default_rng(1)
    start, end = rng.normal(size=(40, 3)) * 10, rng.normal(size=(40, 3)) * 10
    got = closest_approach(start, end, chunk=7)
    s = np.linspace(0, 1, 4001)
    i, j = np.triu_indices(40, k=1)
    r0, d = start[i] - start[j], (end - start)[i] - (end - start)[j]
    dense = np.linalg.norm(r0[None] + s[:, None, None] * d[None], axis=2)
    assert got.distance_m <= dense.min() + 1e-12
    assert got.distance_m > dense.min() - 1e-3
    k = np.unravel_index(np.argmin(dense), dense.shape)[1]
    assert got.pair == (int(i[k]), int(j[k]))
    # antipodal swap through the centre: everyone meets at s = 1/2
    ring = shape_offsets("polygon", 8, 2, radius_m=5.0)
    hit = closest_approach(ring, -ring)
    assert hit.distance_m < 1e-9 and np.isclose(hit.s, 0.5)
