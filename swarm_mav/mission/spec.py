"""The mission as frozen dataclasses: what a validated mission file holds.

The schema is documented in docs/mission-format.md. Validation here is structural (types,
shapes, ranges, unknown keys); whether the graph is connected enough and the gains stable is
the certificate's job (`swarm_mav.control.certificate`), run by `check` and before any flight.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from swarm_mav.mission.networks import NetworkSpec, keys_of, network_index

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
    sysids: tuple[int, ...]  # each vehicle's MAVLink system id (on its own network)
    connections: tuple[str, ...] | None
    networks: tuple[NetworkSpec, ...] = ()  # several MAVLink networks; () is one network
    # the autopilot model the mock flies and `check` certifies with: ideal | px4 | arducopter | a
    # model YAML (resolved against the mission's directory); None: the mock's ideal double integrator
    model: str | None = None

    @property
    def network(self) -> tuple[int, ...]:
        """Each vehicle's network, 0-based (all 0 on a single network)."""
        return network_index(self.networks, self.count)

    @property
    def keys(self) -> tuple[int, ...]:
        """Each vehicle's key, network * 256 + sysid (`swarm_mav.vehicle_key`): its identity past the link."""
        return keys_of(self.networks, self.sysids)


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
    # the disturbance state (swarm_mav.control.disturbance): off by default; its random-walk
    # intensity, in d's unit per sqrt(s) (m/s^2 in acceleration mode, m/s in velocity mode)
    disturbance: bool = False
    disturbance_walk_std: float = 0.3


@dataclass(frozen=True)
class SetpointSpec:
    mode: Literal["acceleration", "velocity"]
    max_accel_mps2: float
    max_speed_mps: float
    # governor: the reference governor on delta(t) engages when a command saturates
    # (swarm_mav.control.antiwindup); none: the paper's law through saturation
    anti_windup: Literal["governor", "none"] = "governor"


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
    right_hand_deg: float = 30.0
    solver: Literal["daqp", "osqp"] = "daqp"
    split: Literal["auto", "nominal", "half"] = "auto"  # auto: nominal in velocity mode, half in acceleration mode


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
