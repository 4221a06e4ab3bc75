"""Communication graphs (docs/theory.md §2): adjacency, Laplacian, connectivity.

Conventions
-----------
- Vehicle indices in this module are **0-based**. Mission files number vehicles from 1;
  `swarm_mav.mission` converts them.
- ``adjacency[i, j] = 1`` iff vehicle i **receives** information from vehicle j, so information
  flows j -> i. The Laplacian is ``L = D_in - A`` with ``D_in = diag(sum_j a_ij)`` and ``L 1 = 0``.
- ``is_connected`` is docs/theory.md §2's "connected" for a digraph: L has a *simple* zero eigenvalue.
  That holds iff the digraph has a directed spanning tree (one root whose information reaches
  every vehicle), which is what we test combinatorially (exact, no eigenvalue tolerance).
  For an undirected graph it is ordinary connectivity.
- ``is_strongly_connected``: every vehicle's information reaches every other vehicle.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from swarm_mav.errors import GraphError

__all__ = ["Graph"]


@dataclass(frozen=True, eq=False)
class Graph:
    """A directed communication graph on N vehicles.

    Parameters
    ----------
    adjacency : (N, N) ndarray of 0/1 floats, zero diagonal; ``a_ij = 1`` iff i receives from j.
    """

    adjacency: np.ndarray

    def __post_init__(self) -> None:
        a = np.array(self.adjacency, dtype=float)
        if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 1:
            raise GraphError(f"adjacency must be a square (N, N) matrix, got shape {a.shape}")
        if not np.all((a == 0.0) | (a == 1.0)):
            raise GraphError("adjacency entries must be 0 or 1")
        if np.any(np.diag(a) != 0.0):
            raise GraphError("a vehicle cannot receive from itself (adjacency diagonal must be 0)")
        a.setflags(write=False)
        object.__setattr__(self, "adjacency", a)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_edges(cls, n_vehicles: int, edges: Iterable[Sequence[int]]) -> Graph:
        """Edges ``(i, j)``, **0-based**, meaning i receives from j (a_ij = 1)."""
        _check_count(n_vehicles)
        a = np.zeros((n_vehicles, n_vehicles))
        for edge in edges:
            i, j = (int(edge[0]), int(edge[1]))
            if not (0 <= i < n_vehicles and 0 <= j < n_vehicles):
                raise GraphError(f"edge ({i}, {j}) names a vehicle outside 0..{n_vehicles - 1}")
            if i == j:
                raise GraphError(f"edge ({i}, {j}): a vehicle cannot receive from itself")
            a[i, j] = 1.0
        return cls(a)

    @classmethod
    def circulant(cls, n_vehicles: int, offsets: Iterable[int]) -> Graph:
        """Vehicle i receives from ``(i - o) mod N`` for each offset o (offset 1: the directed ring)."""
        _check_count(n_vehicles)
        a = np.zeros((n_vehicles, n_vehicles))
        idx = np.arange(n_vehicles)
        offs = [int(o) for o in offsets]
        if not offs:
            raise GraphError("circulant graph needs at least one offset")
        for o in offs:
            if o % n_vehicles == 0:
                raise GraphError(f"circulant offset {o} is a multiple of N = {n_vehicles} (a self-loop)")
            a[idx, (idx - o) % n_vehicles] = 1.0
        return cls(a)

    @classmethod
    def directed_ring(cls, n_vehicles: int) -> Graph:
        """The paper's ring: i listens to i-1, vehicle 0 to vehicle N-1 (information 0->1->...->N-1->0)."""
        return cls.circulant(n_vehicles, [1])

    @classmethod
    def ring(cls, n_vehicles: int) -> Graph:
        """Undirected ring: each vehicle hears both ring neighbours."""
        if n_vehicles == 2:
            return cls.complete(2)
        return cls.circulant(n_vehicles, [1, -1])

    @classmethod
    def complete(cls, n_vehicles: int) -> Graph:
        _check_count(n_vehicles)
        return cls(np.ones((n_vehicles, n_vehicles)) - np.eye(n_vehicles))

    @classmethod
    def k_nearest(cls, positions: np.ndarray, k: int, symmetric: bool = True) -> Graph:
        """Each vehicle receives from its k nearest vehicles (Euclidean, ties broken by index).

        positions : (N, n) ndarray. With ``symmetric`` the graph is made undirected (a_ij = a_ji = 1
        whenever either is a k-nearest neighbour of the other).
        """
        pos = np.asarray(positions, dtype=float)
        if pos.ndim != 2:
            raise GraphError(f"positions must be (N, n), got shape {pos.shape}")
        n = pos.shape[0]
        _check_count(n)
        if not 1 <= k <= n - 1:
            raise GraphError(f"k-nearest needs 1 <= k <= N-1 = {n - 1}, got k = {k}")
        nearest = _nearest(pos, k)
        a = np.zeros((n, n))
        a[np.repeat(np.arange(n), k), nearest.ravel()] = 1.0
        if symmetric:
            a = np.maximum(a, a.T)
        return cls(a)

    # ------------------------------------------------------------------ properties
    @property
    def n_vehicles(self) -> int:
        return int(self.adjacency.shape[0])

    @cached_property
    def laplacian(self) -> np.ndarray:
        """(N, N) ndarray, ``L = D_in - A``."""
        lap = np.diag(self.adjacency.sum(axis=1)) - self.adjacency
        lap.setflags(write=False)
        return lap

    @cached_property
    def laplacian_csr(self) -> sp.csr_matrix:
        """L as a CSR sparse matrix, for the tick (O(edges) per product, deterministic order)."""
        return sp.csr_matrix(self.laplacian)

    @property
    def in_degree(self) -> np.ndarray:
        """(N,) number of vehicles each vehicle receives from."""
        return self.adjacency.sum(axis=1)

    @property
    def is_undirected(self) -> bool:
        return bool(np.array_equal(self.adjacency, self.adjacency.T))

    def neighbours(self, i: int) -> np.ndarray:
        """0-based indices of the vehicles that vehicle i receives from."""
        return np.flatnonzero(self.adjacency[i])

    @cached_property
    def _components(self) -> tuple[int, np.ndarray]:
        return connected_components(sp.csr_matrix(self.adjacency), directed=True, connection="strong")

    @property
    def is_strongly_connected(self) -> bool:
        """Every vehicle's information reaches every other vehicle."""
        return self._components[0] == 1

    @property
    def is_connected(self) -> bool:
        """L has a simple zero eigenvalue, i.e. the digraph has a directed spanning tree.

        Tested exactly: in the condensation (strong components), exactly one component
        receives nothing from outside itself; it holds the possible roots.
        """
        n_comp, labels = self._components
        if n_comp == 1:
            return True
        i, j = np.nonzero(self.adjacency)  # i receives from j
        cross = labels[i] != labels[j]
        receiving = np.zeros(n_comp, dtype=bool)
        receiving[labels[i[cross]]] = True
        return int(np.count_nonzero(~receiving)) == 1

    def roots(self) -> np.ndarray:
        """0-based vehicles whose information reaches every vehicle (empty if not connected)."""
        if not self.is_connected:
            return np.array([], dtype=int)
        n_comp, labels = self._components
        i, j = np.nonzero(self.adjacency)
        cross = labels[i] != labels[j]
        receiving = np.zeros(n_comp, dtype=bool)
        receiving[labels[i[cross]]] = True
        root_comp = int(np.flatnonzero(~receiving)[0])
        return np.flatnonzero(labels == root_comp)

    def without(self, vehicles: Iterable[int]) -> Graph:
        """The graph on the remaining vehicles (0-based indices to drop), renumbered in order.

        The coordinator calls this when vehicles are lost, then re-checks connectivity.
        """
        drop = {int(v) for v in vehicles}
        bad = [v for v in drop if not 0 <= v < self.n_vehicles]
        if bad:
            raise GraphError(f"cannot drop vehicles {sorted(bad)}: outside 0..{self.n_vehicles - 1}")
        keep = np.array([i for i in range(self.n_vehicles) if i not in drop], dtype=int)
        if keep.size == 0:
            raise GraphError("cannot drop every vehicle")
        return Graph(self.adjacency[np.ix_(keep, keep)])

    def edges(self) -> list[tuple[int, int]]:
        """0-based (i, j) pairs with a_ij = 1."""
        i, j = np.nonzero(self.adjacency)
        return list(zip(i.tolist(), j.tolist(), strict=True))


