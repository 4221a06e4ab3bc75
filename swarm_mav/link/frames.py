"""Geodetic <-> local NED, and one common mission frame for vehicles that each report
LOCAL_POSITION_NED relative to their own EKF origin.

North and east are exact: the WGS-84 ECEF tangent plane at the origin. Down is the altitude
difference, -(alt - alt0), because PX4 and ArduPilot both report z that way; it differs from the
tangent-plane depth by the curvature drop d^2 / 2R (7.8 cm at 1 km) by design. The inverse is
Newton-iterated to below 1e-9 m. (A flat-earth/equirectangular shortcut was measured against this
at 1e-4 relative, 0.1 m at 1 km at 584 m altitude, from ignoring altitude in the radius and the
curvature of parallels, so it is not used.)

The axes of two vehicles' tangent frames differ by a rotation of about d / R (d the distance
between their origins): 1.6e-4 rad at 1 km, i.e. 1.6 cm for a vehicle 100 m from its own origin.
``MissionFrame`` treats it as a translation only; at swarm scale (origins within 100 m) the
error is below 2 mm. The autopilots' own projections (PX4 ``lib/geo`` azimuthal equidistant on a
6,371 km sphere, ArduPilot ``Location`` equirectangular) differ from WGS-84 by up to ~0.3 % of
their own displacement; that error is theirs and is not corrected here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_mav.errors import LinkError
from swarm_mav.vehicle_key import KEY_SPACE, MAX_NETWORKS, is_key

__all__ = [
    "ORIGIN_SOURCES",
    "WGS84_A",
    "WGS84_F",
    "Geodetic",
    "MissionFrame",
    "ecef_to_enu",
    "geodetic_to_ecef",
    "geodetic_to_ned",
    "ned_to_geodetic",
    "sphere_geodetic_to_ned",
    "sphere_ned_to_geodetic",
]

WGS84_A = 6378137.0
WGS84_F = 1 / 298.257223563
_E2 = WGS84_F * (2 - WGS84_F)


@dataclass(frozen=True, slots=True)
class Geodetic:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL

    def __post_init__(self) -> None:
        ok = (math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg) and math.isfinite(self.alt_m)
              and -90 <= self.lat_deg <= 90 and -180 <= self.lon_deg <= 180)
        if not ok:
            raise LinkError(f"invalid geodetic position lat {self.lat_deg} lon {self.lon_deg} alt {self.alt_m}")


def _radii(lat_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s2 = np.sin(lat_rad) ** 2
    w = np.sqrt(1 - _E2 * s2)
    m = WGS84_A * (1 - _E2) / w ** 3  # meridional
    n = WGS84_A / w                   # prime vertical
    return m, n


def _wrap180(d: np.ndarray) -> np.ndarray:
    return (d + 180.0) % 360.0 - 180.0


def geodetic_to_ned(lat_deg, lon_deg, alt_m, origin: Geodetic) -> np.ndarray:
    """(..., 3) NED metres of geodetic points relative to ``origin`` (see module docstring)."""
    alt = np.asarray(alt_m, dtype=np.float64)
    enu = ecef_to_enu(geodetic_to_ecef(lat_deg, lon_deg, alt), origin)
    n, e, d = np.broadcast_arrays(enu[..., 1], enu[..., 0], -(alt - origin.alt_m))
    return np.stack([n, e, d], axis=-1)


def ned_to_geodetic(ned, origin: Geodetic) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of ``geodetic_to_ned``: a radii-of-curvature first guess, then Newton steps."""
    p = np.asarray(ned, dtype=np.float64)
    alt = origin.alt_m - p[..., 2]
    lat0 = math.radians(origin.lat_deg)
    m, n = _radii(np.asarray(lat0))
    lat = origin.lat_deg + np.degrees(p[..., 0] / (m + origin.alt_m))
    lon = origin.lon_deg + np.degrees(p[..., 1] / ((n + origin.alt_m) * math.cos(lat0)))
    for _ in range(4):
        err = p[..., :2] - geodetic_to_ned(lat, lon, alt, origin)[..., :2]
        mm, nn = _radii(np.radians(lat))
        lat = lat + np.degrees(err[..., 0] / (mm + alt))
        lon = lon + np.degrees(err[..., 1] / ((nn + alt) * np.cos(np.radians(lat))))
    return lat, _wrap180(lon), alt


