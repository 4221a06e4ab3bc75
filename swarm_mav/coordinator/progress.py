"""The live progress line: one status line, redrawn in place on a terminal, logged every few
seconds otherwise (CI logs and pipes get readable lines, not carriage-return soup).

Progress and the summary go to stdout (so a run's summary can be piped); warnings and errors go
to stderr (`Progress.warn`). Expected pre-arm refusals while an autopilot boots are folded into
one line per distinct text (`PrearmNotice`), not one line per vehicle and retry."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import TextIO

__all__ = ["KeptProgress", "PrearmNotice", "Progress", "Status", "is_prearm_text"]


@dataclass(frozen=True)
class Status:
    t_s: float
    duration_s: float
    phase: str
    formation_error_m: float
    healthy: int
    lost: int
    loop_rate_hz: float
    late_ticks: int

    def line(self) -> str:
        return (f"t={self.t_s:6.1f}/{self.duration_s:.0f} s  {self.phase:<9}  "
                f"formation error {self.formation_error_m:8.4f} m  "
                f"vehicles {self.healthy} ok / {self.lost} lost  "
                f"loop {self.loop_rate_hz:5.1f} Hz  late {self.late_ticks}")


class Progress:
    """Rate-limited by wall time: drawing must never cost the control loop."""

    def __init__(self, stream: TextIO | None = None, *, every_s: float | None = None,
                 err_stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stdout
        self.err_stream = err_stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s if every_s is not None else (0.2 if self.tty else 5.0)
        self._last = -float("inf")
        self._drawn = False

    def due(self) -> bool:
        """Whether the next `update` would draw (so callers can skip computing the status)."""
        return time.monotonic() - self._last >= self.every_s

    def update(self, status: Status, *, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.every_s:
            return
        self._last = now
        if self.tty:
            self.stream.write("\r\x1b[2K" + status.line())
            self._drawn = True
        else:
            self.stream.write(status.line() + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line that must stay on screen (warnings, mode changes)."""
        if self._drawn:
            self.stream.write("\r\x1b[2K")
            self._drawn = False
        self.stream.write(text + "\n")
        self.stream.flush()

    def warn(self, text: str) -> None:
        """A warning or error line: stderr, after clearing a status line drawn on the terminal."""
        if self._drawn:
            self.stream.write("\r\x1b[2K")
            self.stream.flush()
            self._drawn = False
        self.err_stream.write(text + "\n")
        self.err_stream.flush()

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False


# What PX4 and ArduPilot say while they refuse to arm because their checks have not passed yet
# (the EKF settling after boot): expected, and retried until they pass.
_PREARM = ("arming denied", "prearm:", "preflight fail", "arm: ", "waiting for home",
           "need position estimate", "resolve system health")


def is_prearm_text(text: str) -> bool:
    low = text.lower()
    return any(p in low for p in _PREARM)


class KeptProgress(Progress):
    """Progress that keeps its messages and warnings in `lines` instead of printing them: for
    callers (and tests) that fly a mission in-process and read what it said."""

    def __init__(self) -> None:
        import io

        super().__init__(io.StringIO(), every_s=1e9)
        self.lines: list[str] = []

    def message(self, text: str) -> None:
        self.lines.append(text)

    def warn(self, text: str) -> None:
        self.lines.append(text)


class PrearmNotice:
    """Folds pre-arm refusals into one progress line per distinct autopilot text (the first vehicle
    to say it is named; `said` keeps every vehicle that did)."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress
        self.said: dict[str, set[int]] = {}

    def offer(self, sysid: int, text: str) -> bool:
        """True if the text was a pre-arm refusal (shown once, or not at all if already shown)."""
        if not is_prearm_text(text):
            return False
        first = text not in self.said
        self.said.setdefault(text, set()).add(sysid)
        if first:
            self.progress.message(f"pre-arm checks not passed yet (expected while the autopilot boots; "
                                  f"retrying): sysid {sysid}: \"{text}\"")
        return True
