"""The sampled certificate with the disturbance state: the separation principle (docs/theory.md).

With the [p, v, d] Kalman bank at its steady-state gain K (`swarm_mav.control.disturbance`) and
d̂ cancelled in the commands, one tick of the double-integrator loop, per axis, is::

    x+ = A_c(x) + B (u(x, v - e_v) - b d̂ + b d) = A_c x + (terms in e)     (controller, plant)
    e+ = (I - K H) F e,   e = [p, v, d] - [p̂, v̂, d̂]                      (the filter's error)
    d+ = d                                                                (the disturbance itself)

because the ground station predicts with the very u it sends, and u + b (d - d̂) = u + b e_d. So the
map is block triangular: its spectrum is the controller's (the sampled loop with v̂ = v and the
disturbance cancelled exactly: `swarm_mav.control.certificate.sampled_loop_matrix` without an
observer) together with the filter's error eigenvalues, one set of three per vehicle, and d's own
eigenvalue 1 (exogenous: it never reaches the formation). Neither part depends on the other: the
disturbance state slows nothing in the controller, and it is stable when both radii are below 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_mav.control.certificate import Certificate
from swarm_mav.control.controller import ControlLaw
from swarm_mav.control.disturbance import disturbance_steady_state, error_eigenvalues

__all__ = ["SeparatedSpectrum", "disturbance_input_gain", "separated_spectrum", "with_separated_check"]


@dataclass(frozen=True, eq=False)
class SeparatedSpectrum:
    controller: np.ndarray  # eigenvalues of the sampled loop with v̂ = v, d̂ = d (free translation removed)
    observer: np.ndarray  # (N, 3) the filter's error eigenvalues per vehicle
    dt_s: float

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.concatenate([self.controller, self.observer.ravel()])

    @property
    def controller_radius(self) -> float:
        return float(np.max(np.abs(self.controller))) if self.controller.size else 0.0

    @property
    def observer_radius(self) -> float:
        return float(np.max(np.abs(self.observer)))

    @property
    def observer_rate(self) -> float:
        """1/s: the slowest error mode's decay, -ln|z| / dt."""
        return float(-np.log(self.observer_radius) / self.dt_s)

    def lines(self) -> list[str]:
        rho = max(self.controller_radius, self.observer_radius)
        return [f"with the disturbance state (separation principle): sampled spectral radius {rho:.4f} = max("
                f"controller {self.controller_radius:.4f}, observer error {self.observer_radius:.4f}); the "
                f"estimate converges at {self.observer_rate:.3g} 1/s"]


def disturbance_input_gain(mode: str, gamma: np.ndarray) -> np.ndarray:
    """(N,) b: 1 in acceleration mode (d an acceleration bias), gamma_i in velocity mode."""
    gamma = np.asarray(gamma, dtype=float)
    return gamma.copy() if mode == "velocity" else np.ones_like(gamma)


def separated_spectrum(law: ControlLaw, dt: float, mode: str, accel_noise_std_mps2: float,
                       position_noise_std_m: float, walk_std: float) -> SeparatedSpectrum:
    """The spectrum of the sampled loop with the disturbance state (module docstring)."""
    from swarm_mav.control.certificate import sampled_loop_matrix

    N = law.n_vehicles
    M = sampled_loop_matrix(law, dt, None, None)  # v̂ = v: the controller alone
    # without an observer the p_hat, v_hat blocks (2, 3) only copy p, v (their columns are zero);
    # without pins vd_hat and its g (5, 7) stay constant
    blocks = (0, 1, 4, 6) if law.pins is None else (0, 1, 4, 5, 6, 7)
    live = np.concatenate([np.arange(k * N, (k + 1) * N) for k in blocks])
    z = np.linalg.eigvals(M[np.ix_(live, live)])
    # a common shift of p (the free translation) is the one eigenvalue exactly 1
    j = int(np.argmin(np.abs(z - 1.0)))
    if z.size and abs(z[j] - 1.0) < 1e-7:
        z = np.delete(z, j)
    b = disturbance_input_gain(mode, law.gamma)
    cache: dict[float, np.ndarray] = {}
    obs = np.zeros((N, 3), dtype=complex)
    for i, bi in enumerate(b):
        if float(bi) not in cache:
            K, _ = disturbance_steady_state(dt, float(bi), accel_noise_std_mps2, position_noise_std_m, walk_std)
            cache[float(bi)] = error_eigenvalues(K, dt, float(bi))
        obs[i] = cache[float(bi)]
    return SeparatedSpectrum(z, obs, dt)


def with_separated_check(cert: Certificate, spectrum: SeparatedSpectrum) -> Certificate:
    """`swarm_mav.control.certificate.with_sampled_check` for the disturbance state: the sampled
    radius is max(controller, observer error); a radius >= 1 is a problem (StabilityError)."""
    from dataclasses import replace

    rho = max(spectrum.controller_radius, spectrum.observer_radius)
    problems = list(cert.problems)
    if not np.isfinite(rho) or rho >= 1.0 - 1e-12:
        problems.append(f"the sampled loop at {1 / spectrum.dt_s:g} Hz with the disturbance state is unstable "
                        f"(spectral radius {rho:.4f} >= 1): lower the gains or raise control_rate_hz")
    return replace(cert, sampled_rate_hz=1.0 / spectrum.dt_s, sampled_spectral_radius=rho, problems=tuple(problems))
