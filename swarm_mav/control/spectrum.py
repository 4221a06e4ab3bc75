"""Laplacian spectra at scale (N = 1,000-3,000): closed form, dense or sparse, and the best circulant.

The certificate needs the graph block's eigenvalues, those of ``L_r = Q L Q'``. Since ``L 1 = 0`` and
``[1/sqrt N; Q]`` is orthogonal, ``spec(L) = {0} ∪ spec(L_r)``: the reduced spectrum is L's with one
zero removed, and no (N-1) x (N-1) product is ever formed.

How the eigenvalues are found, cheapest first:
- **circulant** (vehicle i receives from i - o mod N for each offset o, which covers the rings):
  ``lambda_m = sum_o (1 - exp(-2 pi i m o / N))``, m = 0..N-1, exact and O(N |offsets|);
- N <= DENSE_MAX_VEHICLES: LAPACK on the dense L (symmetric L: ``eigvalsh``), complete;
- larger symmetric L: ARPACK (``eigsh``) in shift-invert mode around a small negative shift for the
  slowest modes, plus the largest eigenvalue: a partial spectrum;
- larger directed L: ARPACK ``eigs`` for the smallest real parts; partial.
Partial spectra are enough for the decay rate (the slowest modes), not for the sampled-loop check,
which then needs all eigenvalues (`LaplacianSpectrum.complete`).

`best_circulant` searches circulant offset sets of a given size for the largest slowest rate
``min_{m != 0} Re lambda_m``, using the closed form (no eigen-solver, no simulation).
"""

from __future__ import annotations

import itertools
import math
import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from swarm_mav.control.graph import Graph
from swarm_mav.errors import GraphError

__all__ = [
    "CIRCULANT_METHOD",
    "DENSE_MAX_VEHICLES",
    "LaplacianSpectrum",
    "best_circulant",
    "circulant_eigenvalues",
    "circulant_offsets",
    "laplacian_spectrum",
    "pinned_spectrum",
    "reduced",
    "slowest_rate",
]

DENSE_MAX_VEHICLES = 1500  # LAPACK on a dense non-symmetric L: ~1 s at 1,000 on one core, O(N^3)
DENSE_MAX_SYMMETRIC = 500  # beyond, ARPACK's shift-invert on the sparse L is faster
N_SLOW = 6  # eigenvalues the sparse solvers return at the slow end
CIRCULANT_METHOD = "circulant closed form"  # its values are lambda_m in the order m = 0..N-1


@dataclass(frozen=True)
class LaplacianSpectrum:
    """Eigenvalues of L (complex, the zero included). ``complete``: all N of them; else the slow end
    (and, for symmetric L, the largest). ``method`` says how they were found."""

    values: np.ndarray
    complete: bool
    method: str


def circulant_offsets(graph: Graph) -> tuple[int, ...] | None:
    """The offsets o (0 < o < N) if vehicle i receives from exactly the vehicles (i - o) mod N."""
    N = graph.n_vehicles
    i, j = np.nonzero(graph.adjacency)
    if i.size == 0 or i.size % N:
        return None
    offs = (i - j) % N
    first = np.unique(offs[i == 0])
    if first.size * N != i.size:
        return None
    counts = np.bincount(offs, minlength=N)
    if not np.all(counts[first] == N):
        return None
    return tuple(int(o) for o in first)


def circulant_eigenvalues(n_vehicles: int, offsets: tuple[int, ...] | list[int]) -> np.ndarray:
    """(N,) complex: lambda_m = sum_o (1 - exp(-2 pi i m o / N)), eigenvector x_i = exp(2 pi i m i / N)."""
    N = int(n_vehicles)
    m = np.arange(N)
    lam = np.zeros(N, dtype=complex)
    for o in offsets:
        lam += 1.0 - np.exp(-2j * np.pi * ((m * int(o)) % N) / N)
    return lam


_CACHE: weakref.WeakKeyDictionary[Graph, LaplacianSpectrum] = weakref.WeakKeyDictionary()


def laplacian_spectrum(graph: Graph) -> LaplacianSpectrum:
    """L's eigenvalues by the cheapest exact route (module docstring); computed once per graph."""
    spec = _CACHE.get(graph)
    if spec is None:
        spec = _CACHE[graph] = _compute(graph)
    return spec


def pinned_spectrum(graph: Graph, pins: np.ndarray) -> np.ndarray:
    """Eigenvalues of F = L + diag(pins) (the reference observer's matrix): all of them up to
    DENSE_MAX_VEHICLES, the N_SLOW smallest real parts beyond (ARPACK)."""
    d = np.asarray(pins, dtype=float)
    if graph.n_vehicles <= DENSE_MAX_VEHICLES:
        return np.linalg.eigvals(np.asarray(graph.laplacian) + np.diag(d)).astype(complex)
    F = sp.csc_matrix(graph.laplacian_csr + sp.diags(d))
    try:
        return np.asarray(spla.eigs(F, k=N_SLOW, which="SR", return_eigenvectors=False,
                                    maxiter=20 * graph.n_vehicles), dtype=complex)
    except spla.ArpackNoConvergence:
        return np.linalg.eigvals(F.toarray()).astype(complex)


