"""What a Link hands the coordinator: frozen dataclasses of plain floats and ints, never a
pymavlink message, plus numpy batches for the two hot messages.

Units: positions in metres (NED, the vehicle's own EKF frame), angles in degrees for geodetic
coordinates, ``time_boot_ms`` is the vehicle's own clock, ``t_recv_s`` is the ground station's
``time.monotonic()`` when the frame arrived (for link health only, never for control).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm_mav.errors import LinkError

__all__ = [
    "Heartbeat", "LocalPosition", "GlobalPosition", "HomePosition", "Origin", "CommandAck",
    "StatusText", "ExtendedState", "Timesync", "SystemTime", "ParamValue", "Malformed", "Event",
    "PositionBatch", "SetpointBatch", "PollResult", "LinkCounters",
]


@dataclass(frozen=True, slots=True)
class Heartbeat:
    sysid: int
    compid: int
    autopilot: str          # 'px4' | 'ardupilot' | 'generic'
    vehicle_type: int       # MAV_TYPE
    base_mode: int
    custom_mode: int
    system_status: int      # MAV_STATE
    armed: bool
    mode: str               # decoded per flavour: 'OFFBOARD', 'AUTO_LOITER', 'GUIDED', 'BRAKE', ...
    t_recv_s: float


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED without its velocity fields: the coordinator uses positions only."""
    sysid: int
    time_boot_ms: int
    x: float
    y: float
    z: float
    t_recv_s: float


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT: alt_m is AMSL, relative_alt_m above home."""
    sysid: int
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    t_recv_s: float = 0.0


@dataclass(frozen=True, slots=True)
class HomePosition:
    """HOME_POSITION: geodetic home and its position (x, y, z) in the vehicle's local frame."""
    sysid: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    x: float
    y: float
    z: float
    t_recv_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Origin:
    """GPS_GLOBAL_ORIGIN: the geodetic origin of the vehicle's LOCAL_POSITION_NED frame."""
    sysid: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    t_recv_s: float = 0.0


@dataclass(frozen=True, slots=True)
class CommandAck:
    sysid: int
    command: int
    result: int             # MAV_RESULT; masks.MAV_RESULT names it
    t_recv_s: float = 0.0


@dataclass(frozen=True, slots=True)
class StatusText:
    sysid: int
    severity: int           # MAV_SEVERITY, 0 emergency .. 7 debug
    text: str
    t_recv_s: float = 0.0
    chunk_id: int = 0       # MAVLink 2 `id`: non-zero for a text sent in 50-byte chunks
    chunk_seq: int = 0      # its chunk number


@dataclass(frozen=True, slots=True)
class ExtendedState:
    sysid: int
    landed_state: int       # MAV_LANDED_STATE: 1 on ground, 2 in air, 3 taking off, 4 landing
    t_recv_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Timesync:
    """TIMESYNC from a vehicle: tc1 != 0 is its answer to our request ts1 (ns)."""
    sysid: int
    tc1: int
    ts1: int
    t_recv_s: float = 0.0


@dataclass(frozen=True, slots=True)
class SystemTime:
    """SYSTEM_TIME: the vehicle's UTC clock (GPS on real vehicles) against its boot clock.
    time_unix_usec 0 means the vehicle does not know UTC."""
    sysid: int
    time_unix_usec: int
    time_boot_ms: int
    t_recv_s: float = 0.0


@dataclass(frozen=True, slots=True)
class ParamValue:
    sysid: int
    name: str
    value: float
    param_type: int
    index: int
    count: int
    t_recv_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Malformed:
    """Bytes that were not a valid frame (bad CRC, bad length, bad signature, unknown garbage)."""
    reason: str
    nbytes: int
    t_recv_s: float = 0.0


