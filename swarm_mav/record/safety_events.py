"""The safety filter and the slot assignment in a flight record, as /events messages.

On every tick where the filter changed a command, one `safety` event (JSON text) lists those
vehicles only: sysid, the nominal command, the filtered command, the bits of the constraints
that bind (pair 1, geofence 2, ceiling 4, speed 32, braked 8, deadlock rule 16), their count, and
the smallest separation the filter measured that tick. Ticks where it did nothing write nothing,
so a conflict-free flight's record is unchanged. The assignment is one `assignment` event at
control start: for each formation key, the slot (1-based) each sysid takes.

The control path only takes the rows (`safety_event_rows`, a few array selections); their JSON
(up to 2.4 ms on a 1,000-vehicle tick where the filter changes hundreds of commands) is written
by the recorder's writer, off the control path (`SafetyEventRows.text`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm_mav.control.filter_stage import SafetyOutput

__all__ = ["SAFETY_EVENT", "ASSIGNMENT_EVENT", "SafetyEventRows", "safety_event_rows", "safety_event_text",
           "assignment_event_text", "parse_safety_event"]

SAFETY_EVENT = "safety"
ASSIGNMENT_EVENT = "assignment"


def _rows(a: np.ndarray) -> list[list[float]]:
    return np.round(np.asarray(a, dtype=float), 6).tolist()


@dataclass(frozen=True, eq=False)
class SafetyEventRows:
    """The vehicles whose command the filter changed on one tick, as arrays; `text()` is the event."""

    tick: int
    t_s: float
    sysids: np.ndarray
    nominal: np.ndarray
    filtered: np.ndarray
    kinds: np.ndarray
    n_active: np.ndarray
    braked: np.ndarray
    min_separation_m: float

    def text(self) -> str:
        sep = self.min_separation_m
        return json.dumps({
            "tick": self.tick, "t_s": self.t_s, "sysids": self.sysids.tolist(),
            "nominal": _rows(self.nominal), "filtered": _rows(self.filtered),
            "kinds": self.kinds.astype(int).tolist(), "n_active": self.n_active.astype(int).tolist(),
            "braked": self.braked.tolist(), "min_separation_m": float(sep) if np.isfinite(sep) else None})


def safety_event_rows(tick: int, t_s: float, sysids: np.ndarray, safety: SafetyOutput | None) -> SafetyEventRows | None:
    """The `safety` event of one tick as rows, or None when the filter changed nothing."""
    if safety is None:
        return None
    r = safety.result
    hit = np.flatnonzero(r.active)
    if hit.size == 0:
        return None
    return SafetyEventRows(int(tick), float(t_s), np.asarray(sysids)[hit], safety.nominal[hit], r.command[hit],
                           r.kinds[hit], r.n_active[hit], r.braked[hit], float(r.min_separation_m))


def safety_event_text(tick: int, t_s: float, sysids: np.ndarray, safety: SafetyOutput | None) -> str | None:
    """The `safety` event of one tick, or None when the filter changed nothing."""
    rows = safety_event_rows(tick, t_s, sysids, safety)
    return None if rows is None else rows.text()


def assignment_event_text(assignment: np.ndarray | None, sysids: np.ndarray) -> str | None:
    """The `assignment` event ({"sysids": [...], "slots": [[key 0 slots], ...]}), or None when every
    key keeps the file's order."""
    if assignment is None:
        return None
    return json.dumps({"sysids": np.asarray(sysids).tolist(), "slots": (np.asarray(assignment) + 1).tolist()})


def parse_safety_event(text: str) -> dict[str, Any]:
    """A `safety` event's JSON back as a dict (the report reads it)."""
    return json.loads(text)
