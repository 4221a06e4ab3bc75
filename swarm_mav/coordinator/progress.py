"""The live progress line: one status line, redrawn in place on a terminal, logged every few
seconds otherwise (CI logs and pipes get readable lines, not carriage-return soup)."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import TextIO

__all__ = ["Status", "Progress"]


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

    def __init__(self, stream: TextIO | None = None, *, every_s: float | None = None) -> None:
        self.stream = stream or sys.stderr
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

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
