"""Stability certificate (docs/theory.md §6): A_xi / A_eta / A_sigma, Hurwitz, decay rate, settling.

Error coordinates ``sigma = [phi; q; v~; x~; vbar_d]`` (vehicle-major, axis-minor ordering, so
``M ⊗ I_n`` is ``np.kron(M, I_n)``)::

    A_sigma = [ -K⊗I   c(L Q'⊗I)   0      0     0
                 0     -c(L_r⊗I)   Q⊗I    0     Q⊗I
                 0      0         -Γ⊗I    E     0
                 0      0          0      A_o   0
                 0      0          0      0    -mu(F⊗I) ]

The x~ block is present when velocity is estimated (laws 19, 28; A_eta), the vbar_d block under
partial information (law 28; A_sigma); neither gives A_xi (law 8). The matrix is block upper
triangular, so its spectrum is the union of the diagonal blocks' spectra; `certify` uses that
(cheap for N = 1000) and `build_a_sigma` builds the full matrix (tests check the two agree).

Predicted settling: the error is dominated by the slowest mode, ``e(t) ~ e0 exp(alpha t)`` with
alpha the decay rate and e0 the initial formation error max_ij ||p_ij - delta_ij(0)||, so the
estimate is ``t_tol = ln(e0 / tol) / |alpha|``. It is an estimate, not a bound: transient growth
(non-normal modes, repeated eigenvalues) and forcing by delta(t) or v_d(t) can lengthen it.
For the paper's §6.1 run it predicts 6.54 s / 8.84 s against 6.81 s / 8.94 s simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from swarm_mav.control.graph import Graph
from swarm_mav.control.spectrum import laplacian_spectrum, pinned_spectrum, reduced
from swarm_mav.errors import GraphError, StabilityError

__all__ = ["q_matrix", "build_a_sigma", "Mode", "Certificate", "certify", "sampled_loop_matrix",
           "with_sampled_check"]

HURWITZ_MARGIN = 1e-9  # real parts above -margin count as not Hurwitz


def q_matrix(n_vehicles: int) -> np.ndarray:
    """Q : (N-1, N), first column -1/sqrt(N), others I - theta 11', theta = (N - sqrt N)/(N(N-1)).

    Q 1 = 0, Q Q' = I, Q'Q = I - 11'/N.
    """
    N = int(n_vehicles)
    if N < 2:
        raise GraphError(f"the certificate needs at least 2 vehicles, got {N}")
    theta = (N - math.sqrt(N)) / (N * (N - 1))
    Q = np.empty((N - 1, N))
    Q[:, 0] = -1.0 / math.sqrt(N)
    Q[:, 1:] = np.eye(N - 1) - theta
    return Q


def _observer_block(xi1: float, xi2: float, n: int) -> np.ndarray:
    I = np.eye(n)
    return np.block([[-xi1 * I, I], [-xi2 * I, np.zeros((n, n))]])  # A - Xi C


def build_a_sigma(graph: Graph, k: np.ndarray, gamma: np.ndarray, c: float, *, dimension: int = 2,
                  xi1: np.ndarray | None = None, xi2: np.ndarray | None = None,
                  pins: np.ndarray | None = None, mu: float | None = None) -> np.ndarray:
    """The full closed-loop matrix. Without xi it is A_xi (or A_xi plus the vbar_d block); without
    pins it omits the vbar_d block (A_eta). Size (N + (N-1) + N + [2N] + [N]) n."""
    N, n = graph.n_vehicles, int(dimension)
    I = np.eye(n)
    kron = lambda M: np.kron(M, I)  # noqa: E731
    L = graph.laplacian
    Q = q_matrix(N)
    K = np.diag(np.broadcast_to(k, (N,)).astype(float))
    G = np.diag(np.broadcast_to(gamma, (N,)).astype(float))
    observer = xi1 is not None
    partial = pins is not None
    sizes = [N * n, (N - 1) * n, N * n] + ([2 * N * n] if observer else []) + ([N * n] if partial else [])
    offs = np.concatenate([[0], np.cumsum(sizes)])
    A = np.zeros((offs[-1], offs[-1]))

    def put(r: int, col: int, M: np.ndarray) -> None:
        A[offs[r]:offs[r + 1], offs[col]:offs[col + 1]] = M

    put(0, 0, -kron(K))
    put(0, 1, c * kron(L @ Q.T))
    put(1, 1, -c * kron(Q @ L @ Q.T))
    put(1, 2, kron(Q))
    put(2, 2, -kron(G))
    if observer:
        assert xi1 is not None and xi2 is not None  # observer is True only with both gains
        x1 = np.broadcast_to(xi1, (N,))
        x2 = np.broadcast_to(xi2, (N,))
        E = np.zeros((N * n, 2 * N * n))
        Ao = np.zeros((2 * N * n, 2 * N * n))
        for i in range(N):  # building a matrix, not the hot path
            E[i * n:(i + 1) * n, 2 * i * n + n:2 * (i + 1) * n] = G[i, i] * I  # E_i = [0, gamma_i I]
            Ao[2 * i * n:2 * (i + 1) * n, 2 * i * n:2 * (i + 1) * n] = _observer_block(x1[i], x2[i], n)
        put(2, 3, E)
        put(3, 3, Ao)
    if partial:
        r = 4 if observer else 3
        F = L + np.diag(np.asarray(pins, dtype=float))
        put(1, r, kron(Q))
        put(r, r, -float(mu) * kron(F))  # type: ignore[arg-type]
    return A


@dataclass(frozen=True)
class Mode:
    eigenvalue: complex
    block: str  # which diagonal block it comes from

    def __str__(self) -> str:
        z = self.eigenvalue
        if abs(z.imag) < 1e-12:
            return f"{z.real:.4g} ({self.block})"
        return f"{z.real:.4g} ± {abs(z.imag):.4g}i ({self.block})"


@dataclass(frozen=True)
class Certificate:
    """The outcome of `certify`. decay_rate is the largest real part (s^-1; < 0 when Hurwitz)."""

    law: str  # "8", "19" or "28"
    matrix: str  # "A_xi", "A_eta" or "A_sigma"
    n_vehicles: int
    connected: bool
    strongly_connected: bool
    connectivity_ok: bool
    hurwitz: bool
    decay_rate: float
    slowest_modes: tuple[Mode, ...]
    initial_error_m: float | None
    settling_time_s: dict[str, float | None]  # tolerance (str, metres) -> predicted time (s)
    duration_s: float | None
    problems: tuple[str, ...] = field(default=())
    warnings: tuple[str, ...] = field(default=())
    sampled_rate_hz: float | None = None  # the discrete tick checked by `with_sampled_check`
    sampled_spectral_radius: float | None = None

    @property
    def sampled_stable(self) -> bool:
        """The discrete tick's spectral radius is < 1 (True when it was not checked)."""
        return self.sampled_spectral_radius is None or self.sampled_spectral_radius < 1.0 - 1e-12

    @property
    def ok(self) -> bool:
        return self.connectivity_ok and self.hurwitz and self.sampled_stable

    def raise_for_problems(self) -> None:
        """GraphError if the graph fails the proposition's requirement, StabilityError if not Hurwitz."""
        if not self.connectivity_ok:
            raise GraphError("; ".join(p for p in self.problems if p.startswith("graph")))
        if not (self.hurwitz and self.sampled_stable):
            raise StabilityError("; ".join(p for p in self.problems if not p.startswith("graph")))

    def lines(self) -> list[str]:
        yes = lambda b: "yes" if b else "NO"  # noqa: E731
        out = [
            f"law ({self.law}), certificate {self.matrix}, N = {self.n_vehicles}",
            f"graph connected (simple zero eigenvalue of L): {yes(self.connected)}; "
            f"strongly connected: {yes(self.strongly_connected)}",
            f"Hurwitz: {yes(self.hurwitz)}; decay rate (largest real part): {self.decay_rate:.4g} 1/s",
            "slowest modes: " + ", ".join(str(m) for m in self.slowest_modes),
        ]
        if self.initial_error_m is not None:
            parts = [f"{tol} m: " + (f"{t:.2f} s" if t is not None else "never")
                     for tol, t in self.settling_time_s.items()]
            dur = f" (duration {self.duration_s:g} s)" if self.duration_s is not None else ""
            out.append(f"predicted settling from {self.initial_error_m:.3g} m: " + ", ".join(parts) + dur)
        if self.sampled_spectral_radius is not None:
            out.append(f"sampled loop at {self.sampled_rate_hz:g} Hz: spectral radius "
                       f"{self.sampled_spectral_radius:.6f} "
                       f"({'stable' if self.sampled_spectral_radius < 1 else 'UNSTABLE'})")
        out += [f"problem: {p}" for p in self.problems]
        out += [f"warning: {w}" for w in self.warnings]
        return out


