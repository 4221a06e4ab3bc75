"""Suggest a graph and gains that settle in a given time, from spectra alone (no trial simulation).

The certificate predicts settling to tolerance tol from initial formation error e0 as
``ln(e0 / tol) / |alpha|``, alpha the slowest eigenvalue's real part over the diagonal blocks of
A_sigma: -k_i, -gamma_i, the observer poles, -mu (L + D) and the graph block -c L_r. To settle
within S seconds every block must decay faster than ``alpha_req = margin ln(e0 / tol) / S``; the
margin (default 1.25) covers what the estimate ignores (tied modes, transient coupling between
blocks). Gains that are too slow are raised to alpha_req directly. For the graph block the rate is
``c min Re lambda(L_r)``: `swarm_mav.control.spectrum.best_circulant` finds, for d in-neighbours per
vehicle, the circulant offsets maximising ``min Re lambda`` (closed form), and c follows. The
search keeps d (the current graph's largest in-degree) when c need not grow more than
MAX_C_RAISE times; else it adds one neighbour per vehicle at a time and says so. At d = 1 the
directed ring is already the best circulant (every single offset gives the ring's spectrum), so
a ring that is too slow always gets a second neighbour. Every candidate is certified again,
including the sampled loop at the control rate (`with_sampled_check`).

Saturation is outside the linear certificate: two vehicles close their gap at most at twice the
speed limit, so no gain settles faster than ``(e0 - tol) / (2 v_max)``; `suggest` says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_mav.control.certificate import Certificate, certify, with_sampled_check
from swarm_mav.control.controller import ControlLaw
from swarm_mav.control.formation import ConstantFormation
from swarm_mav.control.graph import Graph
from swarm_mav.control.observers import luenberger_discrete_gains
from swarm_mav.control.reference import ZeroReference
from swarm_mav.control.spectrum import best_circulant, pinned_spectrum

__all__ = ["MAX_C_RAISE", "MAX_EXTRA_NEIGHBOURS", "Gains", "Suggestion", "suggest"]

MAX_C_RAISE = 5.0  # c may grow this many times before a neighbour is added instead
MAX_EXTRA_NEIGHBOURS = 4


@dataclass(frozen=True)
class Gains:
    """Uniform gains (scalars). xi1, xi2: Luenberger observer (None: none or Kalman)."""

    k: float
    gamma: float
    c: float
    mu: float | None = None
    xi1: float | None = None
    xi2: float | None = None


@dataclass(frozen=True)
class Suggestion:
    """A circulant graph (offsets) and gains predicted to settle to tolerance_m within settle_s."""

    settle_s: float
    tolerance_m: float
    required_rate: float  # 1/s every block must beat (margin included)
    original_degree: int
    notes: tuple[str, ...]
    offsets: tuple[int, ...] | None = None  # None: nothing found (the notes say what was tried)
    degree: int = 0  # in-neighbours per vehicle
    gains: Gains | None = None
    certificate: Certificate | None = None

    @property
    def found(self) -> bool:
        return self.offsets is not None

    @property
    def predicted_settling_s(self) -> float | None:
        return None if self.certificate is None else self.certificate.settling_time_s.get(f"{self.tolerance_m:g}")

    def lines(self) -> list[str]:
        out = [(f"suggestion for settling to {self.tolerance_m:g} m within {self.settle_s:g} s "
                f"(every mode faster than {-self.required_rate:.4g} 1/s):")]
        out += [f"  note: {n}" for n in self.notes]
        if self.gains is None or self.certificate is None or self.offsets is None:
            return [*out, (f"  none found: no circulant graph with up to {MAX_EXTRA_NEIGHBOURS} more "
                           f"in-neighbours per vehicle meets it; allow more time (or a higher control rate)")]
        g = self.gains
        ctl = f"k: {g.k:.4g}, gamma: {g.gamma:.4g}, c: {g.c:.4g}" + (f", mu: {g.mu:.4g}" if g.mu else "")
        out.append(f"  graph: {{topology: circulant, offsets: {list(self.offsets)}}}   "
                   f"# {self.degree} in-neighbour(s) per vehicle (now {self.original_degree})")
        out.append(f"  controller: {{{ctl}}}")
        if g.xi1 is not None:
            out.append(f"  observer: {{xi1: {g.xi1:.4g}, xi2: {g.xi2:.4g}}}")
        cert = self.certificate
        t = self.predicted_settling_s
        pred = f"  predicted: decay rate {cert.decay_rate:.4g} 1/s, settling to {self.tolerance_m:g} m in "
        pred += (f"{t:.2f} s" if t is not None else "never")
        if cert.sampled_spectral_radius is not None:
            pred += f"; sampled loop at {cert.sampled_rate_hz:g} Hz: spectral radius {cert.sampled_spectral_radius:.6f}"
        out.append(pred)
        return out


def _observer_rate(xi1: float, xi2: float) -> float:
    """Decay rate of the Luenberger error poles s^2 + xi1 s + xi2 (positive)."""
    disc = xi1 * xi1 / 4.0 - xi2
    return xi1 / 2.0 - (math.sqrt(disc) if disc > 0 else 0.0)


def _raise_gains(g: Gains, rate: float, notes: list[str]) -> Gains:
    """Raise k, gamma, the Luenberger poles to at least `rate` (1/s); graph-free blocks only."""
    k, gamma, xi1, xi2 = g.k, g.gamma, g.xi1, g.xi2
    rate = _round_up(1.02 * rate)  # strictly faster, and a number a person can type
    if k < rate:
        notes.append(f"k = {k:g} alone would decay at {-k:g} 1/s: raised to {rate:.3g}")
        k = rate
    if gamma < rate:
        notes.append(f"gamma = {gamma:g} alone would decay at {-gamma:g} 1/s: raised to {rate:.3g}")
        gamma = rate
    if xi1 is not None and xi2 is not None and _observer_rate(xi1, xi2) < rate:
        s = rate / _observer_rate(xi1, xi2)  # scaling both poles by s: xi1 s, xi2 s^2
        x1, x2 = xi1, xi2
        for _ in range(50):  # rounding xi1 up can slow the slow pole: scale on until it does not
            xi1, xi2 = _round_up(x1 * s), _round_up(x2 * s * s)
            if _observer_rate(xi1, xi2) >= rate:
                break
            s *= 1.02
        notes.append(f"observer poles scaled by {s:.3g}: xi1 {g.xi1:g} -> {xi1:.4g}, xi2 {g.xi2:g} -> {xi2:.4g}")
    return Gains(k, gamma, g.c, g.mu, xi1, xi2)


def _certify(graph: Graph, g: Gains, pins: np.ndarray | None, e0: float, tol: float, dt: float,
             observer: str, kalman_gains: tuple[float, float] | None) -> Certificate:
    N = graph.n_vehicles
    k, gamma = np.full(N, g.k), np.full(N, g.gamma)
    luenberger = g.xi1 is not None and g.xi2 is not None
    xi1 = np.full(N, g.xi1) if luenberger else None
    xi2 = np.full(N, g.xi2) if luenberger else None
    cert = certify(graph, k, gamma, g.c, xi1=xi1, xi2=xi2, pins=pins, mu=g.mu, initial_error_m=e0,
                   tolerances_m=(tol,))
    if not cert.ok:
        return cert
    law = ControlLaw(graph, k, gamma, g.c, ConstantFormation(np.zeros((N, 1))),
                     ZeroReference(1), pins=pins, mu=g.mu)
    if observer == "luenberger":
        g1, g2 = luenberger_discrete_gains(np.full(N, g.xi1), np.full(N, g.xi2), dt)
    elif observer == "kalman" and kalman_gains is not None:
        g1, g2 = np.full(N, kalman_gains[0]), np.full(N, kalman_gains[1])
    else:
        g1 = g2 = None  # type: ignore[assignment]
    return with_sampled_check(cert, law, dt, g1, g2)


def _meets(cert: Certificate, rate: float, dt: float, margin: float) -> bool:
    """Continuous decay faster than rate and the sampled loop decaying at least at rate / margin."""
    if not cert.ok or cert.decay_rate > -rate:
        return False
    rho = cert.sampled_spectral_radius
    return rho is None or -math.log(rho) / dt >= rate / margin


def suggest(graph: Graph, gains: Gains, *, initial_error_m: float, settle_s: float, dt: float,
            tolerance_m: float = 0.01, pins: np.ndarray | None = None, observer: str = "luenberger",
            kalman_gains: tuple[float, float] | None = None, max_speed_mps: float | None = None,
            margin: float = 1.25) -> Suggestion:
    """The circulant graph (fewest in-neighbours first) and gains predicted to settle within
    settle_s (module docstring); not `found` when MAX_EXTRA_NEIGHBOURS more neighbours do not suffice."""
    N = graph.n_vehicles
    e0, tol = float(initial_error_m), float(tolerance_m)
    rate = margin * math.log(max(e0, tol) / tol) / float(settle_s)
    notes: list[str] = []
    if max_speed_mps and (e0 - tol) / (2.0 * max_speed_mps) > settle_s:
        notes.append(f"at max_speed_mps {max_speed_mps:g} closing {e0:.3g} m takes at least "
                     f"{(e0 - tol) / (2 * max_speed_mps):.1f} s whatever the gains (saturation is "
                     f"outside the linear prediction)")
    base = _raise_gains(gains, rate, notes) if rate > 0 else gains
    d0 = int(max(1, graph.in_degree.max()))
    for d in range(d0, min(d0 + MAX_EXTRA_NEIGHBOURS, N - 1) + 1):
        offsets, lam = best_circulant(N, d)
        c = max(gains.c, _round_up(1.02 * rate / lam))
        if c > MAX_C_RAISE * gains.c:
            notes.append(f"with {d} in-neighbour(s) the best circulant {list(offsets)} needs c = "
                         f"{rate / lam:.3g} (more than {MAX_C_RAISE:g} x c = {MAX_C_RAISE * gains.c:g})")
            continue
        candidate = Graph.circulant(N, offsets)
        g = Gains(base.k, base.gamma, c, _mu_for(candidate, pins, base.mu, rate), base.xi1, base.xi2)
        cert = _certify(candidate, g, pins, e0, tol, dt, observer, kalman_gains)
        if _meets(cert, rate, dt, margin):
            return Suggestion(float(settle_s), tol, rate, d0, tuple(notes), offsets, d, g, cert)
        notes.append(f"with {d} in-neighbour(s), circulant {list(offsets)} at c = {c:.3g}: "
                     f"{_shortfall(cert, dt)}")
    return Suggestion(float(settle_s), tol, rate, d0, tuple(notes))


def _shortfall(cert: Certificate, dt: float) -> str:
    """Why a candidate failed: its continuous decay rate and what the sampled loop makes of it."""
    rho = cert.sampled_spectral_radius
    text = f"decay rate {cert.decay_rate:.4g} 1/s"
    if rho is not None:
        text += (f", the {1 / dt:g} Hz loop decays at {math.log(rho) / dt:.4g} 1/s" if rho < 1
                 else f", the {1 / dt:g} Hz loop is unstable (spectral radius {rho:.4f})")
    return text


def _mu_for(graph: Graph, pins: np.ndarray | None, mu: float | None, rate: float) -> float | None:
    """mu so that the reference observer -mu (L + D) decays faster than rate (unchanged if it does)."""
    if pins is None or mu is None:
        return mu
    slow = float(np.min(pinned_spectrum(graph, pins).real))
    return max(mu, _round_up(1.02 * rate / slow)) if slow > 0 else mu


def _round_up(x: float) -> float:
    """Up to two significant figures (a gain a person can type)."""
    if x <= 0:
        return x
    e = math.floor(math.log10(x)) - 1
    return math.ceil(x / 10.0 ** e) * 10.0 ** e
