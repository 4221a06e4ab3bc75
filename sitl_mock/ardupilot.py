"""The ArduCopter flavour: mode numbers, GUIDED setpoints, GUID_TIMEOUT, arming and take-off rules.

Sources (ArduPilot): ``ArduCopter/mode.h`` (Mode::Number), ``ArduCopter/GCS_Mavlink.cpp``
(``GCS_MAVLINK_Copter::base_mode``: STABILIZE | MANUAL_INPUT | CUSTOM, plus GUIDED_ENABLED in
AUTO/RTL/LOITER/GUIDED/CIRCLE/POSHOLD/BRAKE/SMART_RTL; ``handle_message_set_position_target_local_ned``:
each of position / velocity / acceleration is ignored when any of its bits is set, the accepted
combinations are pos, vel, acc, vel+acc, pos+vel, pos+vel+acc, anything else stops the vehicle, and
it acts only in GUIDED), ``ArduCopter/mode_guided.cpp`` (velocity / acceleration targets time out
after GUID_TIMEOUT and the vehicle stops), ``libraries/GCS_MAVLink/GCS_Signing.cpp``, and the
measurements in docs/autopilots.md §4 (GUIDED during boot ACKed then reverted, take-off needs
GUIDED and arming, result 4 otherwise).
"""

from __future__ import annotations

import math

import numpy as np

from sitl_mock.codec import mavlink as m
from sitl_mock.flavour import MAV_RESULT, Flavour, rotate_xy
from sitl_mock.fleet import NEVER_US, Behaviour, FleetCore

__all__ = ["ArduPilot", "COPTER_MODE"]

COPTER_MODE = {  # ArduCopter/mode.h Mode::Number
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "CIRCLE": 7,
    "LAND": 9, "POSHOLD": 16, "BRAKE": 17, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
}
_GUIDED_FLAG_MODES = np.array([3, 6, 5, 4, 7, 16, 17, 21])  # base_mode(): MAV_MODE_FLAG_GUIDED_ENABLED
_NEEDS_POSITION = {3, 4, 5, 6, 7, 16, 17, 21}
_NOT_ARMABLE = {3, 6, 9, 21}  # AUTO (no mission), RTL, LAND, SMART_RTL
POS_IGNORE, VEL_IGNORE, ACC_IGNORE = 0x007, 0x038, 0x1C0
YAW_IGNORE, YAW_RATE_IGNORE = 0x400, 0x800
_FRAMES = (m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_LOCAL_OFFSET_NED, m.MAV_FRAME_BODY_NED, m.MAV_FRAME_BODY_OFFSET_NED)


