"""Closed-loop simulation without MAVLink: the plant is integrated, the controller is the core's.

Two loops:
- ``continuous`` (observer luenberger / none): the whole closed loop, state
  [p, v, p_hat, v_hat, phi, vd_hat], integrated by scipy ``solve_ivp`` (DOP853, rtol = 1e-10,
  atol = 1e-12). Tightening both tolerances 100x changes the paper run's formation error by less than
  1e-9 m (tests/test_simulate_paper.py checks it), so the stated error is < 1e-9 m.
- ``sampled``: the coordinator's own tick, `swarm_mav.flight.FlightCore` fed through a
  `SampleFolder` at control_rate_hz (observer step, law, altitude hold, saturation), with the held
  acceleration integrated exactly by a double-integrator plant, so the only errors are the loop's
  own discretisation. The Kalman observer always uses this loop (it is a discrete filter). Its
  record (`swarm-mav simulate --out`) replays bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from swarm_mav.control.controller import ControllerState, control_outputs
from swarm_mav.control.observers import luenberger_rhs
from swarm_mav.control.safety_filter import FilterParams, filter_fleet
from swarm_mav.errors import MissionError
from swarm_mav.flight import FlightCore, SampleFolder, Tick
from swarm_mav.report.metrics import compute_metrics
from swarm_mav.scenario import Scenario

__all__ = ["SimulationResult", "simulate", "simulate_continuous", "simulate_sampled", "resolve_loop", "RTOL",
           "ATOL"]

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
    acted: list[tuple[float, np.ndarray]] = field(default_factory=list, repr=False)  # FlightCore.filter_log

    def metrics(self, certificate_decay_rate: float | None = None) -> dict[str, Any]:
        return compute_metrics(self.t, self.p, self.v, self.v_hat, self.delta, self.delta_dot, self.v_d,
                               None if self.full_information else self.vd_hat, u=self.u,
                               certificate_decay_rate=certificate_decay_rate,
                               extra={"loop": self.loop, **self.info})


def _sample_times(duration_s: float, sample_dt: float) -> np.ndarray:
    n = int(np.floor(duration_s / sample_dt + 1e-9))
    t = np.arange(n + 1) * sample_dt
    return t if abs(t[-1] - duration_s) < 1e-9 else np.append(t, duration_s)


def _continuous_filter(scenario: Scenario) -> FilterParams | None:
    """The safety filter in the continuous loop: the acceleration law's filter (the continuous loop
    has no setpoint mode and no deadlock clock: its right-hand side is a function of the state)."""
    prm = scenario.filter_params()
    if prm is None:
        return None
    m = scenario.mission
    return replace(prm, mode="acceleration", limit=m.setpoint.max_accel_mps2,
                   max_altitude_m=prm.max_altitude_m if scenario.dimension == 3 else None)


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

    fprm = _continuous_filter(scenario)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        p, v, p_hat, v_hat, phi, vd_hat = unpack(y)
        out = control_outputs(ControllerState(phi, vd_hat), t, p, v if full_state else v_hat, law)
        u = out.u if fprm is None else filter_fleet(p, v if full_state else v_hat, out.u, fprm).command
        if full_state:
            dp_hat, dv_hat = v, u  # the estimate is the truth
        else:
            dp_hat, dv_hat = luenberger_rhs(p_hat, v_hat, p, u, xi1, xi2)
        if progress is not None and t - last[0] > 0.01 * T:
            last[0] = t
            progress(min(t / T, 1.0))
        return np.concatenate([v.ravel(), u.ravel(), dp_hat.ravel(), dv_hat.ravel(),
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
        us.append(o.u if fprm is None else filter_fleet(p[k], v_hat[k], o.u, fprm).command)
        thetas.append(o.theta)
    return SimulationResult(
        "continuous", sol.t, p, v, p_hat, v_hat, phi, vd_hat, np.array(us), np.array(thetas),
        np.array([law.formation.delta(tk) for tk in sol.t]),
        np.array([law.formation.delta_dot(tk) for tk in sol.t]),
        np.array([law.reference.v_d(tk) for tk in sol.t]), law.full_information,
        {"integrator": f"solve_ivp DOP853 rtol={rtol:g} atol={atol:g}", "nfev": int(sol.nfev)})


def simulate_sampled(scenario: Scenario, sample_dt: float = 0.1, progress: Progress | None = None,
                     noise_seed: int | None = None,
                     on_tick: Callable[[Tick], None] | None = None) -> SimulationResult:
    """The coordinator's own tick (`FlightCore` fed through a `SampleFolder`, as `run` flies it)
    at control_rate_hz against an exact zero-order-hold double-integrator plant.

    Per tick k: every vehicle reports z = p(t_k) (plus N(0, position_noise_std_m^2) if noise_seed
    is given) stamped time_boot_ms = round(1000 k / rate); the folder folds it; the core ticks at
    t_s = max(sample times of the vehicles in the formation) and returns saturated setpoints; the
    plant then integrates, exactly, the acceleration the core assumes was applied (`u_applied`:
    the saturated acceleration law (19c), plus altitude hold on z for planar missions) until the
    next sample. The plant steps are the millisecond-stamped sample intervals, so the observer's
    dt and the plant's dt are the same numbers. `on_tick` (e.g. a flight recorder) sees every
    tick; the record it writes replays bit for bit (`swarm-mav replay`).

    Unlike the continuous loop, the core never sees the true velocity: with observer "none" the
    velocity comes from the Kalman filter, as in `run`. With a vehicles.model other than ideal the
    plant is that model (`swarm_mav.identify.closed_loop.ModelPlant`, the mock's physics in process:
    its setpoint path, delay, lag, limits and estimate errors; reported positions carry its e_p).
    """
    m = scenario.mission
    law = scenario.law
    N, n = scenario.n_vehicles, scenario.dimension
    rate = m.control_rate_hz
    n_ticks = int(round(scenario.duration_s * rate))
    tick_ms = np.round(np.arange(n_ticks + 1) * 1000.0 / rate).astype(np.int64)
    every = max(1, int(round(sample_dt * rate)))
    rng = np.random.default_rng(noise_seed) if noise_seed is not None else None
    sigma = m.observer.position_noise_std_m
    z_ref = np.full(N, -m.vehicles.altitude_m)  # planar: hold altitude_m above the (common) origin
    p = np.zeros((N, 3))
    v = np.zeros((N, 3))
    p[:, :n], v[:, :n] = scenario.p0, scenario.v0
    if n == 2:
        p[:, 2] = z_ref

    # the mission's vehicles.model (not ideal): the vehicles fly it, as on the mock (identify.closed_loop)
    model = scenario.vehicle_model
    plant = None
    if model is not None and not model.ideal:
        from swarm_mav.identify.closed_loop import ModelPlant

        plant = ModelPlant(scenario, model, p, 0 if noise_seed is None else noise_seed)
        plant.v = v.copy()

    def measure() -> np.ndarray:
        z = p if plant is None else plant.reported()
        return z.copy() if rng is None else z + rng.normal(0.0, sigma, size=p.shape)

    core = FlightCore(scenario, z_ref_m=z_ref)
    folder = SampleFolder(np.zeros(N, dtype=np.int64), np.full(N, tick_ms[0]), measure())
    everyone = np.arange(N)
    rec: dict[str, list[np.ndarray]] = {k: [] for k in
                                        ("t", "p", "v", "p_hat", "v_hat", "phi", "vd_hat", "u", "theta")}
    for k in range(n_ticks + 1):
        if k > 0:
            folder.fold(everyone, np.full(N, tick_ms[k]), measure())
        tick = core.step(folder)
        t_s, cmd = tick.t_s, tick.command
        if on_tick is not None:
            on_tick(tick)
        if k % every == 0 or k == n_ticks:
            for key, val in (("t", np.array(t_s)), ("p", p[:, :n]), ("v", v[:, :n]), ("p_hat", cmd.p_hat[:, :n]),
                             ("v_hat", cmd.v_hat[:, :n]), ("phi", cmd.phi), ("vd_hat", cmd.vd_hat),
                             ("u", cmd.u), ("theta", cmd.theta)):
                rec[key].append(np.array(val, copy=True))
            if progress is not None:
                progress(k / n_ticks)
        if k == n_ticks:
            break
        dt = (tick_ms[k + 1] - tick_ms[k]) / 1000.0
        if plant is not None:
            plant.advance(cmd, dt)
            p, v = plant.p, plant.v
            continue
        # exact double integrator under the held acceleration, over the stamped interval
        a = core.u_applied
        p = p + dt * v + (0.5 * dt * dt) * a
        v = v + dt * a
    ts = np.array(rec["t"])
    arr = {key: np.array(val) for key, val in rec.items() if key != "t"}
    return SimulationResult(
        "sampled", ts, arr["p"], arr["v"], arr["p_hat"], arr["v_hat"], arr["phi"], arr["vd_hat"],
        arr["u"], arr["theta"],
        np.array([law.formation.delta(tk) for tk in ts]),
        np.array([law.formation.delta_dot(tk) for tk in ts]),
        np.array([law.reference.v_d(tk) for tk in ts]), law.full_information,
        {**core.filter_stats.metrics(), "control_rate_hz": rate, "observer_step": core.observer, "core": "FlightCore",
         "plant": "exact zero-order-hold double integrator" if plant is None else
         f"the {plant.model.name} vehicle model, {plant.sub} physics steps per tick",
         "measurement_noise_seed": noise_seed}, core.filter_log)


def resolve_loop(loop: str, scenario: Scenario, noise_seed: int | None = None) -> str:
    """The loop 'auto' stands for: sampled when the observer is the (discrete) Kalman filter, when
    measurement noise is asked for, or when the safety filter is on (the filter, its deadlock
    clock and its neighbour search are per tick, as `run` flies them), else continuous. Other
    values are returned as given. A vehicles.model other than ideal flies only in the sampled loop."""
    model = scenario.vehicle_model
    modelled = model is not None and not model.ideal
    if loop == "continuous" and modelled:
        raise MissionError(f"vehicles.model {model.name} flies in the sampled loop only (the continuous loop is "
                           f"the paper's double integrator): use --loop sampled or auto", field="vehicles.model")
    if loop != "auto":
        return loop
    sampled = (scenario.observer == "kalman" or noise_seed is not None or scenario.filter_params() is not None
               or modelled)
    return "sampled" if sampled else "continuous"


def simulate(scenario: Scenario, sample_dt: float = 0.1, loop: str = "auto",
             progress: Progress | None = None, noise_seed: int | None = None,
             on_tick: Callable[[Tick], None] | None = None) -> SimulationResult:
    """`loop`: 'continuous', 'sampled' or 'auto' (see `resolve_loop`). on_tick: the sampled loop's
    per-tick hook (ignored by the continuous loop)."""
    loop = resolve_loop(loop, scenario, noise_seed)
    if loop == "continuous":
        return simulate_continuous(scenario, sample_dt, progress)
    if loop == "sampled":
        return simulate_sampled(scenario, sample_dt, progress, noise_seed, on_tick=on_tick)
    raise ValueError(f"loop must be 'continuous', 'sampled' or 'auto', got {loop!r}")
