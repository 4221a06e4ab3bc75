"""`swarm-mav agent`: one vehicle's agent, from its own autopilot's link to a safe end.

The same pieces as `run`, for one vehicle: the pre-flight certificate (plus the delayed-data
certificate at this agent's freshness bound), the pymavlink link, `Station`, the phases
(`identify`, `take_off`, `enter_offboard`, `end_flight`), `RunRecorder`. What is new is the
fleet around it, over Zenoh: mission agreement before arming, the start barrier, and the
formation loop (`AgentLoop`) with row i of the law.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.agent.bus import Bus, BusEvent, Faults, mission_key, zenoh_config
from swarm_mav.agent.freshness import freshness_bound
from swarm_mav.agent.loop import AgentLoop, AgentResult
from swarm_mav.agent.message import StateMessage, mission_hash
from swarm_mav.agent.neighbours import NeighbourBuffer
from swarm_mav.agent.roster import Roster, Status
from swarm_mav.agent.row import RowCore
from swarm_mav.control.delay import MAX_DELAY_CHECK_STATES, delay_certificate
from swarm_mav.coordinator.fleet import Fleet
from swarm_mav.coordinator.phases import (
    disarm_on_ground,
    end_flight,
    enter_offboard,
    identify,
    take_off,
)
from swarm_mav.coordinator.progress import Progress
from swarm_mav.coordinator.recording import RunRecorder
from swarm_mav.coordinator.run import (
    _check_positions,
    _stop_on_signals,
    preflight_mission,
)
from swarm_mav.coordinator.station import Station
from swarm_mav.errors import (
    Interrupted,
    LinkTimeout,
    MissionError,
    PreflightError,
    SwarmMavError,
)
from swarm_mav.flight import SampleFolder
from swarm_mav.link import open_link
from swarm_mav.link.base import wait_heartbeats
from swarm_mav.link.frames import Geodetic, MissionFrame
from swarm_mav.link.masks import type_mask_for
from swarm_mav.mission import Mission
from swarm_mav.scenario import Scenario

__all__ = ["START_MARGIN_MS", "AgentOptions", "AgentSummary", "run_agent"]

START_MARGIN_MS = 1000  # mission time 0 is this far after the last agent said it was ready


@dataclass(frozen=True)
class AgentOptions:
    vehicle: int  # 1-based, as in the mission file
    connect: str | None = None  # pymavlink connection string of its own autopilot
    zenoh: tuple[str, ...] = ()  # endpoints to connect to (a zenohd router, or `run --agents`)
    zenoh_mode: str = "client"
    out_dir: Path | None = None
    lockstep: bool = False
    max_age_ms: float | None = None  # None: derived (`swarm_mav.agent.freshness`)
    drop: float = 0.0
    delay_ms: float = 0.0
    seed: int = 0
    wait_operator: bool = False  # arm only after `swarm-mav fleet start`
    connect_timeout_s: float = 15.0
    agree_timeout_s: float = 30.0
    arm_timeout_s: float = 60.0
    climb_timeout_s: float = 90.0
    mode_timeout_s: float = 10.0
    end_timeout_s: float = 10.0
    record: bool = True
    live: str | None = None  # --live HOST:PORT: serve this agent's record over Foxglove WebSocket
    live_wait_s: float = 0.0

    @property
    def max_age_s(self) -> float:
        if self.max_age_ms is None:
            raise ValueError("the neighbour freshness bound is not resolved yet (run_agent derives it)")
        return self.max_age_ms / 1000.0


@dataclass
class AgentSummary:
    mission: str
    sysid: int
    reason: str
    fault: str | None = None
    ticks: int = 0
    lost: list[int] = field(default_factory=list)
    end_problems: list[str] = field(default_factory=list)
    states_received: int = 0  # neighbour states delivered to the agent (after fault injection)
    states_dropped: int = 0  # and dropped by its fault injection (--drop)
    record: str | None = None
    result: AgentResult | None = field(default=None, repr=False)

    @property
    def exit_code(self) -> int:
        return 0 if self.reason in ("completed", "interrupted", "operator") and not self.end_problems else 1

    def text(self) -> str:
        lines = [f"agent sysid {self.sysid}, mission {self.mission}: {self.reason}"
                 + (f" ({self.fault})" if self.fault else "")]
        r = self.result
        if r is not None and r.ticks:
            lines.append(f"  ticks {r.ticks}, CPU {1e6 * r.cpu_s / r.ticks:.0f} us per tick, "
                         f"neighbour data age median {1000 * float(np.median(r.ages_s)):.0f} ms")
        if self.lost:
            lines.append(f"  vehicles lost: sysid {self.lost}")
        lines += [f"  end: {p}" for p in self.end_problems]
        return "\n".join(lines)


def _max_age_ms(scenario: Scenario, options: AgentOptions, progress: Progress) -> float:
    """--max-age-ms, or the bound derived from the rate, the added delay and the drop rate."""
    if options.max_age_ms is not None:
        return options.max_age_ms
    graph = scenario.graph
    edges = sum(len(graph.neighbours(i)) for i in range(scenario.n_vehicles))
    f = freshness_bound(rate_hz=1.0 / scenario.dt_s, delay_s=options.delay_ms / 1000.0, drop=options.drop,
                        edges=edges, duration_s=scenario.mission.duration_s,
                        link_timeout_s=scenario.mission.safety.link_timeout_s)
    progress.message(f.line())
    return 1000.0 * f.max_age_s


def check_delay(scenario: Scenario, max_age_ms: float, progress: Progress) -> None:
    """The delayed-data certificate at the freshness bound; refuse to fly when it fails."""
    d = int(np.ceil(max_age_ms / (1000.0 * scenario.dt_s) - 1e-9))
    if (6 + 3 * d) * scenario.n_vehicles > MAX_DELAY_CHECK_STATES:
        progress.warn(f"warning: the delayed-data certificate at {max_age_ms:g} ms is too large to solve "
                         f"here ({scenario.n_vehicles} vehicles); not checked")
        return
    g1, g2 = scenario.discrete_observer_gains()
    dc = delay_certificate(scenario.law, scenario.dt_s, g1, g2, max_age_ms)
    if not dc.stable:
        raise PreflightError(f"decentralised flight is not certified with neighbour data up to {max_age_ms:g} ms "
                             f"old ({dc.line()}): lower --max-age-ms or the gains; nothing armed")
    progress.message(f"certified: {dc.line()}")


def run_agent(mission: Mission, options: AgentOptions, progress: Progress | None = None) -> AgentSummary:
    progress = progress or Progress()
    N = mission.n_vehicles
    if not 1 <= options.vehicle <= N:
        raise MissionError(f"--vehicle {options.vehicle}: the mission has vehicles 1..{N}")
    if options.lockstep and (options.drop or options.delay_ms):
        raise MissionError("--drop and --delay-ms inject faults in real time; they cannot be used with --lockstep")
    if mission.setpoint.anti_windup != "none":
        from swarm_mav.agent.row import GOVERNOR_MESSAGE

        raise MissionError(GOVERNOR_MESSAGE, path=mission.path, field="setpoint.anti_windup")
    scenario = preflight_mission(mission, bool(options.connect), False, progress)
    max_age_ms = _max_age_ms(scenario, options, progress)
    options = replace(options, max_age_ms=max_age_ms)
    check_delay(scenario, max_age_ms, progress)
    sysid = int(mission.vehicles.sysids[options.vehicle - 1])
    summary = AgentSummary(mission.name, sysid, "completed")
    recorder = live = None
    if options.live is not None and not (options.record and options.out_dir is not None):
        raise PreflightError("--live serves the agent's flight record: it needs the record (an output directory)")
    if options.record and options.out_dir is not None:
        recorder, live = _open_record(Path(options.out_dir) / "run.mcap", mission, scenario, options, progress)
        summary.record = str(Path(options.out_dir) / "run.mcap")
    try:
        with _stop_on_signals() as stop:
            _fly(mission, scenario, options, progress, summary, recorder, stop.is_set)
    finally:
        if recorder is not None:
            from swarm_mav.live.session import close_record_with_view

            close_record_with_view(recorder, live)
    if options.out_dir is not None:
        _write_summary(Path(options.out_dir), summary)
    return summary


def _open_record(path: Path, mission: Mission, scenario: Scenario, options: AgentOptions,
                 progress: Progress) -> tuple[Any, Any]:
    """This agent's run.mcap. The live painter (scene and status for Foxglove) only with --live:
    painting every tick cost a quarter of an agent's CPU, a dozen agents share the machine, and
    neither the merged fleet record nor the report reads what it paints."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if options.live is None:
        from swarm_mav.record.writer import FlightRecorder

        return FlightRecorder(path, mission.text, source="agent"), None
    from swarm_mav.live.session import open_record_with_view

    return open_record_with_view(path, mission.text, scenario, source="agent", say=progress.message,
                                 live=options.live, live_wait_s=options.live_wait_s,
                                 keep=np.array([options.vehicle - 1]))