class ArduPilot(Flavour):
    name = "ardupilot"
    autopilot_id = m.MAV_AUTOPILOT_ARDUPILOTMEGA
    boot_mode = COPTER_MODE["STABILIZE"]
    heartbeat_on_change = False
    takeoff_spool_s = 1.0  # motors spool from ground idle
    takeoff_ramp_s = 2.5  # WPNAV_ACCEL_Z 100 cm/s² up to WPNAV_SPEED_UP
    takeoff_climb_mps = 2.5  # WPNAV_SPEED_UP 250 cm/s
    takeoff_accept_m = 0.1
    land_speed_mps = 0.5  # LAND_SPEED 50 cm/s
    rtl_speed_mps = 5.0
    param_bytewise = False
    sysid_param = "MAV_SYSID"
    flight_sw_version = (4 << 24) | (6 << 16) | (0 << 8) | 255  # Copter 4.6.0 official
    disarm_refused_text = "Disarm: vehicle is flying"
    disarm_refused_result = MAV_RESULT.FAILED

    def param_defaults(self) -> dict[str, tuple[float, int]]:
        f, i16, i8 = m.MAV_PARAM_TYPE_REAL32, m.MAV_PARAM_TYPE_INT16, m.MAV_PARAM_TYPE_INT8
        return {
            "GUID_TIMEOUT": (3.0, f),  # s
            "MAV_SYSID": (1, i16),  # SYSID_THISMAV in older versions (accepted as an alias)
            "DISARM_DELAY": (10, i8),  # s
            "WPNAV_SPEED_UP": (250.0, f),  # cm/s
            "LAND_SPEED": (50, i16),  # cm/s
        }

    def param_alias(self, name: str) -> str:
        return "MAV_SYSID" if name == "SYSID_THISMAV" else name

    def init(self, core: FleetCore) -> None:
        core.params["MAV_SYSID"][:] = core.sysids
        core.auto_yaw = np.zeros(core.n, dtype=bool)  # type: ignore[attr-defined]
        core.last_prearm_text_us = np.full(core.n, NEVER_US, dtype=np.int64)  # type: ignore[attr-defined]
        super().init(core)

    def base_mode(self, custom_mode: np.ndarray, armed: np.ndarray) -> np.ndarray:
        base = np.full(len(custom_mode), m.MAV_MODE_FLAG_STABILIZE_ENABLED | m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                       | m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, dtype=np.uint8)
        base[np.isin(custom_mode, _GUIDED_FLAG_MODES)] |= m.MAV_MODE_FLAG_GUIDED_ENABLED
        base[armed] |= m.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def auto_disarm_delays(self, core: FleetCore) -> tuple[np.ndarray, np.ndarray]:
        # DISARM_DELAY before take-off; LAND disarms about 1 s after touchdown
        return core.params["DISARM_DELAY"], np.ones(core.n)

    def arm_refusal(self, core: FleetCore, i: int) -> tuple[int, str] | None:
        if self.in_prearm(core, i):
            return MAV_RESULT.FAILED, "Arm: Need Position Estimate"
        if int(core.custom_mode[i]) in _NOT_ARMABLE:
            return MAV_RESULT.FAILED, "Arm: Mode not armable"
        return None

    def handle_set_mode(self, core: FleetCore, i: int, base_mode: int, custom_mode: int) -> int:
        if not base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or custom_mode not in COPTER_MODE.values():
            return MAV_RESULT.FAILED
        if custom_mode in _NEEDS_POSITION and self.in_prearm(core, i):
            # measured: ACKed ACCEPTED, then reverted (the heartbeat keeps the old mode)
            return MAV_RESULT.ACCEPTED
        if custom_mode == COPTER_MODE["GUIDED"] and self.reject_guided:
            core.statustext(i, m.MAV_SEVERITY_WARNING, "Mode change to GUIDED failed: rejected")
            return MAV_RESULT.FAILED
        if custom_mode == COPTER_MODE["AUTO"]:
            core.statustext(i, m.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: no mission")
            return MAV_RESULT.FAILED
        b = Behaviour(int(core.behaviour[i]))
        airborne = b not in (Behaviour.IDLE, Behaviour.FALL)
        if custom_mode == COPTER_MODE["LAND"]:
            new_b = Behaviour.LAND if airborne else Behaviour.IDLE
        elif custom_mode in (COPTER_MODE["RTL"], COPTER_MODE["SMART_RTL"]):
            new_b = Behaviour.RTL if airborne else Behaviour.IDLE
        else:  # GUIDED without a target, LOITER, BRAKE, ALT_HOLD / STABILIZE with centred sticks: hold
            new_b = Behaviour.HOLD if airborne else Behaviour.IDLE
        core.sp_pos[i] = core.sp_vel[i] = core.sp_acc[i] = np.nan
        core.set_mode(i, custom_mode, new_b)
        return MAV_RESULT.ACCEPTED

    def cmd_takeoff(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        alt = p[6]
        if (not core.armed[i] or core.custom_mode[i] != COPTER_MODE["GUIDED"] or core.behaviour[i] != Behaviour.IDLE
                or math.isnan(alt) or alt <= 0):
            return MAV_RESULT.FAILED
        self.start_takeoff(core, i, float(alt))  # param7: metres above home
        return MAV_RESULT.ACCEPTED

    def on_takeoff_complete(self, core: FleetCore, i: int) -> None:
        core.set_behaviour(i, Behaviour.HOLD)
        core.hold_pos[i, 2] = -core.takeoff_alt[i]

    def cmd_land(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        return self.handle_set_mode(core, i, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODE["LAND"])

    def cmd_rtl(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        return self.handle_set_mode(core, i, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODE["RTL"])

    def handle_setpoints(self, core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
        ok = np.isin(rec["coordinate_frame"], _FRAMES) & (core.custom_mode[rows] == COPTER_MODE["GUIDED"]) & (
            core.behaviour[rows] != Behaviour.IDLE) & (core.behaviour[rows] != Behaviour.FALL)
        rows, rec = rows[ok], rec[ok]  # outside GUIDED (or on the ground) setpoints are ignored silently
        if not len(rows):
            return
        mask = rec["type_mask"].astype(np.int64)
        use_pos, use_vel, use_acc = (mask & POS_IGNORE) == 0, (mask & VEL_IGNORE) == 0, (mask & ACC_IGNORE) == 0
        valid = (use_vel | ~use_acc | ~use_pos) & (use_pos | use_vel | use_acc)  # pos+acc without vel is invalid
        pos = np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(float)
        vel = np.column_stack([rec["vx"], rec["vy"], rec["vz"]]).astype(float)
        acc = np.column_stack([rec["afx"], rec["afy"], rec["afz"]]).astype(float)
        frame = rec["coordinate_frame"]
        body = (frame == m.MAV_FRAME_BODY_NED) | (frame == m.MAV_FRAME_BODY_OFFSET_NED)
        offset = body | (frame == m.MAV_FRAME_LOCAL_OFFSET_NED)
        if body.any():
            yaw = core.yaw[rows[body]]
            for arr in (pos, vel, acc):
                arr[body] = rotate_xy(arr[body], yaw)
        pos[offset] += core.plant.p[rows[offset]]
        pos[~use_pos] = np.nan
        vel[~use_vel] = np.nan
        acc[~use_acc] = np.nan
        for j, i in enumerate(rows):
            i = int(i)
            if not valid[j]:  # "input is not valid so stop": guided re-initialised, holding
                core.sp_pos[i] = core.sp_vel[i] = core.sp_acc[i] = np.nan
                core.set_behaviour(i, Behaviour.HOLD)
                continue
            core.sp_pos[i], core.sp_vel[i], core.sp_acc[i] = pos[j], vel[j], acc[j]
            if use_vel[j] or use_acc[j]:
                core.sp_target_us[i] = core.t_us
            if core.behaviour[i] != Behaviour.TRACK:
                core.set_behaviour(i, Behaviour.TRACK)
        good = rows[valid]
        keep = rec[valid]
        kmask = mask[valid]
        core.sp_time_us[good] = core.t_us
        core.yaw_sp[good] = np.where((kmask & YAW_IGNORE) == 0, keep["yaw"], np.nan)
        core.yaw_rate_sp[good] = np.where((kmask & YAW_RATE_IGNORE) == 0, keep["yaw_rate"], np.nan)
        core.auto_yaw[good] = (kmask & (YAW_IGNORE | YAW_RATE_IGNORE)) == (YAW_IGNORE | YAW_RATE_IGNORE)  # type: ignore[attr-defined]

    def step_checks(self, core: FleetCore) -> None:
        super().step_checks(core)
        guided_track = (core.custom_mode == COPTER_MODE["GUIDED"]) & (core.behaviour == Behaviour.TRACK) & core.alive
        if guided_track.any():
            has_va = ~np.isnan(core.sp_vel).all(axis=1) | ~np.isnan(core.sp_acc).all(axis=1)
            age_s = (core.t_us - core.sp_target_us) * 1e-6
            timed_out = guided_track & has_va & (age_s > core.params["GUID_TIMEOUT"])
            if timed_out.any():  # mode_guided.cpp: velocity and acceleration targets go to zero: it stops
                core.sp_pos[timed_out] = np.nan
                core.sp_vel[timed_out] = 0.0
                core.sp_acc[timed_out] = np.nan
            # WP_YAW_BEHAVIOR: with yaw ignored the nose turns along the direction of travel
            v = core.plant.v
            auto = guided_track & core.auto_yaw & (np.hypot(v[:, 0], v[:, 1]) > 0.5)  # type: ignore[attr-defined]
            core.yaw_sp[auto] = np.arctan2(v[auto, 1], v[auto, 0])
        # PreArm reports every 30 s while the EKF settles (AP_Arming: PREARM_DISPLAY_PERIOD)
        if self.prearm_s > 0:
            last = core.last_prearm_text_us  # type: ignore[attr-defined]
            due = core.alive & ((core.t_us - core.boot_us) < self.prearm_s * 1e6) & ((core.t_us - last) >= 30_000_000)
            for i in np.nonzero(due)[0]:
                last[i] = core.t_us
                core.statustext(int(i), m.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")
