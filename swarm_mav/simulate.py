"""Closed-loop simulation without MAVLink: the plant is integrated, the controller is the core's.

Two loops:
- ``continuous`` (observer luenberger / none): the whole closed loop, state
  [p, v, p_hat, v_hat, phi, vd_hat], integrated by scipy ``solve_ivp`` (DOP853, rtol = 1e-10,
  atol = 1e-12). Tightening both tolerances 100x changes the paper run's formation error by less than
  1e-9 m (tests/test_simulate_paper.py checks it), so the stated error is < 1e-9 m.
- ``sampled``: the discrete tick the coordinator runs, at control_rate_hz: observer step
  (sampled Luenberger or Kalman bank), `control_outputs`, `advance`, with u held over the period.
  The plant (a double integrator under a held u) is integrated exactly, so the only errors are the
  loop's own discretisation. The Kalman observer always uses this loop (it is a discrete filter).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from swarm_mav.control.controller import ControllerState, Outputs, advance, control_outputs
from swarm_mav.control.observers import (luenberger_discrete_gains, luenberger_rhs, luenberger_step)
from swarm_mav.metrics import compute_metrics
from swarm_mav.scenario import Scenario

__all__ = ["SimulationResult", "simulate", "simulate_continuous", "simulate_sampled", "RTOL", "ATOL"]

RTOL = 1e-10
ATOL = 1e-12

Progress = Callable[[float], None]  # called with the fraction done, 0..1


@dataclass(eq=False)
class SimulationResult:
    """Samples at t : (T,). (T, N, n): p, v, p_hat, v_hat, phi, vd_hat, u, theta, delta, delta_dot.
    v_d : (T, n)."""

    loop: str
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    p_hat: np.ndarray
    v_hat: np.ndarray
    phi: np.ndarray
    vd_hat: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    delta: np.ndarray
    delta_dot: np.ndarray
    v_d: np.ndarray
    full_information: bool
    info: dict[str, Any] = field(default_factory=dict)

    def metrics(self, certificate_decay_rate: float | None = None) -> dict[str, Any]:
        return compute_metrics(self.t, self.p, self.v, self.v_hat, self.delta, self.delta_dot, self.v_d,
                               None if self.full_information else self.vd_hat, u=self.u,
                               certificate_decay_rate=certificate_decay_rate,
                               extra={"loop": self.loop, **self.info})


def _sample_times(duration_s: float, sample_dt: float) -> np.ndarray:
    n = int(np.floor(duration_s / sample_dt + 1e-9))
    t = np.arange(n + 1) * sample_dt
    return t if abs(t[-1] - duration_s) < 1e-9 else np.append(t, duration_s)


def simulate_continuous(scenario: Scenario, sample_dt: float = 0.1, progress: Progress | None = None,
                        rtol: float = RTOL, atol: float = ATOL) -> SimulationResult:
    """Integrate the continuous closed loop (law 8, 19 or 28 with observer (18) / true velocity)."""
    if scenario.observer == "kalman":
        raise ValueError("the Kalman observer is discrete: use simulate_sampled")
    law = scenario.law
    N, n = scenario.n_vehicles, scenario.dimension
    blk = N * n
    full_state = scenario.observer == "none"
    xi1, xi2 = scenario.xi1, scenario.xi2
    T = scenario.duration_s
    last = [0.0]

    def unpack(y: np.ndarray) -> list[np.ndarray]:
        return [y[i * blk:(i + 1) * blk].reshape(N, n) for i in range(6)]

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        p, v, p_hat, v_hat, phi, vd_hat = unpack(y)
        out = control_outputs(ControllerState(phi, vd_hat), t, p, v if full_state else v_hat, law)
        if full_state:
            dp_hat, dv_hat = v, out.u  # the estimate is the truth
        else:
            dp_hat, dv_hat = luenberger_rhs(p_hat, v_hat, p, out.u, xi1, xi2)
        if progress is not None and t - last[0] > 0.01 * T:
            last[0] = t
            progress(min(t / T, 1.0))
        return np.concatenate([v.ravel(), out.u.ravel(), dp_hat.ravel(), dv_hat.ravel(),
                               out.phi_dot.ravel(), out.vd_hat_dot.ravel()])

    st0 = scenario.initial_controller_state()
    y0 = np.concatenate([a.ravel() for a in (scenario.p0, scenario.v0, scenario.p_hat0, scenario.v_hat0,
                                             st0.phi, st0.vd_hat)])
    t_eval = _sample_times(T, sample_dt)
    sol = solve_ivp(rhs, (0.0, T), y0, method="DOP853", t_eval=t_eval, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"integration failed: {sol.message}")
    if progress is not None:
        progress(1.0)
    parts = [sol.y[i * blk:(i + 1) * blk].T.reshape(-1, N, n) for i in range(6)]
    p, v, p_hat, v_hat, phi, vd_hat = parts
    if full_state:
        p_hat, v_hat = p.copy(), v.copy()
    us, thetas = [], []
    for k, tk in enumerate(sol.t):
        o = control_outputs(ControllerState(phi[k], vd_hat[k]), tk, p[k], v_hat[k], law)
        us.append(o.u)
        thetas.append(o.theta)
    return SimulationResult(
        "continuous", sol.t, p, v, p_hat, v_hat, phi, vd_hat, np.array(us), np.array(thetas),
        np.array([law.formation.delta(tk) for tk in sol.t]),
        np.array([law.formation.delta_dot(tk) for tk in sol.t]),
        np.array([law.reference.v_d(tk) for tk in sol.t]), law.full_information,
        {"integrator": f"solve_ivp DOP853 rtol={rtol:g} atol={atol:g}", "nfev": int(sol.nfev)})


def simulate_sampled(scenario: Scenario, sample_dt: float = 0.1, progress: Progress | None = None,
                     noise_seed: int | None = None, kalman_backend: str = "batched") -> SimulationResult:
    """The discrete tick at control_rate_hz against an exactly integrated plant.

    Per tick k (t_k = k dt): measure z = p(t_k) (plus N(0, position_noise_std_m^2) if noise_seed is
    given), update the observer with the u held since t_{k-1}, evaluate the law, hold u for dt.
    """
    law = scenario.law
    N, n = scenario.n_vehicles, scenario.dimension
    dt = scenario.dt_s
    T = scenario.duration_s
    n_ticks = int(round(T / dt))
    every = max(1, int(round(sample_dt / dt)))
    rng = np.random.default_rng(noise_seed) if noise_seed is not None else None
    sigma = scenario.mission.observer.position_noise_std_m
    p, v = scenario.p0.copy(), scenario.v0.copy()
    p_hat, v_hat = scenario.p_hat0.copy(), scenario.v_hat0.copy()
    state = scenario.initial_controller_state()
    u = np.zeros((N, n))
    bank = scenario.kalman_bank(kalman_backend) if scenario.observer == "kalman" else None
    g1, g2 = luenberger_discrete_gains(scenario.xi1, scenario.xi2, dt)
    rec: dict[str, list[np.ndarray]] = {k: [] for k in
                                        ("t", "p", "v", "p_hat", "v_hat", "phi", "vd_hat", "u", "theta")}
    mask = np.ones(N, dtype=bool)
    for k in range(n_ticks + 1):
        t = k * dt
        z = p if rng is None else p + rng.normal(0.0, sigma, size=p.shape)
        if scenario.observer == "none":
            p_hat, v_hat = p, v
        elif bank is not None:
            bank.step(z, np.full(N, t), mask, u)
            p_hat, v_hat = bank.p_hat, bank.v_hat
        elif k > 0:
            p_hat, v_hat = luenberger_step(p_hat, v_hat, z, u, dt, g1, g2)
        out: Outputs = control_outputs(state, t, z, v_hat, law)
        u = out.u
        if k % every == 0 or k == n_ticks:
            for key, val in (("t", np.array(t)), ("p", p), ("v", v), ("p_hat", p_hat), ("v_hat", v_hat),
                             ("phi", state.phi), ("vd_hat", state.vd_hat), ("u", u), ("theta", out.theta)):
                rec[key].append(np.array(val, copy=True))
            if progress is not None:
                progress(k / n_ticks)
        if k == n_ticks:
            break
        # exact double integrator under the held u
        p = p + dt * v + (0.5 * dt * dt) * u
        v = v + dt * u
        state = advance(state, out, dt, law)
    ts = np.array(rec["t"])
    arr = {key: np.array(val) for key, val in rec.items() if key != "t"}
    return SimulationResult(
        "sampled", ts, arr["p"], arr["v"], arr["p_hat"], arr["v_hat"], arr["phi"], arr["vd_hat"],
        arr["u"], arr["theta"],
        np.array([law.formation.delta(tk) for tk in ts]),
        np.array([law.formation.delta_dot(tk) for tk in ts]),
        np.array([law.reference.v_d(tk) for tk in ts]), law.full_information,
        {"control_rate_hz": 1.0 / dt, "observer_step": scenario.observer,
         "measurement_noise_seed": noise_seed})


def simulate(scenario: Scenario, sample_dt: float = 0.1, loop: str = "auto",
             progress: Progress | None = None, noise_seed: int | None = None) -> SimulationResult:
    """`loop`: 'continuous', 'sampled' or 'auto' (continuous unless the observer is Kalman or noise is asked for)."""
    if loop == "auto":
        loop = "sampled" if scenario.observer == "kalman" or noise_seed is not None else "continuous"
    if loop == "continuous":
        return simulate_continuous(scenario, sample_dt, progress)
    if loop == "sampled":
        return simulate_sampled(scenario, sample_dt, progress, noise_seed)
    raise ValueError(f"loop must be 'continuous', 'sampled' or 'auto', got {loop!r}")
