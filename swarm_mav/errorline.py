"""One-line errors for both command lines (`swarm-mav`, `sitl-mock`).

- A usage error (`OneLineParser`) is one line naming the option and pointing at ``--help``; exit 2.
- A SwarmMavError is a message for the user (bad input, a refusing vehicle); exit 1.
- Anything else is a bug in swarm-mav: `report_crash` prints one line that says so, names the
  command and a file holding the traceback to attach to a bug report; exit 1. ``--debug`` prints
  the traceback as well.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import traceback
from typing import NoReturn

__all__ = ["one_line", "report_crash", "OneLineParser", "CRASH_PREFIX", "port_number"]

CRASH_PREFIX = "swarm-mav-crash-"


def one_line(text: object) -> str:
    """``text`` on one line: newlines and runs of blanks become single spaces."""
    return " ".join(str(text).split())


def port_number(text: str, *, allow_zero: bool = False) -> int:
    """argparse type of a UDP/TCP port: an integer in 1..65535 (0 too with allow_zero: "none")."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number 1..65535, got {text!r}") from None
    if not (1 if not allow_zero else 0) <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port {value} is outside {'0' if allow_zero else '1'}..65535")
    return value


def port_or_zero(text: str) -> int:
    return port_number(text, allow_zero=True)


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit 2) instead of usage + error."""

    def error(self, message: str) -> NoReturn:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def _write_traceback(prog: str, argv: list[str], exc: BaseException) -> str | None:
    """Write the traceback to a fresh file in the temporary directory; its path, or None."""
    try:
        fd, path = tempfile.mkstemp(prefix=CRASH_PREFIX, suffix=".txt")
        with os.fdopen(fd, "w") as f:
            f.write(f"{prog} {' '.join(argv)}\n{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n\n")
            f.write("".join(traceback.format_exception(exc)))
        return path
    except OSError:
        return None


def report_crash(prog: str, command: str | None, exc: BaseException, *, debug: bool,
                 argv: list[str] | None = None) -> int:
    """Print the one-line report of an unexpected exception (plus its traceback under --debug); 1."""
    if debug:
        traceback.print_exception(exc, file=sys.stderr)
    name = f"{prog} {command}" if command else prog
    path = _write_traceback(prog, list(sys.argv[1:] if argv is None else argv), exc)
    where = f"attach {path} (the traceback) and the command's input files" if path else \
        "attach the command line and its input files"
    detail = one_line(f"{type(exc).__name__}: {exc}")[:300]
    print(f"{name}: internal error: {detail} -- this is a bug, please report it to the swarm-mav "
          f"developers: {where}" + ("" if debug else "; --debug prints the traceback"), file=sys.stderr)
    return 1