Event = (Heartbeat | LocalPosition | GlobalPosition | HomePosition | Origin | CommandAck | StatusText
         | ExtendedState | Timesync | SystemTime | ParamValue | Malformed)


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class PositionBatch:
    """Every LOCAL_POSITION_NED sample of one poll, in arrival order (a vehicle may appear twice).

    sysid : (M,) int64; time_boot_ms : (M,) int64; xyz : (M, 3) float64 NED metres;
    t_recv_s : (M,) float64 monotonic receive times.
    """
    sysid: np.ndarray
    time_boot_ms: np.ndarray
    xyz: np.ndarray
    t_recv_s: np.ndarray

    @staticmethod
    def empty() -> PositionBatch:
        return PositionBatch(_ro(np.zeros(0, np.int64)), _ro(np.zeros(0, np.int64)),
                             _ro(np.zeros((0, 3))), _ro(np.zeros(0)))

    @staticmethod
    def concat(batches: list[PositionBatch]) -> PositionBatch:
        batches = [b for b in batches if len(b)]
        if not batches:
            return PositionBatch.empty()
        if len(batches) == 1:
            return batches[0]
        return PositionBatch(*(_ro(np.concatenate([getattr(b, f) for b in batches]))
                               for f in ("sysid", "time_boot_ms", "xyz", "t_recv_s")))

    def __len__(self) -> int:
        return int(self.sysid.shape[0])

    def latest(self) -> PositionBatch:
        """Keep the sample with the newest time_boot_ms for each sysid (ties: the later arrival)."""
        if len(self) <= 1:
            return self
        order = np.lexsort((np.arange(len(self)), self.time_boot_ms, self.sysid))
        s = self.sysid[order]
        last = np.append(s[1:] != s[:-1], True)  # (np.r_ costs several times more)
        idx = order[last]
        return PositionBatch(_ro(self.sysid[idx]), _ro(self.time_boot_ms[idx]), _ro(self.xyz[idx]),
                             _ro(self.t_recv_s[idx]))

    def to_events(self) -> list[LocalPosition]:
        return [LocalPosition(int(s), int(t), float(p[0]), float(p[1]), float(p[2]), float(r))
                for s, t, p, r in zip(self.sysid, self.time_boot_ms, self.xyz, self.t_recv_s)]


@dataclass(frozen=True)
class SetpointBatch:
    """SET_POSITION_TARGET_LOCAL_NED for N vehicles at once.

    sysid, time_boot_ms, coordinate_frame, type_mask : (N,) ints; position, velocity,
    acceleration : (N, 3) float NED (m, m/s, m/s^2); yaw, yaw_rate : (N,) rad, rad/s.
    Fields the type_mask ignores may hold anything finite or not; used fields must be finite
    (``codec.check_setpoints`` refuses otherwise).
    """
    sysid: np.ndarray
    time_boot_ms: np.ndarray
    coordinate_frame: np.ndarray
    type_mask: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray

    def __len__(self) -> int:
        return int(np.shape(self.sysid)[0])

    @staticmethod
    def make(sysid, type_mask, *, position=None, velocity=None, acceleration=None, yaw=None,
             yaw_rate=None, time_boot_ms=0, coordinate_frame: int = 1) -> SetpointBatch:
        """Build a batch; absent fields are zeros; scalars broadcast over the N vehicles."""
        sid = np.atleast_1d(np.asarray(sysid, dtype=np.int64))
        n = sid.shape[0]

        # Arrays of the right shape and dtype are taken as they are (no broadcast view: that costs
        # more than the rest of the batch at small N); scalars broadcast.
        def vec3(v):
            if v is None:
                return np.zeros((n, 3))
            a = np.asarray(v, dtype=np.float64)
            if a.shape == (n, 3):
                return a
            try:
                return np.broadcast_to(a, (n, 3))
            except ValueError:
                raise LinkError(f"setpoint field has shape {a.shape}, expected ({n}, 3)") from None

        def vec1(v, dtype):
            a = np.asarray(0 if v is None else v, dtype=dtype)
            if a.shape == (n,):
                return a
            if a.ndim == 0:
                return np.full(n, a, dtype=dtype)
            try:
                return np.broadcast_to(a, (n,))
            except ValueError:
                raise LinkError(f"setpoint field has shape {a.shape}, expected ({n},)") from None

        return SetpointBatch(sid, vec1(time_boot_ms, np.int64), vec1(coordinate_frame, np.int64),
                             vec1(type_mask, np.int64), vec3(position), vec3(velocity),
                             vec3(acceleration), vec1(yaw, np.float64), vec1(yaw_rate, np.float64))


@dataclass(frozen=True)
class PollResult:
    """One poll: the non-hot events in arrival order and every position sample as a batch."""
    events: list[Event]
    positions: PositionBatch

    def __len__(self) -> int:
        return len(self.events) + len(self.positions)


@dataclass
class LinkCounters:
    """Running totals for one Link (mutable; ``snapshot()`` gives a plain dict)."""
    frames_in: int = 0
    frames_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    malformed: int = 0
    signature_failures: int = 0
    unsigned_in: int = 0
    send_errors: int = 0
    per_msg_in: dict[str, int] = field(default_factory=dict)

    def snapshot(self) -> dict[str, object]:
        d = {k: getattr(self, k) for k in ("frames_in", "frames_out", "bytes_in", "bytes_out",
                                           "malformed", "signature_failures", "unsigned_in",
                                           "send_errors")}
        d["per_msg_in"] = dict(self.per_msg_in)
        return d
