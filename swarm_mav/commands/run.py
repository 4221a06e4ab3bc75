"""`swarm-mav run MISSION`: fly a mission over MAVLink.

With no --connect it starts the built-in mock vehicles (one `sitl-mock` process) and flies them;
with --connect it flies the mission's own connection strings (real SITL or hardware), after a
pre-flight summary and the operator's confirmation.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm_mav.errors import MissionError
from swarm_mav.live.options import add_live_arguments

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission YAML file")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="output directory for run.mcap, metrics.json and figures (default: out/<mission name>)")
    parser.add_argument("--connect", action="store_true",
                        help="fly the mission's vehicles.connections (real SITL / hardware) instead of the "
                             "built-in mock")
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--speedup", type=float, metavar="K",
                        help="run the built-in mock K times faster than real time")
    timing.add_argument("--lockstep", action="store_true",
                        help="advance the built-in mock one step per control tick: deterministic and as fast as "
                             "possible")
    parser.add_argument("--link", choices=("pymavlink", "mavsdk"), default="pymavlink",
                        help="link backend (mavsdk: PX4-style vehicles, one connection per vehicle port)")
    parser.add_argument("--dry-run", action="store_true",
                        help="connect and compute, but never arm, change mode or send a setpoint")
    parser.add_argument("--signing-key", type=Path, metavar="FILE",
                        help="MAVLink 2 signing key file: sign every outgoing frame (and the mock checks them)")
    parser.add_argument("--yes", action="store_true", help="do not ask before arming real vehicles")
    parser.add_argument("--mock-arg", action="append", default=[], metavar="ARG",
                        help="extra argument for the built-in sitl-mock, e.g. --mock-arg=--loss=0.2 (repeatable)")
    parser.add_argument("--connect-timeout", type=float, default=15.0, metavar="S",
                        help="seconds a vehicle may stay silent: to its first HEARTBEAT, and between heartbeats "
                             "while it gets ready (default 15)")
    parser.add_argument("--wait-max", type=float, default=180.0, metavar="S",
                        help="seconds a vehicle that keeps heartbeating may take to get ready: its EKF origin "
                             "(ArduCopter: 20-45 s after boot) and pre-arm checks (default 180)")
    parser.add_argument("--no-figures", action="store_true", help="write metrics.json and run.mcap only")
    parser.add_argument("--no-record", action="store_true",
                        help="write no run.mcap (metrics.json and figures still): to measure the recorder's cost")
    parser.add_argument("--cpu-placement", choices=("auto", "off", "pin"), default="auto",
                        help="where a run on the built-in mock puts its processes (Linux, two CPUs or more; see "
                             "docs/performance.md). auto (default): a lockstep run on one network puts the "
                             "control loop on a CPU of its own and the mock and the record's writer (nice 10) "
                             "on the others; "
                             "anything else is left to the scheduler. off: always left to the scheduler. pin: "
                             "that in lockstep on any number of networks too, and a real-time run over several "
                             "networks puts the loop on a CPU of its own, the mocks on the others and the writer "
                             "at idle priority, raised to normal while it is far behind. Either way a writer that "
                             "falls behind loses nothing: up to 1 GiB waits in memory and is written after the flight")
    parser.add_argument("--agents", action="store_true",
                        help="decentralised: one `swarm-mav agent` process per vehicle, talking over a local "
                             "Zenoh router (built-in mock only)")
    parser.add_argument("--agent-arg", action="append", default=[], metavar="ARG",
                        help="with --agents: extra argument for every agent, e.g. --agent-arg=--drop=0.2 (repeatable)")
    add_live_arguments(parser)


def _make_out_dir(out: Path) -> None:
    """Create the output directory up front, so a bad --out fails before any vehicle is touched."""
    if out.exists() and not out.is_dir():
        raise MissionError(f"--out {out}: exists and is not a directory; give a directory for run.mcap, "
                           f"metrics.json and the figures")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MissionError(f"--out {out}: cannot create the output directory: {exc.strerror}") from None


def main(args: argparse.Namespace) -> int:
    from swarm_mav.coordinator.progress import Progress
    from swarm_mav.coordinator.ratewatch import speedup_warning
    from swarm_mav.coordinator.run import RunOptions, run_mission
    from swarm_mav.coordinator.station import STREAM_PERIOD_S
    from swarm_mav.link.rates import mission_rate_warnings
    from swarm_mav.mission import load_mission

    mission = load_mission(args.mission)
    if args.speedup is not None and not args.speedup > 0:
        raise MissionError(f"--speedup must be > 0, got {args.speedup}")
    if args.connect and (args.speedup or args.lockstep):
        raise MissionError("--speedup and --lockstep drive the built-in mock; they cannot be used with --connect")
    if args.lockstep and args.link == "mavsdk":
        raise MissionError("--lockstep needs --link pymavlink: MAVSDK paces its own heartbeats and "
                           "setpoint re-sends by wall time, so it cannot drive the mock step by step")
    if not args.connect_timeout > 0 or args.connect_timeout == float("inf"):
        raise MissionError(f"--connect-timeout must be a number of seconds > 0, got {args.connect_timeout:g}")
    if not args.wait_max > 0 or args.wait_max == float("inf"):
        raise MissionError(f"--wait-max must be a number of seconds > 0, got {args.wait_max:g}")
    out = Path(args.out) if args.out else Path("out") / mission.name
    _make_out_dir(out)
    if args.agents:
        return _run_agents(mission, args, out)
    if args.agent_arg:
        raise MissionError("--agent-arg needs --agents")
    options = RunOptions(out_dir=out, connect=args.connect, lockstep=args.lockstep, speedup=args.speedup,
                         link=args.link, dry_run=args.dry_run, signing_key_file=args.signing_key,
                         yes=args.yes, mock_args=tuple(args.mock_arg), figures=not args.no_figures,
                         connect_timeout_s=args.connect_timeout, wait_max_s=args.wait_max,
                         live=args.live, live_wait_s=args.live_wait, record=not args.no_record,
                         cpu_placement=args.cpu_placement)
    progress = Progress()
    for line in mission_rate_warnings(mission):  # as `check` says them, before anything connects
        progress.warn("warning: " + line)
    too_fast = args.speedup and speedup_warning(args.speedup, mission.control_rate_hz, mission.vehicles.autopilot,
                                                STREAM_PERIOD_S)
    if too_fast:
        progress.warn(f"[rate] {too_fast}")
    summary = run_mission(mission, options, progress)
    progress.message(summary.text())
    return summary.exit_code


def _run_agents(mission, args: argparse.Namespace, out: Path) -> int:
    from swarm_mav.agent.launch import LaunchOptions, launch_agents
    from swarm_mav.coordinator.progress import Progress

    if args.connect or args.speedup or args.link != "pymavlink" or args.dry_run or args.signing_key:
        raise MissionError("--agents flies the built-in mock; for real vehicles start one `swarm-mav agent` per "
                           "vehicle with its own --connect (and not --speedup, --link, --dry-run, --signing-key)")
    if args.live is not None:
        raise MissionError("--live serves one flight record; with --agents each agent has its own: run "
                           "`swarm-mav agent ... --live HOST:PORT` per vehicle, each on its own port")
    progress = Progress()
    summary = launch_agents(mission, LaunchOptions(out_dir=out, lockstep=args.lockstep,
                                                   agent_args=tuple(args.agent_arg),
                                                   mock_args=tuple(args.mock_arg),
                                                   figures=not args.no_figures), progress)
    progress.message(summary.text())
    return summary.exit_code
