"""The autopilot's own velocity estimate in a run record: the reference for the observer's error.

A run controls on positions only, and the link drops the velocity fields of LOCAL_POSITION_NED. The
record keeps every raw frame that came in, though, and those fields are the autopilot's EKF velocity
(PX4's `vehicle_local_position`, ArduPilot's EKF, in the vehicle's local NED frame). The mission frame
is that frame shifted, not turned, so its velocities are the same. `report` measures the observer's
v_hat against them at each tick's own sample, and says why when it cannot: no raw frames recorded,
no LOCAL_POSITION_NED among them, or only NaN velocities (sitl-mock --no-velocity sends NaN, as the
MAVLink spec allows for an unknown field).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

__all__ = ["autopilot_velocities", "velocity_on_grid", "SOURCE"]

SOURCE = "LOCAL_POSITION_NED vx, vy, vz (the autopilot's EKF)"
_LPN_ID = 32


def _is_lpn(b: bytes) -> bool:
    if len(b) >= 10 and b[0] == 0xFD:
        return int.from_bytes(b[7:10], "little") == _LPN_ID
    return len(b) >= 6 and b[0] == 0xFE and b[5] == _LPN_ID


def autopilot_velocities(rec: Any) -> tuple[dict[int, dict[int, np.ndarray]], str]:
    """({sysid: {time_boot_ms: (3,) velocity}}, why empty) from the record's incoming raw frames."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    mav = mav2.MAVLink(None)
    out: dict[int, dict[int, np.ndarray]] = {}
    frames = lpn = 0
    for direction, _, _, data in rec.raw_frames():
        frames += 1
        if direction != "in" or not _is_lpn(data):
            continue
        try:
            m = mav.decode(bytearray(data))
        except Exception:  # a frame the link took but pymavlink will not: skip it, it is not ours to judge
            continue
        lpn += 1
        v = np.array([m.vx, m.vy, m.vz], dtype=float)
        if np.isfinite(v).all():
            out.setdefault(int(m.get_srcSystem()), {})[int(m.time_boot_ms)] = v
    if out:
        return out, ""
    if frames == 0:
        return out, "the record holds no raw MAVLink frames (recorded without them)"
    if lpn == 0:
        return out, f"none of its {frames} raw frames is a LOCAL_POSITION_NED"
    return out, (f"all {lpn} LOCAL_POSITION_NED frames carry NaN velocity (the autopilot did not give one; "
                 "sitl-mock --no-velocity does this)")


def velocity_on_grid(tel: dict[int, dict[str, Any]], sysids: list[int], rows: dict[int, np.ndarray],
                     velocities: dict[int, dict[int, np.ndarray]], T: int, n: int) -> np.ndarray:
    """(T, N, n) the autopilot's velocity of the sample each tick used (NaN where unknown).
    rows[sysid] : (T,) index into that vehicle's telemetry, -1 before its first sample."""
    out = np.full((T, len(sysids), n), np.nan)
    for i, s in enumerate(sysids):
        if s not in tel or s not in velocities or s not in rows:
            continue
        by_ms = velocities[s]
        tb = tel[s]["time_boot_ms"]
        per_sample = np.array([by_ms.get(int(x), (math.nan,) * 3)[:n] if math.isfinite(x) else (math.nan,) * n
                               for x in tb], dtype=float).reshape(-1, n)
        k = rows[s]
        ok = k >= 0
        out[ok, i] = per_sample[k[ok]]
    return out
