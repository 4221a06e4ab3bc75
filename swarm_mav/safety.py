"""Setpoint safety: saturation, finiteness, geofence and separation. Pure numpy, no I/O.

Everything here works on (N, 3) arrays in the mission frame (NED, metres) so that the
coordinator checks all vehicles in one call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "saturate_norm",
    "finite_rows",
    "FenceReport",
    "geofence",
    "min_separation",
    "close_pairs",
]


def saturate_norm(vectors: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale each row down to a Euclidean norm of at most `limit`, keeping its direction.

    vectors : (N, k) ndarray. Returns (saturated (N, k), was_saturated (N,) bool). Non-finite rows
    are returned as zeros and flagged as saturated: a setpoint that cannot be trusted becomes
    "no acceleration / no velocity" rather than NaN on the wire.
    """
    if limit <= 0 or not np.isfinite(limit):
        raise ValueError(f"saturation limit must be a positive finite number, got {limit}")
    out = np.array(vectors, dtype=float, copy=True)
    bad = ~finite_rows(out)
    out[bad] = 0.0
    norms = np.linalg.norm(out, axis=1)
    over = norms > limit
    # a hair under the limit, so that rounding never leaves a norm above it
    out[over] *= (limit * (1.0 - 4 * np.finfo(float).eps) / norms[over])[:, None]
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
        return bool(self.outside.any())


def geofence(positions_ned: np.ndarray, radius_m: float, max_altitude_m: float) -> FenceReport:
    """A cylinder about the mission origin: horizontal radius and a ceiling."""
    distance = np.hypot(positions_ned[:, 0], positions_ned[:, 1])
    altitude = -positions_ned[:, 2]
    outside = (distance > radius_m) | (altitude > max_altitude_m) | ~finite_rows(positions_ned)
    return FenceReport(outside, distance, altitude)


def close_pairs(positions: np.ndarray, min_distance_m: float) -> np.ndarray:
    """(M, 2) int array of vehicle index pairs (i < j) closer than `min_distance_m`.

    A k-d tree keeps this O(N log N): a dense distance matrix at N = 1,000 and 50 Hz costs more
    than the whole control tick.
    """
    if min_distance_m <= 0 or len(positions) < 2:
        return np.empty((0, 2), dtype=np.intp)
    pairs = cKDTree(positions).query_pairs(r=min_distance_m, output_type="ndarray")
    return np.asarray(pairs, dtype=np.intp).reshape(-1, 2)


def min_separation(positions: np.ndarray) -> float:
    """The smallest distance between any two vehicles (inf for fewer than two)."""
    if len(positions) < 2:
        return float("inf")
    distances, _ = cKDTree(positions).query(positions, k=2)
    return float(distances[:, 1].min())
