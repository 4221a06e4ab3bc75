"""Write a `swarm_mav.simulate.SimulationResult` as a flight record (`simulate --out DIR` -> run.mcap).

`record_simulation` writes a finished result (the continuous loop: reportable, not
replayable); `SampledRecorder` records the sampled loop tick by tick, replayable bit for bit.

In `record_simulation` the plant has no MAVLink: telemetry is the true position at each output sample
(time_boot_ms = mission time), there are no setpoints and no raw frames, and theta_dot is not
sampled by the simulator (written as null).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swarm_mav.record.control_start import CONTROL_START_EVENT, ControlStart
from swarm_mav.record.safety_events import ASSIGNMENT_EVENT, assignment_event_text
from swarm_mav.record.ticks import record_tick
from swarm_mav.record.writer import FlightRecorder, RecordStats

if TYPE_CHECKING:
    from swarm_mav.flight import Tick

__all__ = ["record_simulation", "SampledRecorder"]


def record_simulation(path: str | Path, mission_text: str, result: Any, *,
                      sysids: Any = None, source: str = "simulate") -> RecordStats:
    """result: t (T,), p, v_hat, p_hat, phi, theta, u, vd_hat : (T, N, n). Returns the stats."""
    t = np.asarray(result.t, dtype=float)
    T, N, _ = np.asarray(result.p).shape
    ids = np.arange(1, N + 1) if sysids is None else np.asarray(sysids)
    nan = np.full((N, np.asarray(result.p).shape[2]), np.nan)
    with FlightRecorder(path, mission_text, source=source, drop_when_full=False,
                        extra={"loop": getattr(result, "loop", "")}) as rec:
        for k in range(T):
            t_ns = int(round(t[k] * 1e9))
            p = result.p[k]
            rec.telemetry_batch(t_ns, ids, time_boot_ms=int(round(t[k] * 1e3)), position_vehicle=p,
                                position_mission=p, tick=k)
            rec.tick(t_ns, k, ids, p_hat=result.p_hat[k], v_hat=result.v_hat[k], phi=result.phi[k],
                     theta=result.theta[k], theta_dot=nan, u=result.u[k],
                     vd_hat=None if getattr(result, "full_information", True) else result.vd_hat[k],
                     position=p)
    return rec.close()


class SampledRecorder:
    """`simulate_sampled(on_tick=...)` -> run.mcap laid out as `run` writes it, so it replays.

    Per tick k, in order: the samples folded into it on /vehicle/<sysid>/telemetry (the starting
    samples, before control starts, tagged tick -1), then at k = 0 the control_start event, then
    the tick's estimate, controller state and the setpoints the coordinator would send (type_mask
    of the mission's autopilot). Log time = mission time = time_boot_ms (the plant's vehicles boot
    at mission time 0, in the mission frame: every origin offset is zero).
    """

    def __init__(self, recorder: FlightRecorder, mission: Any, assignment: np.ndarray | None = None) -> None:
        self.rec = recorder
        self.assignment = assignment  # Scenario.assignment, written once at control start
        self.sysids = np.asarray(mission.vehicles.keys, dtype=np.int64)  # (network, sysid) keys
        self.flavour = mission.vehicles.autopilot
        self.z_ref_m = np.full(self.sysids.size, -mission.vehicles.altitude_m)  # as simulate_sampled holds it

    def __call__(self, tick: Tick) -> None:
        rec, sysids = self.rec, self.sysids
        t_ns = int(round(tick.t_s * 1e9))
        # every vehicle reports every tick, and its boot clock starts at mission time 0
        tb = np.round(tick.samples.t_s * 1000.0).astype(np.int64)
        z = tick.samples.p
        if tick.k == 0:
            rec.telemetry_batch(tb * 1_000_000, sysids, time_boot_ms=tb, position_vehicle=z, position_mission=z,
                                tick=-1)
            rec.event("phase", "formation control starts (simulate, sampled loop)", t_ns=t_ns)
            cs = ControlStart(sysids, np.zeros(sysids.size, dtype=np.int64), tb, z, self.z_ref_m,
                              np.zeros((sysids.size, 3)), "simulation", t_ns, (self.flavour,) * sysids.size)
            rec.event(CONTROL_START_EVENT, cs.to_json(), t_ns=t_ns)
            assigned = assignment_event_text(self.assignment, sysids)
            if assigned is not None:
                rec.event(ASSIGNMENT_EVENT, assigned, t_ns=t_ns)
        else:
            rec.telemetry_batch(tb * 1_000_000, sysids, time_boot_ms=tb, position_vehicle=z, position_mission=z,
                                tick=tick.k)
        record_tick(rec, t_ns, tick, sysids)
