"""`swarm-mav agent MISSION --vehicle I`: fly one vehicle of a mission as its own agent.

The agent speaks MAVLink only to its own autopilot (--connect, default PX4 SITL's
udpin:127.0.0.1:14540+I-1) and talks to the other agents over Zenoh (--zenoh, default a router
on tcp/127.0.0.1:7447). `swarm-mav run MISSION --agents` starts a whole fleet of them on this
machine; `swarm-mav fleet start|hold|land MISSION` commands them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm_mav.errors import MissionError
from swarm_mav.live.options import add_live_arguments

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission YAML file (every agent must fly the same file)")
    parser.add_argument("--vehicle", type=int, required=True, metavar="I",
                        help="which vehicle of the mission this agent flies (1..N, the order of the mission file)")
    parser.add_argument("--connect", metavar="CONN", default=None,
                        help="pymavlink connection string of this vehicle's autopilot "
                             "(default udpin:127.0.0.1:14540+I-1)")
    parser.add_argument("--zenoh", nargs="+", metavar="ENDPOINT", default=[],
                        help="Zenoh endpoints to connect to, e.g. tcp/192.168.1.10:7447 (default tcp/127.0.0.1:7447)")
    parser.add_argument("--zenoh-mode", choices=("client", "peer"), default="client",
                        help="Zenoh session mode (client: through a router; default)")
    parser.add_argument("--out", metavar="DIR", default=None, help="output directory for this agent's run.mcap")
    parser.add_argument("--lockstep", action="store_true",
                        help="the autopilot is a lockstep sitl-mock: wait for every neighbour's state each tick")
    parser.add_argument("--max-age-ms", type=float, default=None, metavar="MS",
                        help="neighbour data older than this is not used and the neighbour counts as lost "
                             "(default: derived from the control rate, --delay-ms and --drop; about 300 "
                             "without faults)")
    parser.add_argument("--drop", type=float, default=0.0, metavar="F",
                        help="fault injection: drop this fraction of received neighbour states (0..1)")
    parser.add_argument("--delay-ms", type=float, default=0.0, metavar="MS",
                        help="fault injection: deliver received neighbour states this much later")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    parser.add_argument("--yes", action="store_true",
                        help="with --connect: arm without waiting for `swarm-mav fleet start`")
    parser.add_argument("--connect-timeout", type=float, default=15.0, metavar="S",
                        help="seconds to wait for the autopilot's HEARTBEAT and origin (default 15)")
    add_live_arguments(parser)
    parser.add_argument("--agree-timeout", type=float, default=30.0, metavar="S",
                        help="seconds to wait for every other agent before arming (default 30)")


def main(args: argparse.Namespace) -> int:
    from swarm_mav.agent.pilot import AgentOptions, run_agent
    from swarm_mav.coordinator.progress import Progress
    from swarm_mav.mission import load_mission

    mission = load_mission(args.mission)
    if not 0.0 <= args.drop < 1.0:
        raise MissionError(f"--drop must be in [0, 1), got {args.drop}")
    if not args.delay_ms >= 0.0 or not (args.max_age_ms is None or args.max_age_ms > 0.0):
        raise MissionError(f"--delay-ms must be >= 0 and --max-age-ms > 0, got {args.delay_ms}, {args.max_age_ms}")
    out = Path(args.out) if args.out else Path("out") / mission.name / f"agent-{args.vehicle}"
    options = AgentOptions(vehicle=args.vehicle, connect=args.connect, zenoh=tuple(args.zenoh),
                           zenoh_mode=args.zenoh_mode, out_dir=out, lockstep=args.lockstep,
                           max_age_ms=args.max_age_ms, drop=args.drop, delay_ms=args.delay_ms, seed=args.seed,
                           wait_operator=bool(args.connect) and not args.yes,
                           connect_timeout_s=args.connect_timeout, agree_timeout_s=args.agree_timeout,
                           live=args.live, live_wait_s=args.live_wait)
    progress = Progress()
    summary = run_agent(mission, options, progress)
    progress.message(summary.text())
    return summary.exit_code
