"""What both autopilot flavours share: the command and parameter protocols, arming, auto-disarm.

A flavour (`sitl_mock.px4.PX4`, `sitl_mock.ardupilot.ArduPilot`) is one strategy class holding the
autopilot's tables (modes, results, masks, timeouts, with the source files they come from) and
overriding the hooks below. All methods take the `FleetCore` and a vehicle index ``i`` (0-based).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math
import struct
from typing import TYPE_CHECKING, Any

import numpy as np

from sitl_mock.codec import mavlink
from sitl_mock.fleet import Behaviour, common_streams

if TYPE_CHECKING:
    from sitl_mock.fleet import FleetCore, Stream

__all__ = ["Flavour", "MAV_RESULT", "FORCE_MAGIC", "rotate_xy"]

m = mavlink


class MAV_RESULT:  # noqa: N801 - the MAVLink enum's own name
    ACCEPTED = m.MAV_RESULT_ACCEPTED  # 0
    TEMPORARILY_REJECTED = m.MAV_RESULT_TEMPORARILY_REJECTED  # 1
    DENIED = m.MAV_RESULT_DENIED  # 2
    UNSUPPORTED = m.MAV_RESULT_UNSUPPORTED  # 3
    FAILED = m.MAV_RESULT_FAILED  # 4


FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force (both autopilots)
_IDLE = int(Behaviour.IDLE)  # a plain int for the per-step checks


class Flavour:
    """Base strategy; subclasses set the class attributes and override the hooks."""

    name = "generic"
    autopilot_id = m.MAV_AUTOPILOT_GENERIC
    boot_mode = 0
    heartbeat_on_change = False
    # take-off / land / RTL behaviour constants (documented per flavour)
    takeoff_spool_s = 1.0
    takeoff_ramp_s = 1.0
    takeoff_climb_mps = 1.0
    takeoff_accept_m = 0.1
    land_speed_mps = 0.5
    rtl_speed_mps = 5.0
    param_bytewise = False  # PX4 encodes INT32 params bytewise in PARAM_VALUE.param_value
    sysid_param = "MAV_SYSID"
    flight_sw_version = 0
    capabilities = (m.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

    def __init__(self, reject_guided: bool = False, prearm_s: float = 0.0) -> None:
        self.reject_guided = reject_guided
        self.prearm_s = prearm_s

    # ---- tables ------------------------------------------------------------------------------
    def param_defaults(self) -> dict[str, tuple[float, int]]:
        return {}

    def param_alias(self, name: str) -> str:
        return name

    def streams(self, core: FleetCore) -> dict[int, Stream]:
        return common_streams(1.0 / core.cfg.rate_hz)

    def base_mode(self, custom_mode: np.ndarray, armed: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def system_status(self, core: FleetCore, rows: np.ndarray) -> np.ndarray:
        out = np.where(core.armed[rows], m.MAV_STATE_ACTIVE, m.MAV_STATE_STANDBY).astype(np.uint8)
        out[core.failsafe[rows]] = m.MAV_STATE_CRITICAL
        return out

    # ---- hooks ---------------------------------------------------------------------------------
    def init(self, core: FleetCore) -> None:
        core.flew = np.zeros(core.n, dtype=bool)  # type: ignore[attr-defined]
        for i in range(core.n):
            self.on_boot(core, i)

    def on_boot(self, core: FleetCore, i: int) -> None:
        core.flew[i] = False  # type: ignore[attr-defined]

    def on_param(self, core: FleetCore, i: int | None, name: str) -> None:
        pass

    def on_takeoff_complete(self, core: FleetCore, i: int) -> None:
        raise NotImplementedError

    def on_landed(self, core: FleetCore, i: int) -> None:
        pass

    def step_checks(self, core: FleetCore) -> None:
        self._auto_disarm(core)

    def handle_set_mode(self, core: FleetCore, i: int, base_mode: int, custom_mode: int) -> int:
        raise NotImplementedError

    def handle_setpoints(self, core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
        raise NotImplementedError

    def command_handlers(self) -> dict[int, Any]:
        return {
            m.MAV_CMD_COMPONENT_ARM_DISARM: self.cmd_arm_disarm,
            m.MAV_CMD_NAV_TAKEOFF: self.cmd_takeoff,
            m.MAV_CMD_NAV_LAND: self.cmd_land,
            m.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.cmd_rtl,
            m.MAV_CMD_DO_SET_MODE: self.cmd_do_set_mode,
            m.MAV_CMD_SET_MESSAGE_INTERVAL: self.cmd_set_message_interval,
            m.MAV_CMD_REQUEST_MESSAGE: self.cmd_request_message,
            m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.cmd_request_capabilities,
        }

    def handle_command(self, core: FleetCore, i: int, command: int, params: tuple[float, ...]) -> int:
        handler = self.command_handlers().get(command)
        if handler is None:
            return MAV_RESULT.UNSUPPORTED
        return int(handler(core, i, params))

    # ---- commands shared by both -----------------------------------------------------------------
    def in_prearm(self, core: FleetCore, i: int) -> bool:
        return (core.t_us - core.boot_us[i]) < self.prearm_s * 1e6

    def cmd_do_set_mode(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        return self.handle_set_mode(core, i, int(p[0]), self.custom_mode_from_command(p))

    def custom_mode_from_command(self, p: tuple[float, ...]) -> int:
        return int(p[1])

    def cmd_set_message_interval(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        msgid, interval_us = int(p[0]), p[1]
        if msgid not in core.streams or math.isnan(interval_us):
            return MAV_RESULT.UNSUPPORTED if msgid not in core.streams else MAV_RESULT.DENIED
        if interval_us == 0:  # 0: the default rate
            steps = core._steps(core.streams[msgid].default_interval_s)
        elif interval_us < 0:  # -1: disable
            steps = 0
        else:  # rates above the physics rate are capped at one message per step
            steps = core._steps(interval_us * 1e-6)
        core.set_interval(msgid, i, steps)
        return MAV_RESULT.ACCEPTED

    def cmd_request_message(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        msgid = int(p[0])
        if msgid == m.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            core.outbox.append((i, self.autopilot_version(core, i)))
            return MAV_RESULT.ACCEPTED
        if msgid in core.streams:
            core.pending_once.append((msgid, i))  # type: ignore[attr-defined]
            return MAV_RESULT.ACCEPTED
        return MAV_RESULT.UNSUPPORTED

    def cmd_request_capabilities(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        core.outbox.append((i, self.autopilot_version(core, i)))
        return MAV_RESULT.ACCEPTED

    def autopilot_version(self, core: FleetCore, i: int) -> Any:
        uid = 0x4D4F434B00000000 | int(core.sysids[i])  # "MOCK" + sysid
        return m.MAVLink_autopilot_version_message(
            self.capabilities | (m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if self.param_bytewise
                                 else m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST),
            self.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741, uid, [0] * 18)

    def arm_refusal(self, core: FleetCore, i: int) -> tuple[int, str] | None:
        """(MAV_RESULT, STATUSTEXT) if vehicle i may not arm now."""
        return None

    def cmd_arm_disarm(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        forced = int(round(p[1])) == FORCE_MAGIC if not math.isnan(p[1]) else False
        if p[0] >= 0.5:
            if core.armed[i]:
                return MAV_RESULT.ACCEPTED
            refusal = None if forced else self.arm_refusal(core, i)
            if refusal is not None:
                result, text = refusal
                core.statustext(i, m.MAV_SEVERITY_CRITICAL, text)
                return result
            core.armed[i] = True
            core.armed_us[i] = core.t_us
            core.flew[i] = False  # type: ignore[attr-defined]
            core.heartbeat_now[i] = self.heartbeat_on_change
            return MAV_RESULT.ACCEPTED
        if not core.armed[i]:
            return MAV_RESULT.ACCEPTED
        if core.behaviour[i] != Behaviour.IDLE and not forced:
            core.statustext(i, m.MAV_SEVERITY_CRITICAL, self.disarm_refused_text)
            return self.disarm_refused_result
        self.disarm(core, i)
        return MAV_RESULT.ACCEPTED

    disarm_refused_text = "Disarming denied: not landed"
    disarm_refused_result = MAV_RESULT.DENIED

    def disarm(self, core: FleetCore, i: int) -> None:
        core.armed[i] = False
        core.failsafe[i] = False
        core.heartbeat_now[i] = self.heartbeat_on_change
        if core.behaviour[i] != Behaviour.IDLE:
            core.behaviour[i] = Behaviour.FALL

    def auto_disarm_delays(self, core: FleetCore) -> tuple[np.ndarray, np.ndarray]:
        """(seconds armed on the ground before take-off, seconds after landing) before auto-disarm."""
        raise NotImplementedError

    def _auto_disarm(self, core: FleetCore) -> None:
        on_ground = core.behaviour == _IDLE
        if not np.count_nonzero(on_ground):  # (the usual step in the air: one test)
            return
        idle = core.armed & on_ground & core.alive
        if not np.count_nonzero(idle):
            return
        prflt, after_land = self.auto_disarm_delays(core)
        since_arm = (core.t_us - core.armed_us) * 1e-6
        since_land = (core.t_us - core.landed_us) * 1e-6
        flew = core.flew  # type: ignore[attr-defined]
        due = idle & np.where(flew, (after_land > 0) & (since_land >= after_land), (prflt > 0) & (since_arm >= prflt))
        for i in np.nonzero(due)[0]:
            self.disarm(core, int(i))
            self.on_auto_disarm(core, int(i))

    def on_auto_disarm(self, core: FleetCore, i: int) -> None:
        pass

    def cmd_takeoff(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        raise NotImplementedError

    def cmd_land(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        raise NotImplementedError

    def cmd_rtl(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        raise NotImplementedError

    def start_takeoff(self, core: FleetCore, i: int, alt_m: float) -> None:
        core.hold_pos[i] = core.plant.p[i]
        core.takeoff_alt[i] = alt_m
        core.takeoff_start_us[i] = core.t_us
        core.behaviour[i] = Behaviour.TAKEOFF
        core.flew[i] = True  # type: ignore[attr-defined]

    # ---- parameters ----------------------------------------------------------------------------
    def encode_param(self, value: float, ptype: int) -> float:
        if self.param_bytewise and ptype in (m.MAV_PARAM_TYPE_INT32, m.MAV_PARAM_TYPE_UINT8, m.MAV_PARAM_TYPE_INT8,
                                             m.MAV_PARAM_TYPE_INT16, m.MAV_PARAM_TYPE_UINT16, m.MAV_PARAM_TYPE_UINT32):
            fmt = {m.MAV_PARAM_TYPE_INT32: "<i", m.MAV_PARAM_TYPE_UINT32: "<I", m.MAV_PARAM_TYPE_INT16: "<hxx",
                   m.MAV_PARAM_TYPE_UINT16: "<Hxx", m.MAV_PARAM_TYPE_INT8: "<bxxx",
                   m.MAV_PARAM_TYPE_UINT8: "<Bxxx"}[ptype]
            return float(struct.unpack("<f", struct.pack(fmt, int(value)))[0])
        return float(value)

    def decode_param(self, wire: float, ptype: int) -> float:
        if self.param_bytewise and ptype == m.MAV_PARAM_TYPE_INT32:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        if self.param_bytewise and ptype in (m.MAV_PARAM_TYPE_UINT8, m.MAV_PARAM_TYPE_INT8, m.MAV_PARAM_TYPE_INT16,
                                             m.MAV_PARAM_TYPE_UINT16, m.MAV_PARAM_TYPE_UINT32):
            raw = struct.pack("<f", wire)
            fmt = {m.MAV_PARAM_TYPE_UINT32: "<I", m.MAV_PARAM_TYPE_INT16: "<hxx", m.MAV_PARAM_TYPE_UINT16: "<Hxx",
                   m.MAV_PARAM_TYPE_INT8: "<bxxx", m.MAV_PARAM_TYPE_UINT8: "<Bxxx"}[ptype]
            return float(struct.unpack(fmt, raw)[0])
        if ptype != m.MAV_PARAM_TYPE_REAL32 and ptype != m.MAV_PARAM_TYPE_REAL64:
            return float(round(wire))
        return float(wire)


def rotate_xy(v: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Body (heading-aligned) x, y into NED north, east."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = v.copy()
    out[:, 0] = c * v[:, 0] - s * v[:, 1]
    out[:, 1] = s * v[:, 0] + c * v[:, 1]
    return out
