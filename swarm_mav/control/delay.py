"""Neighbour data that is d ticks old: the extrapolation the agents use, and its certificate.

In decentralised flight (swarm_mav.agent) vehicle i evaluates the law with its own sample, phi_i
and vd_hat_i of this tick, and with each in-neighbour's p_j, phi_j, vd_hat_j as last received.
`extrapolate_neighbour` carries a late p_j forward by what every agent knows of its motion; the
certificate `delay_certificate` is the spectral radius of the sampled loop when all neighbour data
is exactly d ticks old (a delayed sampled-data system, made finite by carrying the last d ticks of
(p, phi, vd_hat) in the state). It reduces to `certificate.sampled_loop_matrix` at d = 0 (tested).
A delay that varies between 0 and d (loss, jitter) is not covered exactly by the fixed-delay
radius; the agents' freshness bound uses the worst age, which is the case computed here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_mav.control.certificate import SAMPLED_BLOCKS
from swarm_mav.control.controller import (
    ControlLaw,
    ControllerState,
    Outputs,
    advance,
    control_outputs,
)

__all__ = [
    "MAX_DELAY_CHECK_STATES",
    "DelayCertificate",
    "delay_certificate",
    "delayed_loop_matrix",
    "extrapolate_neighbour",
]

MAX_DELAY_CHECK_STATES = 2500  # (8 + 3 d) N per axis: the eigenproblem is O(states^3)


def extrapolate_neighbour(law: ControlLaw, local: int, p: np.ndarray, vd_hat: np.ndarray,
                          t_j: float, t_s: float) -> np.ndarray:
    """Neighbour `local` (row of `law`)'s position p (its first n axes move) from its sample time
    t_j to t_s: p + [delta_j(t_s) - delta_j(t_j)] + the reference's displacement over (t_j, t_s),
    or vd_hat_j (t_s - t_j) under partial information (v_d is not known to every vehicle).
    Exact for a converged formation; a zero age returns p itself."""
    age = t_s - t_j
    if age == 0.0:
        return p
    n = law.dimension
    shift = law.formation.delta(t_s)[local] - law.formation.delta(t_j)[local]
    if law.pins is None:
        shift = shift + (law.reference.displacement(t_s) - law.reference.displacement(t_j))
    else:
        shift = shift + vd_hat * age
    out = np.array(p, dtype=float, copy=True)
    out[:n] += shift
    return out


def _row_outputs(lin: ControlLaw, cur: tuple[np.ndarray, ...], old: tuple[np.ndarray, ...],
                 v_hat: np.ndarray, age: float) -> Outputs:
    """Each vehicle's row with its own current (p, phi, vd_hat) and its neighbours' `old` ones."""
    N = lin.n_vehicles
    rows: list[Outputs] = []
    for i in range(N):
        p = np.stack([extrapolate_neighbour(lin, j, old[0][j], old[2][j], -age, 0.0) for j in range(N)])
        phi, vd = old[1].copy(), old[2].copy()
        p[i], phi[i], vd[i] = cur[0][i], cur[1][i], cur[2][i]
        rows.append(control_outputs(ControllerState(phi, vd), 0.0, p, v_hat, lin))
    pick = lambda name: np.stack([getattr(r, name)[i] for i, r in enumerate(rows)])
    return Outputs(*(pick(f) for f in ("u", "theta", "theta_dot", "phi_dot", "vd_hat_dot", "vd")))


def delayed_loop_matrix(law: ControlLaw, dt: float, g1: np.ndarray | None, g2: np.ndarray | None,
                        delay_ticks: int) -> np.ndarray:
    """One tick's linear map, per axis, with neighbour data `delay_ticks` old.

    State ``[p, v, p_hat, v_hat, phi, vd_hat, phi_g, vd_g, (p, phi, vd_hat) at k-1, ..., at k-d]``,
    (8 + 3d) N (phi_g, vd_g: the previous g that `advance` extrapolates from, as in `sampled_loop_matrix`).
    Zero formation and reference (the map's linear part); the basis vectors ride in the axis
    dimension as in `sampled_loop_matrix`."""
    from swarm_mav.control.formation import ConstantFormation
    from swarm_mav.control.observers import luenberger_step
    from swarm_mav.control.reference import ZeroReference

    N, d = law.n_vehicles, int(delay_ticks)
    b0 = SAMPLED_BLOCKS
    m = (b0 + 3 * d) * N
    lin = ControlLaw(law.graph, law.k, law.gamma, law.c, ConstantFormation(np.zeros((N, m))),
                     ZeroReference(m), law.pins, law.mu)
    X = np.eye(m).reshape(b0 + 3 * d, N, m)
    p, v, p_hat, v_hat, phi, vd_hat, phi_g, vd_g = X[:b0]
    hist = [tuple(X[b0 + 3 * s: b0 + 3 + 3 * s]) for s in range(d)]  # hist[s]: values at tick k-1-s
    if g1 is None:
        v_hat = v
    cur = (p, phi, vd_hat)
    out = _row_outputs(lin, cur, hist[-1] if d else cur, v_hat, d * dt)
    p1 = p + dt * v + 0.5 * dt * dt * out.u
    v1 = v + dt * out.u
    st1 = advance(ControllerState(phi, vd_hat, phi_g, vd_g, dt), out, dt, lin)
    if g1 is None:
        ph1, vh1 = p1, v1
    else:
        ph1, vh1 = luenberger_step(p_hat, v_hat, p1, out.u, dt, g1, g2)  # type: ignore[arg-type]
    shifted = [cur] + hist[:-1] if d else []
    blocks = [p1, v1, ph1, vh1, st1.phi, st1.vd_hat, st1.phi_g, vd_g if st1.vd_g is None else st1.vd_g]
    blocks += [b for h in shifted for b in h]
    return np.concatenate(blocks, axis=0)


@dataclass(frozen=True)
class DelayCertificate:
    delay_ms: float
    delay_ticks: int
    rate_hz: float
    spectral_radius: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0 - 1e-12

    def line(self) -> str:
        verdict = "stable" if self.stable else "UNSTABLE"
        return (f"neighbour data {self.delay_ms:g} ms old ({self.delay_ticks} ticks at {self.rate_hz:g} Hz): "
                f"spectral radius {self.spectral_radius:.6f} ({verdict})")


DENSE_EIG_MAX = 300  # above this many states the map (mostly a shift register) goes to ARPACK


def _largest_eigenvalues(M: np.ndarray) -> np.ndarray:
    """All eigenvalues (small maps), or the few of largest modulus (large, sparse ones: the
    delayed map is mostly the history shift), which is all the radius needs."""
    if M.shape[0] <= DENSE_EIG_MAX:
        return np.linalg.eigvals(M)
    import scipy.sparse as sp
    from scipy.sparse.linalg import ArpackNoConvergence, eigs

    # eigenvalues crowd the unit circle once d is large: with k = 6 ARPACK returned none of the
    # largest at 40 ticks (flocking12: 0.9920 reported, 0.99895 true), so ask for many more and
    # insist on the one every such map has (the common translation, exactly 1), else go dense
    n = M.shape[0]
    k = min(24, n - 2)
    try:
        z = eigs(sp.csr_matrix(M), k=k, ncv=min(n, 5 * k), which="LM", return_eigenvectors=False, tol=1e-12,
                 maxiter=20000)
    except ArpackNoConvergence:
        return np.linalg.eigvals(M)
    return z if np.min(np.abs(z - 1.0)) < 1e-7 else np.linalg.eigvals(M)


def delay_certificate(law: ControlLaw, dt: float, g1: np.ndarray | None, g2: np.ndarray | None,
                      delay_ms: float) -> DelayCertificate:
    """The delayed sampled loop's spectral radius, with neighbour data delay_ms old (rounded up to
    whole ticks: data that is D ms old at a tick was published ceil(D / T) ticks ago at worst)."""
    if not (delay_ms >= 0 and math.isfinite(delay_ms)):
        raise ValueError(f"delay must be a finite number of ms >= 0, got {delay_ms}")
    d = math.ceil(delay_ms / (1000.0 * dt) - 1e-9)
    states = (SAMPLED_BLOCKS + 3 * d) * law.n_vehicles
    if states > MAX_DELAY_CHECK_STATES:
        raise ValueError(f"a {d}-tick delay for {law.n_vehicles} vehicles is {states} states per axis, "
                         f"above the {MAX_DELAY_CHECK_STATES} this check solves")
    M = delayed_loop_matrix(law, dt, g1, g2, d)
    if law.pins is None:  # vd_hat is constant under full information: drop its blocks
        N = law.n_vehicles
        vd_rows = [5, 7] + [SAMPLED_BLOCKS + 2 + 3 * s for s in range(d)]
        live = np.ones(M.shape[0], dtype=bool)
        for b in vd_rows:
            live[b * N:(b + 1) * N] = False
        M = M[np.ix_(live, live)]
    z = _largest_eigenvalues(M)
    keep = np.ones(z.size, dtype=bool)
    j = int(np.argmin(np.abs(z - 1.0)))
    if abs(z[j] - 1.0) < 1e-7:  # the common translation of every position (see with_sampled_check)
        keep[j] = False
    return DelayCertificate(float(delay_ms), d, 1.0 / dt, float(np.max(np.abs(z[keep]))))