def observer_poles(xi1: np.ndarray, xi2: np.ndarray) -> np.ndarray:
    """(N, 2) roots of s^2 + xi1 s + xi2 (the spectrum of A - Xi C), finite for every finite gain.

    Scaled by m = max(|xi1|/2, sqrt|xi2|) so nothing overflows, and the smaller root taken from the
    product of the roots (xi2) so nothing cancels: xi1 = 1e308 gives -1e308 and -xi2/1e308.
    """
    h = 0.5 * np.asarray(xi1, float)
    x2 = np.asarray(xi2, float)
    m = np.maximum(np.abs(h), np.sqrt(np.abs(x2)))
    m = np.where(m > 0, m, 1.0)
    hs, x2s = h / m, x2 / m / m  # |hs|, |x2s| <= 1
    root = np.sqrt((hs * hs - x2s).astype(complex))
    big = -(hs + np.where(hs >= 0, 1.0, -1.0) * root) * m  # no cancellation
    small = np.divide(x2.astype(complex), big, out=np.zeros_like(big), where=big != 0)
    return np.column_stack([big, small])


def _observer_problem(xi1: np.ndarray, xi2: np.ndarray, slowest: float) -> str:
    if np.all(xi1 > 0) and np.all(xi2 > 0):  # Hurwitz in exact arithmetic, but too slow to count
        return (f"observer A - Xi C is not Hurwitz to margin {HURWITZ_MARGIN:g}: its slowest pole is {slowest:.3g} "
                f"1/s (about -xi2/xi1 when xi1^2 >> xi2): lower xi1 or raise xi2")
    return (f"observer gains make A - Xi C non-Hurwitz (need xi1 > 0 and xi2 > 0, got "
            f"xi1 = {xi1.tolist()}, xi2 = {xi2.tolist()})")


