"""`run`: fly a mission over MAVLink, from pre-flight checks to a safe end.

Order of business: certificate and link budget before any socket; connect and identify; the
pre-flight checks (every vehicle present, origins known, positions valid and inside the fence);
the operator's confirmation for vehicles that are not our mock; take-off; formation control; and
on every way out (mission end, Ctrl-C, SIGTERM, a fault) hold or land, stop streaming, summary.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.coordinator import mockproc
from swarm_mav.coordinator.fleet import Fleet, VehicleState
from swarm_mav.coordinator.fleetlink import mock_arg_lists, open_fleet_link, truth_files
from swarm_mav.coordinator.loop import ClockStart, ControlLoop, LoopResult
from swarm_mav.coordinator.mockproc import MockProcess
from swarm_mav.coordinator.phases import (
    disarm_on_ground,
    end_flight,
    enter_offboard,
    identify,
    listen_for_clashes,
    take_off,
)
from swarm_mav.coordinator.placement import Placement
from swarm_mav.coordinator.progress import PrearmNotice, Progress
from swarm_mav.coordinator.recording import RunRecorder
from swarm_mav.coordinator.station import Station
from swarm_mav.errors import Interrupted, LinkError, PreflightError, SwarmMavError
from swarm_mav.flight import FlightCore
from swarm_mav.link.base import wait_heartbeats
from swarm_mav.link.budget import link_budget
from swarm_mav.link.events import StatusText
from swarm_mav.link.frames import Geodetic, MissionFrame
from swarm_mav.link.masks import type_mask_for
from swarm_mav.link.packing import LOOPBACK_DATAGRAM
from swarm_mav.link.ports import free_port_block
from swarm_mav.mission import Mission
from swarm_mav.report.run_outputs import run_outputs
from swarm_mav.report.tick_budget import BudgetSummary
from swarm_mav.safety import geofence, min_separation
from swarm_mav.scenario import Scenario, build_scenario
from swarm_mav.vehicle_key import describe_vehicle, describe_vehicles

__all__ = ["RunOptions", "RunSummary", "run_mission"]



@dataclass(frozen=True)
class RunOptions:
    out_dir: Path | None = None
    connect: bool = False  # fly the mission's connection strings instead of the built-in mock
    lockstep: bool = False
    speedup: float | None = None
    link: str = "pymavlink"  # 'pymavlink' | 'mavsdk'
    dry_run: bool = False
    signing_key_file: Path | None = None
    yes: bool = False
    mock_args: tuple[str, ...] = ()  # extra sitl-mock arguments (faults, prearm delay)
    connect_timeout_s: float = 15.0
    wait_max_s: float = 180.0  # how long a heartbeating vehicle may take to get ready (EKF, pre-arm)
    arm_timeout_s: float = 60.0
    climb_timeout_s: float = 90.0
    mode_timeout_s: float = 10.0
    end_timeout_s: float = 10.0
    record: bool = True
    figures: bool = True
    live: str | None = None  # --live HOST:PORT: serve the record's channels over Foxglove WebSocket
    live_wait_s: float = 0.0  # --live-wait: hold the start until a viewer subscribes (at most this long)
    confirm: Callable[[str], bool] | None = None  # asks the operator; default reads stdin
    cpu_placement: str = "auto"  # 'auto' | 'off' (the scheduler decides) | 'pin': _placement, coordinator/placement.py


@dataclass
class RunSummary:
    mission: str
    reason: str  # completed | interrupted | fault | refused
    fault: str | None = None
    ticks: int = 0
    late_ticks: int = 0
    tick_budget: BudgetSummary | None = None  # real time only
    periods: int = 0  # real time: control periods of wall time; those without a tick are periods - ticks
    achieved_rate_hz: float = 0.0
    final_formation_error_m: float | None = None
    lost: list[int] = field(default_factory=list)
    end_problems: list[str] = field(default_factory=list)
    out_dir: str | None = None
    metrics: dict[str, Any] | None = None
    record: str | None = None
    result: LoopResult | None = field(default=None, repr=False)
    safety: dict[str, Any] = field(default_factory=dict)  # FlightCore.filter_stats.metrics()
    acted: list[Any] = field(default_factory=list, repr=False)  # FlightCore.filter_log

    @property
    def exit_code(self) -> int:
        return 0 if self.reason in ("completed", "interrupted") and not self.end_problems else 1

    def text(self) -> str:
        lines = [f"mission {self.mission}: {self.reason}" + (f" ({self.fault})" if self.fault else "")]
        of = (f" of {self.periods} control periods ({self.periods - self.ticks} without a tick: no new telemetry, "
              f"or the loop behind)" if self.periods else "")
        lines.append(f"  ticks {self.ticks}{of}, late {self.late_ticks}, loop {self.achieved_rate_hz:.1f} Hz")
        if self.tick_budget is not None:
            lines.append(f"  {self.tick_budget.line()}")
            bursts = self.tick_budget.burst_line()
            if bursts:
                lines.append(f"  {bursts}")
        if self.final_formation_error_m is not None:
            lines.append(f"  final formation error {self.final_formation_error_m:.3g} m")
        if self.lost:
            lines.append(f"  vehicles lost: {describe_vehicles(self.lost)}")
        for p in self.end_problems:
            lines.append(f"  end: {p}")
        if self.out_dir:
            lines.append(f"  output: {self.out_dir}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- pre-flight

def preflight_mission(mission: Mission, connect: bool, signing: bool, progress: Progress) -> Scenario:
    """Checks that need no vehicle: the certificate and the link budget."""
    scenario = build_scenario(mission, check=False)
    cert = scenario.certificate
    try:
        cert.raise_for_problems()
    except SwarmMavError as exc:
        raise PreflightError(f"{mission.path or mission.name}: the stability certificate fails, nothing "
                             f"will be armed: {exc}") from None
    for w in cert.warnings:
        progress.warn(f"warning: {w}")
    if mission.link.baud or mission.link.bandwidth_bytes_s:
        budget = link_budget(mission.n_vehicles, control_rate_hz=mission.control_rate_hz,
                             telemetry_rate_hz=mission.link.telemetry_rate_hz, signed=signing,
                             baud=mission.link.baud, bandwidth_bytes_s=mission.link.bandwidth_bytes_s)
        if budget.warning:
            if connect:
                raise PreflightError(budget.message())
            progress.warn(f"warning: {budget.message()}")
    return scenario


def _check_positions(station: Station, frame: MissionFrame, mission: Mission) -> np.ndarray:
    sysids = np.array(station.sysids)
    xyz = np.stack([station.latest[s].xyz for s in station.sysids])
    p = frame.to_mission(sysids, xyz)
    if not np.isfinite(p).all():
        bad = sysids[~np.isfinite(p).all(axis=1)].tolist()
        raise PreflightError(f"invalid (non-finite) position from vehicle {describe_vehicles(bad)}")
    fence = geofence(p, mission.safety.geofence_radius_m, mission.safety.max_altitude_m)
    if fence.any:
        bad = sysids[fence.outside].tolist()
        raise PreflightError(f"vehicle {describe_vehicles(bad)} is outside the geofence "
                             f"({mission.safety.geofence_radius_m:g} m about the mission origin)")
    return p


def _summary_table(station: Station, p: np.ndarray, mission: Mission) -> str:
    rows = [f"Pre-flight summary for mission {mission.name!r} ({len(station.sysids)} vehicles, "
            f"{mission.setpoint.mode} setpoints, limits {mission.setpoint.max_accel_mps2:g} m/s^2 / "
            f"{mission.setpoint.max_speed_mps:g} m/s, take-off to {mission.vehicles.altitude_m:g} m):"]
    for s, pi in zip(station.sysids, p):
        v = station.fleet.get(s)
        rows.append(f"  {_vehicle_column(s)}  {v.autopilot:<9} mode {v.mode:<12} at N {pi[0]:8.2f} E {pi[1]:8.2f} m")
    rows.append(f"  minimum separation now {min_separation(p):.2f} m; end action: {mission.safety.end_action}")
    return "\n".join(rows)


def _vehicle_column(key: int) -> str:
    net, sid = divmod(int(key), 256)
    return f"sysid {sid:3d}" if net == 0 else f"net {net} sysid {sid:3d}"


def _ask(question: str) -> bool:
    if not sys.stdin or not sys.stdin.isatty():
        return False
    try:
        return input(question + " [y/N] ").strip().lower() in ("y", "yes")
    except EOFError:
        return False


# --------------------------------------------------------------------------- plumbing

@contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """Ctrl-C and SIGTERM set a flag that the loop checks each tick, so a signal never lands in
    the middle of a send and the end phase always runs."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: object) -> None:
        if stop.is_set():  # a second Ctrl-C: the end phase is already running; say so
            print("\nswarm-mav: already stopping (holding / landing the vehicles)", file=sys.stderr)
        stop.set()

    for sig in previous:
        signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def _mock_args(mission: Mission, options: RunOptions, gcs_port: int | None,
               network: int | None = None) -> list[str]:
    count = mission.n_vehicles if network is None else len(mission.vehicles.networks[network].sysids)
    args = ["--vehicles", str(count), "--autopilot", mission.vehicles.autopilot,
            "--rate-hz", f"{mission.link.telemetry_rate_hz:g}", "--no-velocity"]
    if network is not None:
        args += ["--network", str(network)]
    if gcs_port is not None:
        # the network behind one port, frames packed (sitl_mock.router): a step's telemetry in one
        # datagram and its setpoints in one, so a lockstep step wakes the mock once, not once per vehicle
        args += ["--gcs-port", str(gcs_port), "--router", "--max-datagram", str(LOOPBACK_DATAGRAM)]
    # The built-in vehicles can do what the mission allows: the paper missions command far more
    # than a real multirotor's 5 m/s^2 (and their tilt), and fidelity to `simulate` needs that.
    sp = mission.setpoint
    args += ["--max-accel", f"{sp.max_accel_mps2:g}", "--max-speed", f"{max(sp.max_speed_mps, 12.0):g}"]
    tilt_deg = math.degrees(math.atan2(sp.max_accel_mps2, 9.80665)) + 1.0
    if tilt_deg > 45.0:
        args += ["--max-tilt-deg", f"{min(tilt_deg, 89.0):.1f}"]
    if mission.path:
        args += ["--mission", mission.path]
    truth = truth_files(mission, options.out_dir)
    if truth:
        args += ["--truth-out", str(truth[network or 0])]
    if not options.lockstep and len(mission.vehicles.networks) >= 2:  # (as _mock_policy)
        args += list(mockproc.REALTIME_ARGS)
    if options.lockstep:
        args.append("--lockstep")
    elif options.speedup:
        args += ["--speedup", f"{options.speedup:g}"]
    if options.signing_key_file is not None:
        args += ["--signing-key", str(options.signing_key_file)]
    return args + list(options.mock_args)


