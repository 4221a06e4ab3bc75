"""Write a `swarm_mav.simulate.SimulationResult` as a flight record (`simulate --out DIR` -> run.mcap).

The integrated plant has no MAVLink: telemetry is the true position at each output sample
(time_boot_ms = mission time), there are no setpoints and no raw frames, and theta_dot is not
sampled by the simulator (written as null).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.record.writer import FlightRecorder, RecordStats

__all__ = ["record_simulation"]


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
