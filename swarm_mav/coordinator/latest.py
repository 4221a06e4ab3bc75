"""Each vehicle's newest position sample, kept in arrays indexed by vehicle key.

The station folds every poll into it in a few numpy calls (at 1,000 vehicles and 50 Hz a Python
object per vehicle per poll cost more than the control tick); readers see a mapping key -> Sample,
built on demand. The rule is the station's own: a sample replaces the last one when its boot clock
is not older, or when it went back far enough to be a reboot (``flight.is_reboot``).

``update`` only queues a poll's samples; they are folded, in order, by ``settle()`` or by the next
read, so the control loop can fold them after it has sent its tick's setpoints, off the path from a
sample to its setpoint.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np

from swarm_mav.flight import is_reboot
from swarm_mav.link.events import PositionBatch
from swarm_mav.vehicle_key import KEY_SPACE

__all__ = ["LatestSamples", "Sample"]


@dataclass
class Sample:
    time_boot_ms: int
    xyz: np.ndarray  # (3,) the vehicle's own LOCAL_POSITION_NED frame
    t_recv_s: float


class LatestSamples(Mapping[int, Sample]):
    """key -> the vehicle's newest Sample; ``update(batch)`` folds a poll's samples (arrival order)."""

    def __init__(self) -> None:
        self._known = np.zeros(KEY_SPACE, dtype=bool)
        self._tb = np.zeros(KEY_SPACE, dtype=np.int64)
        self._xyz = np.zeros((KEY_SPACE, 3))
        self._tr = np.zeros(KEY_SPACE)
        self._pending: list[PositionBatch] = []

    def update(self, pos: PositionBatch) -> None:
        """Queue a poll's samples (arrival order), folded by `settle` or the next read."""
        self._pending.append(pos)

    def settle(self) -> None:
        """Fold every queued poll, in order."""
        pending, self._pending = self._pending, []
        for pos in pending:
            self._fold(pos)

    def _fold(self, pos: PositionBatch) -> None:
        sid = pos.sysid
        ids = sid.tolist()
        b = pos if len(set(ids)) == len(ids) else pos.latest()  # the poll's newest per vehicle
        sid, tb = b.sysid, b.time_boot_ms
        old = self._tb[sid]
        newer = tb >= old
        take: np.ndarray | slice
        if np.count_nonzero(newer) == len(sid):  # every sample newer (the usual poll): all rows, no gathers
            s, take = sid, slice(None)
        else:
            take = newer | ~self._known[sid] | is_reboot(tb, old)  # newer, first, or a reboot
            s = sid[take]
        self._known[s] = True
        self._tb[s] = tb[take]
        self._xyz[s] = b.xyz[take]
        self._tr[s] = b.t_recv_s[take]

    def __getitem__(self, key: int) -> Sample:
        if self._pending:
            self.settle()
        if not (0 <= key < KEY_SPACE and self._known[key]):
            raise KeyError(key)
        return Sample(int(self._tb[key]), self._xyz[key].copy(), float(self._tr[key]))

    def __contains__(self, key: object) -> bool:
        if self._pending:
            self.settle()
        return isinstance(key, (int, np.integer)) and 0 <= int(key) < KEY_SPACE and bool(self._known[int(key)])

    def __iter__(self) -> Iterator[int]:
        self.settle()
        return iter(np.flatnonzero(self._known).tolist())

    def __len__(self) -> int:
        self.settle()
        return int(np.count_nonzero(self._known))

    def xyz(self, keys: np.ndarray) -> np.ndarray:
        """(len(keys), 3) the newest positions of these vehicles (all must be known)."""
        self.settle()
        return self._xyz[keys].copy()

    def altitude_m(self, key: int) -> float:
        self.settle()
        return float(-self._xyz[key, 2]) if key in self else float("nan")