LZ4_ABOVE_VEHICLES = 255  # more than one network's worth
# lockstep: the writer beside the mock at nice 10, so the mock preempts it (docs/performance.md, 8th session)
LOCKSTEP_WRITER_POLICY = "nice10@others"


def _mock_policy(mission: Mission, options: RunOptions) -> str | None:
    """How the built-in mock's processes are scheduled (coordinator/mockproc.py): real time over
    several networks, mockproc.REALTIME_POLICY; otherwise the scheduler's defaults (lockstep: _placement)."""
    several = len(mission.vehicles.networks) >= 2
    return mockproc.REALTIME_POLICY if several and not options.lockstep else None


def _placement(mission: Mission, options: RunOptions, mocks: list[MockProcess], recorder: Any,
               progress: Progress) -> Placement | None:
    """Where the processes of a run on the built-in mock sit on the CPUs (coordinator/placement.py).
    Lockstep on one network (`auto`, the default, or `pin`; `pin` on several too): the control loop
    on a CPU of its own, the mock and the record's writer (nice 10) on the others. The loop
    and the mock take turns, so the writer fills the mock's CPU between steps instead of preempting
    the loop. Real time over several networks, `pin` only: the mocks on the other CPUs, the writer
    at idle priority, raised while it is far behind."""
    several = len(mission.vehicles.networks) >= 2  # (a one-network mission has networks == ())
    if options.lockstep:
        wanted = options.cpu_placement == "pin" or (options.cpu_placement == "auto" and not several)
    else:
        wanted = options.cpu_placement == "pin" and several
    if not wanted or options.connect or not mocks:
        return None
    writer = getattr(recorder, "child_pid", None)
    placement = Placement([m.pid for m in mocks if m.pid is not None], [] if writer is None else [writer],
                          writer_policy=LOCKSTEP_WRITER_POLICY if options.lockstep else None)
    progress.message(placement.describe())
    on_backlog = getattr(recorder, "on_backlog", None)
    if placement.idle and on_backlog is not None:  # a writer far behind: normal priority until it caught up
        on_backlog(placement.raise_writer)
    return placement


