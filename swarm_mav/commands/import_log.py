"""`swarm-mav import FLIGHT.{tlog,ulg,bin} -o OUT.mcap`: a real autopilot log as a flight record.

Prints what it imported and how much damage it found (corrupt packets, reboots, gaps, duplicate
timestamps). See swarm_mav.record.importers. It never writes over its input nor over any file that
is not a flight record (MCAP); an existing record is replaced only with ``--force``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm_mav.errors import RecordError

__all__ = ["add_arguments", "main", "check_paths"]

MCAP_MAGIC = b"\x89MCAP0\r\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("flight", metavar="FLIGHT", help="MAVLink .tlog, PX4 .ulg or ArduPilot dataflash .bin")
    parser.add_argument("-o", "--out", metavar="OUT.mcap", default=None,
                        help="output record (default: FLIGHT with the suffix .mcap)")
    parser.add_argument("--format", choices=("tlog", "ulg", "bin"), default=None,
                        help="log format (default: from the file's extension)")
    parser.add_argument("--force", action="store_true",
                        help="replace OUT if it is an existing flight record (never the input, never another "
                             "kind of file)")


def _is_record(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def check_flight(flight: Path) -> None:
    if flight.is_dir():
        raise RecordError(f"{flight}: is a directory; expected one log file (.tlog, .ulg or .bin)")
    if not flight.exists():
        raise RecordError(f"{flight}: no such file")


def check_paths(flight: Path, out: Path, *, force: bool) -> None:
    """Refuse a FLIGHT that is not a file, and an OUT that is FLIGHT or would destroy another file."""
    check_flight(flight)
    if out.exists() or out.is_symlink():
        if flight.exists() and out.exists() and out.samefile(flight):
            raise RecordError(f"-o {out}: is the input log itself; choose another output (default: FLIGHT.mcap)")
        if out.is_dir():
            raise RecordError(f"-o {out}: is a directory; expected the path of the .mcap record to write")
        if not _is_record(out):
            raise RecordError(f"-o {out}: exists and is not a flight record (MCAP), it may be a flight log; "
                              f"refusing to overwrite it")
        if not force:
            raise RecordError(f"-o {out}: a flight record already exists there; pass --force to replace it")
    elif out.resolve() == flight.resolve():
        raise RecordError(f"-o {out}: is the input log itself; choose another output")


def main(args: argparse.Namespace) -> int:
    from swarm_mav.record.importers import import_log

    flight = Path(args.flight)
    check_flight(flight)
    out = Path(args.out) if args.out else flight.with_suffix(".mcap")
    check_paths(flight, out, force=args.force)
    report, stats = import_log(flight, out, fmt=args.format)
    print(report.summary())
    print(f"  wrote {stats.summary()}")
    return 0
