"""Mission files: YAML into the frozen dataclasses of ``spec``, with errors that name the file and
the field.

The schema is documented in docs/mission-format.md. Validation here is structural (types,
shapes, ranges, unknown keys); whether the graph is connected enough and the gains stable is
the certificate's job (`swarm_mav.control.certificate`), run by `check` and before any flight.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import yaml

from swarm_mav.errors import MissionError
from swarm_mav.mission.fields import (
    _MISSING,
    _describe,
    _integer,
    _matrix,
    _per_vehicle,
    _Section,
    _vector,
    _vehicle_number,
)
from swarm_mav.mission.networks import NetworkSpec, parse_networks
from swarm_mav.mission.spec import (
    ASSIGN_METHODS,
    CMAC,
    FILTER_TYPES,
    FORMATION_TYPES,
    OBSERVER_TYPES,
    REFERENCE_TYPES,
    SCHEMA_VERSION,
    SHAPE_PARAMS,
    TOPOLOGIES,
    ControllerSpec,
    FilterSpec,
    FormationKey,
    FormationSpec,
    GeoPoint,
    GraphSpec,
    LinkSpec,
    Mission,
    ObserverSpec,
    ReferenceSegment,
    ReferenceSpec,
    SafetySpec,
    SetpointSpec,
    ShapeSpec,
    VehiclesSpec,
)
from swarm_mav.vehicle_key import MAX_SYSID
from swarm_mav.yamlload import load_strict

_Timed = TypeVar("_Timed", FormationKey, ReferenceSegment)  # an item of a timed list (shapes, segments)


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
    networks = _vehicle_networks(s, count)
    sysids_raw = s.raw("sysids", None)
    if networks:
        sysids = tuple(sid for net in networks for sid in net.sysids)
    elif sysids_raw is None:
        if count > MAX_SYSID:
            raise s.error(f"{count} vehicles do not fit one MAVLink network (system ids 1..{MAX_SYSID}): list them "
                          f"in vehicles.networks, e.g. {-(-count // 250)} networks of at most 250", s.field("count"))
        sysids = tuple(range(1, count + 1))
    else:
        if not isinstance(sysids_raw, list) or len(sysids_raw) != count:
            raise s.error(f"expected a list of {count} system ids, got {_describe(sysids_raw)}", s.field("sysids"))
        sysids = tuple(_integer(x, f"{s.field('sysids')}[{i}]", s.path, minimum=1, maximum=255)
                       for i, x in enumerate(sysids_raw))
        dup = sorted({x for x in sysids if sysids.count(x) > 1})
        if dup:
            raise s.error(f"system ids must be unique; duplicated: {dup}", s.field("sysids"))
    connections = _connections(s, count)
    model = _vehicle_model(s)
    s.finish(("count", "initial_positions", "initial_velocities", "autopilot", "altitude_m",
              "origin", "sysids", "connections", "connection", "networks", "model"))
    return VehiclesSpec(count, positions, velocities, autopilot, altitude_m, origin, sysids, connections,  # type: ignore[arg-type]
                        networks, model)


def _connections(s: _Section, count: int) -> tuple[str, ...] | None:
    """``connections``: one string per vehicle; ``connection``: one link every vehicle shares."""
    if s.has("connection") and s.has("connections"):
        raise s.error("give either connection (one link for every vehicle) or connections (one per vehicle), "
                      "not both", s.field("connection"))
    if s.has("connection"):
        one = s.raw("connection")
        if not isinstance(one, str) or not one.strip():
            raise s.error(f"expected a connection string such as 'udpin:0.0.0.0:14550', got {_describe(one)}",
                          s.field("connection"))
        return (one,)
    conns_raw = s.raw("connections", None)
    connections = None
    if conns_raw is not None:
        if not isinstance(conns_raw, list) or len(conns_raw) != count:
            raise s.error(f"expected {count} connection strings (one per vehicle), got {_describe(conns_raw)}; "
                          f"for one link that every vehicle shares, write connection: 'udpin:...' instead",
                          s.field("connections"))
        for i, c in enumerate(conns_raw):
            if not isinstance(c, str) or not c.strip():
                raise s.error(f"expected a connection string such as 'udpin:127.0.0.1:14540', "
                              f"got {_describe(c)}", f"{s.field('connections')}[{i}]")
        connections = tuple(conns_raw)
    return connections


def _vehicle_networks(s: _Section, count: int) -> tuple[NetworkSpec, ...]:
    """vehicles.networks, which replaces vehicles.sysids and vehicles.connections."""
    if not s.has("networks"):
        return ()
    for other in ("sysids", "connections"):
        if s.has(other):
            raise s.error(f"vehicles.networks gives each network's sysids and connection: drop vehicles.{other}",
                          s.field(other))
    return parse_networks(s.raw("networks"), count, s.field("networks"), s.path)


def _vehicle_model(s: _Section) -> str | None:
    """vehicles.model: a packaged model name or a model file (relative to the mission's directory),
    loaded once here so that a bad one is an error naming the field."""
    from sitl_mock.vehicle_model import load_model, model_names

    raw = s.raw("model", None)
    if raw is None:
        return None
    if not isinstance(raw, str) or not raw.strip():
        raise s.error(f"expected one of {', '.join(model_names())} or a model file, got {_describe(raw)}",
                      s.field("model"))
    spec = raw
    looks_like_file = "/" in raw or raw.endswith((".yaml", ".yml"))
    if looks_like_file and s.path is not None and not Path(raw).is_absolute():
        spec = str(Path(s.path).resolve().parent / raw)
    try:
        load_model(spec)
    except ValueError as exc:
        raise s.error(str(exc), s.field("model")) from None
    return spec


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
    keys: list[FormationKey] = []

    def key(k: _Section, at_s: float) -> FormationKey:
        offsets, shape = _offsets_or_shape(k, n_vehicles, dim)
        k.finish(("at_s", "offsets", "shape"))
        return FormationKey(at_s, offsets, shape)

    blend_s = _timed_list(s, "shapes", "shape", key, keys)
    s.finish(("type", "shapes", "blend_s", "assign"))
    return FormationSpec(kind, keys=tuple(keys), blend_s=blend_s, assign=assign)


def _timed_list(s: _Section, name: str, what: str, item: Callable[[_Section, float], _Timed],
                out: list[_Timed]) -> float:
    """Parse s[name], a non-empty list of items each at `at_s` (the first at 0 by default), at least
    blend_s apart, into `out` with item(section, at_s). Returns blend_s."""
    raw = s.raw(name)
    if not isinstance(raw, list) or not raw:
        raise s.error(f"expected a non-empty list of {name}, got {_describe(raw)}", s.field(name))
    blend_s = s.number("blend_s", 1.0, positive=True)
    for i, x in enumerate(raw):
        k = _Section(x, f"{s.field(name)}[{i}]", s.path)
        at_s = k.number("at_s", 0.0 if i == 0 else _MISSING, minimum=0.0)
        new = item(k, at_s)
        if out and at_s < out[-1].at_s + blend_s:
            raise k.error(f"must be at least blend_s ({blend_s} s) after the previous {what} "
                          f"(at {out[-1].at_s} s), got {at_s}", k.field("at_s"))
        out.append(new)
    return blend_s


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
        segments: list[ReferenceSegment] = []

        def segment(g: _Section, at_s: float) -> ReferenceSegment:
            velocity = _vector(g.raw("velocity"), dim, g.field("velocity"), s.path)
            g.finish(("at_s", "velocity"))
            return ReferenceSegment(at_s, velocity)

        blend_s = _timed_list(s, "segments", "segment", segment, segments)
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
        disturbance=s.boolean("disturbance", False),
        disturbance_walk_std=s.number("disturbance_walk_std", 0.3, positive=True),
    )
    if spec.disturbance and kind != "kalman":
        raise s.error(f"needs observer.type: kalman (the disturbance state extends the Kalman bank), got {kind!r}",
                      s.field("disturbance"))
    s.finish(("type", "initial", "xi1", "xi2", "accel_noise_std_mps2", "position_noise_std_m",
              "initial_position_std_m", "initial_velocity_std_mps", "disturbance", "disturbance_walk_std"))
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
        right_hand_deg=c.number("right_hand_deg", d.right_hand_deg, minimum=0.0),
        solver=c.choice("solver", ("daqp", "osqp"), d.solver),  # type: ignore[arg-type]
        split=c.choice("split", ("auto", "nominal", "half"), d.split),  # type: ignore[arg-type]
    )
    if spec.braking_fraction > 1.0:
        raise c.error(f"must be in (0, 1] (a fraction of setpoint.max_accel_mps2), got {spec.braking_fraction}",
                      c.field("braking_fraction"))
    if spec.right_hand_deg >= 90.0:
        raise c.error(f"must be in [0, 90) degrees (0: no right-hand rule), got {spec.right_hand_deg}",
                      c.field("right_hand_deg"))
    c.finish(("gamma", "margin_m", "braking_fraction", "lag_s", "deadlock_s", "deadlock_angle_deg", "right_hand_deg",
              "solver", "split"))
    return spec


NAME_CHARS = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def _safe_name(name: str, top: _Section) -> str:
    """The name becomes a folder (out/<name>): one path component, no '..', no hidden file."""
    if not NAME_CHARS.fullmatch(name) or ".." in name:
        raise top.error(f"must be usable as a folder name: 1-100 letters, digits, '_', '-' or '.', starting with a "
                        f"letter or digit, no '..'; got {name!r}", "name")
    return name


def _inside_geofence(vehicles: VehiclesSpec, safety: SafetySpec, dim: int, top: _Section) -> None:
    """Every vehicle must start inside the fence (run refuses to arm otherwise: say it here)."""
    p = vehicles.initial_positions
    dist = np.hypot(p[:, 0], p[:, 1])
    outside = np.flatnonzero(dist > safety.geofence_radius_m)
    if outside.size:
        i = int(outside[0])
        raise top.error(f"{safety.geofence_radius_m:g} m leaves {outside.size} vehicle(s) outside the geofence at the "
                        f"start: vehicle {i + 1} is {dist[i]:.3g} m from the mission origin "
                        f"(vehicles.initial_positions[{i}])", "safety.geofence_radius_m")
    if dim == 3:
        high = np.flatnonzero(-p[:, 2] > safety.max_altitude_m)
        if high.size:
            i = int(high[0])
            raise top.error(f"{safety.max_altitude_m:g} m is below vehicle {i + 1}'s starting altitude "
                            f"{-p[i, 2]:.3g} m (vehicles.initial_positions[{i}])", "safety.max_altitude_m")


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
    name = _safe_name(top.string("name"), top)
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
        anti_windup=sp.choice("anti_windup", ("governor", "none"), "governor"),  # type: ignore[arg-type]
    )
    sp.finish(("mode", "max_accel_mps2", "max_speed_mps", "anti_windup"))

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
    _inside_geofence(vehicles, safety, dim, top)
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


def parse_mission_text(text: str, *, path: str | None = None) -> Mission:
    """Parse and validate a mission from its YAML text (a file's, or one stored in a flight
    record). Raises MissionError, naming the line of malformed YAML or the field."""
    try:
        data = load_strict(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MissionError(f"malformed YAML: {where}{problem}", path=path) from None
    if data is None:
        raise MissionError("the file is empty (or only comments): a mission is a mapping that starts with "
                           f"version: {SCHEMA_VERSION} and name: (see docs/mission-format.md)", path=path)
    if not isinstance(data, dict):
        raise MissionError(f"expected a mapping of mission fields (version: {SCHEMA_VERSION}, name: ...) at the "
                           f"top level, got {_describe(data)}", path=path)
    return parse_mission(data, path=path, text=text)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file. Raises MissionError naming the file and the field."""
    path_str = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError("no such file", path=path_str) from None
    except IsADirectoryError:
        raise MissionError("is a directory; expected a mission YAML file", path=path_str) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"cannot read: {exc}", path=path_str) from None
    return parse_mission_text(text, path=path_str)