def _finite_problems(named: dict[str, object]) -> list[str]:
    """A problem for each input that is not finite (a gain of inf or nan certifies nothing)."""
    out = []
    for name, value in named.items():
        if value is None:
            continue
        arr = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(arr)):
            out.append(f"{name} must be a finite number for every vehicle, got {arr.ravel().tolist()}")
    return out


def _spectrum(graph: Graph, k: np.ndarray, gamma: np.ndarray, c: float, xi1: np.ndarray | None,
              xi2: np.ndarray | None, pins: np.ndarray | None, mu: float | None
              ) -> list[tuple[np.ndarray, str]]:
    """Eigenvalues of each diagonal block of A_sigma (each once; the n copies are identical)."""
    lam_r = reduced(laplacian_spectrum(graph).values)  # spec(L_r) = spec(L) minus one zero
    blocks = [(-np.asarray(k, float).astype(complex), "phi: -k_i"),
              (-c * lam_r, "graph: -c L_r"),
              (-np.asarray(gamma, float).astype(complex), "velocity loop: -gamma_i")]
    if xi1 is not None and xi2 is not None:
        blocks.append((observer_poles(xi1, xi2).T.ravel(), "observer: A - Xi C"))
    if pins is not None and mu is not None:
        blocks.append((-mu * pinned_spectrum(graph, pins), "reference observer: -mu (L + D)"))
    return blocks


