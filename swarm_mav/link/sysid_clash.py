"""Two vehicles answering as one system id, seen in their position stream before anything arms.

One autopilot has one boot clock: its LOCAL_POSITION_NED time_boot_ms only moves forward, except
for a packet that the network delays (a fraction of a second) and a reboot (the clock starts again,
and the old one is never heard again). Two vehicles with the same MAV_SYS_ID / SYSID_THISMAV,
behind one router or on one radio channel, send two clocks that keep interleaving, and often two
different positions at the same timestamp. Two source addresses for one system id say the same
thing more directly; the station checks those from the heartbeats (`Station.duplicated_sysids`).

`BootClocks` sorts each system id's samples, in arrival order, into clocks: a sample continues the
clock whose newest time is the latest one not after it, within `CONTINUE_MS`; otherwise it starts a
new clock. A clash is two clocks that both keep being heard: the newer one has `MIN_SAMPLES`
samples and at least `MIN_SHARE` of the system id's samples since it began (a network that holds
packets back starts stray clocks that get only those few), and the older one is heard again after
it began. Or it is `MIN_SAMPLES` timestamps that arrive twice with positions more than
`SAME_POSITION_M` apart. Two vehicles whose clocks and positions are both the same are not told
apart here (only by their source addresses). Pure: the caller passes the samples in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["BootClocks", "CONTINUE_MS", "MIN_SAMPLES", "MIN_SHARE", "SAME_POSITION_M"]

CONTINUE_MS = 2_000  # a clock's next sample comes within 2 s (telemetry at >= 0.5 Hz)
MIN_SAMPLES = 5
SAME_POSITION_M = 0.01
MIN_SHARE = 0.3  # two vehicles at one rate share about half each; a reordering network far less
MAX_CLOCKS = 8  # per system id; more is noise (or a reboot loop), and is a clash already


@dataclass
class _Clock:
    first_ms: int
    last_ms: int
    last_xyz: np.ndarray
    samples: int = 1
    born: int = 0  # the system id's arrival index at its first sample
    heard: int = 0  # ... and at its latest sample


@dataclass
class BootClocks:
    clocks: dict[int, list[_Clock]] = field(default_factory=dict)
    conflicts: dict[int, int] = field(default_factory=dict)  # same timestamp, another position
    arrivals: dict[int, int] = field(default_factory=dict)  # samples per system id

    def add(self, sysids: np.ndarray, time_boot_ms: np.ndarray, xyz: np.ndarray) -> None:
        """Samples in arrival order: sysids, time_boot_ms : (M,); xyz : (M, 3)."""
        for sid, tb, p in zip(np.asarray(sysids).tolist(), np.asarray(time_boot_ms).tolist(), np.asarray(xyz)):
            self.arrivals[int(sid)] = self.arrivals.get(int(sid), 0) + 1
            self._add(int(sid), int(tb), p)

    def _add(self, sid: int, tb: int, p: np.ndarray) -> None:
        mine = self.clocks.setdefault(sid, [])
        now = self.arrivals[sid]
        behind = [c for c in mine if c.last_ms <= tb <= c.last_ms + CONTINUE_MS]
        if behind:
            c = max(behind, key=lambda c: c.last_ms)
            if tb == c.last_ms and np.linalg.norm(p - c.last_xyz) > SAME_POSITION_M:
                self.conflicts[sid] = self.conflicts.get(sid, 0) + 1
            c.last_ms, c.last_xyz, c.heard = tb, np.array(p, dtype=float), now
            c.samples += 1
        else:
            if len(mine) >= MAX_CLOCKS:  # forget a stray (a delayed packet), never a clock that is heard
                strays = [c for c in mine if c.samples < MIN_SAMPLES]
                if not strays:
                    return
                mine.remove(min(strays, key=lambda c: c.heard))
            mine.append(_Clock(tb, tb, np.array(p, dtype=float), born=now, heard=now))

    def clashes(self) -> dict[int, str]:
        """sysid -> what shows two vehicles behind it, for every system id that has them."""
        out: dict[int, str] = {}
        for sid, mine in sorted(self.clocks.items()):
            n = self.arrivals.get(sid, 0)
            live = [c for c in mine if c.samples >= MIN_SAMPLES]
            pairs = [(a, b) for a in live for b in live if a.born < b.born and a.heard > b.born
                     and b.samples >= MIN_SHARE * (n - b.born + 1)]
            if pairs:
                a, b = pairs[0]
                out[sid] = (f"two boot clocks interleave: one at {a.last_ms / 1000:.1f} s since boot "
                            f"({a.samples} samples), one at {b.last_ms / 1000:.1f} s ({b.samples} samples)")
            elif self.conflicts.get(sid, 0) >= MIN_SAMPLES:
                out[sid] = (f"{self.conflicts[sid]} timestamps arrived twice with two different positions "
                            f"(more than {SAME_POSITION_M:g} m apart)")
        return out
