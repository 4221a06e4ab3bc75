"""Per-autopilot tables: type_mask, coordinate frame, custom modes, and the hold/land/offboard modes.

One table per flavour, each citing where it comes from:

- PX4: ``src/modules/commander/px4_custom_mode.h`` (``union px4_custom_mode``: ``reserved`` u16,
  ``main_mode`` u8, ``sub_mode`` u8, so ``custom_mode = main << 16 | sub << 24``), and
  ``src/modules/mavlink/mavlink_receiver.cpp`` (``handle_message_set_position_target_local_ned``:
  per-axis ignore bits, frames LOCAL_NED and BODY_NED).
- ArduCopter: ``ArduCopter/mode.h`` (``enum class Mode::Number``) and
  ``ArduCopter/GCS_MAVLink_Copter.cpp`` (``handle_message_set_position_target_local_ned``:
  position, velocity and acceleration each all-or-nothing; yaw / yaw_rate bits separate).
- The measured values in docs/autopilots.md §1 (PX4 1.18 SIH and ArduCopter SITL).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Literal

import numpy as np

from swarm_mav.errors import LinkError

__all__ = [
    "Flavour", "SetpointMode",
    "POSITION_TARGET_TYPEMASK", "TYPE_MASK", "type_mask_for", "field_used",
    "MAV_FRAME_LOCAL_NED", "MAV_FRAME_BODY_NED",
    "MAV_AUTOPILOT_GENERIC", "MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_AUTOPILOT_PX4", "flavour_of",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_MODE_FLAG_SAFETY_ARMED",
    "PX4_MODES", "ARDUCOPTER_MODES", "px4_custom_mode", "decode_mode", "encode_mode",
    "ROLE_MODES", "role_mode", "SETPOINT_LOSS_TIMEOUT_S",
    "MAV_CMD", "MAV_RESULT", "MAV_TYPE_GCS", "MAV_COMP_ID_AUTOPILOT1", "MAV_COMP_ID_MISSIONPLANNER",
    "MAV_AUTOPILOT_INVALID", "MAV_STATE_ACTIVE", "ARM_FORCE_MAGIC", "takeoff_params", "land_params",
]

Flavour = Literal["px4", "ardupilot", "generic"]
SetpointMode = Literal["acceleration", "velocity", "velocity_only", "position"]

# MAV_AUTOPILOT (common.xml)
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8  # a ground station or a router, not a vehicle
MAV_TYPE_GCS = 6
MAV_STATE_ACTIVE = 4
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_MISSIONPLANNER = 190

# MAV_MODE_FLAG (common.xml)
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# MAV_FRAME (common.xml). PX4 accepts only these two for SET_POSITION_TARGET_LOCAL_NED.
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8

# POSITION_TARGET_TYPEMASK (common.xml): a set bit means "ignore this field".
POSITION_TARGET_TYPEMASK: Mapping[str, int] = MappingProxyType({
    "X": 1, "Y": 2, "Z": 4, "VX": 8, "VY": 16, "VZ": 32, "AX": 64, "AY": 128, "AZ": 256,
    "FORCE": 512, "YAW": 1024, "YAW_RATE": 2048,
})

# type_mask per flavour and setpoint mode (docs/autopilots.md §1).
# - acceleration: 0x0C3F, accelerations only, yaw and yaw rate ignored (both flavours).
# - velocity: velocity with acceleration feed-forward. PX4 takes per-axis bits, so 0x0C07 (yaw
#   ignored). ArduCopter takes whole groups; with both yaw bits set WP_YAW_BEHAVIOR turns the nose
#   along the track, so we send 0x0807 with a yaw target to hold the heading instead.
# - velocity_only: 0x0DC7 (accelerations and yaw ignored).
# - position: 0x09F8 (position and yaw; velocity, acceleration and yaw rate ignored).
TYPE_MASK: Mapping[str, Mapping[str, int]] = MappingProxyType({
    "px4": MappingProxyType({"acceleration": 0x0C3F, "velocity": 0x0C07, "velocity_only": 0x0DC7,
                             "position": 0x09F8}),
    "ardupilot": MappingProxyType({"acceleration": 0x0C3F, "velocity": 0x0807, "velocity_only": 0x0DC7,
                                   "position": 0x09F8}),
})


def type_mask_for(flavour: str, mode: str) -> int:
    """The SET_POSITION_TARGET_LOCAL_NED type_mask for a flavour ('generic' uses PX4's) and mode."""
    table = TYPE_MASK.get("px4" if flavour == "generic" else flavour)
    if table is None or mode not in table:
        raise LinkError(f"no type_mask for autopilot {flavour!r} setpoint mode {mode!r}; "
                        f"modes: {sorted(TYPE_MASK['px4'])}")
    return table[mode]


# Column order of the 11 float fields in a setpoint and the ignore bit of each.
_FIELD_BITS = np.array([1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048], dtype=np.uint16)


def field_used(type_mask: np.ndarray) -> np.ndarray:
    """(N,) uint16 masks -> (N, 11) bool: x y z vx vy vz ax ay az yaw yaw_rate not ignored."""
    m = np.asarray(type_mask, dtype=np.uint16).reshape(-1, 1)
    return (m & _FIELD_BITS) == 0


# ---- PX4 custom modes: px4_custom_mode.h (main, sub) ---------------------------------------
# PX4_CUSTOM_MAIN_MODE: MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7.
# PX4_CUSTOM_SUB_MODE_AUTO: READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6, (RTGS 7),
# FOLLOW_TARGET 8, PRECLAND 9.
PX4_MODES: Mapping[str, tuple[int, int]] = MappingProxyType({
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0),
    "AUTO_READY": (4, 1), "AUTO_TAKEOFF": (4, 2), "AUTO_LOITER": (4, 3), "AUTO_MISSION": (4, 4),
    "AUTO_RTL": (4, 5), "AUTO_LAND": (4, 6), "AUTO_FOLLOW_TARGET": (4, 8), "AUTO_PRECLAND": (4, 9),
    "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
})


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 (main, sub) pair: main << 16 | sub << 24."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


