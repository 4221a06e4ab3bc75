"""A control tick as the flight record holds it: the one function every driver records a tick with.

Rows for the vehicles in the formation only (so the set of sysids with a setpoint at tick k is
the formation at tick k, which is how replay learns of a shrinking formation): estimates,
controller state, the setpoints as sent, and the measured positions for /swarm/poses; and, on a
tick where the safety filter changed a command, one `safety` event.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from swarm_mav.record.safety_events import SAFETY_EVENT, safety_event_rows

if TYPE_CHECKING:
    from swarm_mav.flight import Tick
    from swarm_mav.record.writer import FlightRecorder

__all__ = ["active_pairs", "record_tick"]


def active_pairs(tick: Tick, sysids: np.ndarray) -> np.ndarray | None:
    """(K, 2) sysids of the pairs whose separation constraint bound a command this tick (each pair
    once, lower index first), or None: what the live view draws as safety/active."""
    safety = tick.command.safety
    if safety is None or len(safety.result.pairs) == 0:
        return None
    pairs = np.sort(np.asarray(safety.result.pairs, dtype=np.int64), axis=1)
    # np.unique(pairs, axis=0) by one key per pair (lower * n + upper: the same lexicographic order,
    # as indices are >= 0): a 1-D unique costs a tenth of the row-wise one at thousands of pairs
    n = int(pairs.max()) + 1
    key = np.unique(pairs[:, 0] * n + pairs[:, 1])
    return np.asarray(sysids)[np.stack([key // n, key % n], axis=1)]


def record_tick(rec: FlightRecorder, t_ns: int, tick: Tick, sysids: np.ndarray, *, events: bool = True) -> None:
    """Record `tick` at log time `t_ns`; sysids : (N,) the fleet, in the core's order. events=False:
    no `safety` event (replay copies the recorded ones)."""
    cmd = tick.command
    # (the whole fleet: rows without masked copies)
    a = slice(None) if np.count_nonzero(cmd.active) == len(cmd.active) else cmd.active
    rec.tick(t_ns, tick.k, sysids[a], p_hat=cmd.p_hat[a], v_hat=cmd.v_hat[a], phi=cmd.phi[a],
             theta=cmd.theta[a], theta_dot=cmd.theta_dot[a], u=cmd.u[a], vd_hat=cmd.vd_hat[a],
             setpoint=tick.setpoints, position=tick.samples.p[a], t_s=tick.t_s,
             active_pairs=active_pairs(tick, sysids))
    safety = safety_event_rows(tick.k, tick.t_s, sysids, cmd.safety) if events else None
    if safety is not None:  # (its JSON is written by the recorder's writer: SafetyEventRows.text)
        rec.event(SAFETY_EVENT, safety, t_ns=t_ns)
