"""MockConfig: everything one mock fleet needs, as frozen data (built by the CLI or by tests)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sitl_mock.dynamics import DynamicsParams
from sitl_mock.vehicle_model import VehicleModel
from swarm_mav.link.packing import MAX_DATAGRAM, MAX_UDP_PAYLOAD

__all__ = ["MockConfig", "CMAC_HOME", "EARTH_RADIUS_M", "ned_to_geodetic", "grid_positions",
           "MAX_VEHICLES_PER_NETWORK", "network_problem"]

# ArduPilot SITL's default location, Canberra Model Aircraft Club (Tools/autotest/locations.txt)
CMAC_HOME = (-35.363261, 149.165230, 584.0)
EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial radius; flat-earth offsets as in MAVLink's local frames
# MAVLink system ids are one byte, 1..255 (0 is broadcast): one network holds at most 255 vehicles
MAX_VEHICLES_PER_NETWORK = 255


def network_problem(vehicles: int, reuse_sysids: bool) -> str | None:
    """Why ``vehicles`` cannot share one MAVLink network, or None. The one place this limit lives."""
    if vehicles <= MAX_VEHICLES_PER_NETWORK or reuse_sysids:
        return None
    return (f"{vehicles} vehicles do not fit one MAVLink network: system ids are 1..{MAX_VEHICLES_PER_NETWORK}, "
            f"so vehicle {MAX_VEHICLES_PER_NETWORK + 1} would repeat sysid 1 and a ground station could not tell "
            f"them apart; run one sitl-mock per group of at most {MAX_VEHICLES_PER_NETWORK} vehicles, each on its "
            f"own ports (with a mission: list the groups in vehicles.networks and start one sitl-mock per network "
            f"with --network J, or let swarm-mav run start them), or --reuse-sysids for a load test that tells "
            f"vehicles apart by source address")


def ned_to_geodetic(origin: tuple[float, float, float], ned: np.ndarray) -> np.ndarray:
    """(N, 3) NED offsets from ``origin`` (lat°, lon°, alt m) to (lat°, lon°, alt m AMSL), flat earth."""
    lat0, lon0, alt0 = origin
    ned = np.atleast_2d(np.asarray(ned, dtype=float))
    lat = lat0 + np.degrees(ned[:, 0] / EARTH_RADIUS_M)
    lon = lon0 + np.degrees(ned[:, 1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    alt = alt0 - (ned[:, 2] if ned.shape[1] > 2 else 0.0)
    return np.column_stack([lat, lon, alt])


def grid_positions(n: int, spacing_m: float = 5.0) -> np.ndarray:
    """(n, 3) homes on a square grid ``spacing_m`` apart, centred on the origin (NED, down 0)."""
    cols = max(1, math.ceil(math.sqrt(n)))
    idx = np.arange(n)
    north = (idx // cols).astype(float)
    east = (idx % cols).astype(float)
    pos = np.column_stack([north - north.mean(), east - east.mean(), np.zeros(n)]) * spacing_m
    return pos


@dataclass(frozen=True)
class MockConfig:
    """A mock fleet.

    Ports: PX4 style, vehicle i (1-based) sends UDP to ``gcs_host:(base_port + i - 1)``, or to
    ``gcs_port`` for every vehicle if set. ArduPilot style, vehicle i is a TCP server on
    ``base_port + 10 (i - 1)`` and, with ``udp_out_port`` (``--out udp:HOST:P``), also sends UDP to
    P + i - 1 (or to ``gcs_port`` for all).
    """

    vehicles: int = 1
    autopilot: Literal["px4", "ardupilot"] = "px4"
    base_port: int | None = None  # default 14540 (px4) / 5760 (ardupilot)
    gcs_port: int | None = None
    udp_out_port: int | None = None
    bind_host: str = "127.0.0.1"
    gcs_host: str = "127.0.0.1"
    home: tuple[float, float, float] = CMAC_HOME
    # mission-frame NED positions of each vehicle's home (N, 3); None: a 5 m grid around ``home``
    initial_positions: tuple[tuple[float, float, float], ...] | None = None
    sysids: tuple[int, ...] | None = None
    rate_hz: float = 50.0
    speedup: float = 1.0
    lockstep: bool = False
    lockstep_timeout_s: float = 0.5
    no_velocity: bool = False
    position_noise_m: float = 0.0
    seed: int = 0
    loss: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    kill: tuple[tuple[int, float], ...] = ()  # (vehicle number, sim time s)
    reboot: tuple[tuple[int, float], ...] = ()
    jump: tuple[tuple[int, float, tuple[float, float, float]], ...] = ()  # (vehicle, t s, NED step m)
    prearm_s: float = 2.0
    origin_s: float = 0.0  # no EKF origin / home (HOME_POSITION, GPS_GLOBAL_ORIGIN) this long after boot
    reject_offboard: bool = False  # PX4: refuse OFFBOARD; ArduPilot: refuse GUIDED
    params: tuple[tuple[str, float], ...] = ()
    signing_key: bytes | None = None
    epoch_unix_s: float | None = None  # SYSTEM_TIME epoch; None: wall clock at start (0 in lockstep)
    dynamics: DynamicsParams = field(default_factory=DynamicsParams)
    truth_path: str | None = None  # write the true state (every step) to this .npz at exit
    reuse_sysids: bool = False  # allow > 255 vehicles, sysids repeating (load tests only)
    router: bool = False  # with gcs_port: every vehicle behind one socket, frames packed (sitl_mock.router)
    max_datagram: int = MAX_DATAGRAM  # router: the longest datagram of packed frames (loopback: up to 65,507)
    read_at_steps: bool = False  # real time: read what arrived only at each step's time, not as it arrives
    # the autopilot's setpoint response and estimate errors (sitl_mock.vehicle_model); ideal: dynamics
    vehicle_model: VehicleModel = field(default_factory=VehicleModel)

    def resolved_base_port(self) -> int:
        if self.base_port is not None:
            return self.base_port
        return 14540 if self.autopilot == "px4" else 5760

    def udp_ports(self) -> list[int]:
        """The GCS port each vehicle sends UDP to (empty for ArduPilot vehicles without UDP output)."""
        if self.autopilot == "px4":
            base = self.resolved_base_port()
            return [self.gcs_port if self.gcs_port is not None else base + i for i in range(self.vehicles)]
        if self.gcs_port is not None:
            return [self.gcs_port] * self.vehicles
        if self.udp_out_port is not None:
            return [self.udp_out_port + i for i in range(self.vehicles)]
        return []

    def _port_problem(self) -> str | None:
        base = self.resolved_base_port()
        for name, value in (("base-port", base), ("gcs-port", self.gcs_port), ("out", self.udp_out_port)):
            if value is not None and not 1 <= value <= 65535:
                return f"--{name} {value} is outside 1..65535"
        last = self.vehicles - 1
        layouts = [("UDP", "base-port", base, 1)] if self.autopilot == "px4" and self.gcs_port is None else []
        if self.autopilot == "ardupilot":
            layouts.append(("TCP", "base-port", base, 10))
            if self.udp_out_port is not None and self.gcs_port is None:
                layouts.append(("UDP", "out", self.udp_out_port, 1))
        for kind, name, first, stride in layouts:
            if first + stride * last > 65535:
                return (f"--{name} {first} with {self.vehicles} vehicles needs {kind} ports up to "
                        f"{first + stride * last} (vehicle i on {first} + {stride}(i - 1)), beyond 65535: "
                        f"choose a base port <= {65535 - stride * last}")
        return None

    def home_offsets(self) -> np.ndarray:
        if self.initial_positions is None:
            return grid_positions(self.vehicles)
        pos = np.array(self.initial_positions, dtype=float)
        if pos.shape[1] == 2:
            pos = np.column_stack([pos, np.zeros(len(pos))])
        return pos

    def resolved_sysids(self) -> tuple[int, ...]:
        # beyond 255 vehicles (only with reuse_sysids) they repeat and the ground station tells
        # vehicles apart by their endpoint (each vehicle has its own socket)
        return self.sysids if self.sysids is not None else tuple(k % 255 + 1 for k in range(self.vehicles))

    def validate(self) -> None:
        """Raise ValueError with a one-line message naming the bad field."""
        if self.vehicles < 1:
            raise ValueError(f"vehicles must be >= 1, got {self.vehicles}")
        problem = network_problem(self.vehicles, self.reuse_sysids) or self._port_problem()
        if problem:
            raise ValueError(problem)
        if self.autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"autopilot must be px4 or ardupilot, got {self.autopilot!r}")
        for name in ("rate_hz", "speedup", "lockstep_timeout_s", "position_noise_m", "latency_ms", "jitter_ms",
                     "prearm_s", "origin_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name.replace('_', '-')} must be a finite number, got {getattr(self, name)}")
        if not self.rate_hz > 0:
            raise ValueError(f"rate-hz must be > 0, got {self.rate_hz}")
        if not self.speedup > 0:
            raise ValueError(f"speedup must be > 0, got {self.speedup}")
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        for name in ("latency_ms", "jitter_ms", "position_noise_m", "prearm_s", "origin_s", "lockstep_timeout_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        self.vehicle_model.validate()
        sysids = self.resolved_sysids()
        unique = len(set(sysids)) == len(sysids) or self.reuse_sysids
        if len(sysids) != self.vehicles or not unique or not all(1 <= s <= 255 for s in sysids):
            raise ValueError(f"sysids must be {self.vehicles} unique ids in 1..255, got {sysids}")
        if self.router and self.gcs_port is None:
            raise ValueError("--router puts every vehicle behind one socket sending to --gcs-port: give --gcs-port")
        if not 64 <= self.max_datagram <= MAX_UDP_PAYLOAD:
            raise ValueError(f"--max-datagram must be 64..{MAX_UDP_PAYLOAD} bytes (a UDP payload), "
                             f"got {self.max_datagram}")
        if self.max_datagram != MAX_DATAGRAM and not self.router:
            raise ValueError("--max-datagram sizes --router's packed datagrams: give --router")
        if self.read_at_steps and self.lockstep:
            raise ValueError("--read-at-steps is for real time: a lockstep mock reads what arrives as it arrives")
        if self.initial_positions is not None and len(self.initial_positions) != self.vehicles:
            raise ValueError(f"initial positions: expected {self.vehicles} rows, got {len(self.initial_positions)}")
        for what, items in (("kill", self.kill), ("reboot", self.reboot),
                            ("jump", tuple((v, t) for v, t, _ in self.jump))):
            for vehicle, t in items:
                if not 1 <= vehicle <= self.vehicles or t < 0:
                    raise ValueError(f"--{what} {vehicle}@{t}: vehicle must be 1..{self.vehicles} and time >= 0")