def record_compression(mission: Mission) -> str:
    """zstd, or lz4 for a swarm larger than one network: at 1,000 vehicles the record is about
    0.7 MB of JSON a tick, and zstd (level 3, the mcap library's) took 11 ms of the writer's CPU a
    tick for it, lz4 about 3 ms (benchmarks/bench_scale_run.py). Both are Foxglove-readable."""
    return "lz4" if mission.n_vehicles > LZ4_ABOVE_VEHICLES else "zstd"


def _free_udp_base(n: int) -> int:
    """A base port with n consecutive free loopback UDP ports (PX4-style per-vehicle ports)."""
    import socket

    try:
        return free_port_block(socket.SOCK_DGRAM, n)[0]
    except OSError as exc:
        raise LinkError(str(exc)) from None


# --------------------------------------------------------------------------- the run

def run_mission(mission: Mission, options: RunOptions, progress: Progress | None = None) -> RunSummary:
    progress = progress or Progress()
    signing_key = None
    if options.signing_key_file is not None:
        from swarm_mav.link.codec import load_signing_key

        signing_key = load_signing_key(str(options.signing_key_file))
    scenario = preflight_mission(mission, options.connect, signing_key is not None, progress)
    out_dir = Path(options.out_dir) if options.out_dir is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    recorder = live = None
    if options.live is not None and not (options.record and out_dir is not None):
        raise PreflightError("--live serves the flight record's channels: it needs the record (an output directory)")
    if options.record and out_dir is not None:
        from swarm_mav.live.session import close_record_with_view, open_record_with_view

        # The writer runs in a (forked, Linux) child process unless a live server needs it here: its
        # JSON and MCAP work then never takes the control loop's GIL. A lockstep run waits for a busy
        # writer (nothing is real time there) rather than dropping records.
        in_child = options.live is None and sys.platform.startswith("linux")
        recorder, live = open_record_with_view(out_dir / "run.mcap", mission.text, scenario, source="run",
                                               say=progress.message, live=options.live,
                                               live_wait_s=options.live_wait_s,
                                               mode="process" if in_child else "thread",
                                               drop_when_full=not options.lockstep,
                                               compression=record_compression(mission))
    try:
        with _stop_on_signals() as stop:
            summary = _fly(mission, scenario, options, progress, signing_key, recorder, stop)
    finally:
        if recorder is not None:
            if backlog := getattr(recorder, "backlog_bytes", 0):
                progress.message(f"finishing the record: its writer has {backlog / 1e6:.1f} MB to catch up on")
            stats = close_record_with_view(recorder, live)
            _say_record_backlog(stats, progress)
    if recorder is not None:
        summary.record = str(out_dir / "run.mcap")  # type: ignore[operator]
    return summary


