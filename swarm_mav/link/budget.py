"""Link budget: bytes per second of setpoints, heartbeats and telemetry against a link's capacity.

Frame size (MAVLink 2, worst case = no payload truncation):
header 10 + payload + CRC 2 (+ signature 13 when signing). Payload lengths are pymavlink's
(extensions included), for the dialect the link uses. Capacity: ``bandwidth_bytes_s`` if given,
else ``baud / 10`` (8N1: 10 bits on the wire per byte). A telemetry radio (SiK) is one half-duplex
channel, so a baud-rate link counts uplink + downlink against the one capacity; a configured
bandwidth is taken as full duplex (each direction on its own) unless ``shared_medium=True``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache

from swarm_mav.errors import LinkError

__all__ = ["frame_bytes", "LinkBudget", "link_budget", "DEFAULT_OTHER_DOWN_HZ", "WARN_FRACTION"]

WARN_FRACTION = 0.7
# What a vehicle sends besides LOCAL_POSITION_NED in a swarm-mav run (per vehicle, Hz).
DEFAULT_OTHER_DOWN_HZ: Mapping[str, float] = {"HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": 1.0,
                                              "EXTENDED_SYS_STATE": 1.0, "SYS_STATUS": 1.0}


@cache
def _payload_len(msg_name: str) -> int:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    cls = getattr(mavlink2, f"MAVLink_{msg_name.lower()}_message", None)
    if cls is None:
        raise LinkError(f"unknown MAVLink message {msg_name!r}")
    return int(cls.unpacker.size)


def frame_bytes(msg_name: str, signed: bool = False) -> int:
    """Worst-case MAVLink 2 frame size of a message, e.g. SET_POSITION_TARGET_LOCAL_NED: 65 (78 signed)."""
    return 10 + _payload_len(msg_name) + 2 + (13 if signed else 0)


@dataclass(frozen=True)
class LinkBudget:
    up_bytes_s: float            # ground station -> vehicles
    down_bytes_s: float          # vehicles -> ground station
    capacity_bytes_s: float | None
    utilisation: float | None    # fraction of capacity, None for an unlimited (network) link
    warning: bool                # utilisation above warn_fraction
    max_control_rate_hz: float | None    # largest setpoint rate that fits (telemetry unchanged)
    max_telemetry_rate_hz: float | None  # largest LOCAL_POSITION_NED rate that fits (control unchanged)
    suggested_rate_hz: float | None      # largest common control = telemetry rate that fits
    streams: dict[str, float] = field(default_factory=dict)  # bytes/s per stream

    def message(self) -> str:
        if self.capacity_bytes_s is None:
            return f"link load {self.up_bytes_s + self.down_bytes_s:.0f} B/s (no capacity limit configured)"
        s = (f"link load {self.up_bytes_s:.0f} B/s up + {self.down_bytes_s:.0f} B/s down = "
             f"{100 * (self.utilisation or 0):.0f}% of {self.capacity_bytes_s:.0f} B/s")
        if self.warning:
            s += (f"; over {100 * WARN_FRACTION:.0f}%: control rate must be <= {self.max_control_rate_hz:.1f} Hz"
                  f" or both rates <= {self.suggested_rate_hz:.1f} Hz")
        return s


def link_budget(n_vehicles: int, *, control_rate_hz: float, telemetry_rate_hz: float,
                signed: bool = False, baud: int | None = None, bandwidth_bytes_s: float | None = None,
                other_down_hz: Mapping[str, float] = DEFAULT_OTHER_DOWN_HZ, gcs_heartbeat_hz: float = 1.0,
                setpoint_msg: str = "SET_POSITION_TARGET_LOCAL_NED", shared_medium: bool | None = None,
                warn_fraction: float = WARN_FRACTION) -> LinkBudget:
    """Budget for ``n_vehicles`` on one link (one radio, or one network port)."""
    for name, v in (("n_vehicles", n_vehicles), ("control_rate_hz", control_rate_hz),
                    ("telemetry_rate_hz", telemetry_rate_hz), ("gcs_heartbeat_hz", gcs_heartbeat_hz)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise LinkError(f"link budget: {name} must be a finite number >= 0, got {v!r}")
    if baud is not None and baud <= 0 or bandwidth_bytes_s is not None and bandwidth_bytes_s <= 0:
        raise LinkError("link budget: baud and bandwidth_bytes_s must be positive")
    n = n_vehicles
    sp = frame_bytes(setpoint_msg, signed)
    hb_up = frame_bytes("HEARTBEAT", signed)
    tel = frame_bytes("LOCAL_POSITION_NED")  # vehicles may sign too; count their frames unsigned
    streams = {
        "setpoints": n * sp * control_rate_hz,
        "gcs_heartbeat": n * hb_up * gcs_heartbeat_hz,
        "LOCAL_POSITION_NED": n * tel * telemetry_rate_hz,
    }
    for name, hz in other_down_hz.items():
        streams[name] = n * frame_bytes(name) * hz
    up = streams["setpoints"] + streams["gcs_heartbeat"]
    down = sum(v for k, v in streams.items() if k not in ("setpoints", "gcs_heartbeat"))
    if bandwidth_bytes_s is not None:
        cap = float(bandwidth_bytes_s)
        shared = bool(shared_medium)
    elif baud is not None:
        cap = baud / 10.0
        shared = True if shared_medium is None else shared_medium
    else:
        return LinkBudget(up, down, None, None, False, None, None, None, streams)
    fixed_up, fixed_down = streams["gcs_heartbeat"], down - streams["LOCAL_POSITION_NED"]
    allow = warn_fraction * cap
    per_ctrl, per_tel = n * sp, n * tel
    if shared:
        util = (up + down) / cap
        r_ctrl = (allow - fixed_up - down) / per_ctrl if per_ctrl else math.inf
        r_tel = (allow - up - fixed_down) / per_tel if per_tel else math.inf
        r_both = (allow - fixed_up - fixed_down) / (per_ctrl + per_tel) if n else math.inf
    else:
        util = max(up, down) / cap
        r_ctrl = (allow - fixed_up) / per_ctrl if per_ctrl else math.inf
        r_tel = (allow - fixed_down) / per_tel if per_tel else math.inf
        r_both = min(r_ctrl, r_tel)
    return LinkBudget(up, down, cap, util, util > warn_fraction, max(0.0, r_ctrl), max(0.0, r_tel),
                      max(0.0, r_both), streams)