_PX4_BY_VALUE = {px4_custom_mode(*ms): name for name, ms in PX4_MODES.items()}

# ---- ArduCopter: ArduCopter/mode.h enum class Mode::Number --------------------------------
ARDUCOPTER_MODES: Mapping[str, int] = MappingProxyType({
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16,
    "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
    "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25, "AUTOROTATE": 26, "AUTO_RTL": 27,
})
_APM_BY_VALUE = {v: k for k, v in ARDUCOPTER_MODES.items()}


def flavour_of(autopilot: int) -> Flavour:
    """HEARTBEAT.autopilot -> 'px4' | 'ardupilot' | 'generic'."""
    names: dict[int, Flavour] = {MAV_AUTOPILOT_PX4: "px4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}
    return names.get(autopilot, "generic")


def decode_mode(flavour: str, base_mode: int, custom_mode: int) -> str:
    """A mode name from a HEARTBEAT. Unknown values give e.g. 'PX4_0x00090000' / 'APM_42'."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"BASE_{base_mode:#04x}"
    if flavour == "ardupilot":
        return _APM_BY_VALUE.get(custom_mode, f"APM_{custom_mode}")
    if flavour == "px4":
        name = _PX4_BY_VALUE.get(custom_mode & 0xFFFF0000)
        if name is None and (custom_mode >> 16) & 0xFF == 3:
            name = "POSCTL"  # newer PX4 has POSCTL sub modes (orbit, slow)
        return name or f"PX4_{custom_mode:#010x}"
    return f"CUSTOM_{custom_mode}"


def encode_mode(flavour: str, mode_name: str) -> tuple[int, int, int]:
    """DO_SET_MODE params (p1 base_mode flag, p2, p3) for a mode name, without the armed bit.

    PX4 commander reads p2 = main mode, p3 = sub mode; ArduPilot reads p2 = mode number.
    """
    name = mode_name.upper().replace(".", "_")
    if flavour == "px4":
        if name not in PX4_MODES:
            raise LinkError(f"unknown PX4 mode {mode_name!r}; known: {sorted(PX4_MODES)}")
        main, sub = PX4_MODES[name]
        return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub
    if flavour == "ardupilot":
        if name not in ARDUCOPTER_MODES:
            raise LinkError(f"unknown ArduCopter mode {mode_name!r}; known: {sorted(ARDUCOPTER_MODES)}")
        return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_MODES[name], 0
    raise LinkError(f"cannot set mode {mode_name!r} on a {flavour!r} autopilot (unknown flavour)")


# The mode a role maps to on each flavour. 'hold' on ArduCopter is BRAKE (stops at once);
# LOITER is the alternative ('hold_alt').
ROLE_MODES: Mapping[str, Mapping[str, str]] = MappingProxyType({
    "px4": MappingProxyType({"offboard": "OFFBOARD", "hold": "AUTO_LOITER", "hold_alt": "AUTO_LOITER",
                             "land": "AUTO_LAND", "takeoff": "AUTO_TAKEOFF", "rtl": "AUTO_RTL"}),
    "ardupilot": MappingProxyType({"offboard": "GUIDED", "hold": "BRAKE", "hold_alt": "LOITER",
                                   "land": "LAND", "takeoff": "GUIDED", "rtl": "RTL"}),
})


def role_mode(flavour: str, role: str) -> str:
    """e.g. role_mode('px4', 'hold') == 'AUTO_LOITER'; role_mode('ardupilot', 'offboard') == 'GUIDED'."""
    try:
        return ROLE_MODES[flavour][role]
    except KeyError:
        raise LinkError(f"no {role!r} mode for autopilot {flavour!r}") from None


# Setpoint-loss timeouts: PX4 COM_OF_LOSS_T default 1 s (and offboard needs > 2 Hz);
# ArduCopter GUID_TIMEOUT default 3 s (velocity / acceleration targets).
SETPOINT_LOSS_TIMEOUT_S: Mapping[str, float] = MappingProxyType({"px4": 1.0, "ardupilot": 3.0})

# MAV_CMD ids used here (common.xml).
MAV_CMD: Mapping[str, int] = MappingProxyType({
    "NAV_TAKEOFF": 22, "NAV_LAND": 21, "DO_SET_MODE": 176, "COMPONENT_ARM_DISARM": 400,
    "SET_MESSAGE_INTERVAL": 511, "REQUEST_MESSAGE": 512, "DO_SET_HOME": 179,
})
ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 to force (common.xml)


def takeoff_params(flavour: str, alt_m: float, home_amsl_m: float) -> tuple[float, ...]:
    """NAV_TAKEOFF's seven params to ``alt_m`` above home. ArduPilot reads param7 as altitude above
    home; PX4 reads it as AMSL, so home's AMSL altitude is added; before that is known PX4 gets NaN
    (its MIS_TAKEOFF_ALT), and NaN in params 1, 4-6 (use the current value)."""
    nan = math.nan
    if flavour == "px4":
        p7 = home_amsl_m + alt_m if math.isfinite(home_amsl_m) else nan
        return (nan, 0.0, 0.0, nan, nan, nan, p7)
    return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(alt_m))


def land_params(flavour: str) -> tuple[float, ...]:
    """NAV_LAND's seven params: land here (PX4: NaN yaw and position, i.e. current)."""
    nan = math.nan
    return (0.0, 0.0, 0.0, nan, nan, nan, nan) if flavour == "px4" else (0.0,) * 7


# MAV_RESULT (common.xml)
MAV_RESULT: Mapping[int, str] = MappingProxyType({
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED",
})
