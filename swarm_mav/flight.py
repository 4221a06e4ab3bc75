"""The coordinator's pure core: one control tick from position samples to saturated setpoints.

`run` feeds it live telemetry, `simulate` a plant's, `replay` recorded telemetry; all get the same
numbers because nothing here reads a clock, a socket or a file. Each driver folds its samples into
a `SampleFolder` and calls `FlightCore.step(folder)`, which returns one `Tick`. One tick::

    samples (newest LOCAL_POSITION_NED per vehicle, mission frame, vehicle timestamps)
      -> observer (Kalman bank or sampled Luenberger, all three axes, per-vehicle dt)
      -> controller (19) / (28) on the formation axes, one vectorised call
      -> altitude hold on z when the mission is planar
      -> saturation to the mission limits (never NaN or Inf)

Only positions enter: telemetry velocity fields never reach this module.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from swarm_mav.control.antiwindup import Limits, engage
from swarm_mav.control.certificate import certify
from swarm_mav.control.controller import (
    ControlLaw,
    ControllerState,
    Outputs,
    OutputTerms,
    advance,
    control_outputs,
    output_terms,
    outputs_from,
)
from swarm_mav.control.disturbance import disturbance_init, disturbance_step
from swarm_mav.control.filter_stage import FilterState, SafetyOutput, safety_step
from swarm_mav.control.jumps import innovations, jumped, predicted, reset_positions
from swarm_mav.control.norms import row_norms
from swarm_mav.control.observers import (
    KalmanState,
    kalman_init,
    kalman_step,
    luenberger_correct,
    luenberger_discrete_gains,
    luenberger_predict,
    luenberger_step,
)
from swarm_mav.control.safety_filter import FilterResult
from swarm_mav.link.events import SetpointBatch
from swarm_mav.link.masks import MAV_FRAME_LOCAL_NED, type_mask_for
from swarm_mav.safety import saturate_norm
from swarm_mav.scenario import Scenario

__all__ = ["Samples", "SampleFolder", "mission_clock_origin", "setpoint_batch", "Command", "FilterStats", "Tick",
           "FlightCore", "ALTITUDE_KP", "ALTITUDE_KD", "REBOOT_JUMP_MS", "is_reboot"]

# Altitude hold for planar missions: a_z = -kp (z - z_ref) - kd v_z, poles at -1 and -2 s^-1.
ALTITUDE_KP = 2.0
ALTITUDE_KD = 3.0
# A vehicle whose boot clock jumps back by more than this rebooted; a smaller step back is a late
# (reordered or duplicated) packet, which is ignored.
REBOOT_JUMP_MS = 2000


def is_reboot(time_boot_ms: ArrayLike, last_ms: ArrayLike) -> np.ndarray:
    """(M,) bool: samples whose boot clock went back by more than REBOOT_JUMP_MS from the last one
    seen: the vehicle rebooted. The one reboot rule of the station, the folder and the recorder."""
    return np.asarray(time_boot_ms, dtype=np.int64) < np.asarray(last_ms, dtype=np.int64) - REBOOT_JUMP_MS


@dataclass(frozen=True, eq=False)
class Samples:
    """One tick's input. mask : (N,) bool, vehicles with a new sample since the last tick;
    t_s : (N,) each sample's time (s, the vehicle's own clock, mission-aligned); p : (N, 3)
    each vehicle's newest mission-frame NED position (new where mask is True, else the previous)."""

    mask: np.ndarray
    t_s: np.ndarray
    p: np.ndarray


def mission_clock_origin(start_ms: np.ndarray, common_minus_boot_ms: np.ndarray) -> np.ndarray:
    """(N,) time_boot_ms of each vehicle at one common instant: the newest of their samples.

    start_ms : (N,) each vehicle's newest time_boot_ms; common_minus_boot_ms : (N,) the offset from
    its boot clock to a clock all vehicles share (UTC from SYSTEM_TIME, or the ground station's
    receive clock when a vehicle does not know UTC)."""
    offset = np.asarray(common_minus_boot_ms, dtype=np.int64)
    now = int((np.asarray(start_ms, dtype=np.int64) + offset).max())
    return now - offset


