"""The fleet core: vectorised vehicle state, autopilot behaviours and telemetry streams (no sockets).

One `FleetCore` holds N vehicles as numpy arrays. The flavour (`sitl_mock.px4` / `sitl_mock.ardupilot`)
owns modes, commands, type_mask rules and failsafes; the core owns what every autopilot does the
same way: the behaviours below, the plant, the clock ticks and the periodic streams.

Behaviours (what the vehicle's own controller does, per vehicle):
  IDLE     on the ground; motors off or idle; does not move
  TAKEOFF  spool up, then climb with a ramped climb rate to the take-off altitude (flavour constants)
  HOLD     hold ``hold_pos`` (PX4 Hold / ArduCopter LOITER, BRAKE, GUIDED without a target)
  TRACK    follow the ground station's setpoint (PX4 OFFBOARD / ArduCopter GUIDED)
  LAND     hold horizontal position, descend at the land speed, stop at the ground (z = 0)
  RTL      fly to home (0, 0) at the current altitude, then LAND (simplified: no climb to RTL_RETURN_ALT)
  FALL     disarmed in the air: free fall to the ground
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from sitl_mock.codec import BatchEncoder, mavlink, payload_dtype
from sitl_mock.config import EARTH_RADIUS_M, MockConfig, ned_to_geodetic
from sitl_mock.dynamics import PlantState, attitude_from_acceleration, step, track_acceleration
from sitl_mock.vehicle_model import ModelState, advance_errors, init_errors, model_acceleration

if TYPE_CHECKING:
    from sitl_mock.flavour import Flavour

__all__ = ["NEVER_US", "ORIGIN_MSGS", "PHASE_GROUPS", "Behaviour", "FleetCore", "LandedState", "Stream"]

NEVER_US = -(1 << 62)
# behind --router in real time: a stream's vehicles come in this many phases (a 1 Hz type of 250
# vehicles: 25 a step on 10 steps a second, not 250 on one)
PHASE_GROUPS = 10


class Behaviour(IntEnum):
    IDLE = 0
    TAKEOFF = 1
    HOLD = 2
    TRACK = 3
    LAND = 4
    RTL = 5
    FALL = 6


# plain ints for the hot loops (an IntEnum member costs an attribute lookup and a conversion per use)
_IDLE, _TAKEOFF, _HOLD, _TRACK, _LAND, _RTL, _FALL = (int(b) for b in Behaviour)
_N_BEHAVIOURS = len(Behaviour)


class LandedState(IntEnum):  # MAV_LANDED_STATE
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Stream:
    """A periodic message: its pymavlink class, default interval and a vectorised payload builder."""

    msg_cls: type
    default_interval_s: float
    build: Callable[[FleetCore, np.ndarray, np.ndarray], None]  # (core, rows, payload records)


class FleetCore:
    """N vehicles' state; see the module docstring. Times are integer microseconds of sim time."""

    def __init__(self, cfg: MockConfig, flavour: Flavour) -> None:
        cfg.validate()
        self.cfg = cfg
        self.flavour = flavour
        n = self.n = cfg.vehicles
        self.step_us = max(1, round(1e6 / cfg.rate_hz))
        self.dt_s = self.step_us * 1e-6
        self.k = 0
        self.sysids = np.array(cfg.resolved_sysids(), dtype=np.uint8)
        self.home_offset = cfg.home_offsets()  # mission frame NED of each home
        self.home_offset[:, 2] = 0.0  # every vehicle boots on the ground at its home
        self.home_geo = ned_to_geodetic(cfg.home, self.home_offset)
        self.plant = PlantState.zeros(n)
        self.estimate_offset = np.zeros((n, 3))  # --jump: the estimator's position step, never the plant's
        self.yaw = np.zeros(n)
        self.yaw_rate = np.zeros(n)
        # the ground station's targets, NaN = not commanded: x y z vx vy vz afx afy afz yaw yaw_rate (the
        # SET_POSITION_TARGET_LOCAL_NED field order), one array so a batch of setpoints is one assignment;
        # sp_pos / sp_vel / sp_acc / yaw_sp / yaw_rate_sp are views of it
        self.setpoint = np.full((n, 11), np.nan)
        self.sp_pos, self.sp_vel, self.sp_acc = self.setpoint[:, 0:3], self.setpoint[:, 3:6], self.setpoint[:, 6:9]
        self.yaw_sp, self.yaw_rate_sp = self.setpoint[:, 9], self.setpoint[:, 10]
        self.armed = np.zeros(n, dtype=bool)
        self.custom_mode = np.full(n, flavour.boot_mode, dtype=np.uint32)
        self.behaviour = np.full(n, Behaviour.IDLE, dtype=np.int8)
        self.failsafe = np.zeros(n, dtype=bool)
        self.hold_pos = np.zeros((n, 3))
        self.takeoff_alt = np.zeros(n)
        self.takeoff_start_us = np.zeros(n, dtype=np.int64)
        self.sp_time_us = np.full(n, NEVER_US, dtype=np.int64)  # last setpoint that kept offboard alive
        self.sp_target_us = np.full(n, NEVER_US, dtype=np.int64)  # last applied vel/acc target (GUID_TIMEOUT)
        self.alive = np.ones(n, dtype=bool)
        self.boot_us = np.zeros(n, dtype=np.int64)
        self._boot_ms_k = -1  # the step whose time_boot_ms _boot_ms holds (-1: none)
        self._boot_ms = np.zeros(n, dtype=np.uint32)
        self.armed_us = np.zeros(n, dtype=np.int64)
        self.landed_us = np.zeros(n, dtype=np.int64)
        self.seq = np.zeros(n, dtype=np.uint8)
        self.rng_noise = np.random.default_rng([cfg.seed, 1])
        self.noise = np.zeros((n, 3))
        # a calibrated autopilot model (None: the ideal double integrator, bit for bit as before)
        self.model = None if cfg.vehicle_model.ideal else cfg.vehicle_model
        self.model_state = None if self.model is None else ModelState.zeros(n, self.model, self.dt_s)
        self.rng_model = np.random.default_rng([cfg.seed, 2])
        if self.model_state is not None:
            init_errors(self.model_state, self.model, self.rng_model)  # type: ignore[arg-type]
        self.outbox: list[tuple[int, Any]] = []  # (vehicle index, pymavlink message) to send now
        # extra heartbeat requested this step (mode change); every vehicle announces itself at boot,
        # so a lockstep ground station discovers the whole fleet at step 0 (in real time the stream
        # phases are staggered by vehicle index, see due_streams)
        self.heartbeat_now = np.ones(n, dtype=bool)
        self.statustext_log: list[tuple[int, int, str]] = []  # (vehicle, t_us, text) for tests / exit report
        self._text_id = 0  # STATUSTEXT id of the last chunked text
        # parameters: name -> (N,) float64 values, and MAV_PARAM_TYPE
        self.param_types: dict[str, int] = {}
        self.params: dict[str, np.ndarray] = {}
        for name, (value, ptype) in flavour.param_defaults().items():
            self.param_types[name] = ptype
            self.params[name] = np.full(n, float(value))
        for name, value in cfg.params:
            self.set_param_all(name, value)
        self.streams: dict[int, Stream] = flavour.streams(self)
        # steps between two messages of each stream, per vehicle (0: disabled); change it with set_interval
        self.interval_steps: dict[int, np.ndarray] = {}
        for msgid, st in self.streams.items():
            self.interval_steps[msgid] = np.full(n, self._steps(st.default_interval_s), dtype=np.int64)
        self._rows = np.arange(n)
        self._uniform: dict[int, int | None] = {}  # msgid -> the interval all vehicles share, None if they differ
        # staggered phases spread a fleet's per-vehicle datagrams over the steps; behind one socket
        # (--router) the frames are packed anyway, and one batch per message type costs less than a
        # few rows of every type at every step (7 encodes a step at 250 vehicles). But all 250 of a
        # 1 Hz type in one step made the ground station decode ~1,250 frames in one tick (4-17 ms at
        # swarm1000): in real time the router's vehicles come in PHASE_GROUPS phases instead
        self._staggered = not cfg.lockstep and not cfg.router
        self._groups = PHASE_GROUPS if cfg.router and not cfg.lockstep else 0
        self._grouped: dict[tuple[int, int], np.ndarray] = {}  # (interval, k % interval) -> rows due
        self.encoders = {msgid: BatchEncoder(st.msg_cls) for msgid, st in self.streams.items()}
        flavour.init(self)

    # ---- helpers -------------------------------------------------------------------------------
    @property
    def t_us(self) -> int:
        return self.k * self.step_us

    def _steps(self, interval_s: float) -> int:
        return max(1, round(interval_s * 1e6 / self.step_us))

    def set_param_all(self, name: str, value: float) -> None:
        name = self.flavour.param_alias(name)
        if name not in self.params:
            known = ", ".join(sorted(self.params))
            raise ValueError(f"unknown parameter {name!r} for {self.flavour.name}; known: {known}")
        self.params[name][:] = float(value)
        self.flavour.on_param(self, None, name)

    def set_interval(self, msgid: int, i: int, steps: int) -> None:
        """Vehicle i sends stream ``msgid`` every ``steps`` steps (0: not at all)."""
        self.interval_steps[msgid][i] = steps
        self._uniform.pop(msgid, None)

    def time_boot_ms(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows),) uint32 each vehicle's boot clock in ms, the whole fleet's worked out once a step
        (several streams and the truth log read it; reset_vehicle, the only writer of boot_us, clears it)."""
        if self._boot_ms_k != self.k:
            self._boot_ms = ((self.t_us - self.boot_us) // 1000).astype(np.uint32)
            self._boot_ms_k = self.k
        return self._boot_ms[rows]

    def statustext(self, i: int, severity: int, text: str) -> None:
        """Vehicle i says `text`. Longer than STATUSTEXT's 50 bytes, it goes out in chunks that
        share a non-zero id, chunk_seq 0, 1, ..., as PX4 and ArduPilot send them (MAVLink 2)."""
        self.statustext_log.append((i, self.t_us, text))
        raw = text.encode()
        if len(raw) <= 50:
            self.outbox.append((i, mavlink.MAVLink_statustext_message(severity, raw, 0, 0)))
            return
        self._text_id = self._text_id % 65535 + 1
        for seq, start in enumerate(range(0, len(raw) + 1, 50)):  # a 50k-byte text ends with an empty chunk
            self.outbox.append((i, mavlink.MAVLink_statustext_message(severity, raw[start:start + 50],
                                                                      self._text_id, seq)))

    def set_mode(self, i: int, custom_mode: int, behaviour: Behaviour | None) -> None:
        """Switch vehicle i's mode; ``behaviour`` None keeps the current one."""
        if self.custom_mode[i] != custom_mode:
            self.heartbeat_now[i] = self.flavour.heartbeat_on_change
        self.custom_mode[i] = custom_mode
        if behaviour is not None:
            self.set_behaviour(i, behaviour)

    def set_behaviour(self, i: int, behaviour: Behaviour) -> None:
        if behaviour in (Behaviour.HOLD, Behaviour.TRACK, Behaviour.RTL, Behaviour.LAND):
            if self.behaviour[i] != behaviour or behaviour == Behaviour.HOLD:
                self.hold_pos[i] = self.plant.p[i]
        if behaviour == Behaviour.IDLE:
            self.landed_us[i] = self.t_us
        self.behaviour[i] = behaviour

    def landed(self) -> np.ndarray:
        return self.behaviour == Behaviour.IDLE

    def landed_state(self) -> np.ndarray:
        b = self.behaviour
        out = np.full(self.n, LandedState.IN_AIR, dtype=np.uint8)
        out[b == Behaviour.IDLE] = LandedState.ON_GROUND
        out[b == Behaviour.TAKEOFF] = LandedState.TAKEOFF
        out[b == Behaviour.LAND] = LandedState.LANDING
        return out

    def mission_positions(self) -> np.ndarray:
        return self.home_offset + self.plant.p

    def reset_vehicle(self, i: int) -> None:
        """A reboot: back on the ground at home, disarmed, boot mode, streams and setpoints reset."""
        self.plant.p[i] = 0.0
        self.estimate_offset[i] = 0.0
        self.plant.v[i] = 0.0
        self.plant.a[i] = 0.0
        self.yaw[i] = 0.0
        self.armed[i] = False
        self.failsafe[i] = False
        self.custom_mode[i] = self.flavour.boot_mode
        self.behaviour[i] = Behaviour.IDLE
        self.sp_pos[i] = self.sp_vel[i] = self.sp_acc[i] = np.nan
        self.sp_time_us[i] = self.sp_target_us[i] = NEVER_US
        self.boot_us[i] = self.t_us
        self._boot_ms_k = -1
        if self.model_state is not None:
            ms = self.model_state
            for x in (ms.integral, ms.v_ref, ms.a_shaped, ms.a_ach):
                x[i] = 0.0
            ms.delay_line[:, i] = 0.0
        self.heartbeat_now[i] = True
        for msgid, st in self.streams.items():
            self.set_interval(msgid, i, self._steps(st.default_interval_s))
        self.flavour.on_boot(self, i)

    # ---- one physics step ------------------------------------------------------------------------
    def advance(self) -> None:
        """Integrate from t_k to t_{k+1}, then run the autopilots' checks at t_{k+1}."""
        b = self.behaviour
        count = np.bincount(b, minlength=_N_BEHAVIOURS).tolist()  # vehicles per behaviour: skip empty branches
        pos_sp, vel_sp, acc_sp, masks = self._targets(b, count)
        to, rtl, spooling = masks
        fall = (b == _FALL) if count[_FALL] else None
        grounded = ((b == _IDLE) | ~self.alive) if count[_IDLE] else ~self.alive
        if spooling is not None:
            grounded |= spooling
        if self.model_state is None:
            a_cmd = track_acceleration(self.plant, pos_sp, vel_sp, acc_sp, self.cfg.dynamics)
        else:
            a_cmd = self._model_acceleration(pos_sp, vel_sp, acc_sp, grounded)
        self.plant = step(self.plant, a_cmd, grounded, self.dt_s, self.cfg.dynamics, free_fall=fall)
        self._turn(grounded)
        self.k += 1
        self._arrived(b, count, to, rtl)

    def _targets(self, b: np.ndarray, count: list[int]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[Any, Any, Any]]:
        """Each vehicle's position, velocity and acceleration targets (NaN: none) for its behaviour,
        and the take-off, RTL and spooling-up masks (None where no vehicle has that behaviour)."""
        fl, n, t_us = self.flavour, self.n, self.t_us
        p = self.plant.p
        if count[_TRACK] == n:  # the usual control phase: every vehicle follows its setpoint
            sp = self.setpoint[:, :9].copy()
            pos_sp, vel_sp, acc_sp = sp[:, 0:3], sp[:, 3:6], sp[:, 6:9]
            # per axis: no position, velocity or acceleration (logical_and.reduce: .all's values, without its dispatch)
            none = np.logical_and.reduce(np.isnan(sp).reshape(n, 3, 3), axis=1)
        else:
            pos_sp = np.full((n, 3), np.nan)
            vel_sp = np.full((n, 3), np.nan)
            acc_sp = np.full((n, 3), np.nan)
            none = None
            if count[_TRACK]:
                track = b == _TRACK
                pos_sp[track] = self.sp_pos[track]
                vel_sp[track] = self.sp_vel[track]
                acc_sp[track] = self.sp_acc[track]
                none = track[:, None] & np.isnan(self.sp_pos) & np.isnan(self.sp_vel) & np.isnan(self.sp_acc)
        if none is not None and np.count_nonzero(none):
            pos_sp[none] = self.hold_pos[none]  # an axis with no target holds (PX4 per-axis masks)
        if count[_HOLD]:
            hold = b == _HOLD
            pos_sp[hold] = self.hold_pos[hold]
        # take-off: spool-up, then a climb rate ramped over ramp_s up to climb_mps, slowing near the target
        to = spooling = rtl = None
        if count[_TAKEOFF]:
            to = b == _TAKEOFF
            since_s = (t_us - self.takeoff_start_us) * 1e-6 - fl.takeoff_spool_s
            spooling = to & (since_s < 0)
            climbing = to & ~spooling
            ramp = np.clip(since_s / max(fl.takeoff_ramp_s, 1e-6), 0.0, 1.0) * fl.takeoff_climb_mps
            alt = -p[:, 2]
            vz_up = np.minimum(ramp, np.maximum(0.0, self.cfg.dynamics.kp_pos * (self.takeoff_alt - alt)))
            pos_sp[climbing, :2] = self.hold_pos[climbing, :2]
            vel_sp[climbing, 2] = -vz_up[climbing]
        if count[_LAND]:
            land = b == _LAND
            pos_sp[land, :2] = self.hold_pos[land, :2]
            vel_sp[land, 2] = fl.land_speed_mps
        if count[_RTL]:
            rtl = b == _RTL
            d = -p[rtl, :2]
            dist = np.hypot(d[:, 0], d[:, 1])
            speed = np.minimum(fl.rtl_speed_mps, self.cfg.dynamics.kp_pos * dist)
            vel_sp[rtl, :2] = d * (speed / np.maximum(dist, 1e-9))[:, None]
            pos_sp[rtl, 2] = self.hold_pos[rtl, 2]
        return pos_sp, vel_sp, acc_sp, (to, rtl, spooling)

    def _turn(self, grounded: np.ndarray) -> None:
        """Yaw: towards the yaw target at up to 90°/s, or at the commanded rate. No yaw commanded (the
        swarm's masks ignore yaw): rate 0 (yaw_sp, yaw_rate_sp: setpoint columns 9, 10)."""
        n = self.n
        if np.count_nonzero(np.isnan(self.setpoint[:, 9:11])) == 2 * n:
            self.yaw_rate = np.zeros(n)
            if np.count_nonzero(self.yaw):
                self.yaw = np.angle(np.exp(1j * (self.yaw + self.yaw_rate * self.dt_s)))
            else:
                self.yaw = np.zeros(n)  # what the wrap of 0 + 0 gives
            return
        no_yaw_sp, no_rate_sp = np.isnan(self.yaw_sp), np.isnan(self.yaw_rate_sp)
        yaw_sp = np.where(no_yaw_sp, 0.0, self.yaw_sp)  # (NaN or finite: Inf targets are refused)
        dyaw = np.where(no_yaw_sp, 0.0, np.angle(np.exp(1j * (yaw_sp - self.yaw))))
        rate = np.clip(dyaw / self.dt_s, -np.pi / 2, np.pi / 2)
        rate = np.where(no_rate_sp | ~no_yaw_sp, rate, np.where(no_rate_sp, 0.0, self.yaw_rate_sp))
        rate[grounded] = 0.0
        self.yaw_rate = rate
        self.yaw = np.angle(np.exp(1j * (self.yaw + rate * self.dt_s)))

    def _arrived(self, b: np.ndarray, count: list[int], to: Any, rtl: Any) -> None:
        """Events at t_{k+1} (landed, home reached, take-off done: behaviours the step's start
        decided, in `count`, `to`, `rtl`), the position noise of the next reports, the autopilots' checks."""
        fl, n = self.flavour, self.n
        self.announce_origin()
        p = self.plant.p
        if count[_LAND] or count[_FALL]:
            touched = ((b == _LAND) | (b == _FALL)) & (p[:, 2] >= 0.0)
            for i in np.nonzero(touched)[0]:
                self.set_behaviour(int(i), Behaviour.IDLE)
                fl.on_landed(self, int(i))
        if count[_RTL]:
            home_reached = rtl & (np.hypot(p[:, 0], p[:, 1]) < 0.3)
            for i in np.nonzero(home_reached)[0]:
                self.set_behaviour(int(i), Behaviour.LAND)
        if count[_TAKEOFF]:
            done = to & (-p[:, 2] >= self.takeoff_alt - fl.takeoff_accept_m)
            for i in np.nonzero(done)[0]:
                fl.on_takeoff_complete(self, int(i))
        if self.cfg.position_noise_m > 0:
            self.noise = self.rng_noise.normal(0.0, self.cfg.position_noise_m, (n, 3))
        if self.model_state is not None:  # the reported position's own error (the truth stays plant.p)
            advance_errors(self.model_state, self.model, self.dt_s, self.rng_model)  # type: ignore[arg-type]
            white = self.noise if self.cfg.position_noise_m > 0 else 0.0
            self.noise = white + self.model_state.e_p
        fl.step_checks(self)

    def _model_acceleration(self, pos_sp: np.ndarray, vel_sp: np.ndarray, acc_sp: np.ndarray,
                            grounded: np.ndarray) -> np.ndarray:
        """The model's horizontal response (what the flights identified); the vertical axis keeps the
        ideal loop, so take-off, altitude hold and landing behave as with the ideal model."""
        dyn = self.cfg.dynamics
        a = track_acceleration(self.plant, pos_sp, vel_sp, acc_sp, dyn)
        a_xy = model_acceleration(self.model_state, self.model, self.plant.p, self.plant.v,  # type: ignore[arg-type]
                                  pos_sp, vel_sp, acc_sp, self.dt_s, dyn.max_speed_mps, dyn.max_climb_mps,
                                  dyn.max_descent_mps, grounded)
        a[:, :2] = a_xy[:, :2]
        return a

    # ---- telemetry -----------------------------------------------------------------------------
    def due_streams(self, rows_alive: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """[(msgid, vehicle rows)] due at the current step, in a fixed order, rows ascending.

        A stream of interval I steps is due at steps k with (k + i) % I == 0 for vehicle index i in
        real time: the phases are staggered by index, which spreads a large fleet's work evenly over
        the steps. In lockstep they are aligned (k % I == 0 for every vehicle): there is no wall-clock
        budget to spread, and each due message type is built and encoded once for the whole fleet (at
        N = 6 staggered phases meant ~3 message types with one row each every step). Behind one socket
        (--router) in real time, vehicle i's phase is its group's, (i mod G) * I // G for
        G = PHASE_GROUPS: a type is encoded once per group (not 7 encodes a step at 250), and the
        ground station gets a 1 Hz type's frames a group at a time, not the whole fleet's in one tick.
        """
        out = []
        k = self.k
        all_alive = None
        alive_rows = None  # np.nonzero(rows_alive)[0], worked out once (the aligned streams share it)
        none = self._rows[:0]
        uniform = self._uniform
        for msgid, interval in self.interval_steps.items():
            if msgid in uniform:
                iv = uniform[msgid]
            else:
                iv = uniform[msgid] = int(interval[0]) if (interval == interval[0]).all() else None
            if iv is None:  # vehicles differ (SET_MESSAGE_INTERVAL per vehicle): the general rule
                phase = (k + self._rows) if self._staggered else (k + self._offsets(interval))
                due = rows_alive & (interval > 0) & ((phase % np.maximum(interval, 1)) == 0)
                rows = np.nonzero(due)[0]
            elif iv <= 0:
                rows = none
            elif self._staggered or (self._groups and iv > 1):
                rows = self._rows[(-k) % iv::iv] if self._staggered else self._grouped_rows(iv, k)
                if len(rows):
                    if all_alive is None:
                        all_alive = np.count_nonzero(rows_alive) == len(rows_alive)
                    if not all_alive:
                        rows = rows[rows_alive[rows]]
            elif k % iv == 0:
                if alive_rows is None:
                    alive_rows = np.nonzero(rows_alive)[0]
                rows = alive_rows
            else:
                rows = none
            if msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT and np.count_nonzero(self.heartbeat_now):
                due = rows_alive & self.heartbeat_now
                due[rows] = True
                rows = np.nonzero(due)[0]
            if len(rows) and msgid in ORIGIN_MSGS:
                rows = rows[self.origin_known(rows)]
            if len(rows):
                out.append((msgid, rows))
        self.heartbeat_now[:] = False
        return out

    def _offsets(self, interval: np.ndarray | int) -> np.ndarray:
        """(n,) each vehicle's phase offset for streams of these intervals: 0 (aligned), or behind a
        router in real time its group's share of the interval, (i mod G) * interval // G."""
        if not self._groups:
            return np.zeros(self.n, dtype=np.int64)
        return ((self._rows % self._groups) * interval) // self._groups

    def _grouped_rows(self, iv: int, k: int) -> np.ndarray:
        """Rows (ascending) of a stream every vehicle sends every iv steps, due at step k, grouped."""
        key = (iv, k % iv)
        rows = self._grouped.get(key)
        if rows is None:
            rows = self._grouped[key] = np.nonzero((k + self._offsets(iv)) % iv == 0)[0]
        return rows

    def origin_known(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows),) bool: the vehicle's EKF has its origin (cfg.origin_s after boot)."""
        return (self.t_us - self.boot_us[rows]) >= getattr(self.cfg, "origin_s", 0.0) * 1e6

    def announce_origin(self) -> None:
        """'EKF3 IMU0 origin set' at the step the origin becomes known (ArduPilot's text)."""
        wait_us = getattr(self.cfg, "origin_s", 0.0) * 1e6
        if wait_us <= 0:
            return
        since = self.t_us - self.boot_us
        for i in np.nonzero(self.alive & (since >= wait_us) & (since - self.step_us < wait_us))[0]:
            self.statustext(int(i), mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")

    def build_payloads(self, msgid: int, rows: np.ndarray) -> np.ndarray:
        rec = self.encoders[msgid].empty(len(rows))
        self.streams[msgid].build(self, rows, rec)
        return rec


# the EKF origin's messages, withheld until it is known (cfg.origin_s)
ORIGIN_MSGS = frozenset({mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN})


# ---- stream builders (shared by both flavours) --------------------------------------------------

def build_local_position_ned(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    if len(rows) == core.n:  # every vehicle (rows are ascending): the same values without three gathers
        p = core.plant.p + core.noise + core.estimate_offset
    else:
        p = core.plant.p[rows] + core.noise[rows] + core.estimate_offset[rows]
    rec["time_boot_ms"] = core.time_boot_ms(rows)
    xyz_v = _lpn_floats(rec)  # x y z vx vy vz as one (m, 6) float32 view: two casts, not six field writes
    xyz_v[:, 0:3] = p
    if core.cfg.no_velocity:
        xyz_v[:, 3:6] = np.nan
    else:  # the autopilot's own velocity estimate (with a vehicle model, truth + its error)
        v = core.plant.v[rows] if core.model_state is None else core.plant.v[rows] + core.model_state.e_v[rows]
        xyz_v[:, 3:6] = v


_LPN_DTYPE = payload_dtype(mavlink.MAVLink_local_position_ned_message)
assert [_LPN_DTYPE.fields[f][1] for f in ("x", "y", "z", "vx", "vy", "vz")] == [4, 8, 12, 16, 20, 24]  # type: ignore[index]
assert _LPN_DTYPE.itemsize == 28 and all(_LPN_DTYPE.fields[f][0] == np.dtype("<f4")  # type: ignore[index]
                                         for f in ("x", "y", "z", "vx", "vy", "vz"))


def _lpn_floats(rec: np.ndarray) -> np.ndarray:
    """(m, 6) float32 view of LOCAL_POSITION_NED payload records' x .. vz (contiguous after time_boot_ms)."""
    return rec.view(np.uint8).reshape(len(rec), 28)[:, 4:].view("<f4")


def _lat_lon_alt(core: FleetCore, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    home = core.home_geo[rows]
    p = core.plant.p[rows]
    lat = home[:, 0] + np.degrees(p[:, 0] / EARTH_RADIUS_M)
    lon = home[:, 1] + np.degrees(p[:, 1] / (EARTH_RADIUS_M * np.cos(np.radians(home[:, 0]))))
    return lat, lon, home[:, 2] - p[:, 2]


def build_global_position_int(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    lat, lon, alt = _lat_lon_alt(core, rows)
    v = core.plant.v[rows]
    rec["time_boot_ms"] = core.time_boot_ms(rows)
    rec["lat"] = np.round(lat * 1e7).astype(np.int32)
    rec["lon"] = np.round(lon * 1e7).astype(np.int32)
    rec["alt"] = np.round(alt * 1000).astype(np.int32)
    rec["relative_alt"] = np.round(-core.plant.p[rows, 2] * 1000).astype(np.int32)
    rec["vx"] = np.clip(np.round(v[:, 0] * 100), -32767, 32767).astype(np.int16)
    rec["vy"] = np.clip(np.round(v[:, 1] * 100), -32767, 32767).astype(np.int16)
    rec["vz"] = np.clip(np.round(v[:, 2] * 100), -32767, 32767).astype(np.int16)
    rec["hdg"] = (np.round(np.degrees(core.yaw[rows]) * 100) % 36000).astype(np.uint16)


def build_attitude(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    roll, pitch = attitude_from_acceleration(core.plant.a[rows], core.yaw[rows])
    rec["time_boot_ms"] = core.time_boot_ms(rows)
    rec["roll"], rec["pitch"], rec["yaw"] = roll, pitch, core.yaw[rows]
    rec["yawspeed"] = core.yaw_rate[rows]


def build_sys_status(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    # gyro | accel | mag | abs pressure | GPS | angular rate | attitude | z/alt | xy position | motors
    sensors = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x400 | 0x800 | 0x1000 | 0x2000 | 0x8000
    rec["onboard_control_sensors_present"] = sensors
    rec["onboard_control_sensors_enabled"] = sensors
    rec["onboard_control_sensors_health"] = sensors
    rec["load"] = 150
    rec["voltage_battery"] = 12150
    rec["current_battery"] = np.where(core.armed[rows], 1000, 0)
    rec["battery_remaining"] = 100


def build_extended_sys_state(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    rec["vtol_state"] = 0  # MAV_VTOL_STATE_UNDEFINED: not a VTOL
    rec["landed_state"] = core.landed_state()[rows]


def build_home_position(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    home = core.home_geo[rows]
    rec["latitude"] = np.round(home[:, 0] * 1e7).astype(np.int32)
    rec["longitude"] = np.round(home[:, 1] * 1e7).astype(np.int32)
    rec["altitude"] = np.round(home[:, 2] * 1000).astype(np.int32)
    rec["q"] = (1.0, 0.0, 0.0, 0.0)
    rec["time_usec"] = core.t_us


def build_gps_global_origin(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    home = core.home_geo[rows]  # EKF origin = home: LOCAL_POSITION_NED is relative to it
    rec["latitude"] = np.round(home[:, 0] * 1e7).astype(np.int32)
    rec["longitude"] = np.round(home[:, 1] * 1e7).astype(np.int32)
    rec["altitude"] = np.round(home[:, 2] * 1000).astype(np.int32)
    rec["time_usec"] = core.t_us


def build_system_time(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    epoch = core.epoch_unix_us if hasattr(core, "epoch_unix_us") else 0
    rec["time_unix_usec"] = epoch + core.t_us
    rec["time_boot_ms"] = core.time_boot_ms(rows)


def build_heartbeat(core: FleetCore, rows: np.ndarray, rec: np.ndarray) -> None:
    fl = core.flavour
    rec["type"] = mavlink.MAV_TYPE_QUADROTOR
    rec["autopilot"] = fl.autopilot_id
    rec["custom_mode"] = core.custom_mode[rows]
    rec["base_mode"] = fl.base_mode(core.custom_mode[rows], core.armed[rows])
    rec["system_status"] = fl.system_status(core, rows)
    rec["mavlink_version"] = 3


def common_streams(rate_interval_s: float) -> dict[int, Stream]:
    m = mavlink
    return {
        m.MAVLINK_MSG_ID_HEARTBEAT: Stream(m.MAVLink_heartbeat_message, 1.0, build_heartbeat),
        m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: Stream(m.MAVLink_local_position_ned_message, rate_interval_s,
                                                    build_local_position_ned),
        m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: Stream(m.MAVLink_global_position_int_message, 0.1,
                                                     build_global_position_int),
        m.MAVLINK_MSG_ID_ATTITUDE: Stream(m.MAVLink_attitude_message, 0.1, build_attitude),
        m.MAVLINK_MSG_ID_SYS_STATUS: Stream(m.MAVLink_sys_status_message, 1.0, build_sys_status),
        m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: Stream(m.MAVLink_extended_sys_state_message, 1.0,
                                                    build_extended_sys_state),
        m.MAVLINK_MSG_ID_SYSTEM_TIME: Stream(m.MAVLink_system_time_message, 1.0, build_system_time),
        m.MAVLINK_MSG_ID_HOME_POSITION: Stream(m.MAVLink_home_position_message, 5.0, build_home_position),
        m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: Stream(m.MAVLink_gps_global_origin_message, 5.0,
                                                   build_gps_global_origin),
    }
