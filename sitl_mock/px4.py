"""The PX4 flavour: modes, commands, offboard setpoints and the offboard-loss failsafe.

Sources (PX4-Autopilot): ``src/modules/commander/px4_custom_mode.h`` (custom_mode = main << 16 |
sub << 24), ``src/modules/mavlink/mavlink_receiver.cpp`` (SET_POSITION_TARGET_LOCAL_NED: frames
LOCAL_NED and BODY_NED only, per-axis ignore bits, every accepted message refreshes the offboard
signal), ``src/modules/commander/Commander.cpp`` (arming / mode results), the parameter docs for
COM_OF_LOSS_T, COM_OBL_RC_ACT, NAV_RCL_ACT, MIS_TAKEOFF_ALT, COM_DISARM_LAND, COM_DISARM_PRFLT, and
the measurements in docs/autopilots.md §3, §5 (base_mode 0x1d / 0x9d / 0x91, failsafe timings,
SIH take-off ~7 s to 2 m).
"""

from __future__ import annotations

import math

import numpy as np

from sitl_mock.codec import mavlink as m
from sitl_mock.flavour import MAV_RESULT, Flavour, rotate_xy
from sitl_mock.fleet import NEVER_US, Behaviour, FleetCore

__all__ = ["PX4", "PX4_MODE"]


def _mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


PX4_MODE = {  # px4_custom_mode.h: PX4_CUSTOM_MAIN_MODE_* and PX4_CUSTOM_SUB_MODE_AUTO_*
    "MANUAL": _mode(1), "ALTCTL": _mode(2), "POSCTL": _mode(3), "ACRO": _mode(5), "OFFBOARD": _mode(6),
    "STABILIZED": _mode(7), "AUTO_READY": _mode(4, 1), "AUTO_TAKEOFF": _mode(4, 2), "AUTO_LOITER": _mode(4, 3),
    "AUTO_MISSION": _mode(4, 4), "AUTO_RTL": _mode(4, 5), "AUTO_LAND": _mode(4, 6),
}
_MANUAL_MODES = {PX4_MODE[k] for k in ("MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED")}
_OFFBOARD = PX4_MODE["OFFBOARD"]
_TRACK, _FALL = int(Behaviour.TRACK), int(Behaviour.FALL)
# SET_POSITION_TARGET_LOCAL_NED type_mask ignore bit of x y z vx vy vz afx afy afz yaw yaw_rate
_IGNORE_BITS = np.array([1 << k for k in range(9)] + [1024, 2048], dtype=np.uint16)
_F0 = 4  # payload offset of x (after time_boot_ms); the float32 fields x .. yaw_rate follow contiguously
_AUTO_MAIN = 4

# Failsafe timing after the last setpoint, modelled on the measured SIH run: "Failsafe activated" at
# COM_OF_LOSS_T + 0.08 s (measured 1.07-1.09 s), the new mode at COM_OF_LOSS_T + 0.18 s (1.15-1.28 s).
FAILSAFE_TEXT_DELAY_S = 0.08
FAILSAFE_ACTION_DELAY_S = 0.18
OFFBOARD_SETPOINT_MAX_AGE_S = 0.5  # offboard needs setpoints above 2 Hz to be entered


