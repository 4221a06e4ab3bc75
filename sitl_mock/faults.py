"""Fault injection on the mock's links: loss, latency, jitter, duplicates, reordering; kill / reboot.

Each datagram (UDP) or write (TCP) in either direction is planned independently:
  - lost with probability ``loss``;
  - otherwise delayed by ``latency_ms`` + U(0, ``jitter_ms``) of wall time (one way, so a round trip
    gets twice the latency);
  - with probability ``reorder`` held back a further ``REORDER_HOLD_S`` so later datagrams overtake it;
  - with probability ``duplicate`` delivered twice.
Draws come from one seeded generator in a fixed order per datagram, so a run is reproducible.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FaultPlan", "parse_vehicle_at", "REORDER_HOLD_S"]

REORDER_HOLD_S = 0.03  # longer than a 50 Hz step: the next datagram overtakes


class FaultPlan:
    def __init__(self, loss: float = 0.0, latency_ms: float = 0.0, jitter_ms: float = 0.0,
                 duplicate: float = 0.0, reorder: float = 0.0, seed: int = 0) -> None:
        self.loss = loss
        self.latency_s = latency_ms * 1e-3
        self.jitter_s = jitter_ms * 1e-3
        self.duplicate = duplicate
        self.reorder = reorder
        self.rng = np.random.default_rng([seed, 2])
        self.active = any(x > 0 for x in (loss, latency_ms, jitter_ms, duplicate, reorder))
        self.dropped = 0
        self.delivered = 0

    def plan(self) -> list[float]:
        """Delays (s) at which to deliver one datagram: [] lost, [d] once, [d, d'] duplicated."""
        u = self.rng.random(4)
        if u[0] < self.loss:
            self.dropped += 1
            return []
        d = self.latency_s + u[1] * self.jitter_s
        if u[2] < self.reorder:
            d += REORDER_HOLD_S
        self.delivered += 1
        return [d, d] if u[3] < self.duplicate else [d]


def parse_jump(text: str) -> tuple[int, float, tuple[float, float, float]]:
    """'2@3.5:8,0[,0]' -> (2, 3.5, (8.0, 0.0, 0.0)): vehicle, sim time, the NED step (m) of its estimate."""
    try:
        at, step = text.split(":")
        vehicle, t = parse_vehicle_at(at)
        d = [float(x) for x in step.split(",")]
        if len(d) not in (2, 3) or not all(abs(x) < 1e6 for x in d):
            raise ValueError
    except ValueError:
        raise ValueError(f"expected VEHICLE@SECONDS:NORTH,EAST[,DOWN] like 2@3.5:8,0, got {text!r}") from None
    return vehicle, t, (d[0], d[1], d[2] if len(d) == 3 else 0.0)


def parse_vehicle_at(text: str) -> tuple[int, float]:
    """'3@12.5' -> (3, 12.5): vehicle number (1-based) and sim time in seconds."""
    try:
        vehicle, t = text.split("@")
        out = int(vehicle), float(t)
    except ValueError:
        raise ValueError(f"expected VEHICLE@SECONDS like 2@10.5, got {text!r}") from None
    if out[0] < 1 or not out[1] >= 0:
        raise ValueError(f"expected a vehicle number >= 1 and a time >= 0, got {text!r}")
    return out