def certify(graph: Graph, k: np.ndarray, gamma: np.ndarray, c: float, *,
            xi1: np.ndarray | None = None, xi2: np.ndarray | None = None,
            pins: np.ndarray | None = None, mu: float | None = None,
            initial_error_m: float | None = None, duration_s: float | None = None,
            tolerances_m: tuple[float, ...] = (0.01, 0.001), n_modes: int = 4) -> Certificate:
    """Certify a graph + gains (+ observer gains xi, + pins and mu for partial information).

    Never raises for an unstable or badly connected configuration: it reports it (``ok``,
    ``problems``); call `Certificate.raise_for_problems` to turn that into GraphError/StabilityError.
    """
    N = graph.n_vehicles
    k = np.broadcast_to(np.asarray(k, float), (N,))
    gamma = np.broadcast_to(np.asarray(gamma, float), (N,))
    if xi1 is not None:
        xi1 = np.broadcast_to(np.asarray(xi1, float), (N,))
        xi2 = np.broadcast_to(np.asarray(xi2, float), (N,))
    partial = pins is not None
    law = "28" if partial else ("19" if xi1 is not None else "8")
    matrix = "A_sigma" if partial else ("A_eta" if xi1 is not None else "A_xi")
    problems: list[str] = []
    warnings: list[str] = []
    connected, strong = graph.is_connected, graph.is_strongly_connected
    if partial:
        pins = np.asarray(pins, dtype=bool)
        connectivity_ok = strong and bool(pins.any())
        if not strong:
            problems.append("graph: partial information (law 28) needs a strongly connected graph "
                            "(every vehicle's information must reach every other)")
        if not pins.any():
            problems.append("graph: partial information needs at least one pinned vehicle")
    else:
        connectivity_ok = connected
        if not connected:
            problems.append("graph: not connected: L has a repeated zero eigenvalue (no vehicle's "
                            "information reaches all others)")
    problems += _finite_problems({"gain k": k, "gain gamma": gamma, "coupling c": c, "observer gain xi1": xi1,
                                  "observer gain xi2": xi2, "mu": mu if partial else None})
    if problems and not all(p.startswith("graph") for p in problems):  # nothing finite to certify
        return Certificate(law, matrix, N, connected, strong, connectivity_ok, False, math.nan, (),
                           initial_error_m, {}, duration_s, tuple(problems), ())
    for name, g in (("k", k), ("gamma", gamma)):
        if np.any(g <= 0):
            problems.append(f"gain {name} must be > 0 for every vehicle, got {g.tolist()}")
    if not c > 0:
        problems.append(f"coupling c must be > 0, got {c}")
    if partial and not (mu is not None and mu > 0):
        problems.append(f"mu must be > 0, got {mu}")

    with np.errstate(all="ignore"):  # overflow is reported below, not printed
        blocks = _spectrum(graph, k, gamma, c, xi1, xi2, pins if partial else None, mu)
    overflow = [name for zs, name in blocks if not np.all(np.isfinite(zs))]
    if overflow:
        problems.append(f"eigenvalues of {', '.join(overflow)} overflow: the gains are too large to compute with")
        return Certificate(law, matrix, N, connected, strong, connectivity_ok, False, math.nan, (),
                           initial_error_m, {}, duration_s, tuple(problems), ())
    modes = [Mode(complex(z), name) for zs, name in blocks for z in zs]
    modes.sort(key=lambda m: (-round(m.eigenvalue.real, 9), -abs(m.eigenvalue.imag)))  # ties: oscillatory first
    decay = max(m.eigenvalue.real for m in modes)
    hurwitz = decay < -HURWITZ_MARGIN
    for zs, name in blocks:
        if np.max(zs.real) >= -HURWITZ_MARGIN:
            if name.startswith("observer"):
                problems.append(_observer_problem(np.asarray(xi1), np.asarray(xi2), float(np.max(zs.real))))
            elif name.startswith("graph"):
                if connectivity_ok:  # already reported as a graph problem otherwise
                    problems.append("graph block -c L_r is not Hurwitz")
            elif not name.startswith(("phi", "velocity")):
                problems.append(f"{name} is not Hurwitz (largest real part {np.max(zs.real):.3g})")
    # distinct slowest modes, conjugate pairs shown once
    slowest: list[Mode] = []
    for m in modes:
        if m.eigenvalue.imag < -1e-12:
            continue
        if any(abs(m.eigenvalue - s.eigenvalue) < 1e-9 and m.block == s.block for s in slowest):
            continue
        slowest.append(m)
        if len(slowest) == n_modes:
            break
    settling: dict[str, float | None] = {}
    if initial_error_m is not None:
        for tol in tolerances_m:
            if not hurwitz:
                settling[f"{tol:g}"] = None
            elif initial_error_m <= tol:
                settling[f"{tol:g}"] = 0.0
            else:
                settling[f"{tol:g}"] = math.log(initial_error_m / tol) / -decay
        if duration_s is not None:
            for tol_text, t in settling.items():
                if t is not None and t > duration_s:
                    warnings.append(f"predicted settling to {tol_text} m ({t:.1f} s) exceeds the mission "
                                    f"duration ({duration_s:g} s)")
    return Certificate(law, matrix, N, connected, strong, connectivity_ok, hurwitz, float(decay),
                       tuple(slowest), initial_error_m, settling, duration_s, tuple(problems),
                       tuple(warnings))