def _compute(graph: Graph) -> LaplacianSpectrum:
    N = graph.n_vehicles
    offs = circulant_offsets(graph)
    if offs is not None:
        return LaplacianSpectrum(circulant_eigenvalues(N, offs), True, CIRCULANT_METHOD)
    symmetric = graph.is_undirected
    if (DENSE_MAX_SYMMETRIC if symmetric else DENSE_MAX_VEHICLES) >= N:
        L = np.asarray(graph.laplacian)
        vals = np.linalg.eigvalsh(L).astype(complex) if symmetric else np.linalg.eigvals(L).astype(complex)
        return LaplacianSpectrum(vals, True, "dense (LAPACK)")
    L_csr = sp.csc_matrix(graph.laplacian_csr, dtype=float)
    try:
        if symmetric:
            slow = spla.eigsh(L_csr, k=N_SLOW, sigma=-1e-3, which="LM", return_eigenvectors=False)
            top = spla.eigsh(L_csr, k=1, which="LA", return_eigenvectors=False)
            return LaplacianSpectrum(np.concatenate([slow, top]).astype(complex), False,
                                     "sparse symmetric (ARPACK eigsh, shift-invert)")
        slow = spla.eigs(L_csr, k=N_SLOW, which="SR", return_eigenvectors=False, maxiter=20 * N)
        return LaplacianSpectrum(np.asarray(slow, dtype=complex), False, "sparse (ARPACK eigs)")
    except spla.ArpackNoConvergence:  # rare; exact and slower
        vals = np.linalg.eigvals(np.asarray(graph.laplacian)).astype(complex)
        return LaplacianSpectrum(vals, True, "dense (LAPACK; ARPACK did not converge)")


def reduced(values: np.ndarray) -> np.ndarray:
    """The spectrum of L_r = Q L Q': L's eigenvalues with the one nearest zero removed."""
    vals = np.asarray(values, dtype=complex)
    j = int(np.argmin(np.abs(vals)))
    return np.delete(vals, j)


def slowest_rate(values: np.ndarray) -> float:
    """min Re lambda over the reduced spectrum: the graph block decays at c times this (1/s per unit c)."""
    return float(np.min(reduced(values).real))


def _rates(N: int, offsets: np.ndarray) -> np.ndarray:
    """(C,) slowest rate of each candidate offset set, offsets : (C, d). Re lambda_m is
    sum_o (1 - cos(2 pi m o / N)); m and N - m are mirror images, so m = 1..N/2 suffice."""
    m = np.arange(1, N // 2 + 1)
    cos_table = np.cos(2.0 * np.pi * np.arange(N) / N)
    re = np.zeros((offsets.shape[0], m.size))
    for col in range(offsets.shape[1]):
        re += 1.0 - cos_table[(offsets[:, col, None] * m[None, :]) % N]
    return re.min(axis=1)


def best_circulant(n_vehicles: int, n_offsets: int, *, candidates: int = 1500,
                   seed: int = 0) -> tuple[tuple[int, ...], float]:
    """Offsets (offset 1 first: the ring link, then long-range ones) of a circulant graph with
    ``n_offsets`` in-neighbours per vehicle maximising its slowest rate; returns (offsets, rate).

    Exhaustive for two offsets and for small fleets; else seeded random sets plus the geometric guess
    (1, N^(1/d), N^(2/d), ...) refined by coordinate search. Deterministic for a given seed.
    """
    N, d = int(n_vehicles), int(n_offsets)
    if not 1 <= d <= N - 1:
        raise GraphError(f"a circulant graph on {N} vehicles has 1..{N - 1} offsets, asked for {d}")
    if d == 1:  # every single offset coprime to N gives the ring's spectrum, reordered
        return (1,), float(_rates(N, np.array([[1]]))[0])
    half = N // 2
    exhaustive = d == 2 or math.comb(N - 2, d - 1) <= candidates
    if d == 2:
        cand = np.stack([np.ones(half - 1, int), np.arange(2, half + 1)], axis=1)
    elif exhaustive:  # small fleets: every set
        rest = np.array(list(itertools.combinations(range(2, N), d - 1)), dtype=int)
        cand = np.concatenate([np.ones((rest.shape[0], 1), int), rest], axis=1)
    else:
        rng = np.random.default_rng(seed)
        rand = np.sort(rng.integers(2, half + 1, size=(candidates, d - 1)), axis=1)
        guess = np.round(N ** (np.arange(1, d) / d)).astype(int).clip(2, half)
        cand = np.concatenate([np.ones((candidates + 1, 1), int), np.vstack([guess, rand])], axis=1)
    cand = cand[_distinct(cand)]
    rates = _rates(N, cand)
    best = cand[int(np.argmax(rates))].copy()
    best_rate = float(rates.max())
    if not exhaustive:
        best, best_rate = _refine(N, best, best_rate)
    return tuple(int(o) for o in best), best_rate


def _distinct(offsets: np.ndarray) -> np.ndarray:
    """(C,) bool: the rows whose offsets are pairwise different (a repeated offset is one link)."""
    s = np.sort(offsets, axis=1)
    return np.all(np.diff(s, axis=1) > 0, axis=1)


def _refine(N: int, best: np.ndarray, best_rate: float) -> tuple[np.ndarray, float]:
    """Coordinate search around an offset set (each long-range offset moved by up to +-span)."""
    span = max(2, int(math.sqrt(N)) // 2)
    for _ in range(4):
        improved = False
        for col in range(1, best.size):
            trial = np.repeat(best[None, :], 2 * span + 1, axis=0)
            trial[:, col] = np.clip(best[col] + np.arange(-span, span + 1), 2, N // 2)
            trial = trial[_distinct(trial)]
            if trial.shape[0] == 0:
                continue
            rates = _rates(N, trial)
            j = int(np.argmax(rates))
            if rates[j] > best_rate + 1e-12:
                best, best_rate, improved = trial[j].copy(), float(rates[j]), True
        if not improved:
            break
    return best, best_rate
