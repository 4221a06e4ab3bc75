"""The ``control_start`` event of a flight record: what replay needs to rebuild the flight core.

Written by every driver that records control ticks (`run`, `simulate --loop sampled`, `replay`),
read by replay, report and serve."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm_mav.errors import RecordError

__all__ = ["CONTROL_START_EVENT", "ControlStart"]

CONTROL_START_EVENT = "control_start"


@dataclass(frozen=True, eq=False)
class ControlStart:
    """The control_start event: what replay needs to rebuild the core (arrays over the fleet)."""

    sysids: np.ndarray
    boot0_ms: np.ndarray
    start_ms: np.ndarray
    p0: np.ndarray
    z_ref_m: np.ndarray
    offsets: np.ndarray
    clock_source: str
    t_ns: int
    flavours: tuple[str, ...] | None = None

    @staticmethod
    def parse(text: str, where: str = "the record") -> ControlStart:
        try:
            d = json.loads(text)
            sysids = np.asarray(d["sysids"], dtype=np.int64)
            n = sysids.size
            cs = ControlStart(
                sysids, np.asarray(d["boot0_ms"], dtype=np.int64).reshape(n),
                np.asarray(d["start_ms"], dtype=np.int64).reshape(n),
                np.asarray(d["p0"], dtype=float).reshape(n, 3),
                np.broadcast_to(np.asarray(d["z_ref_m"], dtype=float), (n,)).copy(),
                np.asarray(d.get("offsets", np.zeros((n, 3))), dtype=float).reshape(n, 3),
                str(d.get("clock_source", "")), int(d.get("t_ns", 0)),
                tuple(str(f) for f in d["flavours"]) if d.get("flavours") else None)
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordError(f"{where}: the control_start event is malformed ({exc})") from None
        if cs.flavours is not None and len(cs.flavours) != n:
            raise RecordError(f"{where}: control_start names {len(cs.flavours)} flavours for {n} vehicles")
        return cs

    def to_json(self) -> str:
        d: dict[str, Any] = {
            "sysids": self.sysids.tolist(), "boot0_ms": self.boot0_ms.tolist(),
            "start_ms": self.start_ms.tolist(), "clock_source": self.clock_source,
            "p0": self.p0.tolist(), "z_ref_m": self.z_ref_m.tolist(), "offsets": self.offsets.tolist(),
            "t_ns": self.t_ns}
        if self.flavours is not None:
            d["flavours"] = list(self.flavours)
        return json.dumps(d)