def sampled_loop_matrix(law: object, dt: float, g1: np.ndarray | None, g2: np.ndarray | None) -> np.ndarray:
    """The linear map of one discrete tick (as `swarm_mav.simulate.simulate_sampled` runs it), per axis.

    State ``[p, v, p_hat, v_hat, phi, vd_hat, phi_g, vd_g]`` (8N,) with zero formation and reference
    (the map's linear part); phi_g, vd_g are the previous tick's g that `advance` extrapolates from:
    u = law(phi, vd_hat, p, v_hat); plant p+ = p + dt v + dt^2/2 u, v+ = v + dt u; phi, vd_hat by
    `advance`; observer `luenberger_step` with gains (g1, g2) (None: true velocity).
    The n axes decouple identically, so the 8N basis vectors ride in the axis dimension: one tick
    on (N, 8N) arrays gives the whole (8N, 8N) matrix.
    """
    from swarm_mav.control.controller import (
        ControlLaw,
        ControllerState,
        advance,
        control_outputs,
    )
    from swarm_mav.control.formation import ConstantFormation
    from swarm_mav.control.observers import luenberger_step
    from swarm_mav.control.reference import ZeroReference

    assert isinstance(law, ControlLaw)
    N = law.n_vehicles
    m = SAMPLED_BLOCKS * N
    lin = ControlLaw(law.graph, law.k, law.gamma, law.c, ConstantFormation(np.zeros((N, m))),
                     ZeroReference(m), law.pins, law.mu)
    X = np.eye(m).reshape(SAMPLED_BLOCKS, N, m)  # X[b, i, col]: block b, vehicle i, basis column
    p, v, p_hat, v_hat, phi, vd_hat, phi_g, vd_g = X
    if g1 is None:
        v_hat = v
    state = ControllerState(phi, vd_hat, phi_g, vd_g, dt)
    out = control_outputs(state, 0.0, p, v_hat, lin)
    p1 = p + dt * v + 0.5 * dt * dt * out.u
    v1 = v + dt * out.u
    st1 = advance(state, out, dt, lin)
    if g1 is None:
        ph1, vh1 = p1, v1
    else:
        ph1, vh1 = luenberger_step(p_hat, v_hat, p1, out.u, dt, g1, g2)  # type: ignore[arg-type]
    return np.concatenate([p1, v1, ph1, vh1, st1.phi, st1.vd_hat, st1.phi_g,
                           vd_g if st1.vd_g is None else st1.vd_g], axis=0)


SAMPLED_BLOCKS = 8
FULL_INFORMATION_BLOCKS = (0, 1, 2, 3, 4, 6)  # vd_hat and vd_g are unused (constant) without pins


MAX_SAMPLED_CHECK_N = 300  # the whole (8N, 8N) eigenproblem costs O(N^3)


