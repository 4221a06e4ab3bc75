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
from swarm_mav.flight import FlightCore, SampleFolder
from swarm_mav.scenario import Scenario

__all__ = ["PHYSICS_HZ", "Flight", "fly"]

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


def fly(scenario: Scenario, model: VehicleModel, *, duration_s: float | None = None, seed: int = 0,
        core_factory: Callable[[Scenario, np.ndarray], FlightCore] | None = None) -> Flight:
    """Fly the scenario's mission on `model` (see module docstring). core_factory builds the
    FlightCore (default: the mission's own)."""
    m = scenario.mission
    N, n = scenario.n_vehicles, scenario.dimension
    rate = m.control_rate_hz
    sub = max(1, round(PHYSICS_HZ / rate))
    dt = 1.0 / (rate * sub)
    z_ref = np.full(N, -m.vehicles.altitude_m)
    p = np.zeros((N, 3))
    v = np.zeros((N, 3))
    p[:, :n] = scenario.p0
    if n == 2:
        p[:, 2] = z_ref
    core = core_factory(scenario, z_ref) if core_factory else FlightCore(scenario, z_ref_m=z_ref)
    ms = ModelState.zeros(N, model, dt)
    rng = np.random.default_rng([seed, 2])
    init_errors(ms, model, rng)
    folder = SampleFolder(np.zeros(N, dtype=np.int64), np.zeros(N, dtype=np.int64), p + ms.e_p)
    no_target = np.full((N, 3), np.nan)
    grounded = np.zeros(N, dtype=bool)
    speed = max(m.setpoint.max_speed_mps, 12.0)
    n_ticks = round((duration_s if duration_s is not None else m.duration_s) * rate)
    ts, P, err, true_err, sep = [], [], [], [], []
    everyone = np.arange(N)
    for k in range(n_ticks + 1):
        if k > 0:
            folder.fold(everyone, np.full(N, round(k * 1000 / rate)), p + ms.e_p)
        t = float(folder.t_s.max())
        cmd = core.tick(t, folder.take())
        ts.append(t)
        P.append(p.copy())
        delta = scenario.law.formation.delta(t)
        err.append(float(pdist(folder.p[:, :n] - delta).max()) if N > 1 else 0.0)
        true_err.append(float(pdist(p[:, :n] - delta).max()) if N > 1 else 0.0)
        sep.append(float(pdist(p[:, :2]).min()) if N > 1 else np.inf)
        vel = cmd.velocity if m.setpoint.mode == "velocity" else no_target
        for _ in range(sub):
            a = model_acceleration(ms, model, p, v, no_target, vel, cmd.acceleration, dt, speed, 3.0, 1.5,
                                   grounded)
            if model.ideal:
                a = cmd.acceleration if m.setpoint.mode == "acceleration" else \
                    KV_VERTICAL * (vel - v) + cmd.acceleration
            else:  # the vertical axis: the ideal loop (what the mock does)
                a[:, 2] = cmd.acceleration[:, 2] if m.setpoint.mode == "acceleration" else \
                    KV_VERTICAL * (vel[:, 2] - v[:, 2]) + cmd.acceleration[:, 2]
            p = p + v * dt + 0.5 * a * dt * dt
            v = v + a * dt
            advance_errors(ms, model, dt, rng)
    return Flight(np.array(ts), np.array(P), np.array(err), np.array(true_err), np.array(sep))