def _write_summary(out: Path, s: AgentSummary) -> None:
    r = s.result
    d: dict[str, Any] = {"sysid": s.sysid, "reason": s.reason, "fault": s.fault, "lost": s.lost,
                         "end_problems": s.end_problems, "states_received": s.states_received,
                         "states_dropped": s.states_dropped}
    if r is not None:
        d.update(ticks=r.ticks, cpu_s=r.cpu_s, t_s=r.t_s, lost_at_s={str(k): v for k, v in r.lost_at_s.items()},
                 age_median_s=float(np.median(r.ages_s)) if r.ages_s else None,
                 age_max_s=float(np.max(r.ages_s)) if r.ages_s else None)
    (out / "agent.json").write_text(json.dumps(d) + "\n", encoding="utf-8")


# --------------------------------------------------------------------------- the flight

@dataclass
class _Ctx:
    """What the phases share: the fleet view over Zenoh, and how to tell the others our phase."""

    mission: Mission
    options: AgentOptions
    progress: Progress
    station: Station
    bus: Bus
    roster: Roster
    sysid: int
    stop: Callable[[], bool]
    record_event: Callable[..., None]
    phase: str = "waiting"
    start_ms: int | None = None
    lost: tuple[int, ...] = ()
    operator: str | None = None  # the last operator command heard: start | hold | land
    operator_id: str = ""
    reason: str = ""
    early: list[StateMessage] = field(default_factory=list)  # neighbour states that came before the formation
    _status_wall: float = -1e9

    def status(self, phase: str | None = None, lost: list[int] | None = None, *, force: bool = True) -> None:
        if phase is not None:
            self.phase = phase
        if lost is not None:
            self.lost = tuple(lost)
        now = time.monotonic()
        if force or now - self._status_wall >= 0.25:
            self._status_wall = now
            self.bus.publish_status(Status(self.sysid, self.roster.mission_hash, self.phase, self.start_ms,
                                           self.lost, self.operator_id, self.reason))

    def obey(self, command: str, command_id: str) -> None:
        """An operator command: remembered, and acknowledged in the next status."""
        if command_id != self.operator_id:
            self.operator, self.operator_id = command, command_id
            self.record_event("operator", f"the operator says {command}")
            self.status()

    def handle(self, events: list[BusEvent]) -> None:
        for ev in events:
            if ev.kind == "state":
                self.early.append(ev.payload)  # a neighbour already at tick 0: kept for the formation loop
            elif ev.kind == "status":
                self.roster.saw_status(ev.payload)
            elif ev.kind == "alive":
                self.roster.saw_liveliness(ev.sysid, bool(ev.payload))
            elif ev.kind == "operator":
                self.obey(ev.payload["command"], ev.payload["id"])

    def wait(self, done: Callable[[], bool], timeout_s: float, what: str,
             each: Callable[[], None] | None = None) -> None:
        """Pump the vehicle and the bus until done(); LinkTimeout / Interrupted otherwise."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.stop():
                raise Interrupted(f"{what}: interrupted by the operator")
            if self.operator in ("hold", "land"):
                raise Interrupted(f"{what}: the operator said {self.operator}")
            if time.monotonic() > deadline:
                raise LinkTimeout(f"{what}: not within {timeout_s:g} s")
            self.station.pump(0.005)
            self.handle(self.bus.events(0.0))
            if each is not None:
                each()
            self.status(force=False)


def _agree(ctx: _Ctx) -> None:
    """Every vehicle's agent present, all flying this mission file: else refuse before arming."""
    r = ctx.roster

    def agreed() -> bool:
        if r.mismatches():
            sid, other = min(r.mismatches().items())
            raise PreflightError(f"mission mismatch: the agent of vehicle sysid {sid} flies mission file "
                                 f"{other[:12]}, this agent (sysid {ctx.sysid}) {r.mission_hash[:12]} "
                                 f"({ctx.mission.path or ctx.mission.name}): nothing armed")
        if r.out():
            sid, why = min(r.out().items())
            raise PreflightError(f"the agent of vehicle sysid {sid} stopped before take-off ({why}): nothing armed")
        return not r.missing()

    try:
        ctx.wait(agreed, ctx.options.agree_timeout_s, "waiting for every vehicle's agent")
    except LinkTimeout:
        raise PreflightError(f"no agent for vehicle sysid {r.missing()} within {ctx.options.agree_timeout_s:g} s: "
                             "nothing armed") from None
    if ctx.options.wait_operator:
        ctx.progress.message("mission agreed by every agent; waiting for `swarm-mav fleet start`")
        ctx.wait(lambda: ctx.operator == "start", 24 * 3600.0, "waiting for the operator's start")