class PX4(Flavour):
    name = "px4"
    autopilot_id = m.MAV_AUTOPILOT_PX4
    boot_mode = PX4_MODE["AUTO_LOITER"]  # disarmed SIH heartbeat: base_mode 0x1d, an AUTO mode
    heartbeat_on_change = True  # the measured mode change shows in the heartbeat within ~0.1 s
    # take-off calibrated to the measured SIH climb (~7 s from the command to 2 m, MIS_TAKEOFF_ALT 2.5 m)
    takeoff_spool_s = 2.5  # arming-to-lift-off, spool-up and take-off detection
    takeoff_ramp_s = 3.0  # MPC_TKO_RAMP_T
    takeoff_climb_mps = 0.8
    takeoff_accept_m = 0.8  # NAV_MC_ALT_RAD: Hold takes over and climbs the rest
    land_speed_mps = 0.7  # MPC_LAND_SPEED
    rtl_speed_mps = 5.0
    param_bytewise = True
    sysid_param = "MAV_SYS_ID"
    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
    disarm_refused_text = "Disarming denied: not landed"
    disarm_refused_result = MAV_RESULT.DENIED

    def param_defaults(self) -> dict[str, tuple[float, int]]:
        i32, f = m.MAV_PARAM_TYPE_INT32, m.MAV_PARAM_TYPE_REAL32
        return {
            "COM_OBL_RC_ACT": (0, i32),  # 0 Position (needs RC), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm
            "COM_OF_LOSS_T": (1.0, f),  # s
            "NAV_RCL_ACT": (2, i32),  # 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm (lockdown)
            "MIS_TAKEOFF_ALT": (2.5, f),  # m above home
            "COM_DISARM_LAND": (2.0, f),  # s
            "COM_DISARM_PRFLT": (10.0, f),  # s
            "MAV_SYS_ID": (1, i32),
        }

    def init(self, core: FleetCore) -> None:
        core.user_mode = np.full(core.n, self.boot_mode, dtype=np.uint32)  # type: ignore[attr-defined]
        core.fs_stage = np.zeros(core.n, dtype=np.int8)  # type: ignore[attr-defined]
        core.params["MAV_SYS_ID"][:] = core.sysids
        super().init(core)

    def on_boot(self, core: FleetCore, i: int) -> None:
        super().on_boot(core, i)
        core.user_mode[i] = self.boot_mode  # type: ignore[attr-defined]
        core.fs_stage[i] = 0  # type: ignore[attr-defined]

    def base_mode(self, custom_mode: np.ndarray, armed: np.ndarray) -> np.ndarray:
        main = (custom_mode >> 16) & 0xFF
        f = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        base = np.full(len(custom_mode), f, dtype=np.uint8)
        auto = main == _AUTO_MAIN
        base[auto] |= m.MAV_MODE_FLAG_AUTO_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED
        base[main == 6] |= m.MAV_MODE_FLAG_STABILIZE_ENABLED  # OFFBOARD: 0x11 / 0x91 measured
        manual = np.isin(main, (1, 2, 3, 5, 7))
        base[manual] |= m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED
        base[main == 3] |= m.MAV_MODE_FLAG_GUIDED_ENABLED
        base[armed] |= m.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def auto_disarm_delays(self, core: FleetCore) -> tuple[np.ndarray, np.ndarray]:
        return core.params["COM_DISARM_PRFLT"], core.params["COM_DISARM_LAND"]

    def arm_refusal(self, core: FleetCore, i: int) -> tuple[int, str] | None:
        if self.in_prearm(core, i):  # EKF not yet using GPS
            return MAV_RESULT.TEMPORARILY_REJECTED, "Arming denied: Resolve system health failures first"
        return None

    def cmd_arm_disarm(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        was = bool(core.armed[i])
        result = super().cmd_arm_disarm(core, i, p)
        if not was and core.armed[i] and core.custom_mode[i] == PX4_MODE["AUTO_TAKEOFF"]:
            self.start_takeoff(core, i, float(core.params["MIS_TAKEOFF_ALT"][i]))
        return result

    def custom_mode_from_command(self, p: tuple[float, ...]) -> int:
        main = 0 if math.isnan(p[1]) else int(p[1])
        sub = 0 if math.isnan(p[2]) else int(p[2])
        return _mode(main, sub)

    def disarm(self, core: FleetCore, i: int) -> None:
        super().disarm(core, i)
        if core.fs_stage[i]:  # type: ignore[attr-defined]
            # measured: after a failsafe landing and disarm the heartbeat shows the user's mode again
            core.custom_mode[i] = core.user_mode[i]  # type: ignore[attr-defined]
            core.fs_stage[i] = 0  # type: ignore[attr-defined]

    def handle_set_mode(self, core: FleetCore, i: int, base_mode: int, custom_mode: int) -> int:
        if not base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT.DENIED
        b = Behaviour(int(core.behaviour[i]))
        airborne = b not in (Behaviour.IDLE, Behaviour.FALL)
        if custom_mode == PX4_MODE["OFFBOARD"]:
            age_s = (core.t_us - core.sp_time_us[i]) * 1e-6
            if self.reject_guided or age_s > OFFBOARD_SETPOINT_MAX_AGE_S:
                core.statustext(i, m.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not possible")
                return MAV_RESULT.TEMPORARILY_REJECTED
            new_b = Behaviour.TRACK if (airborne or core.armed[i]) else Behaviour.IDLE
        elif custom_mode == PX4_MODE["AUTO_LOITER"] or custom_mode == PX4_MODE["AUTO_READY"]:
            new_b = Behaviour.HOLD if airborne else Behaviour.IDLE
        elif custom_mode == PX4_MODE["AUTO_TAKEOFF"]:
            if core.armed[i] and b == Behaviour.IDLE:
                self._set(core, i, custom_mode, None)
                self.start_takeoff(core, i, float(core.params["MIS_TAKEOFF_ALT"][i]))
                return MAV_RESULT.ACCEPTED
            new_b = Behaviour.HOLD if airborne else Behaviour.IDLE
        elif custom_mode == PX4_MODE["AUTO_LAND"]:
            new_b = Behaviour.LAND if airborne else Behaviour.IDLE
        elif custom_mode == PX4_MODE["AUTO_RTL"]:
            new_b = Behaviour.RTL if airborne else Behaviour.IDLE
        elif custom_mode in _MANUAL_MODES or custom_mode == PX4_MODE["AUTO_MISSION"]:
            # no RC in SITL / no mission uploaded: the mode's requirements are not met
            core.statustext(i, m.MAV_SEVERITY_CRITICAL, "Switching to mode is currently not possible")
            return MAV_RESULT.TEMPORARILY_REJECTED
        else:
            return MAV_RESULT.DENIED
        self._set(core, i, custom_mode, new_b if new_b != b or new_b == Behaviour.HOLD else None)
        return MAV_RESULT.ACCEPTED

    def _set(self, core: FleetCore, i: int, custom_mode: int, b: Behaviour | None) -> None:
        core.user_mode[i] = custom_mode  # type: ignore[attr-defined]
        core.fs_stage[i] = 0  # type: ignore[attr-defined]
        core.failsafe[i] = False
        core.set_mode(i, custom_mode, b)

    def cmd_takeoff(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        alt_amsl = p[6]
        rel = float(core.params["MIS_TAKEOFF_ALT"][i])
        if not math.isnan(alt_amsl) and alt_amsl > core.home_geo[i, 2]:
            rel = float(alt_amsl - core.home_geo[i, 2])  # PX4: param7 is AMSL; NaN means MIS_TAKEOFF_ALT
        b = core.behaviour[i]
        if b == Behaviour.TAKEOFF:  # a repeated command (its ACK was lost): keep climbing, new target
            core.takeoff_alt[i] = rel
            return MAV_RESULT.ACCEPTED
        self._set(core, i, PX4_MODE["AUTO_TAKEOFF"], None)
        core.takeoff_alt[i] = rel
        if core.armed[i] and b == Behaviour.IDLE:
            self.start_takeoff(core, i, rel)
        elif b not in (Behaviour.IDLE, Behaviour.FALL):
            self.on_takeoff_complete(core, i)  # already flying: go to the take-off altitude and Hold
        return MAV_RESULT.ACCEPTED

    def on_takeoff_complete(self, core: FleetCore, i: int) -> None:
        self._set(core, i, PX4_MODE["AUTO_LOITER"], Behaviour.HOLD)
        core.hold_pos[i, 2] = -core.takeoff_alt[i]

    def cmd_land(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        self._set(core, i, PX4_MODE["AUTO_LAND"], Behaviour.LAND if core.behaviour[i] != Behaviour.IDLE else None)
        return MAV_RESULT.ACCEPTED

    def cmd_rtl(self, core: FleetCore, i: int, p: tuple[float, ...]) -> int:
        self._set(core, i, PX4_MODE["AUTO_RTL"], Behaviour.RTL if core.behaviour[i] != Behaviour.IDLE else None)
        return MAV_RESULT.ACCEPTED

    # ---- offboard setpoints ------------------------------------------------------------------------
    def handle_setpoints(self, core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
        frame = rec["coordinate_frame"]
        local = frame == m.MAV_FRAME_LOCAL_NED
        any_body = np.count_nonzero(local) < len(local)  # (every frame LOCAL_NED, the usual batch: no body rows)
        if any_body:
            ok = local | (frame == m.MAV_FRAME_BODY_NED)
            if np.count_nonzero(ok) < len(ok):
                rows, rec, frame = rows[ok], rec[ok], frame[ok]
                if not len(rows):
                    return
        # bits 0-8 ignore x y z vx vy vz afx afy afz, 10 yaw, 11 yaw rate: a clear bit means "use";
        # the float32 fields x .. yaw_rate are contiguous in the payload (one (k, 11) view)
        use = (rec["type_mask"][:, None] & _IGNORE_BITS) == 0
        f = np.ascontiguousarray(rec).view(np.uint8).reshape(len(rec), -1)[:, _F0:_F0 + 44].view("<f4")
        target = np.where(use, f, np.nan)  # float32, as the fields
        pos, vel, acc = target[:, 0:3], target[:, 3:6], target[:, 6:9]
        body = (frame == m.MAV_FRAME_BODY_NED) if any_body else None
        if body is not None and np.count_nonzero(body):
            yaw = core.yaw[rows[body]]
            for arr in (vel, acc, pos):
                arr[body] = rotate_xy(arr[body], yaw)
            pos[body] += core.plant.p[rows[body]]
        core.setpoint[rows] = target  # sp_pos, sp_vel, sp_acc, yaw_sp, yaw_rate_sp
        core.sp_time_us[rows] = core.t_us  # every accepted message keeps offboard alive
        b = core.behaviour[rows]
        waiting = b != _TRACK  # in the control phase every vehicle already tracks: nothing to start
        if np.count_nonzero(waiting):
            start = waiting & (core.custom_mode[rows] == _OFFBOARD) & core.armed[rows] & (b != _FALL)
            for i in rows[start]:
                core.set_behaviour(int(i), Behaviour.TRACK)

    def step_checks(self, core: FleetCore) -> None:
        super().step_checks(core)
        loss_t = core.params["COM_OF_LOSS_T"]
        oldest = int(np.minimum.reduce(core.sp_time_us))
        if oldest != NEVER_US and \
                (core.t_us - oldest) * 1e-6 <= float(np.minimum.reduce(loss_t)) + FAILSAFE_TEXT_DELAY_S - 1e-9:
            # every stream's age is at most the oldest's, every threshold at least the smallest (both
            # sides monotone, the same float operations as below): nothing can be due (the usual step)
            return
        offboard = (core.custom_mode == PX4_MODE["OFFBOARD"]) & core.armed & core.alive
        if not np.count_nonzero(offboard) and not np.count_nonzero(core.fs_stage):  # type: ignore[attr-defined]
            return
        age_s = (core.t_us - core.sp_time_us) * 1e-6
        age_s[core.sp_time_us == NEVER_US] = np.inf
        if not (age_s > loss_t + FAILSAFE_TEXT_DELAY_S - 1e-9).any():
            return  # no setpoint stream is late (the action, at a longer age, cannot be due either)
        stage = core.fs_stage  # type: ignore[attr-defined]
        for i in np.nonzero(offboard & (stage == 0) & (age_s > loss_t + FAILSAFE_TEXT_DELAY_S - 1e-9))[0]:
            stage[i] = 1
            core.failsafe[i] = True
            core.statustext(int(i), m.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        for i in np.nonzero(offboard & (stage == 1) & (age_s > loss_t + FAILSAFE_ACTION_DELAY_S - 1e-9))[0]:
            stage[i] = 2
            self._failsafe_action(core, int(i))

    def _failsafe_action(self, core: FleetCore, i: int) -> None:
        action = int(core.params["COM_OBL_RC_ACT"][i])
        if action in (0, 1, 2):  # position / altitude / manual need RC: there is none, so NAV_RCL_ACT
            action = {1: 5, 2: 3, 3: 4, 5: 6, 6: 7}.get(int(core.params["NAV_RCL_ACT"][i]), 5)
        airborne = core.behaviour[i] not in (Behaviour.IDLE, Behaviour.FALL)
        if action == 3:
            core.set_mode(i, PX4_MODE["AUTO_RTL"], Behaviour.RTL if airborne else None)
        elif action == 4:
            core.set_mode(i, PX4_MODE["AUTO_LAND"], Behaviour.LAND if airborne else None)
        elif action in (6, 7):
            self.disarm(core, i)  # terminate / disarm: it falls
        else:
            core.set_mode(i, PX4_MODE["AUTO_LOITER"], Behaviour.HOLD if airborne else None)