def with_sampled_check(cert: Certificate, law: object, dt: float, g1: np.ndarray | None,
                       g2: np.ndarray | None) -> Certificate:
    """Add the discrete tick's spectral radius at period dt; radius >= 1 is a problem (StabilityError).

    The continuous certificate cannot see this: large gains at a low control rate destabilise the
    sampled loop although A_sigma is Hurwitz. Computed per Laplacian eigenvalue
    (`swarm_mav.control.modal`) where that is exact (uniform gains, regular graph), else from the
    whole tick matrix up to MAX_SAMPLED_CHECK_N vehicles, else skipped (fields None).
    """
    with np.errstate(all="ignore"):  # overflow is reported below, not printed
        rho_or_none = _modal_radius(law, dt, g1, g2)
        if rho_or_none is not None:
            rho = rho_or_none
        elif getattr(law, "n_vehicles", 0) <= MAX_SAMPLED_CHECK_N:
            rho = _dense_radius(law, dt, g1, g2)
        else:
            return cert
    problems = list(cert.problems)
    if not math.isfinite(rho):
        problems.append(f"the sampled loop at {1 / dt:g} Hz cannot be evaluated: one tick overflows (gains far "
                        f"too large for a {dt:g} s period): lower the gains or raise control_rate_hz")
        rho = math.inf
    elif rho >= 1.0 - 1e-12:
        problems.append(f"the sampled loop at {1 / dt:g} Hz is unstable (spectral radius {rho:.4f} >= 1): "
                        f"lower the gains or raise control_rate_hz")
    return replace(cert, sampled_rate_hz=1.0 / dt, sampled_spectral_radius=rho, problems=tuple(problems))


def _dense_radius(law: object, dt: float, g1: np.ndarray | None, g2: np.ndarray | None) -> float:
    n_vehicles = getattr(law, "n_vehicles", 0)
    M = sampled_loop_matrix(law, dt, g1, g2)
    if getattr(law, "pins", None) is None:
        live = np.concatenate([np.arange(b * n_vehicles, (b + 1) * n_vehicles) for b in FULL_INFORMATION_BLOCKS])
        M = M[np.ix_(live, live)]
    if not np.all(np.isfinite(M)):
        return math.inf  # the tick overflows: reported by with_sampled_check
    z = np.linalg.eigvals(M)
    # A common shift of p and p_hat changes nothing the law sees: that one eigenvalue is exactly 1
    # (the mode Q removes in the continuous certificate). Drop it, if present.
    keep = np.ones(z.size, dtype=bool)
    j = int(np.argmin(np.abs(z - 1.0)))
    if abs(z[j] - 1.0) < 1e-7:
        keep[j] = False
    return float(np.max(np.abs(z[keep])))


def _uniform(x: np.ndarray | None) -> bool:
    return x is None or bool(np.all(np.asarray(x) == np.asarray(x).flat[0]))


def _modal_radius(law: object, dt: float, g1: np.ndarray | None, g2: np.ndarray | None) -> float | None:
    """The sampled radius one Laplacian eigenvalue at a time (`swarm_mav.control.modal`), or None
    where that is not exact or affordable: gains differing between vehicles, an irregular graph,
    an incomplete spectrum, or (partial information) a vd_hat block too large for LAPACK."""
    from swarm_mav.control.controller import ControlLaw, _etd_weights
    from swarm_mav.control.modal import modal_spectral_radius
    from swarm_mav.control.spectrum import DENSE_MAX_VEHICLES

    assert isinstance(law, ControlLaw)
    deg = law.graph.in_degree
    spec = laplacian_spectrum(law.graph)
    if not (spec.complete and all(_uniform(x) for x in (law.k, law.gamma, g1, g2, deg))):
        return None
    rho = modal_spectral_radius(spec.values, float(law.k[0]), float(law.gamma[0]), law.c, float(deg[0]), dt,
                                None if g1 is None else float(g1[0]), None if g2 is None else float(g2[0]))
    if law.pins is None:
        return rho
    if law.n_vehicles > DENSE_MAX_VEHICLES:
        return None
    # [vd_hat, vd_g]+ under `advance` (it drives, is not driven): g = G vd_hat, G = beta - mu (L + D),
    # vd_hat+ = w0 vd_hat + w1 g + w2 (g - vd_g), vd_g+ = g
    w0, w1, w2 = _etd_weights(law.vd_hat_decay, dt)
    F = np.asarray(law.graph.laplacian) + np.diag(law.pins.astype(float))
    G = np.diag(law.vd_hat_decay) - float(law.mu) * F  # type: ignore[arg-type]
    vd_map = np.block([[np.diag(w0) + (w1 + w2)[:, None] * G, -np.diag(w2)], [G, np.zeros_like(G)]])
    if not np.all(np.isfinite(vd_map)):
        return math.inf
    return max(rho, float(np.max(np.abs(np.linalg.eigvals(vd_map)))))