def _common_offset(station: Station, sysid: int) -> tuple[int, str]:
    """time_boot_ms -> the shared clock (ms): SYSTEM_TIME's UTC, else this computer's UTC on arrival."""
    utc = station.fleet.get(sysid).utc_minus_boot_ms
    if utc is not None:
        return int(utc), "SYSTEM_TIME"
    s = station.latest[sysid]
    return round((time.time() - (time.monotonic() - s.t_recv_s)) * 1000.0) - s.time_boot_ms, "receive time"


def _barrier(ctx: _Ctx, offset_ms: int) -> int:
    """Airborne and ready: propose mission time 0 and wait until every agent is ready. Returns the
    agreed mission time 0 on the shared clock. Until then each step of the vehicle is answered
    with the hold stream; in lockstep the sample at time 0 is left for tick 0's setpoint."""
    station, me = ctx.station, ctx.sysid
    period = max(1, round(1000.0 / ctx.mission.control_rate_hz))
    now_ms = station.latest[me].time_boot_ms + offset_ms
    ctx.start_ms = (now_ms // period) * period + START_MARGIN_MS  # on the telemetry grid (lockstep: exact)
    ctx.status("airborne")
    r = ctx.roster

    def ready() -> bool:
        if r.out():
            sid, why = min(r.out().items())
            raise PreflightError(f"the agent of vehicle sysid {sid} is out before the formation ({why})")
        if r.token_gone:
            raise PreflightError(f"the agent of vehicle sysid {sorted(r.token_gone)} vanished before the formation")
        return r.all_ready()

    ctx.wait(ready, ctx.options.agree_timeout_s + ctx.options.climb_timeout_s, "waiting for every agent airborne")
    return r.start_ms(ctx.start_ms)


def _wait_for_time0(ctx: _Ctx, t0_ms: int, offset_ms: int, p_of: Callable[[], np.ndarray],
                    mhash: bytes, n: int) -> None:
    """Until the first sample at or after mission time 0: keep the vehicle fed and tell the
    neighbours where it is (phi = vd_hat = 0, the initial state), so that tick 0 has fresh data."""
    station, me = ctx.station, ctx.sysid
    if ctx.options.lockstep:
        station.set_ticking(False)  # from here every step is answered by hand, the one at time 0 by tick 0
    seen = -1
    zero = np.zeros(n)

    def arrived() -> bool:
        nonlocal seen
        tb = station.latest[me].time_boot_ms
        if tb == seen:
            return False
        seen = tb
        t = (tb + offset_ms - t0_ms) / 1000.0
        if t >= 0:
            return True
        ctx.bus.publish_state(StateMessage(me, 0, t, p_of(), zero, zero, 3, mhash))
        if ctx.options.lockstep and station.stream is not None:
            station.link.send_setpoints(station.stream)  # "step done" for a step before time 0
        return False

    ctx.wait(arrived, (t0_ms - station.latest[me].time_boot_ms - offset_ms) / 1000.0 + ctx.options.connect_timeout_s,
             "waiting for mission time 0")


def _connect(mission: Mission, options: AgentOptions, progress: Progress, station: Station) -> MissionFrame:
    sysid = station.sysids[0]
    events, _ = wait_heartbeats(station.link, [sysid], options.connect_timeout_s, names={sysid: str(options.vehicle)})
    station.fleet.fold(events)
    identify(station, telemetry_rate_hz=mission.link.telemetry_rate_hz, timeout_s=options.connect_timeout_s)
    station.track_addresses = False
    o = mission.vehicles.origin
    frame = MissionFrame(Geodetic(o.lat_deg, o.lon_deg, o.alt_m))
    lat, lon, alt = station.fleet.get(sysid).local_origin  # type: ignore[misc]
    frame.set_vehicle_origin(sysid, Geodetic(lat, lon, alt))
    _check_positions(station, frame, mission)
    autopilot = station.fleet.get(sysid).autopilot
    progress.message(f"agent of vehicle {options.vehicle} (sysid {sysid}, {autopilot}) connected")
    return frame


def _fly(mission: Mission, scenario: Scenario, options: AgentOptions, progress: Progress,
         summary: AgentSummary, recorder: Any, stop: Callable[[], bool]) -> None:
    index = options.vehicle - 1
    sysid = summary.sysid
    sysids = [int(s) for s in mission.vehicles.sysids]
    run_rec = RunRecorder(recorder, [sysid]) if recorder is not None else None

    def record_event(kind: str, text: str, sid: int | None = None) -> None:
        if run_rec is not None:
            run_rec.event(kind, text, sid)
        if kind in ("link", "fault", "warning", "operator", "phase"):
            progress.warn(f"[{kind}] {text}")

    graph = scenario.graph
    in_nbrs = [sysids[j] for j in graph.neighbours(index)]
    faults = Faults(options.drop, options.delay_ms / 1000.0, seed=options.seed + sysid)
    conf = zenoh_config(options.zenoh or ("tcp/127.0.0.1:7447",), mode=options.zenoh_mode)
    bus = Bus(conf, mission_key(mission.name), sysid, in_nbrs, faults=faults, reliable_state=options.lockstep)
    connect = options.connect or f"udpin:127.0.0.1:{14540 + index}"
    link = open_link("pymavlink", [connect], on_frame=run_rec.on_frame if run_rec is not None else None)
    roster = Roster(sysids, sysid, hashlib.sha256(mission.text.encode("utf-8")).hexdigest())
    try:
        with link:
            station = Station(link, Fleet(), [sysid], lockstep=options.lockstep, stop=stop)
            if run_rec is not None:
                station.listen(positions=run_rec.on_positions, after_pump=run_rec.flush_raw)
            ctx = _Ctx(mission, options, progress, station, bus, roster, sysid, stop, record_event)
            _phases(ctx, scenario, summary, run_rec, in_nbrs)
    finally:
        summary.states_received, summary.states_dropped = bus.received, bus.faults.dropped
        bus.close()


def _phases(ctx: _Ctx, scenario: Scenario, summary: AgentSummary, run_rec: RunRecorder | None,
            in_nbrs: list[int]) -> None:
    """Connect, agree, take off, start together, fly the formation, and always end safely."""
    station, mission, options = ctx.station, ctx.mission, ctx.options
    ctx.status("waiting")
    frame = _connect(mission, options, ctx.progress, station)
    if run_rec is not None:
        run_rec.frame = frame
    airborne = False
    try:
        _agree(ctx)
        ctx.record_event("preflight", f"mission agreed by {len(ctx.roster.sysids)} agents")
        ctx.progress.message(f"arming and taking off to {mission.vehicles.altitude_m:g} m")
        take_off(station, mission.vehicles.altitude_m, arm_timeout_s=options.arm_timeout_s,
                 climb_timeout_s=options.climb_timeout_s, mode_timeout_s=options.mode_timeout_s)
        airborne = True
        enter_offboard(station, mode_timeout_s=options.mode_timeout_s)
        offset_ms, clock_source = _common_offset(station, ctx.sysid)
        t0_ms = _barrier(ctx, offset_ms)
        p_of = lambda: frame.to_mission(np.array([ctx.sysid]), station.latest[ctx.sysid].xyz[None])[0]
        _wait_for_time0(ctx, t0_ms, offset_ms, p_of, mission_hash(mission.text), scenario.dimension)
    except SwarmMavError as exc:
        interrupted = isinstance(exc, Interrupted)
        summary.reason, summary.fault = ("interrupted", None) if interrupted else ("refused", str(exc))
        ctx.reason = str(exc)
        ctx.status("refused" if not interrupted else "done")
        ctx.record_event("fault", str(exc))
        station.finish_uninterruptible()  # the way down runs to the end
        if airborne:
            summary.end_problems += end_flight(station, station.sysids, _end_action(ctx),
                                               timeout_s=options.end_timeout_s)
        else:
            summary.end_problems += disarm_on_ground(station, station.sysids, timeout_s=options.climb_timeout_s)
        return
    ctx.status("formation")
    ctx.record_event("phase", "formation control starts")
    result = AgentResult("fault", "the formation loop failed")
    try:
        result = _formation(ctx, scenario, frame, run_rec, t0_ms, offset_ms, clock_source)
    finally:  # whatever happened in the loop, the vehicle holds or lands
        station.finish_uninterruptible()
        ctx.reason = result.reason if result.reason == "completed" else (result.fault or result.reason)
        action = _end_action(ctx, result.operator)
        ctx.status("holding" if action == "hold" else "landing", result.lost)
        summary.end_problems += end_flight(station, station.sysids, action, timeout_s=options.end_timeout_s)
    summary.reason, summary.fault, summary.ticks, summary.lost = result.reason, result.fault, result.ticks, result.lost
    summary.result = result
    if result.fault:
        ctx.record_event("fault", result.fault)
    ctx.reason = result.fault or result.reason
    ctx.status("done")


def _end_action(ctx: _Ctx, operator: str | None = None) -> str:
    op = operator or ctx.operator
    return op if op in ("hold", "land") else ctx.mission.safety.end_action


def _formation(ctx: _Ctx, scenario: Scenario, frame: MissionFrame, run_rec: RunRecorder | None,
               t0_ms: int, offset_ms: int, clock_source: str) -> AgentResult:
    station, me, mission = ctx.station, ctx.sysid, ctx.mission
    index = ctx.options.vehicle - 1
    s = station.latest[me]
    p0 = frame.to_mission(np.array([me]), s.xyz[None])
    boot0 = np.array([t0_ms - offset_ms], dtype=np.int64)
    folder = SampleFolder(boot0, np.array([s.time_boot_ms]), p0)
    z_ref = float(frame.offsets(np.array([me]))[0, 2] - mission.vehicles.altitude_m)
    row = RowCore(scenario, index, z_ref_m=z_ref)
    flavour = station.fleet.get(me).autopilot
    if run_rec is not None:
        run_rec.control_start(boot0_ms=boot0, start_ms=folder.last_ms, p0=folder.p, z_ref_m=np.array([z_ref]),
                              offsets=frame.offsets(np.array([me])), clock_source=clock_source, flavours=[flavour])
    sysids = np.array(ctx.roster.sysids, dtype=np.int64)
    buffer = NeighbourBuffer([int(sysids[j]) for j in row.in_neighbours()], ctx.options.max_age_s)
    for msg in ctx.early[-64 * len(buffer.sysids) - 1:]:
        buffer.put(msg)
    loop = AgentLoop(station, ctx.bus, ctx.roster, row, frame, folder, sysids,
                     type_mask_for(flavour, mission.setpoint.mode), mission_hash(mission.text),
                     mission.duration_s, mission.safety.link_timeout_s,
                     (mission.safety.geofence_radius_m, mission.safety.max_altitude_m),
                     mission.safety.min_separation_m, ctx.options.lockstep, ctx.stop, buffer,
                     on_tick=run_rec.tick if run_rec is not None else None, on_event=ctx.record_event,
                     publish_status=lambda phase, lost: ctx.status(phase, lost), on_operator=ctx.obey,
                     period_s=scenario.dt_s)
    return loop.run()
