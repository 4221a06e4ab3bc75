"""The newest usable state of each in-neighbour: late, lost, duplicated and reordered messages.

Pure: the caller says what arrived and what mission time it is (its own vehicle's sample time),
never a wall clock. A message is identified by (t_s, seq); one that is not newer than the one
held is a duplicate or arrived out of order and is dropped. A neighbour's sample is usable while
its age t - t_s is at most `max_age_s`; beyond that the neighbour counts as silent (lost), the
rule the issue asks for and that `swarm_mav.control.delay` certifies.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from swarm_mav.agent.message import StateMessage

__all__ = ["HISTORY", "BufferStats", "NeighbourBuffer"]

HISTORY = 16  # messages kept per neighbour, for lockstep's exact-tick match


@dataclass
class BufferStats:
    accepted: int = 0
    duplicates: int = 0  # the same (t_s, seq) again
    reordered: int = 0  # older than the one held
    foreign: int = 0  # from a vehicle that is not an in-neighbour


class NeighbourBuffer:
    """sysids : the in-neighbours' system ids; max_age_s : the freshness bound (s, mission time)."""

    def __init__(self, sysids: Iterable[int], max_age_s: float) -> None:
        if not max_age_s >= 0:
            raise ValueError(f"max_age_s must be >= 0, got {max_age_s}")
        self.sysids = sorted(int(s) for s in sysids)
        self.max_age_s = float(max_age_s)
        self.newest: dict[int, StateMessage] = {}
        self._recent: dict[int, deque[StateMessage]] = {s: deque(maxlen=HISTORY) for s in self.sysids}
        self.stats = BufferStats()

    def put(self, msg: StateMessage) -> bool:
        """Offer one arrived message; True when it became the newest of its sender."""
        if msg.sysid not in self.sysids:
            self.stats.foreign += 1
            return False
        held = self.newest.get(msg.sysid)
        if held is not None:
            if (msg.t_s, msg.seq) == (held.t_s, held.seq):
                self.stats.duplicates += 1
                return False
            if (msg.t_s, msg.seq) < (held.t_s, held.seq):
                self.stats.reordered += 1
                return False
        self.newest[msg.sysid] = msg
        self._recent[msg.sysid].append(msg)
        self.stats.accepted += 1
        return True

    def at(self, sysid: int, t_s: float) -> StateMessage | None:
        """Lockstep: the neighbour's message of exactly this tick, if it is among the last few
        (a neighbour already a tick ahead has sent a newer one, which this tick must not use)."""
        for m in reversed(self._recent.get(sysid, ())):
            if m.t_s == t_s:
                return m
        return None

    def usable(self, t_s: float) -> dict[int, StateMessage]:
        """Neighbour sysid -> newest message not older than max_age_s at mission time t_s."""
        return {s: m for s, m in self.newest.items() if t_s - m.t_s <= self.max_age_s}

    def silent(self, t_s: float) -> list[int]:
        """In-neighbours with no usable message at t_s (never heard, or older than the bound)."""
        ok = self.usable(t_s)
        return [s for s in self.sysids if s not in ok]

    def waiting_for(self, t_s: float) -> list[int]:
        """Lockstep: in-neighbours whose message for mission time t_s has not come yet (one that
        has moved past t_s without it, having missed the step, is not waited for)."""
        return [s for s in self.sysids if self.at(s, t_s) is None
                and not (s in self.newest and self.newest[s].t_s > t_s)]

    def has_step(self, t_s: float) -> bool:
        """Lockstep: every in-neighbour's message for t_s is in (or it has moved past it)."""
        return not self.waiting_for(t_s)

    def ages(self, t_s: float) -> np.ndarray:
        """(K,) age (s) of each in-neighbour's newest message at t_s (inf if never heard)."""
        return np.array([t_s - self.newest[s].t_s if s in self.newest else np.inf for s in self.sysids])

    def forget(self, sysids: Iterable[int]) -> None:
        """Stop listening to these (lost and dropped from the graph)."""
        gone = {int(s) for s in sysids}
        self.sysids = [s for s in self.sysids if s not in gone]
        for s in gone:
            self.newest.pop(s, None)
            self._recent.pop(s, None)
