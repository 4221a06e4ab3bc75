"""Laplacian spectra at scale and the per-eigenvalue sampled check, against dense LAPACK."""

import numpy as np
import pytest

from swarm_mav.control.certificate import (
    _dense_radius,
    _modal_radius,
    certify,
    q_matrix,
)
from swarm_mav.control.controller import ControlLaw
from swarm_mav.control.formation import ConstantFormation
from swarm_mav.control.graph import Graph
from swarm_mav.control.observers import kalman_steady_state, luenberger_discrete_gains
from swarm_mav.control.reference import ZeroReference
from swarm_mav.control.spectrum import (
    DENSE_MAX_SYMMETRIC,
    _rates,
    best_circulant,
    circulant_eigenvalues,
    circulant_offsets,
    laplacian_spectrum,
    reduced,
    slowest_rate,
)


def _same_multiset(a, b, atol=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert np.min(np.abs(a[:, None] - b[None, :]), axis=1).max() < atol
    assert np.min(np.abs(b[:, None] - a[None, :]), axis=1).max() < atol


@pytest.mark.parametrize("N, offsets", [(6, [1]), (24, [1, 2, 5]), (50, [1, -1, 7]), (37, [3, 11])])
def test_circulant_closed_form_matches_lapack(N, offsets):
    g = Graph.circulant(N, offsets)
    assert set(circulant_offsets(g)) == {o % N for o in offsets}
    spec = laplacian_spectrum(g)
    assert spec.complete and spec.method == "circulant closed form"
    _same_multiset(spec.values, np.linalg.eigvals(g.laplacian))


def test_reduced_spectrum_is_that_of_q_l_qt():
    rng = np.random.default_rng(4)
    a = (rng.random((30, 30)) < 0.15).astype(float)
    np.fill_diagonal(a, 0.0)
    g = Graph(a)
    assert circulant_offsets(g) is None
    Q = q_matrix(30)
    _same_multiset(reduced(laplacian_spectrum(g).values), np.linalg.eigvals(Q @ g.laplacian @ Q.T))


def test_sparse_symmetric_slow_end_matches_lapack():
    rng = np.random.default_rng(0)
    g = Graph.k_nearest(rng.uniform(0, 100, size=(DENSE_MAX_SYMMETRIC + 100, 2)), 4)
    spec = laplacian_spectrum(g)
    assert not spec.complete and "eigsh" in spec.method
    dense = np.linalg.eigvalsh(g.laplacian)
    assert slowest_rate(spec.values) == pytest.approx(dense[1], rel=1e-7)
    assert spec.values.real.max() == pytest.approx(dense[-1], rel=1e-7)


def test_directed_ring_of_100_is_the_specs_number():
    cert = certify(Graph.directed_ring(100), 5.0, 5.0, 2.0)
    assert cert.decay_rate == pytest.approx(-2 * (1 - np.cos(2 * np.pi / 100)), rel=1e-12)


def test_best_circulant_is_the_exhaustive_optimum_on_a_small_fleet():
    N = 40
    offsets, rate = best_circulant(N, 3)
    assert offsets[0] == 1 and len(set(offsets)) == 3
    exhaustive = max(slowest_rate(circulant_eigenvalues(N, [1, a, b]))
                     for a in range(2, N) for b in range(a + 1, N))
    assert rate == pytest.approx(exhaustive, rel=1e-12)
    assert rate == pytest.approx(slowest_rate(circulant_eigenvalues(N, offsets)), rel=1e-12)


def test_best_circulant_at_scale_beats_random_offsets():
    N = 1000
    _, rate = best_circulant(N, 3)
    rng = np.random.default_rng(7)
    others = np.concatenate([np.ones((200, 1), int), rng.integers(2, N // 2, size=(200, 2))], axis=1)
    assert rate > _rates(N, others).max()
    assert rate > 50 * slowest_rate(circulant_eigenvalues(N, [1]))


def _law(graph, k, gamma, c, pins=None, mu=None):
    N = graph.n_vehicles
    return ControlLaw(graph, k, gamma, c, ConstantFormation(np.zeros((N, 2))), ZeroReference(2), pins, mu)


@pytest.mark.parametrize("observer", ["luenberger", "kalman", "none"])
@pytest.mark.parametrize("graph, k, gamma, c, pinned", [
    (Graph.directed_ring(6), 5.0, 5.0, 2.0, False),
    (Graph.directed_ring(6), 5.0, 150.0, 2.0, False),  # unstable at 50 Hz
    (Graph.circulant(24, [1, 2, 5]), 2.0, 4.0, 2.0, True),
    (Graph.circulant(30, [1, -1, 4]), 3.0, 8.0, 20.0, False),
])
def test_modal_sampled_radius_equals_the_whole_tick_matrix(graph, k, gamma, c, pinned, observer):
    N, dt = graph.n_vehicles, 0.02
    pins = (np.arange(N) % 6 == 0) if pinned else None
    law = _law(graph, k, gamma, c, pins, 5.0 if pinned else None)
    if observer == "luenberger":
        g1, g2 = luenberger_discrete_gains(np.full(N, 6.0), np.full(N, 5.0), dt)
    elif observer == "kalman":
        K, _ = kalman_steady_state(dt, 1.0, 0.02)
        g1, g2 = np.full(N, K[0]), np.full(N, K[1])
    else:
        g1 = g2 = None
    assert _modal_radius(law, dt, g1, g2) == pytest.approx(_dense_radius(law, dt, g1, g2), abs=1e-10)


def test_modal_check_declines_irregular_graphs_and_mixed_gains():
    g = Graph.from_edges(5, [(1, 0), (2, 1), (3, 2), (4, 3), (0, 4), (0, 2)])  # in-degree 2 at vehicle 0
    assert _modal_radius(_law(g, 5.0, 5.0, 2.0), 0.02, None, None) is None
    mixed = _law(Graph.directed_ring(5), np.array([5.0, 5, 5, 5, 4]), 5.0, 2.0)
    assert _modal_radius(mixed, 0.02, None, None) is None


@pytest.mark.parametrize("positions", [
    np.random.default_rng(0).uniform(0, 100, size=(800, 2)),
    np.array([[4.0 * (i % 30), 4.0 * (i // 30)] for i in range(900)]),  # a grid: ties everywhere
    np.random.default_rng(1).uniform(0, 50, size=(700, 3)),
])
def test_k_nearest_by_kd_tree_equals_the_distance_table(positions):
    d2 = np.sum((positions[:, None] - positions[None]) ** 2, axis=-1)
    np.fill_diagonal(d2, np.inf)
    want = np.argsort(d2, axis=1, kind="stable")[:, :4]
    g = Graph.k_nearest(positions, 4, symmetric=False)
    for i in (0, 17, 450, len(positions) - 1):
        assert set(g.neighbours(i)) == set(want[i])
    assert np.all(g.in_degree == 4)