class SampleFolder:
    """Position samples, in arrival order, folded into each tick's `Samples`. Pure: no clocks.

    boot0_ms : (N,) each vehicle's time_boot_ms at mission time 0 (one common instant across the
    fleet); start_ms : (N,) time_boot_ms of each vehicle's newest sample then, p0 : (N, 3) its
    mission-frame position. Mission time of a sample is (time_boot_ms - boot0_ms) / 1000.
    """

    def __init__(self, boot0_ms: np.ndarray, start_ms: np.ndarray, p0: np.ndarray) -> None:
        self.boot0_ms = np.asarray(boot0_ms, dtype=np.int64).copy()
        self.last_ms = np.asarray(start_ms, dtype=np.int64).copy()
        self.p = np.asarray(p0, dtype=float).copy()
        self.t_s = (self.last_ms - self.boot0_ms) / 1000.0
        self.fresh = np.ones(len(self.boot0_ms), dtype=bool)  # the starting samples are the first
        self.rebooted = np.zeros(len(self.boot0_ms), dtype=bool)
        self._every = list(range(len(self.boot0_ms)))  # the vehicle indices in order, as a list to compare

    def fold(self, index: np.ndarray, time_boot_ms: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Take rows (vehicle index (M,), time_boot_ms (M,), mission-frame p (M, 3)), in arrival
        order. Returns (N,) bool: vehicles found to have rebooted by these rows."""
        newly = np.zeros(len(self.boot0_ms), dtype=bool)
        if len(index) == 0:
            return newly
        index = np.asarray(index, dtype=np.int64)
        tb = np.asarray(time_boot_ms, dtype=np.int64)
        p = np.asarray(p, dtype=float)
        finite = np.isfinite(p)
        if np.count_nonzero(finite) < finite.size:  # a corrupt sample is no sample
            finite = finite.all(axis=1)
            index, tb, p = index[finite], tb[finite], p[finite]
        ids = index.tolist()
        # every vehicle once, in order (a lockstep step): the same rows as views, not gathers and scatters
        at: np.ndarray | slice = slice(None) if ids == self._every else index
        back = is_reboot(tb, self.last_ms[at])
        if np.count_nonzero(back):  # (counts cost a fraction of .any() / .all() at a few rows)
            hit = np.unique(index[back])
            newly[hit] = ~self.rebooted[hit]
            self.rebooted[hit] = True
        if len(set(ids)) < len(ids):  # a vehicle twice: its newest sample (ties: the later arrival)
            order = np.lexsort((np.arange(len(index)), tb, index))
            ordered = index[order]
            rows = order[np.append(ordered[1:] != ordered[:-1], True)]  # (np.r_ costs several times more)
            index, tb, p = index[rows], tb[rows], p[rows]
            at = index
        newer = (tb > self.last_ms[at]) & ~self.rebooted[at]
        if np.count_nonzero(newer) < len(newer):
            index, tb, p = index[newer], tb[newer], p[newer]
            at = index
        self.last_ms[at] = tb
        self.t_s[at] = (tb - self.boot0_ms[at]) / 1000.0
        self.p[at] = p
        self.fresh[at] = True
        return newly

    def take(self) -> Samples:
        """This tick's samples; the fresh marks are then cleared."""
        out = Samples(self.fresh.copy(), self.t_s.copy(), self.p.copy())
        self.fresh[:] = False
        return out


@dataclass(frozen=True, eq=False)
class Command:
    """One tick's output, all in the mission frame (NED). Shapes (N, n) for controller quantities,
    (N, 3) for estimates and setpoints; rows of inactive vehicles are zero.

    acceleration : what acceleration mode sends (u, saturated); velocity : what velocity mode sends
    (theta, saturated) with acceleration as its feed-forward (theta_dot, saturated).
    """

    t_s: float
    active: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    phi: np.ndarray
    vd_hat: np.ndarray
    p_hat: np.ndarray
    v_hat: np.ndarray
    acceleration: np.ndarray
    velocity: np.ndarray
    saturated: np.ndarray
    safety: SafetyOutput | None = None  # the filter's report, None with safety.filter: off


@dataclass(frozen=True)
class FilterStats:
    """The safety filter over a flight: vehicle-ticks flown and filtered, brakes, the smallest
    separation it measured (from the samples it filtered)."""

    vehicle_ticks: int = 0
    active: int = 0
    braked: int = 0
    min_separation_m: float = float("inf")

    def add(self, r: FilterResult, flying: int) -> FilterStats:
        return FilterStats(self.vehicle_ticks + flying, self.active + int(r.active.sum()),
                           self.braked + int(r.braked.sum()), min(self.min_separation_m, r.min_separation_m))

    def metrics(self) -> dict[str, float | int | None]:
        """metrics.json keys: safety_filter_active_fraction (of vehicle-ticks), brakes, and the
        smallest separation at a tick (None if never measured)."""
        frac = self.active / self.vehicle_ticks if self.vehicle_ticks else 0.0
        sep = self.min_separation_m if np.isfinite(self.min_separation_m) else None
        return {"safety_filter_active_fraction": frac, "safety_filter_brakes": self.braked,
                "min_separation_tick_m": sep}


@dataclass(frozen=True, eq=False)
class Tick:
    """One control tick, as every driver, the recorder and replay see it: its number k, its
    mission time t_s, the core's input (samples) and output (command), and the wire setpoints
    built from the command (the vehicles still in the formation)."""

    k: int
    t_s: float
    samples: Samples
    command: Command
    setpoints: SetpointBatch


@dataclass(frozen=True, eq=False)
class _Ahead:
    """The next tick's work that does not depend on its samples, done while the vehicles step
    (`FlightCore.prepare`). Valid only for the samples it assumed (every vehicle, at sample_t_s)
    and the objects it started from (basis, by identity; the core never changes them in place)."""

    t_s: float
    sample_t_s: np.ndarray
    basis: tuple[object, ...]
    dt: np.ndarray  # sample_t_s - estimate.t_s
    jump_base: np.ndarray  # jumps.predicted(...): what `innovations` measures the samples against
    state: ControllerState  # advance_to(t_s)'s state
    terms: OutputTerms  # control_outputs' terms at t_s
    luenberger: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None  # p_pred, v_pred, g1, g2


class FlightCore:
    """The deterministic heart of `run`, `simulate` and `replay`.

    scenario : the mission's core objects; mode : 'acceleration' | 'velocity';
    z_ref_m : (N,) or scalar, mission-frame NED altitude to hold when the mission is planar;
    sysids, type_mask : (N,) what the setpoints of `step` are addressed with (default: the
    mission's sysids and its autopilot's type_mask for the setpoint mode).
    """

    def __init__(self, scenario: Scenario, *, z_ref_m: float | np.ndarray, sysids: np.ndarray | None = None,
                 type_mask: np.ndarray | None = None) -> None:
        m = scenario.mission
        self.scenario = scenario
        self.mode = m.setpoint.mode
        self.max_accel = m.setpoint.max_accel_mps2
        self.max_speed = m.setpoint.max_speed_mps
        self.N, self.n = scenario.n_vehicles, scenario.dimension
        self.z_ref = np.broadcast_to(np.asarray(z_ref_m, dtype=float), (self.N,)).copy()
        self.observer = scenario.observer if scenario.observer != "none" else "kalman"
        self.law: ControlLaw = scenario.law
        self.keep = np.arange(self.N)  # vehicles in the formation (indices into the full fleet)
        self._all_rows = np.arange(self.N)
        self.state: ControllerState = scenario.initial_controller_state()
        self.estimate: KalmanState | None = None  # p, v (N, 3) at each vehicle's last sample
        self.u_applied = np.zeros((self.N, 3))  # the acceleration held since each last sample
        # the disturbance state (control/disturbance.py): d's input gain b per vehicle and axis,
        # 1 in acceleration mode, the velocity loop's gain (gamma; ALTITUDE_KD on a held altitude) in velocity mode
        self.disturbance = m.observer.disturbance
        self.b_d = np.ones((self.N, 3))
        if self.mode == "velocity":
            self.b_d[:, : self.n] = scenario.law.gamma[:, None]
            self.b_d[:, self.n:] = ALTITUDE_KD
        self.t_prev: float | None = None
        self._outputs: Outputs | None = None
        self._gains: dict[tuple[bytes, bytes], tuple[np.ndarray, np.ndarray]] = {}
        # anti-windup (swarm_mav.control.antiwindup): the law without the governor, and until when
        # the governed shape trajectory replaces delta(t); it engages only when a command saturates
        self.anti_windup = m.setpoint.anti_windup == "governor"
        self.base_law: ControlLaw = scenario.law
        self.governed_until: float | None = None
        self.governor_jerk = scenario.autopilot_jerk_mps3
        self.filter_params = scenario.filter_params()  # None: safety.filter off
        self.filter_state = FilterState.start(self.N)
        self.filter_stats = FilterStats()
        self.filter_log: list[tuple[float, np.ndarray]] = []  # (t_s, positions of the vehicles it changed)
        self.sysids = np.asarray(m.vehicles.keys if sysids is None else sysids, dtype=np.int64)  # (network, sysid) keys
        self.type_mask = (np.full(self.N, type_mask_for(m.vehicles.autopilot, self.mode), dtype=np.int64)
                          if type_mask is None else np.asarray(type_mask, dtype=np.int64))
        self.ticks = 0  # the number of the next tick
        # position jumps (control/jumps.py): each vehicle's last innovation, and where the observer was reset
        self.innovation = np.full(self.N, np.inf)
        self.jump_log: list[tuple[float, int, float]] = []  # (t_s, vehicle index, step m)
        self._ahead: _Ahead | None = None  # the next tick's sample-free work (prepare)

    # ------------------------------------------------------------------ vehicles lost

    def drop(self, lost: np.ndarray) -> None:
        """Take the vehicles in the (N,) bool `lost` out of the formation.

        Raises GraphError / StabilityError when the rest no longer meet the certificate: the
        caller then holds every vehicle.
        """
        lost_now = np.flatnonzero(lost[self.keep])
        if lost_now.size == 0:
            return
        law = self.law.without(lost_now)
        base_law = self.base_law.without(lost_now)
        observing = self.scenario.observer != "none"
        keep_local = np.setdiff1d(np.arange(len(self.keep)), lost_now)
        xi1, xi2 = self.scenario.xi1[self.keep][keep_local], self.scenario.xi2[self.keep][keep_local]
        certify(law.graph, law.k, law.gamma, law.c, xi1=xi1 if observing else None,
                xi2=xi2 if observing else None, pins=law.pins, mu=law.mu).raise_for_problems()
        self.law, self.base_law = law, base_law
        self.state = self.state.select(keep_local)
        self.keep = self.keep[keep_local]
        self._outputs = None

    # ------------------------------------------------------------------ the tick

    def _init_estimate(self, samples: Samples) -> KalmanState:
        o = self.scenario.mission.observer
        p0 = np.where(samples.mask[:, None], samples.p, 0.0)
        if o.initial == "zero" and self.scenario.observer != "none":
            p0 = p0.copy()
            p0[:, : self.n] = 0.0  # the paper: p_hat(0) = v_hat(0) = 0 on the formation axes
        init = disturbance_init if self.disturbance else kalman_init
        return init(p0, np.zeros((self.N, 3)), o.initial_position_std_m, o.initial_velocity_std_mps, samples.t_s)

    def _u_predicted(self, est: KalmanState) -> np.ndarray:
        """The acceleration the observer predicts with: the held u, plus b d̂ with the disturbance state."""
        return self.u_applied if est.d is None else self.u_applied + self.b_d * est.d

    def _reset_jumps(self, est: KalmanState, samples: Samples, ahead: _Ahead | None) -> KalmanState:
        """Move the observer of a vehicle whose position jumped to the new position, keeping its
        velocity, so the jump never becomes a velocity (docs/autopilots.md, real flight logs)."""
        dt = samples.t_s - est.t_s if ahead is None else ahead.dt
        mask = samples.mask
        u = self._u_predicted(est)
        if ahead is None:
            innov = innovations(est.p, est.v, samples.p, np.where(mask, dt, 0.0), u)
        else:  # (every vehicle sampled: where(mask, dt, 0) is dt) innovations' own arithmetic
            innov = row_norms(samples.p - ahead.jump_base)
        rows = jumped(est.p, est.v, samples.p, dt, u, mask, self.innovation, innovation=innov)
        if not np.count_nonzero(rows):  # (the usual tick: the same values as the general np.where below)
            self.innovation = innov if ahead is not None else np.where(mask, innov, self.innovation)  # (ahead: all)
            return est
        self.innovation = np.where(mask & ~rows, innov, np.where(rows, 0.0, self.innovation))
        t_s = float(samples.t_s[rows].max())
        self.jump_log += [(t_s, int(i), float(innov[i])) for i in np.flatnonzero(rows)]
        r_var = self.scenario.mission.observer.position_noise_std_m ** 2
        p, P = reset_positions(est.p, est.P, samples.p, rows, r_var, est.v, dt, u)
        return KalmanState(p, est.v, est.P if P is None else P, est.t_s, est.d)

    def _observe(self, samples: Samples, ahead: _Ahead | None = None) -> KalmanState:
        est = self.estimate
        if est is None:
            return self._init_estimate(samples)
        reset = self._reset_jumps(est, samples, ahead)
        if reset is not est:  # a vehicle's observer was moved: the prediction made ahead is not its
            ahead = None
        est = reset
        mask = samples.mask
        if self.observer == "kalman":
            o = self.scenario.mission.observer
            if self.disturbance:
                return disturbance_step(est, samples.p, samples.t_s, mask, self.u_applied, self.b_d,
                                        o.accel_noise_std_mps2**2, o.position_noise_std_m**2,
                                        o.disturbance_walk_std**2)
            return kalman_step(est, samples.p, samples.t_s, mask, self.u_applied,
                               o.accel_noise_std_mps2**2, o.position_noise_std_m**2)
        sampled = np.count_nonzero(mask)
        if sampled == 0:
            return est
        if ahead is not None and ahead.luenberger is not None:  # (sampled == N) predicted while the vehicles stepped
            p_new, v_new = luenberger_correct(*ahead.luenberger[:2], samples.p, *ahead.luenberger[2:])
            return KalmanState(p_new, v_new, est.P, samples.t_s.copy())
        if sampled == self.N:  # every vehicle sampled (the usual tick): the same rows, without copies
            idx = self._all_rows
            dt = samples.t_s - est.t_s
            g1, g2 = self._luenberger_gains(idx, dt)
            p_new, v_new = luenberger_step(est.p, est.v, samples.p, self.u_applied, dt, g1, g2)
            return KalmanState(p_new, v_new, est.P, samples.t_s.copy())
        idx = np.flatnonzero(mask)
        dt = samples.t_s[idx] - est.t_s[idx]
        g1, g2 = self._luenberger_gains(idx, dt)
        p_new, v_new = luenberger_step(est.p[idx], est.v[idx], samples.p[idx], self.u_applied[idx], dt, g1, g2)
        p, v, t = est.p.copy(), est.v.copy(), est.t_s.copy()
        p[idx], v[idx], t[idx] = p_new, v_new, samples.t_s[idx]
        return KalmanState(p, v, est.P, t)

    def _luenberger_gains(self, idx: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pole-matched gains for each sample's own dt (zero for a repeated timestamp), cached: a
        fleet one control period on takes a dozen dt values an ulp apart (see controller._WeightCache)."""
        key = (idx.tobytes(), dt.tobytes())
        gains = self._gains.get(key)
        if gains is not None:
            return gains
        xi1, xi2 = self.scenario.xi1[idx], self.scenario.xi2[idx]
        g1, g2 = luenberger_discrete_gains(xi1, xi2, np.where(dt > 0, dt, 1.0))
        if len(self._gains) >= 64:  # bounded (a drifting clock)
            self._gains.clear()
        gains = self._gains[key] = (np.where(dt > 0, g1, 0.0), np.where(dt > 0, g2, 0.0))
        return gains

    def mission_time(self, folder: SampleFolder) -> float:
        """The time the next tick runs at: the newest sample of the vehicles in the formation."""
        return float(folder.t_s.max() if self.keep.size == self.N else folder.t_s[self.keep].max())

    def step(self, folder: SampleFolder) -> Tick:
        """The one tick every driver runs: take the folder's samples, tick at `mission_time`, and
        address the setpoints."""
        t_s = self.mission_time(folder)
        samples = folder.take()
        cmd = self.tick(t_s, samples)
        tick = Tick(self.ticks, t_s, samples, cmd, setpoint_batch(cmd, self.sysids, self.type_mask))
        self.ticks += 1
        return tick

    def advance_to(self, t_s: float) -> ControllerState:
        """Integrate the controller state (phi, vd_hat) to mission time t_s under the last tick's
        outputs (ETD2 with u held); idempotent for one t_s. `tick` calls it; the per-vehicle agent
        calls it first to publish its state at t_s before it hears its neighbours'."""
        if self.t_prev is not None and self._outputs is not None and t_s > self.t_prev:
            self.state = advance(self.state, self._outputs, t_s - self.t_prev, self.law)
            self.t_prev = t_s
        return self.state

    def prepare(self, folder: SampleFolder, step_ms: np.ndarray) -> None:
        """Do ahead what the next tick needs but its samples do not feed, assuming every vehicle's
        next sample comes step_ms (N,) after its last one in `folder` (lockstep: one mock step): the
        controller's integration to that time, the law's terms of time and state, the observers'
        predictions. The loop calls it while the vehicles step. The tick uses it only if its samples
        are exactly those and nothing it started from has changed, else it computes everything
        itself; either way the same operations on the same values: the same setpoints, bit for bit."""
        self._ahead = None
        est = self.estimate
        if est is None or self.t_prev is None or self._outputs is None:
            return
        sample_t_s = (folder.last_ms + step_ms - folder.boot0_ms) / 1000.0  # SampleFolder.fold's t_s
        t_s = float(sample_t_s.max() if self.keep.size == self.N else sample_t_s[self.keep].max())  # mission_time
        if not t_s > self.t_prev:
            return
        state = advance(self.state, self._outputs, t_s - self.t_prev, self.law)  # advance_to(t_s)
        dt = sample_t_s - est.t_s
        luenberger = None
        if self.observer == "luenberger":
            p_pred, v_pred = luenberger_predict(est.p, est.v, self.u_applied, dt)
            luenberger = (p_pred, v_pred, *self._luenberger_gains(self._all_rows, dt))
        if luenberger is not None and est.d is None and np.count_nonzero(dt > 0.0) == self.N:
            jump_base = luenberger[0]  # (u held, every dt > 0: jumps.predicted's very arithmetic)
        else:
            jump_base = predicted(est.p, est.v, dt, self._u_predicted(est))
        self._ahead = _Ahead(t_s, sample_t_s, self._basis(), dt, jump_base, state, output_terms(state, t_s, self.law),
                             luenberger)

    def _basis(self) -> tuple[object, ...]:
        return (self.estimate, self.u_applied, self.state, self._outputs, self.law, self.keep, self.t_prev)

    def _take_ahead(self, t_s: float, samples: Samples) -> _Ahead | None:
        """The work `prepare` did, if it is this tick's: the same time, every vehicle sampled at the
        times it assumed, and the same estimate, input, controller state, outputs, law and fleet."""
        ahead, self._ahead = self._ahead, None
        if ahead is None or ahead.t_s != t_s or np.count_nonzero(samples.mask) < self.N:
            return None
        est, u, state, outputs, law, keep, t_prev = ahead.basis
        if not (est is self.estimate and u is self.u_applied and state is self.state and outputs is self._outputs
                and law is self.law and keep is self.keep and t_prev is self.t_prev):
            return None
        return ahead if samples.t_s.tobytes() == ahead.sample_t_s.tobytes() else None

    def tick(self, t_s: float, samples: Samples) -> Command:
        """Advance to mission time `t_s` with this tick's samples and return the setpoints.

        A non-finite sample is no sample: the observer skips it and the controller uses the
        vehicle's estimate instead, so one corrupt packet never reaches phi or a neighbour."""
        finite = np.isfinite(samples.p)
        if np.count_nonzero(finite) < finite.size:
            bad = ~finite.all(axis=1)
            fallback = self.estimate.p if self.estimate is not None else np.zeros_like(samples.p)
            samples = Samples(samples.mask & ~bad, samples.t_s,
                              np.where(bad[:, None], fallback, samples.p))
        ahead = self._take_ahead(t_s, samples)
        self.estimate = self._observe(samples, ahead)
        est = self.estimate
        n = self.n
        whole = self.keep.size == self.N  # the whole fleet flies: rows as slices (same values, no copies)
        keep: slice | np.ndarray = slice(None) if whole else self.keep
        p = samples.p[keep, :n]
        v_hat = est.v[keep, :n]
        out = self._control(t_s, p, v_hat, ahead)
        N = self.N
        acc = np.zeros((N, 3))
        vel = np.zeros((N, 3))
        acc[keep, :n] = out.u
        vel[keep, :n] = out.theta
        if est.d is not None:  # cancel the estimated disturbance (control/disturbance.py)
            d_hat = est.d[keep, :n]
            acc[keep, :n] -= self.b_d[keep, :n] * d_hat  # velocity mode: the answer to theta - d_hat
            if self.mode == "velocity":
                vel[keep, :n] -= d_hat
        if n == 2:  # hold the formation altitude
            z_err = samples.p[keep, 2] - self.z_ref[keep]
            acc[keep, 2] = -ALTITUDE_KP * z_err - ALTITUDE_KD * est.v[keep, 2]
            vel[keep, 2] = -(ALTITUDE_KP / ALTITUDE_KD) * z_err
        acc, saturated = saturate_norm(acc, self.max_accel)
        vel, sat_v = saturate_norm(vel, self.max_speed)
        # The observer's known input until the next sample: the acceleration law (19c), which in
        # velocity mode is what the autopilot's own velocity loop approximately produces.
        self.u_applied = acc.copy()
        if self.mode == "velocity":
            ff = np.zeros((N, 3))
            ff[keep, :n] = out.theta_dot
            acc, sat_a = saturate_norm(ff, self.max_accel)
            saturated = sat_v | sat_a
        active = np.zeros(N, dtype=bool)
        active[keep] = True
        if not whole:
            acc[~active] = 0.0
            vel[~active] = 0.0
        if self.anti_windup:
            self._govern(t_s, p, v_hat, out, bool(saturated[keep].any()))
        acc, vel, safety = self._safety(t_s, samples.p, est.v, acc, vel, active)
        full = self._fleet_rows
        return Command(t_s, active, full(out.u, keep), full(out.theta, keep), full(out.theta_dot, keep),
                       full(self.state.phi, keep), full(self.state.vd_hat, keep), est.p.copy(), est.v.copy(),
                       acc, vel, saturated & active, safety)

    def _control(self, t_s: float, p: np.ndarray, v_hat: np.ndarray, ahead: _Ahead | None) -> Outputs:
        """`advance_to(t_s)`, then the law at t_s on the formation's rows p, v_hat (N_keep, n):
        from what `prepare` did ahead, if this tick has it."""
        if ahead is None:
            self.advance_to(t_s)
            out = control_outputs(self.state, t_s, p, v_hat, self.law)
        else:
            self.state = ahead.state
            out = outputs_from(ahead.terms, p, v_hat)
        self._outputs, self.t_prev = out, t_s
        return out

    def _fleet_rows(self, a: np.ndarray, keep: slice | np.ndarray) -> np.ndarray:
        """(N, n) for the fleet from the formation's rows `a` (zeros for vehicles out of it)."""
        if isinstance(keep, slice):  # the whole fleet
            return np.array(a, dtype=float)
        f = np.zeros((self.N, self.n))
        f[keep] = a
        return f

    def _safety(self, t_s: float, p: np.ndarray, v_hat: np.ndarray, acc: np.ndarray, vel: np.ndarray,
                active: np.ndarray) -> tuple[np.ndarray, np.ndarray, SafetyOutput | None]:
        """The safety filter between the saturated setpoints and the link (None: filter off)."""
        if self.filter_params is None:
            return acc, vel, None
        safety, self.filter_state = safety_step(self.filter_state, t_s, p, v_hat, acc, vel, self.filter_params, active)
        acc, vel = self._filtered(safety, acc, v_hat)
        self.filter_stats = self.filter_stats.add(safety.result, int(active.sum()))
        if safety.result.active.any():
            self.filter_log.append((t_s, p[safety.result.active].copy()))
        return acc, vel, safety

    def _filtered(self, safety: SafetyOutput, acc: np.ndarray, v_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The filtered setpoints, and the acceleration the observer (and `simulate`'s plant) takes
        as applied: the filtered acceleration; in velocity mode, for a vehicle whose velocity the
        filter changed, the velocity loop's answer gamma_i (v_filtered - v_hat), saturated."""
        hit = safety.result.active
        if not hit.any():
            return acc, safety.velocity
        if self.mode == "acceleration":
            self.u_applied = safety.acceleration.copy()
            return safety.acceleration, safety.velocity
        gamma = np.zeros(self.N)
        gamma[self.keep] = self.law.gamma
        loop, _ = saturate_norm(gamma[:, None] * (safety.velocity - v_hat), self.max_accel)
        self.u_applied = np.where(hit[:, None], loop, self.u_applied)
        return safety.acceleration, safety.velocity


    def _govern(self, t_s: float, p: np.ndarray, v_hat: np.ndarray, out: Outputs, saturated: bool) -> None:
        """Engage the reference governor when a command saturates; hand delta(t) back when done."""
        if self.governed_until is not None and t_s >= self.governed_until:
            self.law, self.governed_until = self.base_law, None
        if self.governed_until is not None or not saturated:
            return
        limits = Limits(self.max_speed, self.max_accel, self.governor_jerk)
        gov, self.state = engage(t_s, p, out.theta, out.vd, self.base_law.k, self.base_law.formation, limits,
                                 self.state)
        self.law = replace(self.base_law, formation=gov)  # type: ignore[arg-type]  # a Formation (protocol)
        self.governed_until = gov.end_s
        self._outputs = control_outputs(self.state, t_s, p, v_hat, self.law)


def setpoint_batch(cmd: Command, sysids: np.ndarray, type_mask: np.ndarray) -> SetpointBatch:
    """The SET_POSITION_TARGET_LOCAL_NED batch for a command: the vehicles still in the formation,
    velocity and acceleration (the same in every parallel local NED frame, so no frame offset),
    LOCAL_NED, time_boot_ms = mission time in ms. `run` sends it; `replay` compares with it."""
    n = len(cmd.active)
    if np.count_nonzero(cmd.active) == n:  # the whole fleet (the usual tick): what make() builds, without its checks
        return SetpointBatch(np.array(sysids, dtype=np.int64), np.full(n, int(round(cmd.t_s * 1000)), dtype=np.int64),
                             np.full(n, MAV_FRAME_LOCAL_NED, dtype=np.int64), np.array(type_mask, dtype=np.int64),
                             np.zeros((n, 3)), cmd.velocity.copy(), cmd.acceleration.copy(), np.zeros(n), np.zeros(n))
    active = cmd.active
    sid, mask = np.asarray(sysids)[active], np.asarray(type_mask)[active]
    vel, acc = cmd.velocity[active], cmd.acceleration[active]
    return SetpointBatch.make(sid, mask, velocity=vel, acceleration=acc,
                              coordinate_frame=MAV_FRAME_LOCAL_NED, time_boot_ms=int(round(cmd.t_s * 1000)))