def _say_record_backlog(stats: Any, progress: Progress) -> None:
    """How far the record's writer fell behind (its spool, record/child.py), and what it dropped."""
    if stats.spooled_batches:
        progress.message(f"the record's writer fell behind: {stats.spooled_batches} batches, at most "
                         f"{stats.spool_peak_bytes / 1e6:.1f} MB, waited in memory"
                         + (f" (it ran at normal priority {stats.writer_behind} times)" if stats.writer_behind else "")
                         + f"; it finished the record {stats.close_s:.1f} s after the flight")
    if stats.dropped:
        progress.warn(f"warning: the flight record dropped {stats.dropped} records "
                      f"({stats.dropped_by_kind}): its writer fell behind by more than the backlog "
                      f"kept in memory for it")


def _fly(mission: Mission, scenario: Scenario, options: RunOptions, progress: Progress,
         signing_key: bytes | None, recorder: Any, stop: threading.Event) -> RunSummary:
    summary = RunSummary(mission.name, "completed", out_dir=str(options.out_dir) if options.out_dir else None)
    sysids = list(mission.vehicles.keys)  # (network, sysid) keys; network 0's are its sysids
    names = {s: f"{i + 1}" for i, s in enumerate(sysids)}

    run_rec = RunRecorder(recorder, sysids) if recorder is not None else None

    def record_event(kind: str, text: str, sysid: int | None = None) -> None:
        if run_rec is not None:
            run_rec.event(kind, text, sysid)

    def on_mode(v: VehicleState, old: str, new: str) -> None:
        record_event("mode", f"{describe_vehicle(v.sysid)}: {old} -> {new}", v.sysid)

    prearm = PrearmNotice(progress)

    def on_text(v: VehicleState, st_: StatusText) -> None:
        record_event("statustext", st_.text, v.sysid)
        if not v.armed and prearm.offer(v.sysid, st_.text):
            return  # an expected refusal while the EKF settles: one line per distinct text
        if st_.severity <= 4:  # warning and worse reach the operator
            progress.warn(f"vehicle {describe_vehicle(v.sysid)}: {st_.text}")

    on_frame = run_rec.on_frame if run_rec is not None else None

    link, mock_ports = open_fleet_link(mission, options.link, options.connect, signing_key, on_frame,
                                       _free_udp_base)
    fleet = Fleet(on_mode_change=on_mode, on_statustext=on_text)
    mocks: list[MockProcess] = []
    with link:
        try:
            if not options.connect:  # one mock process per network, each on its network's port
                for args in mock_arg_lists(link, mock_ports,
                                           lambda port, net: _mock_args(mission, options, port, net)):
                    mocks.append(MockProcess(args, policy=_mock_policy(mission, options)))
                    mocks[-1].__enter__()
            station = Station(link, fleet, sysids, lockstep=options.lockstep, dry_run=options.dry_run,
                              stop=stop.is_set, patience_s=options.wait_max_s,
                              silence_s=options.connect_timeout_s, notify=progress.message)
            if run_rec is not None:
                station.listen(positions=run_rec.on_positions, after_pump=run_rec.flush_raw)
            placement = _placement(mission, options, mocks, recorder, progress)
            try:
                _fly_connected(station, mission, scenario, options, progress, summary, names, stop,
                               run_rec, record_event)
            finally:
                if placement is not None:
                    placement.restore()
        finally:
            for mock in mocks:
                mock.stop()  # it writes its truth file as it exits
    if summary.result is not None and summary.result.t:
        _outputs(summary, scenario, options)
    return summary


