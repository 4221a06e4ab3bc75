"""The safety filter and the slot assignment in a flight record, as /events messages.

On every tick where the filter changed a command, one `safety` event (JSON text) lists those
vehicles only: sysid, the nominal command, the filtered command, the bits of the constraints
that bind (pair 1, geofence 2, ceiling 4, speed 32, braked 8, deadlock rule 16), their count, and
the smallest separation the filter measured that tick. Ticks where it did nothing write nothing,
so a conflict-free flight's record is unchanged. The assignment is one `assignment` event at
control start: for each formation key, the slot (1-based) each sysid takes.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from swarm_mav.control.filter_stage import SafetyOutput

__all__ = ["SAFETY_EVENT", "ASSIGNMENT_EVENT", "safety_event_text", "assignment_event_text", "parse_safety_event"]

SAFETY_EVENT = "safety"
ASSIGNMENT_EVENT = "assignment"


def _rows(a: np.ndarray) -> list[list[float]]:
    return np.round(np.asarray(a, dtype=float), 6).tolist()


def safety_event_text(tick: int, t_s: float, sysids: np.ndarray, safety: SafetyOutput | None) -> str | None:
    """The `safety` event of one tick, or None when the filter changed nothing."""
    if safety is None:
        return None
    r = safety.result
    hit = np.flatnonzero(r.active)
    if hit.size == 0:
        return None
    sep = r.min_separation_m
    return json.dumps({
        "tick": int(tick), "t_s": float(t_s), "sysids": np.asarray(sysids)[hit].tolist(),
        "nominal": _rows(safety.nominal[hit]), "filtered": _rows(r.command[hit]),
        "kinds": r.kinds[hit].astype(int).tolist(), "n_active": r.n_active[hit].astype(int).tolist(),
        "braked": r.braked[hit].tolist(), "min_separation_m": float(sep) if np.isfinite(sep) else None})


def assignment_event_text(assignment: np.ndarray | None, sysids: np.ndarray) -> str | None:
    """The `assignment` event ({"sysids": [...], "slots": [[key 0 slots], ...]}), or None when every
    key keeps the file's order."""
    if assignment is None:
        return None
    return json.dumps({"sysids": np.asarray(sysids).tolist(), "slots": (np.asarray(assignment) + 1).tolist()})


def parse_safety_event(text: str) -> dict[str, Any]:
    """A `safety` event's JSON back as a dict (the report reads it)."""
    return json.loads(text)
