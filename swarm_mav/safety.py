"""Setpoint safety: saturation, finiteness, geofence and separation. Pure numpy, no I/O.

Everything here works on (N, 3) arrays in the mission frame (NED, metres) so that the
coordinator checks all vehicles in one call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from swarm_mav.control.norms import row_norms

__all__ = [
    "saturate_norm",
    "finite_rows",
    "FenceReport",
    "geofence",
    "fence_clear",
    "min_separation",
    "close_pairs",
]

# a hair under the limit, so that rounding never leaves a norm above it
_UNDER_LIMIT = 1.0 - 4 * np.finfo(float).eps
_FEW = 16  # close_pairs: fleets up to this size are first checked pair by pair, without a k-d tree
_FEW_MARGIN = 1.0 + 1e-6  # ... with a margin far above rounding, so only the tree says which pairs are close


def saturate_norm(vectors: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale each row down to a Euclidean norm of at most `limit`, keeping its direction.

    vectors : (N, k) ndarray. Returns (saturated (N, k), was_saturated (N,) bool). Non-finite rows
    are returned as zeros and flagged as saturated: a setpoint that cannot be trusted becomes
    "no acceleration / no velocity" rather than NaN on the wire.
    """
    if not (limit > 0 and math.isfinite(limit)):
        raise ValueError(f"saturation limit must be a positive finite number, got {limit}")
    out = np.array(vectors, dtype=float, copy=True)
    finite = np.isfinite(out)
    if np.count_nonzero(finite) == finite.size:  # (a count costs a fraction of .all() / .any() at a few rows)
        bad = np.zeros(len(out), dtype=bool)
    else:  # (the masked writes cost more than the rest at a few vehicles: only when needed)
        bad = ~finite.all(axis=1)
        out[bad] = 0.0
    norms = row_norms(out)
    over = norms > limit
    if np.count_nonzero(over):
        out[over] *= (limit * _UNDER_LIMIT / norms[over])[:, None]
    return out, over | bad


def finite_rows(values: np.ndarray) -> np.ndarray:
    """(N,) bool: rows whose every entry is finite."""
    return np.isfinite(values).all(axis=1)


@dataclass(frozen=True, eq=False)
class FenceReport:
    outside: np.ndarray  # (N,) bool: beyond the radius or above the ceiling
    distance_m: np.ndarray  # (N,) horizontal distance from the mission origin
    altitude_m: np.ndarray  # (N,) height above the mission origin (-down)

    @property
    def any(self) -> bool:
        return bool(np.count_nonzero(self.outside))


def geofence(positions_ned: np.ndarray, radius_m: float, max_altitude_m: float) -> FenceReport:
    """A cylinder about the mission origin: horizontal radius and a ceiling."""
    distance = np.hypot(positions_ned[:, 0], positions_ned[:, 1])
    altitude = -positions_ned[:, 2]
    outside = (distance > radius_m) | (altitude > max_altitude_m) | ~finite_rows(positions_ned)
    return FenceReport(outside, distance, altitude)


def fence_clear(p: np.ndarray, radius_m: float, altitude_m: float) -> bool:
    """True when every row of p (M, 3) is finite, within radius_m of the origin horizontally and
    at most altitude_m up (the usual tick), in a few calls: then `geofence` with limits no smaller finds
    no vehicle outside, nor near the edge at bounds no smaller (tests/coordinator/test_loop_fence.py). NaN propagates
    through the reductions, and hypot is Inf for an infinite x or y, so either makes it False."""
    if not len(p):
        return True
    z = p[:, 2]
    return bool(np.maximum.reduce(np.hypot(p[:, 0], p[:, 1])) <= radius_m and -np.minimum.reduce(z) <= altitude_m
                and np.maximum.reduce(z) < np.inf)


def close_pairs(positions: np.ndarray, min_distance_m: float) -> np.ndarray:
    """(M, 2) int array of vehicle index pairs (i < j) closer than `min_distance_m`.

    A k-d tree keeps this O(N log N): a dense distance matrix at N = 1,000 and 50 Hz costs more
    than the whole control tick.
    """
    if min_distance_m <= 0 or len(positions) < 2:
        return np.empty((0, 2), dtype=np.intp)
    if len(positions) <= _FEW and not _any_close(positions.tolist(), min_distance_m * _FEW_MARGIN):
        return np.empty((0, 2), dtype=np.intp)  # the usual answer at a few vehicles, without a tree
    pairs = cKDTree(positions).query_pairs(r=min_distance_m, output_type="ndarray")
    return np.asarray(pairs, dtype=np.intp).reshape(-1, 2)


def _any_close(points: list[list[float]], distance_m: float) -> bool:
    """Whether any two points are within distance_m, or any coordinate is not finite (plain
    Python: a few points cost less than one numpy call each)."""
    if not all(math.isfinite(c) for pt in points for c in pt):
        return True
    dist = math.dist
    return any(dist(a, b) <= distance_m for i, a in enumerate(points) for b in points[i + 1:])


def min_separation(positions: np.ndarray) -> float:
    """The smallest distance between any two vehicles (inf for fewer than two)."""
    if len(positions) < 2:
        return float("inf")
    distances, _ = cKDTree(positions).query(positions, k=2)
    return float(distances[:, 1].min())