def _outputs(summary: RunSummary, scenario: Scenario, options: RunOptions) -> None:
    """Metrics (and, with an output directory, metrics.json and figures), scored on the embedded
    mock's true velocity when there is one."""
    truth = [] if options.connect else truth_files(scenario.mission, options.out_dir)
    summary.metrics = run_outputs(scenario, summary.result, truth=truth, out_dir=options.out_dir,
                                  figures=options.figures, safety=summary.safety, acted=summary.acted)
    summary.final_formation_error_m = summary.metrics["formation_error"][-1]


def _fly_connected(station: Station, mission: Mission, scenario: Scenario, options: RunOptions,
                   progress: Progress, summary: RunSummary, names: dict[int, str],
                   stop: threading.Event, run_rec: RunRecorder | None,
                   record_event: Callable[..., None]) -> RunSummary:
    events, _ = wait_heartbeats(station.link, station.sysids, options.connect_timeout_s, names=names)
    station.fleet.fold(events)
    flavours = sorted({station.fleet.get(s).autopilot for s in station.sysids})
    progress.message(f"connected: {len(station.sysids)} vehicles ({', '.join(flavours)}); identifying")
    identify(station, telemetry_rate_hz=mission.link.telemetry_rate_hz, timeout_s=options.connect_timeout_s,
             few_streams=len(mission.vehicles.networks) > 1)
    listen_for_clashes(station)
    dup = station.duplicated_sysids()
    station.track_addresses = False  # checked; the control loop need not build vehicle tables per poll
    if dup:
        sid, why = next(iter(sorted(dup.items())))
        raise PreflightError(f"system id {sid} is used by more than one vehicle ({why}); nothing was armed: "
                             "give every vehicle its own MAV_SYS_ID (PX4) / SYSID_THISMAV (ArduPilot)")
    origin = mission.vehicles.origin
    frame = MissionFrame(Geodetic(origin.lat_deg, origin.lon_deg, origin.alt_m))
    for s in station.sysids:
        lat, lon, alt = station.fleet.get(s).local_origin  # type: ignore[misc]
        frame.set_vehicle_origin(s, Geodetic(lat, lon, alt))
    if run_rec is not None:
        run_rec.frame = frame
    p0 = _check_positions(station, frame, mission)
    table = _summary_table(station, p0, mission)
    if options.connect and not options.dry_run and not options.yes:
        progress.message(table)
        ask = options.confirm or _ask
        if not ask("Arm and fly these vehicles?"):
            raise PreflightError("not confirmed: nothing armed (pass --yes to skip the question)")
    record_event("preflight", table)
    if stop.is_set():
        summary.reason = "interrupted"
        return summary

    # Planar missions hold each vehicle at altitude_m above its own home (mission-frame NED z).
    z_ref = frame.offsets(np.array(station.sysids))[:, 2] - mission.vehicles.altitude_m
    airborne = False
    if not options.dry_run:
        try:
            progress.message(f"arming and taking off to {mission.vehicles.altitude_m:g} m")
            take_off(station, mission.vehicles.altitude_m, arm_timeout_s=options.arm_timeout_s,
                     climb_timeout_s=options.climb_timeout_s, mode_timeout_s=options.mode_timeout_s)
            airborne = True
            enter_offboard(station, mode_timeout_s=options.mode_timeout_s)
            progress.message("all vehicles in offboard control: formation control starts")
        except SwarmMavError as exc:
            interrupted = isinstance(exc, Interrupted)
            summary.reason, summary.fault = ("interrupted", None) if interrupted else ("refused", str(exc))
            record_event("fault", str(exc))
            station.finish_uninterruptible()  # the way down must run to the end, whatever the operator presses
            summary.end_problems += disarm_on_ground(station, station.sysids, timeout_s=options.climb_timeout_s) \
                if not airborne else end_flight(station, station.sysids, mission.safety.end_action,
                                                timeout_s=options.end_timeout_s)
            return summary
        record_event("phase", "formation control starts")

    from swarm_mav.control.assignment import describe_assignment

    for line in describe_assignment(scenario.assignment, mission.formation.assign or "auto"):
        progress.message(line)
    flavours = [station.fleet.get(s).autopilot for s in station.sysids]
    type_mask = np.array([type_mask_for(f, mission.setpoint.mode) for f in flavours], dtype=np.int64)
    core = FlightCore(scenario, z_ref_m=z_ref, sysids=np.array(station.sysids), type_mask=type_mask)

    def on_start(start: ClockStart) -> None:
        if run_rec is not None:
            run_rec.control_start(boot0_ms=start.boot0_ms, start_ms=start.start_ms, p0=start.p0, z_ref_m=z_ref,
                                  offsets=frame.offsets(np.array(station.sysids)), clock_source=start.clock_source,
                                  flavours=start.flavours)
            run_rec.assignment(scenario.assignment)
            run_rec.defer(True)  # from here the loop records each tick's traffic after sending its setpoints

    loop_obj = ControlLoop(station, core, frame, duration_s=mission.duration_s, rate_hz=mission.control_rate_hz,
                           lockstep=options.lockstep, dry_run=options.dry_run, progress=progress,
                           link_timeout_s=mission.safety.link_timeout_s,
                           geofence_radius_m=mission.safety.geofence_radius_m,
                           max_altitude_m=mission.safety.max_altitude_m,
                           min_separation_m=mission.safety.min_separation_m, on_start=on_start,
                           on_tick=run_rec.tick if run_rec is not None else None,
                           on_event=record_event)
    try:
        result = loop_obj.run()
    except SwarmMavError as exc:
        result = LoopResult("fault", fault=str(exc))
    finally:
        if run_rec is not None:
            run_rec.defer(False)
        station.finish_uninterruptible()  # the way down must run to the end, whatever the operator presses
        if not options.dry_run:
            progress.message(f"ending: every vehicle to {mission.safety.end_action}")
            summary.end_problems += end_flight(station, station.sysids, mission.safety.end_action,
                                               timeout_s=options.end_timeout_s)
    if options.dry_run:
        progress.message(f"dry run: {result.ticks} ticks of setpoints computed and recorded, none sent")
    summary.reason, summary.fault = result.reason, result.fault
    summary.ticks, summary.late_ticks, summary.periods = result.ticks, result.late_ticks, result.periods
    if result.budget is not None:
        summary.tick_budget = result.budget.summary(late_ticks=result.late_ticks, periods=result.periods)
    summary.achieved_rate_hz, summary.lost = result.achieved_rate_hz, result.lost
    if result.fault:
        progress.warn(f"fault: {result.fault}")
        record_event("fault", result.fault)
    summary.result = result
    summary.safety = core.filter_stats.metrics()
    summary.acted = core.filter_log
    return summary
