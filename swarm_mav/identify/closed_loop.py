"""Fly a mission's controller against a vehicle model, in process (no sockets, no clocks).

The loop is `run --lockstep` on the mock without MAVLink: the coordinator's own `FlightCore`
ticks at control_rate_hz on the reported positions (truth + the model's reported-position error),
its setpoints (velocity or acceleration, as the mission's mode sends them) drive the model's
horizontal response (`sitl_mock.vehicle_model`) and the ideal vertical loop, integrated at the
physics rate. It is what `identify` uses to check that a fitted model reproduces a record, and
what the calibration fits closed-loop parameters with.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import pdist

from sitl_mock.vehicle_model import (
    ModelState,
    VehicleModel,
    advance_errors,
    init_errors,
    model_acceleration,
)
from swarm_mav.flight import Command, FlightCore, SampleFolder
from swarm_mav.scenario import Scenario

__all__ = ["PHYSICS_HZ", "Flight", "ModelPlant", "fly"]

PHYSICS_HZ = 50.0
KV_VERTICAL = 4.0  # the ideal mock's velocity loop, for the vertical axis


@dataclass(frozen=True, eq=False)
class Flight:
    t: np.ndarray  # (T,) control ticks, s
    p: np.ndarray  # (T, N, 3) true mission-frame positions
    formation_error: np.ndarray  # (T,) m, max_ij ||z_ij - δ_ij|| of the reported positions z (as a record's)
    true_formation_error: np.ndarray  # (T,) m, the same of the true positions
    min_separation: np.ndarray  # (T,) m, horizontal, true

    def settling_time(self, tol_m: float, after_s: float = 0.0) -> float | None:
        """First time after which the formation error stays below tol_m (None: never)."""
        above = np.nonzero((self.formation_error >= tol_m) & (self.t >= after_s))[0]
        if above.size == 0:
            return after_s
        j = above[-1] + 1
        return float(self.t[j]) if j < len(self.t) else None

    def breach_s(self, limit_m: float) -> float | None:
        below = np.nonzero(self.min_separation < limit_m)[0]
        return float(self.t[below[0]]) if below.size else None


class ModelPlant:
    """The vehicles under a model, between control ticks: the true state p, v : (N, 3), the model's
    autopilot state and its errors. `reported` is what LOCAL_POSITION_NED says (p + e_p); `advance`
    flies one control period under a tick's setpoints, at the physics rate, the horizontal axes
    through the model (`sitl_mock.vehicle_model`) and the vertical through the ideal loop, as the mock."""

    def __init__(self, scenario: Scenario, model: VehicleModel, p0: np.ndarray, seed: int = 0) -> None:
        m = scenario.mission
        self.model = model
        self.mode = m.setpoint.mode
        self.sub = max(1, round(PHYSICS_HZ / m.control_rate_hz))
        self.p = np.array(p0, dtype=float)
        self.v = np.zeros_like(self.p)
        N = self.p.shape[0]
        self.state = ModelState.zeros(N, model, 1.0 / (m.control_rate_hz * self.sub))
        self.rng = np.random.default_rng([seed, 2])
        init_errors(self.state, model, self.rng)
        self.no_target = np.full((N, 3), np.nan)
        self.grounded = np.zeros(N, dtype=bool)
        self.speed = max(m.setpoint.max_speed_mps, 12.0)

    def reported(self) -> np.ndarray:
        return self.p + self.state.e_p

    def advance(self, cmd: Command, period_s: float) -> None:
        """Fly period_s under the command's setpoints (velocity mode: velocity + feed-forward)."""
        dt = period_s / self.sub
        ms, model, p, v = self.state, self.model, self.p, self.v
        vel = cmd.velocity if self.mode == "velocity" else self.no_target
        for _ in range(self.sub):
            a = model_acceleration(ms, model, p, v, self.no_target, vel, cmd.acceleration, dt, self.speed, 3.0, 1.5,
                                   self.grounded)
            if model.ideal:
                a = cmd.acceleration if self.mode == "acceleration" else \
                    KV_VERTICAL * (vel - v) + cmd.acceleration
            else:  # the vertical axis: the ideal loop (what the mock does)
                a[:, 2] = cmd.acceleration[:, 2] if self.mode == "acceleration" else \
                    KV_VERTICAL * (vel[:, 2] - v[:, 2]) + cmd.acceleration[:, 2]
            p = p + v * dt + 0.5 * a * dt * dt
            v = v + a * dt
            advance_errors(ms, model, dt, self.rng)
        self.p, self.v = p, v


def fly(scenario: Scenario, model: VehicleModel, *, duration_s: float | None = None, seed: int = 0,
        core_factory: Callable[[Scenario, np.ndarray], FlightCore] | None = None) -> Flight:
    """Fly the scenario's mission on `model` (see module docstring). core_factory builds the
    FlightCore (default: the mission's own)."""
    m = scenario.mission
    N, n = scenario.n_vehicles, scenario.dimension
    rate = m.control_rate_hz
    z_ref = np.full(N, -m.vehicles.altitude_m)
    p0 = np.zeros((N, 3))
    p0[:, :n] = scenario.p0
    if n == 2:
        p0[:, 2] = z_ref
    core = core_factory(scenario, z_ref) if core_factory else FlightCore(scenario, z_ref_m=z_ref)
    plant = ModelPlant(scenario, model, p0, seed)
    folder = SampleFolder(np.zeros(N, dtype=np.int64), np.zeros(N, dtype=np.int64), plant.reported())
    n_ticks = round((duration_s if duration_s is not None else m.duration_s) * rate)
    ts, P, err, true_err, sep = [], [], [], [], []
    everyone = np.arange(N)
    for k in range(n_ticks + 1):
        if k > 0:
            folder.fold(everyone, np.full(N, round(k * 1000 / rate)), plant.reported())
        t = float(folder.t_s.max())
        cmd = core.tick(t, folder.take())
        ts.append(t)
        P.append(plant.p.copy())
        delta = scenario.law.formation.delta(t)
        err.append(float(pdist(folder.p[:, :n] - delta).max()) if N > 1 else 0.0)
        true_err.append(float(pdist(plant.p[:, :n] - delta).max()) if N > 1 else 0.0)
        sep.append(float(pdist(plant.p[:, :2]).min()) if N > 1 else np.inf)
        plant.advance(cmd, 1.0 / rate)
    return Flight(np.array(ts), np.array(P), np.array(err), np.array(true_err), np.array(sep))
