"""Write a `swarm_mav.simulate.SimulationResult` as a flight record (`simulate --out DIR` -> run.mcap).

`record_simulation` writes a finished result (the continuous loop: reportable, not
replayable); `SampledRecorder` records the sampled loop tick by tick, replayable bit for bit.

In `record_simulation` the plant has no MAVLink: telemetry is the true position at each output sample
(time_boot_ms = mission time), there are no setpoints and no raw frames, and theta_dot is not
sampled by the simulator (written as null).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.record.writer import FlightRecorder, RecordStats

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
        from swarm_mav.link.masks import type_mask_for

        self.rec = recorder
        self.assignment = assignment  # Scenario.assignment, written once at control start
        self.sysids = np.asarray(mission.vehicles.sysids, dtype=np.int64)
        self.flavour = mission.vehicles.autopilot
        self.type_mask = np.full(self.sysids.size, type_mask_for(self.flavour, mission.setpoint.mode), dtype=np.int64)

    def __call__(self, tk: Any) -> None:
        from swarm_mav.flight import setpoint_batch as setpoints_of
        from swarm_mav.record.control_start import CONTROL_START_EVENT, ControlStart
        from swarm_mav.record.safety_events import (
            ASSIGNMENT_EVENT,
            SAFETY_EVENT,
            assignment_event_text,
            safety_event_text,
        )
        from swarm_mav.record.writer import SetpointBatch as RecordedSetpoints

        rec, sysids = self.rec, self.sysids
        t_ns = int(round(tk.t_s * 1e9))
        if tk.k == 0:
            rec.telemetry_batch(tk.time_boot_ms * 1_000_000, sysids, time_boot_ms=tk.time_boot_ms,
                                position_vehicle=tk.z, position_mission=tk.z, tick=-1)
            rec.event("phase", "formation control starts (simulate, sampled loop)", t_ns=t_ns)
            cs = ControlStart(sysids, tk.boot0_ms, tk.start_ms, tk.p0, tk.z_ref_m, np.zeros((sysids.size, 3)),
                              "simulation", t_ns, (self.flavour,) * sysids.size)
            rec.event(CONTROL_START_EVENT, cs.to_json(), t_ns=t_ns)
            assigned = assignment_event_text(self.assignment, sysids)
            if assigned is not None:
                rec.event(ASSIGNMENT_EVENT, assigned, t_ns=t_ns)
        else:
            rec.telemetry_batch(tk.time_boot_ms * 1_000_000, sysids, time_boot_ms=tk.time_boot_ms,
                                position_vehicle=tk.z, position_mission=tk.z, tick=tk.k)
        cmd = tk.command
        sp = setpoints_of(cmd, sysids, self.type_mask)
        a = cmd.active
        rec.tick(t_ns, tk.k, sysids[a], p_hat=cmd.p_hat[a], v_hat=cmd.v_hat[a], phi=cmd.phi[a],
                 theta=cmd.theta[a], theta_dot=cmd.theta_dot[a], u=cmd.u[a], vd_hat=cmd.vd_hat[a],
                 setpoint=RecordedSetpoints(sp.time_boot_ms, sp.type_mask, sp.coordinate_frame, sp.position,
                                            sp.velocity, sp.acceleration, sp.yaw, sp.yaw_rate),
                 position=tk.samples.p[a])
        safety = safety_event_text(tk.k, tk.t_s, sysids, cmd.safety)
        if safety is not None:
            rec.event(SAFETY_EVENT, safety, t_ns=t_ns)
