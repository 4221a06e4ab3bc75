"""Graphs: adjacency conventions (docs/theory.md §2), topologies, connectivity definitions."""

import numpy as np
import pytest

from swarm_mav.control.graph import Graph
from swarm_mav.errors import GraphError


def test_directed_ring_is_the_papers_laplacian():
    L = Graph.directed_ring(6).laplacian
    expected = np.eye(6) - np.roll(np.eye(6), -1, axis=1)  # row i: +1 at i, -1 at i-1
    assert L[0, 5] == -1 and L[1, 0] == -1
    np.testing.assert_array_equal(L, expected)
    np.testing.assert_array_equal(L @ np.ones(6), np.zeros(6))


def test_edges_are_receiver_then_sender_zero_based():
    g = Graph.from_edges(3, [(1, 0), (2, 1)])
    assert g.adjacency[1, 0] == 1 and g.adjacency[0, 1] == 0
    assert g.is_connected and not g.is_strongly_connected
    assert g.roots().tolist() == [0]


@pytest.mark.parametrize("n", [2, 3, 7])
def test_named_topologies(n):
    assert Graph.ring(n).is_undirected and Graph.ring(n).is_strongly_connected
    assert Graph.complete(n).adjacency.sum() == n * (n - 1)
    c = Graph.circulant(n, [1])
    np.testing.assert_array_equal(c.adjacency, Graph.directed_ring(n).adjacency)


def test_circulant_offsets_mean_receive_from_i_minus_o():
    g = Graph.circulant(24, [1, 2, 5])
    assert set(g.neighbours(0).tolist()) == {23, 22, 19}
    assert np.all(g.in_degree == 3)


def test_k_nearest_symmetric_and_directed():
    pos = np.array([[0.0, 0], [1, 0], [2.1, 0], [10, 0]])
    d = Graph.k_nearest(pos, 1, symmetric=False)
    assert d.neighbours(3).tolist() == [2] and d.neighbours(0).tolist() == [1]
    s = Graph.k_nearest(pos, 1, symmetric=True)
    assert s.is_undirected and 3 in s.neighbours(2)


def test_connectivity_matches_simple_zero_eigenvalue():
    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(2, 7))
        a = (rng.random((n, n)) < 0.3).astype(float)
        np.fill_diagonal(a, 0)
        g = Graph(a)
        zeros = np.sum(np.abs(np.linalg.eigvals(g.laplacian)) < 1e-9)
        assert g.is_connected == (zeros == 1)


def test_without_drops_and_renumbers():
    g = Graph.directed_ring(5).without([2])
    assert g.n_vehicles == 4
    assert not g.is_strongly_connected and g.is_connected  # 3 lost its sender: a chain remains
    assert not Graph.directed_ring(5).without([1, 3]).is_connected


@pytest.mark.parametrize("make, match", [
    (lambda: Graph.from_edges(3, [(0, 0)]), "itself"),
    (lambda: Graph.from_edges(3, [(0, 5)]), "outside"),
    (lambda: Graph.circulant(4, [4]), "multiple"),
    (lambda: Graph.k_nearest(np.zeros((3, 2)), 3), "k-nearest"),
    (lambda: Graph(np.ones((2, 3))), "square"),
])
def test_bad_graphs(make, match):
    with pytest.raises(GraphError, match=match):
        make()
