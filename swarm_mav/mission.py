"""Mission files: YAML into frozen dataclasses, with errors that name the file and the field.

The schema is documented in docs/mission-format.md. Validation here is structural (types,
shapes, ranges, unknown keys); whether the graph is connected enough and the gains stable is
the certificate's job (`swarm_mav.control.certificate`), run by `check` and before any flight.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from swarm_mav.errors import MissionError

__all__ = [
    "SCHEMA_VERSION",
    "Mission",
    "VehiclesSpec",
    "GeoPoint",
    "GraphSpec",
    "ShapeSpec",
    "FormationKey",
    "FormationSpec",
    "ReferenceSegment",
    "ReferenceSpec",
    "ControllerSpec",
    "ObserverSpec",
    "SetpointSpec",
    "SafetySpec",
    "FilterSpec",
    "LinkSpec",
    "load_mission",
    "parse_mission",
]

SCHEMA_VERSION = 1

# ArduPilot SITL's default home (CMAC, Canberra): the customary origin of simulated flights.
CMAC = (-35.363261, 149.165230, 584.0)

TOPOLOGIES = ("directed-ring", "ring", "complete", "circulant", "k-nearest", "edges")
FORMATION_TYPES = ("constant", "tanh", "piecewise")
REFERENCE_TYPES = ("zero", "constant", "tanh-pulse", "piecewise")
OBSERVER_TYPES = ("kalman", "luenberger", "none")
ASSIGN_METHODS = ("auto", "bottleneck", "none")
FILTER_TYPES = ("cbf", "off")

# shape kind -> {parameter: (required, default)}; z_step_m is added for 2D kinds.
SHAPE_PARAMS: dict[str, dict[str, tuple[bool, float | None]]] = {
    "polygon": {"radius_m": (True, None), "rotation_deg": (False, 0.0)},
    "line": {"spacing_m": (True, None), "heading_deg": (False, 90.0)},
    "grid": {"spacing_m": (True, None), "columns": (False, None)},
    "v": {"spacing_m": (True, None), "angle_deg": (False, 90.0)},
    "sphere": {"radius_m": (True, None)},
}


@dataclass(frozen=True)
class GeoPoint:
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, eq=False)
class VehiclesSpec:
    count: int
    initial_positions: np.ndarray  # (N, n) mission frame, metres
    initial_velocities: np.ndarray  # (N, n)
    autopilot: Literal["px4", "ardupilot"]
    altitude_m: float
    origin: GeoPoint
    sysids: tuple[int, ...]
    connections: tuple[str, ...] | None


@dataclass(frozen=True, eq=False)
class GraphSpec:
    topology: str
    offsets: tuple[int, ...] | None = None
    k: int | None = None
    symmetric: bool = True
    edges: tuple[tuple[int, int], ...] | None = None  # 0-based (i receives from j)


@dataclass(frozen=True)
class ShapeSpec:
    kind: str
    params: Mapping[str, float]


@dataclass(frozen=True, eq=False)
class FormationKey:
    at_s: float
    offsets: np.ndarray | None  # (N, n), or None when `shape` is given
    shape: ShapeSpec | None


@dataclass(frozen=True, eq=False)
class FormationSpec:
    type: str
    offsets: np.ndarray | None = None
    shape: ShapeSpec | None = None
    delta0: np.ndarray | None = None
    delta1: np.ndarray | None = None
    a: float = 1.0
    b: float = 0.0
    keys: tuple[FormationKey, ...] = ()
    blend_s: float = 1.0
    assign: str | None = None  # auto | bottleneck | none; None: auto for shapes, none for offsets


@dataclass(frozen=True, eq=False)
class ReferenceSegment:
    at_s: float
    velocity: np.ndarray  # (n,)


@dataclass(frozen=True, eq=False)
class ReferenceSpec:
    type: str
    velocity: np.ndarray | None = None
    base: np.ndarray | None = None
    amplitude: np.ndarray | None = None
    t_on_s: float = 0.0
    t_off_s: float = 0.0
    rate: float = 1.0
    segments: tuple[ReferenceSegment, ...] = ()
    blend_s: float = 1.0
    pins: np.ndarray | None = None  # (N,) bool; None means every vehicle knows v_d

    @property
    def full_information(self) -> bool:
        return self.pins is None


@dataclass(frozen=True, eq=False)
class ControllerSpec:
    k: np.ndarray  # (N,)
    gamma: np.ndarray  # (N,)
    c: float
    mu: float | None


@dataclass(frozen=True, eq=False)
class ObserverSpec:
    type: str
    initial: Literal["measured", "zero"]
    xi1: np.ndarray  # (N,)
    xi2: np.ndarray  # (N,)
    accel_noise_std_mps2: float
    position_noise_std_m: float
    initial_position_std_m: float
    initial_velocity_std_mps: float


@dataclass(frozen=True)
class SetpointSpec:
    mode: Literal["acceleration", "velocity"]
    max_accel_mps2: float
    max_speed_mps: float


@dataclass(frozen=True)
class FilterSpec:
    """safety.filter and safety.cbf (docs/mission-format.md, "Safety filter")."""

    type: Literal["cbf", "off"] = "cbf"
    gamma: float = 1.0
    margin_m: float = 0.2
    braking_fraction: float = 0.5
    lag_s: float = 0.3
    deadlock_s: float = 1.0
    deadlock_angle_deg: float = 90.0
    solver: Literal["daqp", "osqp"] = "daqp"


@dataclass(frozen=True)
class SafetySpec:
    geofence_radius_m: float
    max_altitude_m: float
    min_separation_m: float
    end_action: Literal["hold", "land"]
    link_timeout_s: float
    filter: FilterSpec = field(default_factory=FilterSpec)


@dataclass(frozen=True)
class LinkSpec:
    telemetry_rate_hz: float
    baud: int | None
    bandwidth_bytes_s: float | None


@dataclass(frozen=True, eq=False)
class Mission:
    version: int
    name: str
    description: str
    duration_s: float
    dimension: int
    vehicles: VehiclesSpec
    graph: GraphSpec
    formation: FormationSpec
    reference: ReferenceSpec
    controller: ControllerSpec
    observer: ObserverSpec
    control_rate_hz: float
    setpoint: SetpointSpec
    safety: SafetySpec
    link: LinkSpec
    path: str | None = None
    text: str = field(default="", repr=False)

    @property
    def n_vehicles(self) -> int:
        return self.vehicles.count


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
    return number


def _integer(value: object, where: str, path: str | None, *, minimum: int | None = None,
             maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MissionError(f"expected a whole number, got {_describe(value)}", path=path, field=where)
    if minimum is not None and value < minimum:
        raise MissionError(f"must be >= {minimum}, got {value}", path=path, field=where)
    if maximum is not None and value > maximum:
        raise MissionError(f"must be <= {maximum}, got {value}", path=path, field=where)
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

def _vehicles(s: _Section, dim: int) -> VehiclesSpec:
    count = s.integer("count", minimum=2)
    positions = _matrix(s.raw("initial_positions"), count, dim, s.field("initial_positions"), s.path)
    velocities_raw = s.raw("initial_velocities", None)
    velocities = (np.zeros((count, dim)) if velocities_raw is None else
                  _matrix(velocities_raw, count, dim, s.field("initial_velocities"), s.path))
    autopilot = s.choice("autopilot", ("px4", "ardupilot"), "px4")
    altitude_m = s.number("altitude_m", 5.0, positive=True)
    o = s.section("origin")
    origin = GeoPoint(
        lat_deg=o.number("lat_deg", CMAC[0]),
        lon_deg=o.number("lon_deg", CMAC[1]),
        alt_m=o.number("alt_m", CMAC[2]),
    )
    if not -90.0 <= origin.lat_deg <= 90.0:
        raise o.error(f"must be within [-90, 90], got {origin.lat_deg}", o.field("lat_deg"))
    if not -180.0 <= origin.lon_deg <= 180.0:
        raise o.error(f"must be within [-180, 180], got {origin.lon_deg}", o.field("lon_deg"))
    o.finish(("lat_deg", "lon_deg", "alt_m"))
    sysids_raw = s.raw("sysids", None)
    if sysids_raw is None:
        sysids = tuple(range(1, count + 1))
    else:
        if not isinstance(sysids_raw, list) or len(sysids_raw) != count:
            raise s.error(f"expected a list of {count} system ids, got {_describe(sysids_raw)}", s.field("sysids"))
        sysids = tuple(_integer(x, f"{s.field('sysids')}[{i}]", s.path, minimum=1, maximum=255)
                       for i, x in enumerate(sysids_raw))
        dup = sorted({x for x in sysids if sysids.count(x) > 1})
        if dup:
            raise s.error(f"system ids must be unique; duplicated: {dup}", s.field("sysids"))
    conns_raw = s.raw("connections", None)
    connections = None
    if conns_raw is not None:
        if not isinstance(conns_raw, list) or len(conns_raw) not in (1, count):
            raise s.error(f"expected a list of 1 (shared) or {count} connection strings, "
                          f"got {_describe(conns_raw)}", s.field("connections"))
        for i, c in enumerate(conns_raw):
            if not isinstance(c, str) or not c.strip():
                raise s.error(f"expected a connection string such as 'udpin:127.0.0.1:14540', "
                              f"got {_describe(c)}", f"{s.field('connections')}[{i}]")
        connections = tuple(conns_raw)
    s.finish(("count", "initial_positions", "initial_velocities", "autopilot", "altitude_m",
              "origin", "sysids", "connections"))
    return VehiclesSpec(count, positions, velocities, autopilot, altitude_m, origin, sysids, connections)  # type: ignore[arg-type]


def _graph(s: _Section, n_vehicles: int) -> GraphSpec:
    topology = s.choice("topology", TOPOLOGIES)
    spec = GraphSpec(topology=topology)
    if topology == "circulant":
        raw = s.raw("offsets")
        if not isinstance(raw, list) or not raw:
            raise s.error(f"expected a non-empty list of offsets, got {_describe(raw)}", s.field("offsets"))
        offsets = tuple(_integer(x, f"{s.field('offsets')}[{i}]", s.path, minimum=1, maximum=n_vehicles - 1)
                        for i, x in enumerate(raw))
        spec = GraphSpec(topology, offsets=offsets)
    elif topology == "k-nearest":
        k = s.integer("k", minimum=1, maximum=n_vehicles - 1)
        spec = GraphSpec(topology, k=k, symmetric=s.boolean("symmetric", True))
    elif topology == "edges":
        raw = s.raw("edges")
        if not isinstance(raw, list) or not raw:
            raise s.error(f"expected a non-empty list of [i, j] pairs, got {_describe(raw)}", s.field("edges"))
        edges = []
        for e, pair in enumerate(raw):
            where = f"{s.field('edges')}[{e}]"
            if not isinstance(pair, list) or len(pair) != 2:
                raise s.error(f"expected a pair [i, j] (vehicle i receives from j), got {_describe(pair)}", where)
            i = _vehicle_number(pair[0], n_vehicles, f"{where}[0]", s.path)
            j = _vehicle_number(pair[1], n_vehicles, f"{where}[1]", s.path)
            if i == j:
                raise s.error(f"a vehicle cannot receive from itself ({i + 1})", where)
            edges.append((i, j))
        spec = GraphSpec(topology, edges=tuple(edges))
    s.finish({"circulant": ("topology", "offsets"), "k-nearest": ("topology", "k", "symmetric"),
              "edges": ("topology", "edges")}.get(topology, ("topology",)))
    return spec


def _shape(value: object, where: str, path: str | None, dim: int) -> ShapeSpec:
    s = _Section(value, where, path)
    kind = s.choice("kind", tuple(SHAPE_PARAMS))
    if kind == "sphere" and dim != 3:
        raise s.error("the sphere shape needs dimension: 3", s.field("kind"))
    params: dict[str, float] = {}
    table = dict(SHAPE_PARAMS[kind])
    if kind != "sphere" and dim == 3:
        table["z_step_m"] = (False, 0.0)
    for name, (required, default) in table.items():
        if name == "columns":
            value_int = s.integer(name, None, minimum=1, allow_null=True)
            if value_int is not None:
                params[name] = value_int
            continue
        value_f = s.number(name, _MISSING if required else default,
                           positive=name.endswith("_m") and name != "z_step_m")
        params[name] = value_f
    s.finish(("kind", *table))
    return ShapeSpec(kind, params)


def _offsets_or_shape(s: _Section, n_vehicles: int, dim: int) -> tuple[np.ndarray | None, ShapeSpec | None]:
    if s.has("offsets") and s.has("shape"):
        raise s.error("give either offsets or shape, not both")
    if s.has("offsets"):
        return _matrix(s.raw("offsets"), n_vehicles, dim, s.field("offsets"), s.path), None
    if s.has("shape"):
        return None, _shape(s.raw("shape"), s.field("shape"), s.path, dim)
    raise s.error("needs offsets (one row per vehicle) or a shape")


def _assign(s: _Section, kind: str) -> str | None:
    value = s.raw("assign", None)
    if value is None:
        return None
    if value not in ASSIGN_METHODS:
        raise s.error(f"got {_describe(value)}; allowed: {', '.join(ASSIGN_METHODS)}", s.field("assign"))
    if kind == "tanh" and value != "none":
        raise s.error("a tanh morph keeps its rows (delta0, delta1 per vehicle): only 'none' applies",
                      s.field("assign"))
    return str(value)


def _formation(s: _Section, n_vehicles: int, dim: int) -> FormationSpec:
    kind = s.choice("type", FORMATION_TYPES, "constant")
    assign = _assign(s, kind)
    if kind == "constant":
        offsets, shape = _offsets_or_shape(s, n_vehicles, dim)
        s.finish(("type", "offsets", "shape", "assign"))
        return FormationSpec(kind, offsets=offsets, shape=shape, assign=assign)
    if kind == "tanh":
        spec = FormationSpec(
            kind,
            delta0=_matrix(s.raw("delta0"), n_vehicles, dim, s.field("delta0"), s.path),
            delta1=_matrix(s.raw("delta1"), n_vehicles, dim, s.field("delta1"), s.path),
            a=s.number("a"),
            b=s.number("b", 0.0),
        )
        s.finish(("type", "delta0", "delta1", "a", "b", "assign"))
        return spec
    raw = s.raw("shapes")
    if not isinstance(raw, list) or not raw:
        raise s.error(f"expected a non-empty list of shapes, got {_describe(raw)}", s.field("shapes"))
    blend_s = s.number("blend_s", 1.0, positive=True)
    keys = []
    for i, item in enumerate(raw):
        k = _Section(item, f"{s.field('shapes')}[{i}]", s.path)
        at_s = k.number("at_s", 0.0 if i == 0 else _MISSING, minimum=0.0)
        offsets, shape = _offsets_or_shape(k, n_vehicles, dim)
        k.finish(("at_s", "offsets", "shape"))
        if keys and at_s < keys[-1].at_s + blend_s:
            raise k.error(f"must be at least blend_s ({blend_s} s) after the previous shape "
                          f"(at {keys[-1].at_s} s), got {at_s}", k.field("at_s"))
        keys.append(FormationKey(at_s, offsets, shape))
    s.finish(("type", "shapes", "blend_s", "assign"))
    return FormationSpec(kind, keys=tuple(keys), blend_s=blend_s, assign=assign)


def _reference(s: _Section, n_vehicles: int, dim: int) -> ReferenceSpec:
    kind = s.choice("type", REFERENCE_TYPES, "zero")
    pins_raw = s.raw("pins", "all")
    pins: np.ndarray | None
    if pins_raw == "all":
        pins = None
    elif isinstance(pins_raw, list) and pins_raw:
        pins = np.zeros(n_vehicles, dtype=bool)
        for i, x in enumerate(pins_raw):
            pins[_vehicle_number(x, n_vehicles, f"{s.field('pins')}[{i}]", s.path)] = True
        if pins.all():
            pins = None
    else:
        raise s.error(f"expected 'all' or a non-empty list of vehicle numbers (1..{n_vehicles}) "
                      f"that know v_d, got {_describe(pins_raw)}", s.field("pins"))
    vec = lambda key: _vector(s.raw(key), dim, s.field(key), s.path)  # noqa: E731
    if kind == "zero":
        spec = ReferenceSpec(kind, pins=pins)
        allowed: tuple[str, ...] = ("type", "pins")
    elif kind == "constant":
        spec = ReferenceSpec(kind, velocity=vec("velocity"), pins=pins)
        allowed = ("type", "velocity", "pins")
    elif kind == "tanh-pulse":
        spec = ReferenceSpec(kind, base=vec("base"), amplitude=vec("amplitude"),
                             t_on_s=s.number("t_on_s"), t_off_s=s.number("t_off_s"),
                             rate=s.number("rate", 1.0, positive=True), pins=pins)
        if spec.t_off_s <= spec.t_on_s:
            raise s.error(f"t_off_s ({spec.t_off_s}) must be after t_on_s ({spec.t_on_s})", s.field("t_off_s"))
        allowed = ("type", "base", "amplitude", "t_on_s", "t_off_s", "rate", "pins")
    else:
        raw = s.raw("segments")
        if not isinstance(raw, list) or not raw:
            raise s.error(f"expected a non-empty list of segments, got {_describe(raw)}", s.field("segments"))
        blend_s = s.number("blend_s", 1.0, positive=True)
        segments: list[ReferenceSegment] = []
        for i, item in enumerate(raw):
            g = _Section(item, f"{s.field('segments')}[{i}]", s.path)
            at_s = g.number("at_s", 0.0 if i == 0 else _MISSING, minimum=0.0)
            velocity = _vector(g.raw("velocity"), dim, g.field("velocity"), s.path)
            g.finish(("at_s", "velocity"))
            if segments and at_s < segments[-1].at_s + blend_s:
                raise g.error(f"must be at least blend_s ({blend_s} s) after the previous segment "
                              f"(at {segments[-1].at_s} s), got {at_s}", g.field("at_s"))
            segments.append(ReferenceSegment(at_s, velocity))
        spec = ReferenceSpec(kind, segments=tuple(segments), blend_s=blend_s, pins=pins)
        allowed = ("type", "segments", "blend_s", "pins")
    s.finish(allowed)
    return spec


def _controller(s: _Section, n_vehicles: int, partial: bool) -> ControllerSpec:
    k = _per_vehicle(s.raw("k"), n_vehicles, s.field("k"), s.path)
    gamma = _per_vehicle(s.raw("gamma"), n_vehicles, s.field("gamma"), s.path)
    c = s.number("c", positive=True)
    mu = s.number("mu", None, positive=True, allow_null=True)
    if partial and mu is None:
        raise s.error("is required when reference.pins lists only some vehicles "
                      "(the distributed reference observer (24) needs its gain)", s.field("mu"))
    s.finish(("k", "gamma", "c", "mu"))
    return ControllerSpec(k, gamma, c, mu)


def _observer(s: _Section, n_vehicles: int) -> ObserverSpec:
    kind = s.choice("type", OBSERVER_TYPES, "kalman")
    initial = s.choice("initial", ("measured", "zero"), "measured")
    xi1 = _per_vehicle(s.raw("xi1", 6.0), n_vehicles, s.field("xi1"), s.path)
    xi2 = _per_vehicle(s.raw("xi2", 5.0), n_vehicles, s.field("xi2"), s.path)
    spec = ObserverSpec(
        type=kind,
        initial=initial,  # type: ignore[arg-type]
        xi1=xi1,
        xi2=xi2,
        accel_noise_std_mps2=s.number("accel_noise_std_mps2", 0.5, positive=True),
        position_noise_std_m=s.number("position_noise_std_m", 0.05, positive=True),
        initial_position_std_m=s.number("initial_position_std_m", 1.0, positive=True),
        initial_velocity_std_mps=s.number("initial_velocity_std_mps", 1.0, positive=True),
    )
    s.finish(("type", "initial", "xi1", "xi2", "accel_noise_std_mps2", "position_noise_std_m",
              "initial_position_std_m", "initial_velocity_std_mps"))
    return spec


def _safety_filter(sf: _Section) -> FilterSpec:
    """safety.filter (cbf | off) and its parameters, safety.cbf."""
    if sf.data.get("filter") is False:  # YAML 1.1 reads a bare `off` as false
        sf.data["filter"] = "off"
    kind = sf.choice("filter", FILTER_TYPES, "cbf")
    c = sf.section("cbf")
    d = FilterSpec()
    spec = FilterSpec(
        type=kind,  # type: ignore[arg-type]
        gamma=c.number("gamma", d.gamma, positive=True),
        margin_m=c.number("margin_m", d.margin_m, minimum=0.0),
        braking_fraction=c.number("braking_fraction", d.braking_fraction, positive=True),
        lag_s=c.number("lag_s", d.lag_s, minimum=0.0),
        deadlock_s=c.number("deadlock_s", d.deadlock_s, positive=True),
        deadlock_angle_deg=c.number("deadlock_angle_deg", d.deadlock_angle_deg),
        solver=c.choice("solver", ("daqp", "osqp"), d.solver),  # type: ignore[arg-type]
    )
    if spec.braking_fraction > 1.0:
        raise c.error(f"must be in (0, 1] (a fraction of setpoint.max_accel_mps2), got {spec.braking_fraction}",
                      c.field("braking_fraction"))
    c.finish(("gamma", "margin_m", "braking_fraction", "lag_s", "deadlock_s", "deadlock_angle_deg", "solver"))
    return spec


TOP_LEVEL = ("version", "name", "description", "duration_s", "dimension", "vehicles", "graph",
             "formation", "reference", "controller", "observer", "control_rate_hz", "setpoint",
             "safety", "link")


def parse_mission(data: object, *, path: str | None = None, text: str = "") -> Mission:
    """Validate a parsed YAML document and build the Mission. Raises MissionError."""
    top = _Section(data, "", path)
    if not top.has("version"):
        raise top.error(f"is required (this swarm-mav reads version {SCHEMA_VERSION})", "version")
    version = top.integer("version")
    if version != SCHEMA_VERSION:
        raise top.error(f"unsupported version {version}; this swarm-mav reads version {SCHEMA_VERSION}", "version")
    name = top.string("name")
    description = top.raw("description", "")
    if not isinstance(description, str):
        raise top.error(f"expected a string, got {_describe(description)}", "description")
    duration_s = top.number("duration_s", positive=True)
    dim = top.integer("dimension", 2, minimum=2, maximum=3)
    vehicles = _vehicles(top.section("vehicles", required=True), dim)
    n = vehicles.count
    graph = _graph(top.section("graph", required=True), n)
    formation = _formation(top.section("formation", required=True), n, dim)
    reference = _reference(top.section("reference"), n, dim)
    controller = _controller(top.section("controller", required=True), n, not reference.full_information)
    observer = _observer(top.section("observer"), n)
    control_rate_hz = top.number("control_rate_hz", 50.0, positive=True)

    sp = top.section("setpoint")
    setpoint = SetpointSpec(
        mode=sp.choice("mode", ("acceleration", "velocity"), "acceleration"),  # type: ignore[arg-type]
        max_accel_mps2=sp.number("max_accel_mps2", 4.0, positive=True),
        max_speed_mps=sp.number("max_speed_mps", 5.0, positive=True),
    )
    sp.finish(("mode", "max_accel_mps2", "max_speed_mps"))

    sf = top.section("safety")
    safety = SafetySpec(
        geofence_radius_m=sf.number("geofence_radius_m", 100.0, positive=True),
        max_altitude_m=sf.number("max_altitude_m", 50.0, positive=True),
        min_separation_m=sf.number("min_separation_m", 0.3, minimum=0.0),
        end_action=sf.choice("end_action", ("hold", "land"), "hold"),  # type: ignore[arg-type]
        link_timeout_s=sf.number("link_timeout_s", 1.0, positive=True),
        filter=_safety_filter(sf),
    )
    sf.finish(("geofence_radius_m", "max_altitude_m", "min_separation_m", "end_action", "link_timeout_s",
               "filter", "cbf"))
    if vehicles.altitude_m > safety.max_altitude_m:
        raise top.error(f"vehicles.altitude_m ({vehicles.altitude_m}) is above safety.max_altitude_m "
                        f"({safety.max_altitude_m})", "vehicles.altitude_m")

    lk = top.section("link")
    link = LinkSpec(
        telemetry_rate_hz=lk.number("telemetry_rate_hz", control_rate_hz, positive=True),
        baud=lk.integer("baud", None, minimum=1, allow_null=True),
        bandwidth_bytes_s=lk.number("bandwidth_bytes_s", None, positive=True, allow_null=True),
    )
    lk.finish(("telemetry_rate_hz", "baud", "bandwidth_bytes_s"))
    top.finish(TOP_LEVEL)

    return Mission(version, name, description, duration_s, dim, vehicles, graph, formation, reference,
                   controller, observer, control_rate_hz, setpoint, safety, link, path, text)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file. Raises MissionError naming the file and the field."""
    path_str = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError("no such file", path=path_str) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"cannot read: {exc}", path=path_str) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MissionError(f"malformed YAML: {where}{problem}", path=path_str) from None
    return parse_mission(data, path=path_str, text=text)
