"""The sampled loop one Laplacian eigenvalue at a time (exact for uniform gains on a regular graph).

With the same gains for every vehicle and the same in-degree everywhere (so the self-decay
k + c deg is the same number for all), one tick of the coordinator is
``x+ = sum_j A_j ⊗ L^j x`` with small real matrices A_j. In the Schur basis of L (``L = U T U*``,
T upper triangular with L's eigenvalues on its diagonal) that map is block upper triangular, its
diagonal blocks ``sum_j A_j lambda^j``, one per eigenvalue. So the spectrum of the (6N x 6N) tick
is the union of N small (6 x 6) spectra: O(N) instead of O(N^3), and exact (no diagonalisability
assumed). The blocks are computed by running the core's own `control_outputs`, `advance` and
`luenberger_step` on complex modal coordinates, so they cannot drift from the real tick.

Under partial information (law 28) vd_hat evolves on its own (``I - mu W (L + D)``, not a
function of L alone); `swarm_mav.control.certificate.with_sampled_check` adds that block separately.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm_mav.control.formation import ConstantFormation
from swarm_mav.control.reference import ZeroReference

__all__ = ["modal_spectral_radius", "modal_tick_matrices"]

N_BLOCKS = 6  # p, v, p_hat, v_hat, phi, phi_g (the g `advance` extrapolates from)


class _Diagonal:
    """L acting on modal coordinates: multiplication by each mode's eigenvalue."""

    def __init__(self, lams: np.ndarray) -> None:
        self.lams = lams[:, None]

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return self.lams * x


@dataclass(frozen=True, eq=False)
class _ModalLaw:
    """The attributes `control_outputs` and `advance` read, for M decoupled modes."""

    lams: np.ndarray
    k: np.ndarray
    gamma: np.ndarray
    c: float
    phi_decay: np.ndarray
    formation: ConstantFormation = field(init=False)
    reference: ZeroReference = field(default_factory=lambda: ZeroReference(N_BLOCKS))
    pins: None = None
    mu: None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "formation", ConstantFormation(np.zeros((self.lams.size, N_BLOCKS))))

    @property
    def _lap(self) -> _Diagonal:
        return _Diagonal(self.lams)


def modal_tick_matrices(lams: np.ndarray, k: float, gamma: float, c: float, degree: float, dt: float,
                        g1: float | None, g2: float | None) -> np.ndarray:
    """(M, 6, 6) complex: one tick at period dt on the state [p, v, p_hat, v_hat, phi, phi_g] of each mode
    lambda (M,) of L, with zero formation and reference (the tick's linear part, as
    `swarm_mav.control.certificate.sampled_loop_matrix`). g1 None: the law sees the true velocity."""
    from swarm_mav.control.controller import ControllerState, advance, control_outputs
    from swarm_mav.control.observers import luenberger_step

    lams = np.asarray(lams, dtype=complex)
    M = lams.size
    ones = np.ones(M)
    law = _ModalLaw(lams, k * ones, gamma * ones, float(c), (k + c * degree) * ones)
    X = np.broadcast_to(np.eye(N_BLOCKS, dtype=complex)[:, None, :], (N_BLOCKS, M, N_BLOCKS))
    p, v, p_hat, v_hat, phi, phi_g = (np.array(b) for b in X)  # block b, mode, basis column
    if g1 is None:
        v_hat = v
    state = ControllerState(phi, np.zeros_like(phi), phi_g, None, dt)
    out = control_outputs(state, 0.0, p, v_hat, law)  # type: ignore[arg-type]
    p1 = p + dt * v + 0.5 * dt * dt * out.u
    v1 = v + dt * out.u
    st1 = advance(state, out, dt, law)  # type: ignore[arg-type]
    if g1 is None:
        ph1, vh1 = p1, v1
    else:
        ph1, vh1 = luenberger_step(p_hat, v_hat, p1, out.u, dt, g1 * ones, g2 * ones)  # type: ignore[operator]
    return np.stack([p1, v1, ph1, vh1, st1.phi, st1.phi_g], axis=1)  # type: ignore[list-item]  # (M, 6, 6)


def modal_spectral_radius(lams: np.ndarray, k: float, gamma: float, c: float, degree: float, dt: float,
                          g1: float | None, g2: float | None) -> float:
    """Spectral radius of the whole sampled loop from L's complete spectrum lams (N,), the zero
    included. The zero mode's eigenvalue 1 (a common shift of every position, invisible to the
    law) is dropped, as in `with_sampled_check`."""
    lams = np.asarray(lams, dtype=complex)
    T = modal_tick_matrices(lams, k, gamma, c, degree, dt, g1, g2)
    if not np.all(np.isfinite(T)):
        return math.inf  # the tick overflows (gains far too large for dt): reported by the caller
    z = np.linalg.eigvals(T)  # (N, 6)
    j0 = int(np.argmin(np.abs(lams)))
    zero_mode = z[j0]
    i1 = int(np.argmin(np.abs(zero_mode - 1.0)))
    rest = np.abs(np.delete(z, j0, axis=0))
    others = np.abs(np.delete(zero_mode, i1)) if abs(zero_mode[i1] - 1.0) < 1e-7 else np.abs(zero_mode)
    return float(max(rest.max(initial=0.0), others.max(initial=0.0)))
