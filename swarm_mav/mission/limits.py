"""Practical limits of every number in a mission file, in one table (docs/mission-format.md lists it).

A limit is the largest magnitude a field may take. They are generous for real flights, and small
enough that everything computed from them (the certificate's eigenvalues, one sampled tick, a
simulation's arrays) stays finite: ``k: 1e308`` used to pass the schema and then overflow in numpy.
Fields are matched by their path with list indices removed (``vehicles.initial_positions[3][0]``
is ``vehicles.initial_positions``); a number not in the table is held to DEFAULT_LIMIT.
"""

from __future__ import annotations

import re

__all__ = ["LIMITS", "MINIMA", "DEFAULT_LIMIT", "MAX_VEHICLES", "limit_for", "minimum_for"]

MAX_VEHICLES = 5000  # several MAVLink networks of up to 255 sysids each; check stays prompt
DEFAULT_LIMIT = 1e9

_GAIN = 1e4  # 1/s: a gain of 1e4 needs a tick far shorter than any autopilot takes
_LENGTH = 1e5  # m: 100 km about the mission origin
_OFFSET = 1e4  # m: a formation 10 km across
_SPEED = 200.0  # m/s
_TIME = 1e6  # s: schedule times (within duration_s in practice)

LIMITS: dict[str, float] = {
    "duration_s": 86_400.0,  # one day of flight; simulate also bounds what it holds in memory
    "vehicles.count": MAX_VEHICLES,
    "vehicles.initial_positions": _LENGTH,
    "vehicles.initial_velocities": _SPEED,
    "vehicles.altitude_m": 1e4,
    "vehicles.origin.alt_m": 1e5,
    "formation.offsets": _OFFSET,
    "formation.delta0": _OFFSET,
    "formation.delta1": _OFFSET,
    "formation.shapes.offsets": _OFFSET,
    "formation.*shape.radius_m": _OFFSET,
    "formation.*shape.spacing_m": _OFFSET,
    "formation.*shape.z_step_m": _OFFSET,
    "formation.*shape.*_deg": 3600.0,
    "formation.*shape.columns": MAX_VEHICLES,
    "formation.a": 1e3,
    "formation.b": _TIME,
    "formation.blend_s": _TIME,
    "formation.shapes.at_s": _TIME,
    "reference.velocity": _SPEED,
    "reference.base": _SPEED,
    "reference.amplitude": _SPEED,
    "reference.segments.velocity": _SPEED,
    "reference.t_on_s": _TIME,
    "reference.t_off_s": _TIME,
    "reference.rate": 1e3,
    "reference.blend_s": _TIME,
    "reference.segments.at_s": _TIME,
    "controller.k": _GAIN,
    "controller.gamma": _GAIN,
    "controller.c": _GAIN,
    "controller.mu": _GAIN,
    "observer.xi1": _GAIN,
    "observer.xi2": _GAIN * _GAIN,  # xi2 is a squared rate (1/s^2)
    "observer.*_std_*": 1e3,
    "observer.disturbance_walk_std": 1e3,
    "control_rate_hz": 1000.0,
    "setpoint.max_accel_mps2": 200.0,  # 20 g
    "setpoint.max_speed_mps": _SPEED,
    "safety.geofence_radius_m": _LENGTH,
    "safety.max_altitude_m": 1e4,
    "safety.min_separation_m": 1e3,
    "safety.link_timeout_s": 3600.0,
    "link.telemetry_rate_hz": 1000.0,
    "link.baud": 100_000_000,
    "link.bandwidth_bytes_s": 1e10,
}

# Smallest values where "> 0" is not enough: a control period of days certifies nothing useful
MINIMA: dict[str, float] = {
    "control_rate_hz": 0.1,
    "link.telemetry_rate_hz": 0.1,
}

_INDEX = re.compile(r"\[\d+\]")


def _key(field: str) -> str:
    return _INDEX.sub("", field)


def _lookup(table: dict[str, float], field: str) -> float | None:
    key = _key(field)
    if key in table:
        return table[key]
    for pattern, value in table.items():
        if "*" in pattern and re.fullmatch(pattern.replace(".", r"\.").replace("*", ".*"), key):
            return value
    return None


def limit_for(field: str) -> float:
    """The largest magnitude allowed at this field path."""
    found = _lookup(LIMITS, field)
    return DEFAULT_LIMIT if found is None else found


def minimum_for(field: str) -> float | None:
    return _lookup(MINIMA, field)