def _nearest(pos: np.ndarray, k: int) -> np.ndarray:
    """(N, k) indices of each point's k nearest others, ties broken by index. A k-d tree above a few
    hundred vehicles (the (N, N) distance table would cost N^2 memory), then an exact re-sort of
    the candidates by (distance, index) so that both routes give the same neighbours."""
    n = pos.shape[0]
    if n <= 512:
        d2 = np.sum((pos[:, None, :] - pos[None, :, :]) ** 2, axis=-1)
        np.fill_diagonal(d2, np.inf)
        return np.argsort(d2, axis=1, kind="stable")[:, :k]
    extra = min(n, k + 1 + 8)  # a few spares: points at an equal distance are re-sorted by index
    _, idx = cKDTree(pos).query(pos, k=extra)
    out = np.empty((n, k), dtype=int)
    for i in range(n):  # building a graph, not the hot path
        cand = idx[i][idx[i] != i]
        d2 = np.sum((pos[cand] - pos[i]) ** 2, axis=1)
        kth = np.sort(d2)[k - 1]
        if np.count_nonzero(d2 <= kth) < cand.size or extra == n:  # every tie at the k-th distance seen
            order = np.lexsort((cand, d2))
            out[i] = cand[order[:k]]
        else:  # ties may continue past the spares: exact row
            d_all = np.sum((pos - pos[i]) ** 2, axis=1)
            d_all[i] = np.inf
            out[i] = np.argsort(d_all, kind="stable")[:k]
    return out


def _check_count(n_vehicles: int) -> None:
    if int(n_vehicles) < 1:
        raise GraphError(f"a graph needs at least one vehicle, got {n_vehicles}")
