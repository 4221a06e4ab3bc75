"""Typed readers for one mapping of a mission file: each pops its key and names the field path in
its MissionError."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from swarm_mav.errors import MissionError
from swarm_mav.mission.limits import limit_for, minimum_for

# --------------------------------------------------------------------------- reading helpers

_MISSING = object()


def _describe(value: object) -> str:
    if isinstance(value, bool):
        return f"boolean {value!r}"
    if isinstance(value, (int, float)):
        return f"number {value!r}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "a mapping"
    if value is None:
        return "null"
    return type(value).__name__


class _Section:
    """A mapping being read: typed getters that pop keys, then a check for leftovers."""

    def __init__(self, data: object, where: str, path: str | None) -> None:
        self.where = where
        self.path = path
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise self.error(f"expected a mapping, got {_describe(data)}", where)
        self.data: dict[str, Any] = dict(data)

    def field(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def error(self, message: str, field_path: str | None = None) -> MissionError:
        return MissionError(message, path=self.path, field=field_path or self.where or None)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: object = _MISSING) -> Any:
        if key in self.data:
            return self.data.pop(key)
        if default is _MISSING:
            raise self.error("is required", self.field(key))
        return default

    def section(self, key: str, *, required: bool = False) -> _Section:
        value = self.raw(key, _MISSING if required else None)
        return _Section(value, self.field(key), self.path)

    def number(self, key: str, default: object = _MISSING, *, positive: bool = False,
               minimum: float | None = None, allow_null: bool = False) -> Any:
        value = self.raw(key, default)
        if value is None and allow_null:
            return None
        return _number(value, self.field(key), self.path, positive=positive, minimum=minimum)

    def integer(self, key: str, default: object = _MISSING, *, minimum: int | None = None,
                maximum: int | None = None, allow_null: bool = False) -> Any:
        value = self.raw(key, default)
        if value is None and allow_null:
            return None
        return _integer(value, self.field(key), self.path, minimum=minimum, maximum=maximum)

    def string(self, key: str, default: object = _MISSING) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str) or not value.strip():
            raise self.error(f"expected a non-empty string, got {_describe(value)}", self.field(key))
        return value

    def choice(self, key: str, allowed: tuple[str, ...], default: object = _MISSING) -> str:
        value = self.raw(key, default)
        if value not in allowed:
            raise self.error(f"got {_describe(value)}; allowed: {', '.join(allowed)}", self.field(key))
        return str(value)

    def boolean(self, key: str, default: object = _MISSING) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(f"expected true or false, got {_describe(value)}", self.field(key))
        return value

    def finish(self, allowed_hint: tuple[str, ...] | None = None) -> None:
        if self.data:
            key = sorted(self.data, key=str)[0]
            hint = f"; allowed here: {', '.join(allowed_hint)}" if allowed_hint else ""
            raise self.error(f"unknown key {key!r}{hint}", self.field(str(key)))


def _number(value: object, where: str, path: str | None, *, positive: bool = False,
            minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MissionError(f"expected a number, got {_describe(value)}", path=path, field=where)
    number = float(value)
    if not math.isfinite(number):
        raise MissionError(f"expected a finite number, got {number}", path=path, field=where)
    if positive and number <= 0:
        raise MissionError(f"must be > 0, got {value}", path=path, field=where)
    if minimum is not None and number < minimum:
        raise MissionError(f"must be >= {minimum}, got {value}", path=path, field=where)
    _within_limits(number, where, path)
    return number


def _within_limits(number: float, where: str, path: str | None) -> None:
    """The practical limits of `swarm_mav.mission.limits`, for every number read."""
    limit = limit_for(where)
    if abs(number) > limit:
        bound = f"<= {limit:g}" if number > 0 else f">= {-limit:g}"
        raise MissionError(f"must be {bound} (the practical limit of this field, see docs/mission-format.md), "
                           f"got {number:g}", path=path, field=where)
    low = minimum_for(where)
    if low is not None and number < low:
        raise MissionError(f"must be >= {low:g} (the practical limit of this field), got {number:g}",
                           path=path, field=where)


def _integer(value: object, where: str, path: str | None, *, minimum: int | None = None,
             maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MissionError(f"expected a whole number, got {_describe(value)}", path=path, field=where)
    if minimum is not None and value < minimum:
        raise MissionError(f"must be >= {minimum}, got {value}", path=path, field=where)
    if maximum is not None and value > maximum:
        raise MissionError(f"must be <= {maximum}, got {value}", path=path, field=where)
    _within_limits(value, where, path)
    return value


def _matrix(value: object, rows: int, cols: int, where: str, path: str | None) -> np.ndarray:
    """An exact (rows, cols) array of finite numbers."""
    if not isinstance(value, list):
        raise MissionError(f"expected a list of {rows} rows of {cols} numbers, got {_describe(value)}",
                           path=path, field=where)
    if len(value) != rows:
        raise MissionError(f"expected {rows} rows (one per vehicle), got {len(value)}", path=path, field=where)
    out = np.empty((rows, cols))
    for i, row in enumerate(value):
        out[i] = _vector(row, cols, f"{where}[{i}]", path)
    return out


def _vector(value: object, size: int, where: str, path: str | None) -> np.ndarray:
    if not isinstance(value, list) or len(value) != size:
        got = f"{len(value)} numbers" if isinstance(value, list) else _describe(value)
        raise MissionError(f"expected {size} numbers (the mission's dimension), got {got}",
                           path=path, field=where)
    return np.array([_number(x, f"{where}[{j}]", path) for j, x in enumerate(value)])


def _per_vehicle(value: object, n_vehicles: int, where: str, path: str | None) -> np.ndarray:
    """A positive gain, scalar or one per vehicle."""
    if isinstance(value, list):
        if len(value) != n_vehicles:
            raise MissionError(f"expected a number or a list of {n_vehicles} (one per vehicle), "
                               f"got a list of {len(value)}", path=path, field=where)
        return np.array([_number(x, f"{where}[{i}]", path, positive=True) for i, x in enumerate(value)])
    return np.full(n_vehicles, _number(value, where, path, positive=True))


def _vehicle_number(value: object, n_vehicles: int, where: str, path: str | None) -> int:
    """A 1-based vehicle number from the file, returned 0-based."""
    return _integer(value, where, path, minimum=1, maximum=n_vehicles) - 1


# --------------------------------------------------------------------------- sections
