"""The `swarm-mav` command line: argument parsing and error reporting only.

Errors: a SwarmMavError (bad input, a refusing vehicle) is one line ``swarm-mav CMD: error: ...``
and exit status 1; argparse usage errors exit 2; any other exception is a bug, reported by
`swarm_mav.errorline.report_crash` as one line (exit 1), with the traceback under ``--debug``.

Each subcommand lives in `swarm_mav.commands.<module>` with two functions,
`add_arguments(parser)` and `main(args) -> int`. They are imported lazily so that
`swarm-mav check` does not pay for matplotlib or pymavlink.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from swarm_mav import __version__
from swarm_mav.errorline import OneLineParser, one_line, report_crash
from swarm_mav.errors import SwarmMavError

DESCRIPTION = ("Fly PX4 and ArduPilot vehicles in time-varying formation and flocking over MAVLink, "
               "from position telemetry alone (the hierarchical controller of Montanez-Molina et al., "
               "Entropy 2023). Start with: swarm-mav run missions/paper_flocking.yaml --lockstep "
               "(built-in mock vehicles). Docs: README.md, docs/theory.md, docs/autopilots.md.")

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "check": ("swarm_mav.commands.check", "validate a mission and print its stability certificate"),
    "simulate": ("swarm_mav.commands.simulate", "fly a mission in the continuous closed loop, no MAVLink"),
    "run": ("swarm_mav.commands.run", "fly a mission over MAVLink (built-in mock vehicles by default)"),
    "replay": ("swarm_mav.commands.replay", "replay a run.mcap through the controller offline"),
    "report": ("swarm_mav.commands.report", "figures, metrics and an HTML page from a run.mcap"),
    "import": ("swarm_mav.commands.import_log", "convert a tlog / ULog / dataflash BIN into run.mcap"),
    "identify": ("swarm_mav.commands.identify", "fit the vehicles' autopilot response from a run.mcap; write a model"),
    "agent": ("swarm_mav.commands.agent", "fly one vehicle of a mission as its own agent (decentralised, over Zenoh)"),
    "fleet": ("swarm_mav.commands.fleet", "start, hold or land a fleet of agents over Zenoh"),
}


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = OneLineParser(prog="swarm-mav", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"swarm-mav {__version__}")
    parser.add_argument("--debug", action="store_true", help="print the traceback of an internal error")
    common = OneLineParser(add_help=False)  # --debug after the command name too
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules: dict[str, object] = {}
    for name, (module_name, help_text) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # a subcommand not built yet
        sub_parser = sub.add_parser(name, help=help_text, description=help_text, parents=[common])
        module.add_arguments(sub_parser)  # type: ignore[attr-defined]
        modules[name] = module
    return parser, modules


def main(argv: Sequence[str] | None = None) -> int:
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(modules[args.command].main(args))  # type: ignore[attr-defined]
    except SwarmMavError as exc:
        print(f"swarm-mav {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"swarm-mav {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line and a file to report, never a bare traceback
        return report_crash("swarm-mav", args.command, exc, debug=args.debug,
                            argv=None if argv is None else list(argv))


if __name__ == "__main__":
    sys.exit(main())
