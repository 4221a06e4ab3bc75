"""The batched per-mode path of the autopilot certificate against the slow path it replaced (one
`_mode_matrix` build and one eigvals per Laplacian eigenvalue), and the Padé state space against
scipy.signal.tf2ss's."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_mock.vehicle_model import load_model
from swarm_mav.control.autopilot_certificate import (
    LoopModel,
    _mode_matrix,
    closed_loop_eigenvalues,
    mode_eigenvalues,
    pade,
)
from swarm_mav.control.graph import Graph
from swarm_mav.control.spectrum import laplacian_spectrum

GAINS = dict(k=2.0, gamma=4.0, c=1.5, xi1=6.3, xi2=20.0)
MODELS = {"ideal": LoopModel.ideal(), "px4": LoopModel.from_vehicle_model(load_model("px4")),
          "arducopter": LoopModel.from_vehicle_model(load_model("arducopter"))}


def _slow(lams: np.ndarray, model: LoopModel, mode: str, delay_s: float) -> np.ndarray:
    """What closed_loop_eigenvalues computed before: one (1, 1) build and one eigvals per λ."""
    g = GAINS
    one = np.ones(1)
    return np.stack([np.linalg.eigvals(_mode_matrix(np.array([[lam]]), one * g["k"], one * g["gamma"], g["c"],
                                                    one * g["xi1"], one * g["xi2"], model, mode, delay_s))
                     for lam in lams])


def _same_spectrum(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    """Equal multisets up to tol (relative to the largest modulus), matched by nearest neighbour
    both ways: sorting would pair -5.15 + 4.3i with -5.15 - 4.3i when the real parts tie to 1e-15."""
    if a.shape != b.shape:
        return False
    d = np.abs(a[:, None] - b[None, :])
    scale = tol * max(1.0, float(np.abs(a).max()))
    return bool(np.all(d.min(axis=1) < scale) and np.all(d.min(axis=0) < scale))


GRAPHS = {"directed ring 12": Graph.directed_ring(12), "circulant 20 [1, 7]": Graph.circulant(20, [1, 7]),
          "complete 5": Graph.complete(5), "undirected ring 9": Graph.ring(9)}


@pytest.mark.parametrize("graph", GRAPHS.values(), ids=GRAPHS.keys())
@pytest.mark.parametrize("model", MODELS.values(), ids=MODELS.keys())
@pytest.mark.parametrize("mode", ["velocity", "acceleration"])
def test_batched_modes_equal_the_slow_path(graph, model, mode):
    lams = laplacian_spectrum(graph).values
    delay = model.delay_s + 0.01
    g = GAINS
    fast = mode_eigenvalues(lams, g["k"], g["gamma"], g["c"], g["xi1"], g["xi2"], model, mode, delay)
    slow = _slow(lams, model, mode, delay)
    assert fast.shape == slow.shape
    for row_fast, row_slow in zip(fast, slow):
        assert _same_spectrum(row_fast, row_slow)


@pytest.mark.parametrize("n, offsets", [(12, [1]), (21, [1, 5]), (1000, [1, 117, 165])])
def test_mirrored_circulant_modes_are_the_solved_ones(n, offsets):
    """mirror=True solves m <= N/2 and conjugates the rest: the same rows as solving every λ."""
    lams = laplacian_spectrum(Graph.circulant(n, offsets)).values
    g, model = GAINS, MODELS["px4"]
    full = mode_eigenvalues(lams, g["k"], g["gamma"], g["c"], g["xi1"], g["xi2"], model, "velocity", 0.17)
    half = mode_eigenvalues(lams, g["k"], g["gamma"], g["c"], g["xi1"], g["xi2"], model, "velocity", 0.17,
                            mirror=True)
    assert half.shape == full.shape
    for a, b in zip(half, full):
        assert _same_spectrum(a, b)


def test_mode_matrix_is_affine_in_the_laplacian_eigenvalue():
    """The premise of the batching: A(λ) = A0 + λ A1 exactly (no λ² term anywhere in the loop)."""
    g = GAINS
    one = np.ones(1)
    for model in MODELS.values():
        A = [_mode_matrix(np.array([[lam]]), one * g["k"], one * g["gamma"], g["c"], one * g["xi1"],
                          one * g["xi2"], model, "velocity", 0.17) for lam in (0.0, 1.0, 2.0 + 1.0j)]
        assert np.allclose(A[2], A[0] + (2.0 + 1.0j) * (A[1] - A[0]), atol=1e-12)


def test_closed_loop_equal_gains_match_the_dense_fleet_loop():
    """Independent of the modal split: the whole-fleet (5N x 5N and more) matrix has the same
    eigenvalues, the free translation aside."""
    graph = Graph.circulant(10, [1, 3])
    model = MODELS["px4"]
    n = graph.n_vehicles
    g = GAINS
    formation, common = closed_loop_eigenvalues(graph, np.full(n, g["k"]), np.full(n, g["gamma"]), g["c"],
                                                np.full(n, g["xi1"]), np.full(n, g["xi2"]), model, "velocity", 0.17)
    dense = np.linalg.eigvals(_mode_matrix(np.asarray(graph.laplacian, float), np.full(n, g["k"]),
                                           np.full(n, g["gamma"]), g["c"], np.full(n, g["xi1"]),
                                           np.full(n, g["xi2"]), model, "velocity", 0.17))
    ours = np.concatenate([formation, common])
    j = int(np.argmin(np.abs(dense)))  # the free translation, dropped by closed_loop_eigenvalues
    # repeated eigenvalues (the observer's, one per vehicle) are found to about sqrt(eps) by LAPACK
    assert _same_spectrum(ours, np.delete(dense, j), tol=1e-6)


@pytest.mark.parametrize("delay", [0.02, 0.17, 0.6])
def test_pade_state_space_is_scipys(delay):
    """The (3, 3) Padé coefficients through scipy.signal.tf2ss, as the module built it before."""
    from math import factorial

    from scipy.signal import tf2ss

    m = 3
    c = [factorial(2 * m - k) * factorial(m) / (factorial(2 * m) * factorial(k) * factorial(m - k))
         for k in range(m + 1)]
    num = [c[k] * (-delay) ** k for k in range(m + 1)][::-1]
    den = [c[k] * delay ** k for k in range(m + 1)][::-1]
    for ours, scipys in zip(pade(delay), tf2ss(num, den)):
        assert ours.shape == scipys.shape
        assert np.allclose(ours, scipys, rtol=1e-12, atol=1e-12)
