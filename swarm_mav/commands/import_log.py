"""`swarm-mav import FLIGHT.{tlog,ulg,bin} -o OUT.mcap`: a real autopilot log as a flight record.

Prints what it imported and how much damage it found (corrupt packets, reboots, gaps, duplicate
timestamps). See swarm_mav.record.importers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("flight", metavar="FLIGHT", help="MAVLink .tlog, PX4 .ulg or ArduPilot dataflash .bin")
    parser.add_argument("-o", "--out", metavar="OUT.mcap", default=None,
                        help="output record (default: FLIGHT with the suffix .mcap)")
    parser.add_argument("--format", choices=("tlog", "ulg", "bin"), default=None,
                        help="log format (default: from the file's extension)")


def main(args: argparse.Namespace) -> int:
    from swarm_mav.record.importers import import_log

    out = Path(args.out) if args.out else Path(args.flight).with_suffix(".mcap")
    report, stats = import_log(args.flight, out, fmt=args.format)
    print(report.summary())
    print(f"  wrote {stats.summary()}")
    return 0
