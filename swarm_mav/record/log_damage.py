"""Damage in one vehicle's position stream of a real log, found from the samples alone. Pure numpy.

- **position jumps**: one step of at least `JUMP_MIN_M` that would need a speed above `JUMP_SPEED_MPS`
  (the thresholds of `swarm_mav.control.jumps`, where the flight's own observer meets them): it is the
  estimator resetting its position (a new origin, a GPS glitch, the land detector) or a corrupt
  sample. A Kalman observer fed through one would see a huge velocity for a few samples, so
  `report` restarts it there (`segment_starts`).
- **backward time**: a sample older than the newest one already kept (the boot clock stepped back
  by less than a reboot). Such samples are dropped until the clock passes the newest kept time again,
  and `report` restarts its observer there too.
- **non-finite**: NaN or Inf in any axis (PX4 logs NaN before the estimator has a position).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_mav.control.jumps import JUMP_MIN_M, JUMP_SPEED_MPS

__all__ = ["JUMP_MIN_M", "JUMP_SPEED_MPS", "Jump", "BackStep", "position_jumps", "monotonic_keep",
           "segment_starts"]

@dataclass(frozen=True)
class Jump:
    index: int  # the first sample after the jump
    t_s: float  # its time
    distance_m: float
    dt_s: float


@dataclass(frozen=True)
class BackStep:
    index: int  # the first sample older than the newest kept one
    t_s: float  # the newest kept time at that point
    back_s: float  # how far the clock went back
    dropped: int  # samples dropped until the clock passed the newest kept time again


def position_jumps(t_s: np.ndarray, p: np.ndarray, *, min_m: float = JUMP_MIN_M,
                   speed_mps: float = JUMP_SPEED_MPS) -> list[Jump]:
    """Steps of one position stream (t_s increasing) that are at least min_m long and faster than speed_mps."""
    if t_s.size < 2:
        return []
    dp = np.linalg.norm(np.diff(p, axis=0), axis=1)
    dt = np.diff(t_s)
    fast = (dp >= min_m) & (dp > speed_mps * np.maximum(dt, 0.0))
    return [Jump(int(k) + 1, float(t_s[k + 1]), float(dp[k]), float(dt[k])) for k in np.flatnonzero(fast)]


def monotonic_keep(t: np.ndarray) -> tuple[np.ndarray, list[BackStep]]:
    """(keep mask, back steps) of one stream of times: keep a sample only if it is newer than every
    kept one before it (equal times are kept here; duplicates are counted separately)."""
    if t.size == 0:
        return np.ones(0, dtype=bool), []
    newest = np.concatenate([[-np.inf], np.maximum.accumulate(t)[:-1]])  # a dropped sample never raises it
    keep = t >= newest
    edges = np.diff(np.concatenate([[0], (~keep).astype(np.int8), [0]]))
    steps = [BackStep(int(a), float(newest[a]), float(np.max(newest[a:b] - t[a:b])), int(b - a))
             for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))]
    return keep, steps

def segment_starts(t_s: np.ndarray, p: np.ndarray, gap_s: float, after_s: tuple[float, ...] = ()) -> np.ndarray:
    """Indices where an observer run over this stream must start afresh: 0, after each gap longer
    than gap_s, at each position jump, and at the first sample after each time in after_s (where the
    import dropped samples that went back in time: the stamps after such a step are not to be trusted
    against the ones before)."""
    gaps = np.flatnonzero(np.diff(t_s) > gap_s) + 1
    jumps = [j.index for j in position_jumps(t_s, p)]
    backs = [int(k) for k in np.searchsorted(t_s, np.asarray(after_s, dtype=float), side="right") if 0 < k < t_s.size]
    return np.unique(np.concatenate([[0], gaps, np.asarray(jumps + backs, dtype=int)])).astype(int)