def geodetic_to_ecef(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """Exact WGS-84 geodetic -> ECEF (m); used as the reference in tests."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A / np.sqrt(1 - _E2 * np.sin(lat) ** 2)
    h = np.asarray(alt_m, dtype=np.float64)
    return np.stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1 - _E2) + h) * np.sin(lat)], axis=-1)


def ecef_to_enu(ecef, origin: Geodetic) -> np.ndarray:
    """Exact ECEF -> ENU tangent plane at ``origin``."""
    lat, lon = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    d = np.asarray(ecef) - geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    r = np.array([[-math.sin(lon), math.cos(lon), 0.0],
                  [-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)],
                  [math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)]])
    return d @ r.T


# Which message a vehicle's EKF origin came from, best first: GPS_GLOBAL_ORIGIN is the origin;
# HOME_POSITION gives home and home's local position; GLOBAL_POSITION_INT with a LOCAL_POSITION_NED
# of about the same time gives both.
ORIGIN_SOURCES = ("gps_global_origin", "home_position", "global_position")


def sphere_geodetic_to_ned(lat_deg, lon_deg, alt_m, origin: Geodetic, radius_m: float) -> np.ndarray:
    """Flat earth on a sphere: north = dlat R, east = dlon R cos(lat0). What simple simulators (and
    the mock, sitl_mock/config.py, R = 6378137) use; exact inverse of ``sphere_ned_to_geodetic``."""
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    alt = np.asarray(alt_m, dtype=np.float64)
    n = np.radians(lat - origin.lat_deg) * radius_m
    e = np.radians(_wrap180(lon - origin.lon_deg)) * radius_m * math.cos(math.radians(origin.lat_deg))
    return np.stack(np.broadcast_arrays(n, e, -(alt - origin.alt_m)), axis=-1)


def sphere_ned_to_geodetic(ned, origin: Geodetic, radius_m: float):
    p = np.asarray(ned, dtype=np.float64)
    lat = origin.lat_deg + np.degrees(p[..., 0] / radius_m)
    lon = origin.lon_deg + np.degrees(p[..., 1] / (radius_m * math.cos(math.radians(origin.lat_deg))))
    return lat, _wrap180(lon), origin.alt_m - p[..., 2]


class MissionFrame:
    """One NED frame for the whole mission, anchored at a geodetic ``origin``.

    ``earth="wgs84"`` (default, real vehicles) or ``earth="sphere"`` with ``radius_m`` to match a
    simulator that places homes with a spherical flat-earth formula: mixing the two costs ~0.3 % of
    the distance between origins (1.6 cm for homes 5 m apart), which matters for mm-level fidelity.

    ``to_mission``/``to_vehicle`` map (N, 3) positions between each vehicle's own
    LOCAL_POSITION_NED frame and the mission frame: p_mission = p_vehicle + offset(vehicle origin).
    Vectorised over vehicles by a table indexed by vehicle key (`swarm_mav.vehicle_key`: the
    sysid on network 0, network * 256 + sysid elsewhere)."""

    def __init__(self, origin: Geodetic, *, earth: str = "wgs84", radius_m: float = 6378137.0) -> None:
        if earth not in ("wgs84", "sphere"):
            raise LinkError(f"earth model must be 'wgs84' or 'sphere', got {earth!r}")
        self.origin = origin
        self.earth = earth
        self.radius_m = float(radius_m)
        self._offset = np.full((KEY_SPACE, 3), np.nan)
        self._source: dict[int, int] = {}
        self._vehicle_origin: dict[int, Geodetic] = {}

    def ned_of(self, lat_deg, lon_deg, alt_m) -> np.ndarray:
        if self.earth == "sphere":
            return sphere_geodetic_to_ned(lat_deg, lon_deg, alt_m, self.origin, self.radius_m)
        return geodetic_to_ned(lat_deg, lon_deg, alt_m, self.origin)

    def geodetic_of(self, ned) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.earth == "sphere":
            return sphere_ned_to_geodetic(ned, self.origin, self.radius_m)
        return ned_to_geodetic(ned, self.origin)

    def _about(self, ned, ref: Geodetic):
        if self.earth == "sphere":
            return sphere_ned_to_geodetic(ned, ref, self.radius_m)
        return ned_to_geodetic(ned, ref)

    # ---- vehicle origins
    def set_vehicle_origin(self, sysid: int, origin: Geodetic, source: str = "gps_global_origin") -> bool:
        """Record a vehicle's EKF origin. A worse source never replaces a better one. Returns
        whether it was taken."""
        if source not in ORIGIN_SOURCES:
            raise LinkError(f"unknown origin source {source!r}; one of {ORIGIN_SOURCES}")
        rank = ORIGIN_SOURCES.index(source)
        if not is_key(sysid):
            raise LinkError(f"vehicle {sysid} is not (network 0..{MAX_NETWORKS - 1}, sysid 1..255)")
        if self._source.get(sysid, len(ORIGIN_SOURCES)) < rank:
            return False
        self._source[sysid] = rank
        self._vehicle_origin[sysid] = origin
        self._offset[sysid] = self.ned_of(origin.lat_deg, origin.lon_deg, origin.alt_m)
        return True

    def set_vehicle_origin_from_home(self, sysid: int, home: Geodetic, home_local_xyz) -> bool:
        """From HOME_POSITION: the origin is home moved back by home's local (x, y, z)."""
        xyz = np.asarray(home_local_xyz, dtype=np.float64)
        lat, lon, alt = self._about(-xyz, home)
        return self.set_vehicle_origin(sysid, Geodetic(float(lat), float(lon), float(alt)), "home_position")

    def set_vehicle_origin_from_fix(self, sysid: int, fix: Geodetic, local_xyz) -> bool:
        """From a GLOBAL_POSITION_INT and a LOCAL_POSITION_NED taken at about the same time."""
        xyz = np.asarray(local_xyz, dtype=np.float64)
        lat, lon, alt = self._about(-xyz, fix)
        return self.set_vehicle_origin(sysid, Geodetic(float(lat), float(lon), float(alt)), "global_position")

    def vehicle_origin(self, sysid: int) -> Geodetic | None:
        return self._vehicle_origin.get(sysid)

    def origin_source(self, sysid: int) -> str | None:
        r = self._source.get(sysid)
        return None if r is None else ORIGIN_SOURCES[r]

    def has_origin(self, sysids) -> np.ndarray:
        return ~np.isnan(self._offset[np.asarray(sysids, dtype=np.int64), 0])

    def offsets(self, sysids) -> np.ndarray:
        """(N, 3) mission-frame position of each vehicle's origin; raises if one is unknown."""
        s = np.asarray(sysids, dtype=np.int64)
        off = self._offset[s]
        if np.count_nonzero(np.isnan(off[:, 0])):
            missing = sorted(set(s[np.isnan(off[:, 0])].tolist()))
            raise LinkError(f"no EKF origin yet for vehicle sysid {missing} (need GPS_GLOBAL_ORIGIN, "
                            f"HOME_POSITION or GLOBAL_POSITION_INT)")
        return off

    def to_mission(self, sysids, xyz_vehicle) -> np.ndarray:
        return np.asarray(xyz_vehicle, dtype=np.float64) + self.offsets(sysids)

    def to_vehicle(self, sysids, xyz_mission) -> np.ndarray:
        return np.asarray(xyz_mission, dtype=np.float64) - self.offsets(sysids)
