"""What every agent knows of the others: their status reports and liveliness. Pure (no clocks).

Each agent publishes a small status (JSON, a few per second: it is for agreement, not control):
its mission hash, its phase, its proposed mission time 0 and the vehicles it counts as lost.
From these every agent decides the same things the same way:

- mission agreement: every vehicle of the mission has reported, all with this agent's hash,
  before anything is armed (`mismatches`, `missing`);
- the start barrier: every agent airborne and ready; mission time 0 is the latest proposal
  (`start_ms`), an instant on the clock the vehicles share (SYSTEM_TIME / GPS time), so delta(t)
  and v_d(t) agree across agents;
- the lost set: vehicles whose liveliness token went, or that any agent reported silent. The set
  only grows, so every agent applies the central watch's certificate rule to the same set.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

__all__ = ["PHASES", "Roster", "Status", "StatusError"]

# in order: an agent moves forward only
PHASES = ("waiting", "airborne", "formation", "holding", "landing", "refused", "done")
READY_PHASES = ("airborne", "formation")
OUT_PHASES = ("refused", "done")


class StatusError(ValueError):
    pass


@dataclass(frozen=True)
class Status:
    sysid: int
    mission_hash: str
    phase: str
    start_ms: int | None = None  # proposed mission time 0 on the shared clock (ms)
    lost: tuple[int, ...] = ()
    operator: str = ""  # id of the last operator command obeyed
    reason: str = ""

    def encode(self) -> bytes:
        return json.dumps({"v": 1, "sysid": self.sysid, "hash": self.mission_hash, "phase": self.phase,
                           "start_ms": self.start_ms, "lost": list(self.lost), "operator": self.operator,
                           "reason": self.reason}).encode()

    @staticmethod
    def decode(data: bytes) -> Status:
        try:
            d: dict[str, Any] = json.loads(data)
            if d.get("v") != 1 or d["phase"] not in PHASES:
                raise StatusError(f"status version {d.get('v')} / phase {d.get('phase')!r} not understood")
            start = d.get("start_ms")
            return Status(int(d["sysid"]), str(d["hash"]), str(d["phase"]),
                          None if start is None else int(start), tuple(int(s) for s in d.get("lost", ())),
                          str(d.get("operator", "")), str(d.get("reason", "")))
        except (KeyError, TypeError, ValueError) as exc:
            raise StatusError(f"unreadable agent status: {exc}") from None


@dataclass
class Roster:
    """sysids : every vehicle of the mission; me : this agent's sysid; mission_hash : its hash."""

    sysids: list[int]
    me: int
    mission_hash: str
    status: dict[int, Status] = field(default_factory=dict)
    alive: dict[int, bool] = field(default_factory=dict)
    token_gone: set[int] = field(default_factory=set)

    def saw_status(self, st: Status) -> None:
        if st.sysid in self.sysids:
            self.status[st.sysid] = st

    def saw_liveliness(self, sysid: int, alive: bool) -> None:
        if sysid not in self.sysids:
            return
        if self.alive.get(sysid) and not alive:
            self.token_gone.add(sysid)
        self.alive[sysid] = alive

    def others(self) -> list[int]:
        return [s for s in self.sysids if s != self.me]

    def missing(self) -> list[int]:
        """Vehicles with no status yet (no agent, or not yet connected)."""
        return [s for s in self.others() if s not in self.status]

    def mismatches(self) -> dict[int, str]:
        """sysid -> the other mission hash, for agents flying a different mission file."""
        return {s: st.mission_hash for s, st in self.status.items()
                if s != self.me and st.mission_hash != self.mission_hash}

    def out(self) -> dict[int, str]:
        """Agents that refused or ended before the formation started: sysid -> their reason."""
        return {s: st.reason or st.phase for s, st in self.status.items() if s != self.me and st.phase in OUT_PHASES}

    def all_ready(self) -> bool:
        """Every other agent reports airborne and ready (or already flying the formation)."""
        return all(s in self.status and self.status[s].phase in READY_PHASES for s in self.others())

    def start_ms(self, mine: int) -> int:
        """Mission time 0: the latest proposal of all (this agent's own included)."""
        return max([mine] + [st.start_ms for st in self.status.values() if st.start_ms is not None])

    def finished(self) -> set[int]:
        """Agents that flew the whole mission and are ending it: gone, but not lost."""
        return {s for s, st in self.status.items()
                if st.phase in ("holding", "landing", "done") and st.reason == "completed"}

    def lost(self) -> set[int]:
        """Tokens gone, and whatever any agent reported lost (a set that only grows)."""
        out = set(self.token_gone)
        for st in self.status.values():
            out.update(s for s in st.lost if s in self.sysids)
        return out
