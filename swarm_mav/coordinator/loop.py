"""The formation phase: the control loop at the mission rate, and the watch around it.

Each tick takes the newest LOCAL_POSITION_NED of every vehicle (already in the mission frame),
runs `FlightCore.tick`, and sends one SET_POSITION_TARGET_LOCAL_NED per vehicle. Mission time
comes from the vehicles' own time_boot_ms, never from the wall clock:

- lockstep: a tick waits until every vehicle still flying has reported the next step, so runs
  are deterministic and go as fast as the machine allows;
- real time: a tick fires every 1 / control_rate_hz of wall time with whatever has arrived
  (packets come late, bunched or not at all; the observer uses each sample's own timestamp).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarm_mav.coordinator.health import LinkHealth
from swarm_mav.coordinator.progress import Progress, Status
from swarm_mav.coordinator.ratewatch import SETPOINT_TIMEOUT_S, RateWatch
from swarm_mav.coordinator.station import Station
from swarm_mav.errors import SwarmMavError
from swarm_mav.flight import FlightCore, SampleFolder, Tick, mission_clock_origin
from swarm_mav.link.events import PositionBatch, SetpointBatch
from swarm_mav.link.frames import MissionFrame
from swarm_mav.link.masks import role_mode
from swarm_mav.report.metrics import formation_error
from swarm_mav.report.tick_budget import TickBudget
from swarm_mav.safety import close_pairs, fence_clear, geofence
from swarm_mav.vehicle_key import KEY_SPACE, describe_vehicle, describe_vehicles

__all__ = ["ControlLoop", "LoopResult", "ClockStart"]

FENCE_WARN_FRACTION = 0.9  # warn at 90% of the geofence radius or ceiling, hold beyond it
SEPARATION_HOLD_S = 0.5  # a separation breach that lasts this long (mission time) holds the fleet
LOCKSTEP_WAIT_S = 2.0  # wall seconds a lockstep tick waits for any telemetry before going on
UTC_TRUST_MS = 500  # SYSTEM_TIME clocks must agree with arrival times to this to align mission time
HEARD_TICKS = 50  # a vehicle silent for this many ticks gets no lockstep TIMESYNC any more
STRAGGLER_S = 0.05  # wall seconds a lockstep tick waits for the rest once a step's first sample is in


@dataclass(frozen=True, eq=False)
class ClockStart:
    """Mission time 0, as the loop fixed it: each vehicle's time_boot_ms then (boot0_ms), its
    starting sample (start_ms, p0: mission frame) and the clock they share (clock_source)."""

    boot0_ms: np.ndarray
    start_ms: np.ndarray
    p0: np.ndarray
    clock_source: str
    flavours: list[str]


@dataclass
class LoopResult:
    reason: str  # 'completed' | 'interrupted' | 'fault'
    fault: str | None = None
    ticks: int = 0
    late_ticks: int = 0  # control periods whose tick started over a period late, or never (skipped behind)
    periods: int = 0  # real time: control periods of wall time the loop ran for (0 in lockstep)
    lost: list[int] = field(default_factory=list)
    left_formation: list[int] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    p: list[np.ndarray] = field(default_factory=list)  # (N, 3) mission frame, sampled 10 Hz
    v_hat: list[np.ndarray] = field(default_factory=list)
    vd_hat: list[np.ndarray] = field(default_factory=list)
    achieved_rate_hz: float = 0.0
    boot0_ms: np.ndarray | None = None  # (N,) each vehicle's time_boot_ms at mission time 0
    budget: TickBudget | None = None  # real time: the work of each tick, as a share of the period


class ControlLoop:
    """The formation phase of `run`. on_start: called once mission time 0 is fixed; on_tick: with
    every tick; on_event: (kind, text, sysid) of what the watch saw."""

    def __init__(self, station: Station, core: FlightCore, frame: MissionFrame, *, duration_s: float,
                 rate_hz: float, lockstep: bool, dry_run: bool, progress: Progress,
                 link_timeout_s: float, geofence_radius_m: float, max_altitude_m: float,
                 min_separation_m: float,
                 on_start: Callable[[ClockStart], None] | None = None,
                 on_tick: Callable[[Tick], None] | None = None,
                 on_event: Callable[[str, str, int | None], None] | None = None) -> None:
        self.station, self.core, self.frame = station, core, frame
        self.sysids = np.array(station.sysids, dtype=np.int64)
        self.index = {int(s): i for i, s in enumerate(station.sysids)}
        self.N = len(station.sysids)
        self.duration_s, self.period_s = duration_s, 1.0 / rate_hz
        self.lockstep, self.dry_run = lockstep, dry_run
        self.progress = progress
        self.health = LinkHealth(self.N, link_timeout_s)
        self.fence = (geofence_radius_m, max_altitude_m)
        # inside both: neither the geofence's fault nor its warning (min: a bound of 0 or less too)
        self._fence_clear_bounds = (min(FENCE_WARN_FRACTION * geofence_radius_m, geofence_radius_m),
                                    min(FENCE_WARN_FRACTION * max_altitude_m, max_altitude_m))
        self.min_separation_m = min_separation_m
        self.on_start, self.on_tick, self.on_event = on_start, on_tick, on_event
        self.flavours = [station.fleet.get(int(s)).autopilot for s in station.sysids]
        self.offboard_mode = [role_mode(f, "offboard") for f in self.flavours]
        self.folder: SampleFolder | None = None
        self._newest_ms = np.full(self.N, np.iinfo(np.int64).min)  # newest time_boot_ms collected
        self._heard_at = np.zeros(self.N, dtype=np.int64)  # tick count when each was last heard
        self._ticks = 0
        self.clock_source = ""
        self._index_of = np.full(KEY_SPACE, -1, dtype=np.int64)  # by vehicle key
        self._index_of[self.sysids] = np.arange(self.N)
        self._fence_warned: set[int] = set()
        timeout = min((SETPOINT_TIMEOUT_S.get(f, 0.5) for f in self.flavours), default=0.5)
        self._jumps_said = 0  # FlightCore.jump_log entries already said
        self.rate_watch = RateWatch(self.period_s, timeout, hint="with the built-in mock a lower --speedup, or "
                                    "--lockstep; otherwise a lower control_rate_hz or fewer vehicles per station",
                                    telemetry_hz=core.scenario.mission.link.telemetry_rate_hz)
        self._last_sp: SetpointBatch | None = None  # re-sent when a tick has nothing new
        self._rate_mark = (0, time.monotonic())  # (ticks, wall time) when the rate was last shown
        self._waited_s = 0.0  # lockstep: wall seconds spent waiting for telemetry (the link health's clock)
        self._last_ms_before = np.zeros(self.N, dtype=np.int64)  # each vehicle's newest time_boot_ms a tick ago

    def _folder(self) -> SampleFolder:
        assert self.folder is not None, "the control loop has not started"
        return self.folder

    @property
    def p(self) -> np.ndarray:
        return self._folder().p

    def _start_clock(self) -> None:
        """Fix mission time 0 and the starting samples.

        In lockstep the mock must be waiting on the step whose telemetry becomes tick 0: the phases
        answered every step (with a tick or the hold stream), so wait for one step we leave
        unanswered, and tick 0's setpoint is what releases it.
        """
        station = self.station
        if self.lockstep:
            seen = {int(s): station.latest[int(s)].time_boot_ms for s in station.sysids}
            deadline = time.monotonic() + LOCKSTEP_WAIT_S
            while time.monotonic() < deadline and not station.stop():
                station.pump(0.01)
                if all(station.latest[s].time_boot_ms > seen[s] for s in seen):
                    break
        station.take_samples()  # what came before mission time 0 is in the starting samples
        # Mission time 0 is one instant on a clock the vehicles share: UTC from SYSTEM_TIME when
        # every vehicle has it (GPS time on real vehicles, the sim clock on the mock: exact and
        # deterministic), else the ground station's receive clock.
        latest = [station.latest[int(s)] for s in station.sysids]
        start_ms = np.array([s.time_boot_ms for s in latest], dtype=np.int64)
        utc = [station.fleet.get(int(s)).utc_minus_boot_ms for s in station.sysids]
        received = np.array([round(s.t_recv_s * 1000.0) - s.time_boot_ms for s in latest], dtype=np.int64)
        offset, self.clock_source = received, "receive time"
        if all(u is not None for u in utc):
            by_utc = np.array(utc, dtype=np.int64)
            # a vehicle without a GPS fix may report a UTC clock that is seconds off: trust UTC only
            # when it agrees with when the samples actually arrived
            spread = (by_utc - received) - np.median(by_utc - received)
            if np.abs(spread).max() <= UTC_TRUST_MS:
                offset, self.clock_source = by_utc, "SYSTEM_TIME"
        p0 = self.frame.to_mission(self.sysids, np.stack([s.xyz for s in latest]))
        self.folder = SampleFolder(mission_clock_origin(start_ms, offset), start_ms, p0)
        self._last_ms_before = self.folder.last_ms.copy()
        if self.on_start is not None:
            self.on_start(ClockStart(self.folder.boot0_ms.copy(), start_ms, p0, self.clock_source, self.flavours))

    def _heard(self, batch: PositionBatch) -> None:
        """The station's position listener: when each vehicle was last heard, and its newest sample."""
        idx = self._index_of[batch.sysid]
        tb = batch.time_boot_ms
        ids = idx.tolist()
        if min(ids) < 0:  # (the station calls with a non-empty batch)
            mine = idx >= 0
            idx, tb = idx[mine], tb[mine]
            ids = idx.tolist()
        if len(set(ids)) == len(ids):  # each vehicle once (the usual poll): np.maximum.at's values, without it
            self._newest_ms[idx] = np.maximum(self._newest_ms[idx], tb)
        else:
            np.maximum.at(self._newest_ms, idx, tb)
        self._heard_at[idx] = self._ticks

    # ------------------------------------------------------------------ watch

    def _event(self, kind: str, text: str, sysid: int | None = None) -> None:
        self.progress.warn(f"[{kind}] {text}")  # all of them need the operator's attention
        if self.on_event is not None:
            self.on_event(kind, text, sysid)

    def _say_jumps(self) -> None:
        """One event per observer reset at a position jump (FlightCore.jump_log), as it happens."""
        log = self.core.jump_log
        for t_s, i, step_m in log[self._jumps_said:]:
            sid = int(self.sysids[i])
            self._event("jump", f"t={t_s:.2f} s: vehicle sysid {sid}'s position jumped {step_m:.1f} m from where "
                        f"its observer predicted it (an estimator reset?): the observer takes the new position "
                        f"and keeps its velocity", sid)
        self._jumps_said = len(log)

    def _take_samples(self, wall_s: float) -> None:
        """Fold what arrived since the last tick (newest sample per vehicle, reboots detected)."""
        if self.station.has_queued_samples():
            batch = self.station.take_samples()
            idx = self._index_of[batch.sysid]
            mine = idx >= 0
            if np.count_nonzero(mine) == len(mine):  # (the usual batch: no masked copies)
                rebooted = self._folder().fold(idx, batch.time_boot_ms, self.frame.to_mission(batch.sysid, batch.xyz))
            else:
                p = self.frame.to_mission(batch.sysid[mine], batch.xyz[mine])
                rebooted = self._folder().fold(idx[mine], batch.time_boot_ms[mine], p)
            for i in np.flatnonzero(rebooted) if np.count_nonzero(rebooted) else ():
                sid = int(self.sysids[i])
                self.health.lost[i] = True
                self._event("reboot", f"vehicle {describe_vehicle(sid)} rebooted (time_boot_ms went back); "
                            "taken out of the formation", sid)
        folder = self._folder()
        self.health.saw(folder.fresh, folder.t_s, wall_s)

    def _watch(self, t_s: float, breach_since: list[float | None]) -> str | None:
        """Link loss, autopilot mode changes, geofence, separation. Returns a fault or None."""
        newly = self.health.check(self._waited_s if self.lockstep else time.monotonic())
        changed = self.station.fleet.take_mode_changes()
        if not self.dry_run:
            for sid in changed:  # only vehicles whose heartbeat showed a new mode
                i = self.index.get(sid)
                v = self.station.fleet.get(sid)
                if i is None or self.health.lost[i] or v.mode == self.offboard_mode[i]:
                    continue
                self._event("mode", f"vehicle {describe_vehicle(sid)} left {self.offboard_mode[i]} for {v.mode} "
                            "(autopilot failsafe?); taken out of the formation", sid)
                self.health.lost[i] = True
        for sid in self.sysids[newly].tolist() if np.count_nonzero(newly) else ():
            self._event("link", f"vehicle {describe_vehicle(sid)} lost: no telemetry for more than "
                        f"{self.health.timeout_s:g} s", sid)
        if np.count_nonzero(self.health.lost[self.core.keep]):
            in_formation = np.zeros(self.N, dtype=bool)
            in_formation[self.core.keep] = True
            lost = self.health.lost & in_formation
            if (in_formation & ~lost).sum() < 2:  # no formation to certify: hold, do not drop
                gone = describe_vehicles(self.sysids[lost].tolist())
                return f"fewer than two vehicles left in the formation (lost: {gone})"
            try:
                self.core.drop(lost)
            except SwarmMavError as exc:
                return (f"without vehicle(s) {describe_vehicles(self.sysids[lost].tolist())} the formation fails its "
                        f"certificate: {exc}")
            if self.core.keep.size < 2:
                return "fewer than two vehicles left in the formation"
        active = self.core.keep
        p_active = self.p if active.size == self.N else self.p[active]  # (keep is sorted: all of them is every row)
        if not fence_clear(p_active, *self._fence_clear_bounds):
            fault = self._fence(p_active, active)
            if fault:
                return fault
        pairs = close_pairs(p_active, self.min_separation_m)
        if len(pairs):
            if breach_since[0] is None:
                breach_since[0] = t_s
                a, b = self.sysids[active][pairs[0]]
                gap = float(np.linalg.norm(self.p[active][pairs[0][0]] - self.p[active][pairs[0][1]]))
                self._event("separation", f"t={t_s:.1f} s: vehicles {describe_vehicle(a)} and "
                            f"{describe_vehicle(b)} are {gap:.2f} m apart, "
                            f"closer than min_separation_m {self.min_separation_m:g} m (the fleet holds if it lasts "
                            f"{SEPARATION_HOLD_S:g} s)", int(a))
            elif t_s - breach_since[0] >= SEPARATION_HOLD_S:
                return f"minimum separation {self.min_separation_m:g} m violated for {SEPARATION_HOLD_S:g} s"
        else:
            breach_since[0] = None
        return None

    def _fence(self, p_active: np.ndarray, active: np.ndarray) -> str | None:
        """The geofence: a fault for a vehicle outside it, a warning (once) for one near its edge."""
        fence = geofence(p_active, *self.fence)
        if fence.any:
            bad = self.sysids[active][fence.outside].tolist()
            return (f"geofence breached by vehicle {describe_vehicles(bad)} (radius {self.fence[0]:g} m, "
                    f"ceiling {self.fence[1]:g} m)")
        near = (fence.distance_m > FENCE_WARN_FRACTION * self.fence[0]) | \
            (fence.altitude_m > FENCE_WARN_FRACTION * self.fence[1])
        for sid in self.sysids[active][near].tolist() if np.count_nonzero(near) else ():
            if sid not in self._fence_warned:
                self._fence_warned.add(sid)
                self._event("geofence", f"vehicle {describe_vehicle(sid)} is within "
                            f"{100 * (1 - FENCE_WARN_FRACTION):.0f}% of the geofence; it holds the fleet if it "
                            "crosses", sid)
        return None

    # ------------------------------------------------------------------ the loop

    def _dead(self) -> np.ndarray:
        """(N,) vehicles that have sent nothing for HEARD_TICKS ticks (as opposed to ones out of
        the formation but alive, such as a rebooted vehicle, whose samples the folder ignores)."""
        return self._ticks - self._heard_at > HEARD_TICKS

    def _wait_for_step(self, t_prev: float) -> None:
        """Lockstep: pump until every vehicle still flying has a sample newer than t_prev.

        The mock sends a step's telemetry for all vehicles at once, so once the first of them is
        in, the rest follow within a moment; a vehicle still missing after STRAGGLER_S is dead or
        its packet was lost, and the tick goes on without it (link health takes it from there).
        Link health's clock is the time spent here: a loop held up elsewhere is not a silent link."""
        start = time.monotonic()
        deadline = start + LOCKSTEP_WAIT_S
        first_seen: float | None = None
        folder = self._folder()
        while True:
            active = self.core.keep
            rows = slice(None) if active.size == self.N else active  # (the whole fleet: views, not gathers)
            # what has been collected but not yet folded tells whether the step is complete
            newer = (self._newest_ms[rows] > folder.last_ms[rows]) | (folder.fresh[rows] & (folder.t_s[rows] > t_prev))
            now = time.monotonic()
            heard = np.count_nonzero(newer)  # (a count costs a fraction of .any() / .all() at a few vehicles)
            if heard and first_seen is None:
                first_seen = now
            if heard == len(newer) or now > deadline or self.station.stop() or \
                    (first_seen is not None and now - first_seen > STRAGGLER_S):
                self._waited_s += now - start
                self._take_samples(self._waited_s)
                return
            self.station.pump(0.002 if first_seen is not None else 0.01)

    def run(self) -> LoopResult:
        res = LoopResult("completed")
        breach_since: list[float | None] = [None]
        station = self.station
        station.stop_stream()
        station.set_ticking(False)  # from here on our setpoints mark each lockstep step done
        station.listen(positions=self._heard)
        station.queue_samples(True)
        gc.collect()
        gc.freeze()  # everything allocated so far lives for the flight: keep it out of collections
        try:
            self._start_clock()
            res.boot0_ms = self._folder().boot0_ms.copy()
            return self._run(res, breach_since)
        finally:
            station.set_ticking(True)
            station.unlisten(self._heard)
            station.queue_samples(False)
            gc.unfreeze()

    def _run(self, res: LoopResult, breach_since: list[float | None]) -> LoopResult:
        t_prev = -1.0
        next_wall = time.monotonic()
        wall0 = next_wall
        self._rate_mark = (0, wall0)
        next_sample_t = 0.0
        res.budget, wake_t0, cpu_t0 = (None if self.lockstep else TickBudget(self.period_s)), wall0, 0.0
        while True:
            if self.station.stop():
                res.reason = "interrupted"
                break
            if self.lockstep:
                self._wait_for_step(t_prev)
            else:
                next_wall, wake_t0, cpu_t0 = self._pace(res, next_wall, t_prev)
            active = self.core.keep
            if not self.lockstep:
                # fold exactly once per tick (replay folds each tick's rows in one call), and only
                # when something newer than the last tick has arrived
                if res.ticks == 0 or (self._newest_ms[active] > self._folder().last_ms[active]).any():
                    self._take_samples(time.monotonic())
            t_s = self.core.mission_time(self._folder()) if active.size else t_prev
            if t_s <= t_prev and res.ticks > 0:
                if not self.lockstep and self.core.keep.size:
                    # nothing new: keep the stream alive with the previous setpoints (PX4 > 2 Hz)
                    self._resend(res)
                fault = self._watch(max(t_prev, 0.0), breach_since)
                if fault:
                    res.reason, res.fault = "fault", fault
                    break
                continue
            tick = self.core.step(self._folder())
            self._send(tick)
            next_sample_t = self._after_send(tick, res, next_sample_t)
            t_prev = t_s
            fault = self._watch(t_s, breach_since)
            if self.lockstep:
                self._prepare_next()
            if res.budget is not None:
                res.budget.add(time.monotonic() - wake_t0, time.thread_time() - cpu_t0, t_s)  # (with the drain)
            if fault:
                res.reason, res.fault = "fault", fault
                break
            if t_s >= self.duration_s - 1e-9:
                break
        res.lost = [int(s) for s in self.sysids[self.health.lost]]
        wall = time.monotonic() - wall0
        res.achieved_rate_hz = res.ticks / wall if wall > 0 else 0.0
        res.periods = 0 if self.lockstep else max(int(wall / self.period_s), res.ticks)
        self.progress.close()
        return res

    def _pace(self, res: LoopResult, next_wall: float, t_prev: float) -> tuple[float, float, float]:
        """Real time: wait for the period's start, drain the link once, count late periods.
        Returns the next period's start, and the wall and CPU clocks at the wake-up."""
        now = time.monotonic()
        if now < next_wall:
            # sleep, then drain every network once: a pump per datagram (4 mocks' bursts, ~5
            # wake-ups a period at 1,000 vehicles) cost more CPU than the tick's own receive
            time.sleep(next_wall - now)
        wake_t0, cpu_t0 = time.monotonic(), time.thread_time()
        self.station.pump(0.0)
        tick_t0 = time.monotonic()
        if tick_t0 - next_wall > self.period_s:
            self._late(res, 1, t_prev)
        next_wall += self.period_s
        behind = time.monotonic() - next_wall
        if behind > self.period_s:  # far behind: do not burst, and count the periods jumped over
            self._late(res, int(behind / self.period_s), t_prev)
            next_wall = time.monotonic()
        return next_wall, wake_t0, cpu_t0

    def _send(self, tick: Tick) -> None:
        """The tick's setpoints; in lockstep a TIMESYNC marks the step done where no setpoint does:
        every vehicle in a dry run, and vehicles out of the formation that still report (rebooted,
        failsafe)."""
        if not self.dry_run:
            self.station.link.send_setpoints(tick.setpoints)
        if self.lockstep:
            ticked = np.zeros(self.N, dtype=bool) if self.dry_run else tick.command.active
            if np.count_nonzero(ticked) < self.N:
                self.station.link.send_timesyncs(self.sysids[~ticked & ~self._dead()].tolist())

    def _after_send(self, tick: Tick, res: LoopResult, next_sample_t: float) -> float:
        """What a tick does once its setpoints are out (in lockstep, while the mock steps): its
        events and record, the station's upkeep, the 10 Hz samples of the result, the progress
        line. Returns the next sample's mission time."""
        t_s, cmd = tick.t_s, tick.command
        self._last_sp = tick.setpoints
        self._say_jumps()
        if self.on_tick is not None:
            self.on_tick(tick)
        self.station.latest.settle()  # the newest samples, folded after the send
        res.ticks += 1
        self._ticks = res.ticks
        if not self.lockstep:
            said = self.rate_watch.tick(t_s, time.monotonic(), res.ticks)
            if said:
                self._event("rate", said)
        self.station.keep_alive()
        if t_s >= next_sample_t - 1e-9:
            res.t.append(t_s)
            res.p.append(self.p.copy())
            res.v_hat.append(cmd.v_hat.copy())
            res.vd_hat.append(cmd.vd_hat.copy())
            next_sample_t += 0.1
        self._progress(t_s, res)
        return next_sample_t

    def _prepare_next(self) -> None:
        """Lockstep: while the mock steps, the next tick's work that its samples do not feed
        (FlightCore.prepare), expecting each vehicle one step (its last step's length) on."""
        folder = self._folder()
        step_ms = folder.last_ms - self._last_ms_before
        self._last_ms_before = folder.last_ms.copy()
        self.core.prepare(folder, step_ms)

    @staticmethod
    def _late(res: LoopResult, periods: int, t_s: float) -> None:
        """Count late periods, and note when they fell (the last tick's mission time) for the summary."""
        res.late_ticks += periods
        if res.budget is not None:
            res.budget.late(t_s, periods)

    def _resend(self, res: LoopResult) -> None:
        sp = self._last_sp
        if sp is not None and not self.dry_run:
            keep = np.isin(sp.sysid, self.sysids[self.core.keep])
            if keep.any():
                self.station.link.send_setpoints(SetpointBatch.make(
                    sp.sysid[keep], sp.type_mask[keep], velocity=sp.velocity[keep],
                    acceleration=sp.acceleration[keep], time_boot_ms=sp.time_boot_ms[keep]))

    def _progress(self, t_s: float, res: LoopResult) -> None:
        if not self.progress.due():  # the formation error costs more than drawing: only when shown
            return
        active = self.core.keep
        dim = self.core.n
        delta = self.core.law.formation.delta(t_s)
        err = float(formation_error(self.p[active, :dim][None], delta[None])[0]) if active.size > 1 else 0.0
        now = time.monotonic()
        ticks0, wall_prev = self._rate_mark
        rate = (res.ticks - ticks0) / (now - wall_prev) if now > wall_prev and res.ticks > ticks0 else 0.0
        self._rate_mark = (res.ticks, now)
        self.progress.update(Status(t_s, self.duration_s, "formation", err, int(active.size),
                                    int(self.health.lost.sum()), rate, res.late_ticks))
