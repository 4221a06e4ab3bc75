"""`swarm-mav fleet start|hold|land MISSION`: the operator's one command to every agent, over Zenoh.

start : agents started with --connect (real vehicles) wait for it before arming;
hold  : every agent leaves the formation and holds position (PX4 AUTO_LOITER / ArduPilot BRAKE-LOITER);
land  : every agent lands its vehicle.
The command is re-sent until every agent that is alive reports it (or --timeout), then each
agent's phase is printed.
"""

from __future__ import annotations

import argparse
import uuid

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=("start", "hold", "land"), help="what every agent should do")
    parser.add_argument("mission", help="mission YAML file (names the fleet: its mission name)")
    parser.add_argument("--zenoh", nargs="+", metavar="ENDPOINT", default=[],
                        help="Zenoh endpoints to connect to (default tcp/127.0.0.1:7447)")
    parser.add_argument("--timeout", type=float, default=10.0, metavar="S",
                        help="seconds to keep sending until every agent has it (default 10)")


def main(args: argparse.Namespace) -> int:
    from swarm_mav.agent.bus import (
        DEFAULT_ENDPOINT,
        mission_key,
        operator_publish,
        zenoh_config,
    )
    from swarm_mav.agent.roster import Status
    from swarm_mav.mission import load_mission

    mission = load_mission(args.mission)
    sysids = [int(s) for s in mission.vehicles.sysids]
    cid = uuid.uuid4().hex[:12]

    def acked(seen: dict[int, Status]) -> bool:
        return all(s in seen and seen[s].operator == cid for s in sysids)

    conf = zenoh_config(args.zenoh or [DEFAULT_ENDPOINT])
    seen = operator_publish(conf, mission_key(mission.name), args.action, cid, acked, args.timeout)
    ok = True
    for s in sysids:
        st = seen.get(s)
        if st is None:
            print(f"  sysid {s:3d}: no agent heard")
            ok = False
            continue
        got = "acknowledged" if st.operator == cid else "NOT acknowledged"
        ok &= st.operator == cid or st.phase == "done"
        print(f"  sysid {s:3d}: {st.phase:<9} {got}" + (f" ({st.reason})" if st.reason else ""))
    print(f"fleet {args.action} {mission.name}: " + ("every agent has it" if ok else "not every agent has it"))
    return 0 if ok else 1
