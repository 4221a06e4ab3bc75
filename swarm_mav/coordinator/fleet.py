"""What the ground station knows about each vehicle, folded from link events.

A `{event type: handler}` table routes each event; nothing here sends anything. Modes and
arming are taken from HEARTBEAT only: an ACK says a command was received, the heartbeat says
it happened (a real ArduCopter ACKs GUIDED during boot and then reverts it).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from swarm_mav.link.events import (
    CommandAck,
    Event,
    ExtendedState,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    Origin,
    StatusText,
    SystemTime,
)

__all__ = ["VehicleState", "Fleet"]

# MAV_LANDED_STATE (common.xml)
LANDED_STATE = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}


@dataclass
class VehicleState:
    sysid: int
    autopilot: str = "unknown"
    mode: str = "UNKNOWN"
    armed: bool = False
    system_status: int = 0
    last_heartbeat_s: float = -1.0
    heartbeats: int = 0
    landed_state: int = 0
    home: tuple[float, float, float] | None = None  # lat_deg, lon_deg, alt_m of HOME_POSITION
    home_local: tuple[float, float, float] | None = None  # HOME_POSITION x, y, z in the local frame
    origin: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN (the EKF origin)
    global_position: tuple[float, float, float, float] | None = None  # lat, lon, alt, relative alt
    utc_minus_boot_ms: int | None = None  # SYSTEM_TIME: UTC (ms) at time_boot_ms 0
    acks: dict[int, int] = field(default_factory=dict)  # command -> newest MAV_RESULT
    statustext: deque[str] = field(default_factory=lambda: deque(maxlen=20))
    text_chunks: dict[int, dict[int, str]] = field(default_factory=dict)  # STATUSTEXT id -> chunks

    @property
    def local_origin(self) -> tuple[float, float, float] | None:
        """The geodetic point of this vehicle's LOCAL_POSITION_NED (0, 0, 0).

        GPS_GLOBAL_ORIGIN names it directly. Failing that, HOME_POSITION gives home and home's
        local coordinates; real vehicles boot with their EKF origin at home, so home_local is
        (0, 0, 0) and home is the origin.
        """
        if self.origin is not None:
            return self.origin
        if self.home is not None and self.home_local is not None and all(abs(c) < 1e-6 for c in self.home_local):
            return self.home
        return None


class Fleet:
    """Per-sysid VehicleState, plus the callbacks the coordinator shows to the user."""

    def __init__(self, on_mode_change: Callable[[VehicleState, str, str], None] | None = None,
                 on_statustext: Callable[[VehicleState, StatusText], None] | None = None) -> None:
        self.vehicles: dict[int, VehicleState] = {}
        self.mode_changed: set[int] = set()  # sysids whose mode changed; the control loop drains it
        self.on_mode_change = on_mode_change
        self.on_statustext = on_statustext
        self._handlers: dict[type, Callable[[VehicleState, object], None]] = {
            Heartbeat: self._heartbeat,  # type: ignore[dict-item]
            CommandAck: self._ack,  # type: ignore[dict-item]
            StatusText: self._statustext,  # type: ignore[dict-item]
            HomePosition: self._home,  # type: ignore[dict-item]
            Origin: self._origin,  # type: ignore[dict-item]
            GlobalPosition: self._global,  # type: ignore[dict-item]
            ExtendedState: self._extended,  # type: ignore[dict-item]
            SystemTime: self._system_time,  # type: ignore[dict-item]
        }

    def take_mode_changes(self) -> set[int]:
        """The sysids whose mode changed since the last call."""
        changed, self.mode_changed = self.mode_changed, set()
        return changed

    def get(self, sysid: int) -> VehicleState:
        v = self.vehicles.get(sysid)
        if v is None:
            v = self.vehicles[sysid] = VehicleState(sysid)
        return v

    def fold(self, events: list[Event]) -> None:
        for ev in events:
            handler = self._handlers.get(type(ev))
            if handler is not None:
                handler(self.get(ev.sysid), ev)  # type: ignore[union-attr]

    def _heartbeat(self, v: VehicleState, hb: Heartbeat) -> None:
        if hb.compid != 1:
            return  # only the autopilot component speaks for the vehicle
        old = v.mode
        v.autopilot, v.mode, v.armed = hb.autopilot, hb.mode, hb.armed
        v.system_status, v.last_heartbeat_s = hb.system_status, hb.t_recv_s
        v.heartbeats += 1
        if old != hb.mode and v.heartbeats > 1:
            self.mode_changed.add(v.sysid)
            if self.on_mode_change is not None:
                self.on_mode_change(v, old, hb.mode)

    def _ack(self, v: VehicleState, ack: CommandAck) -> None:
        v.acks[ack.command] = ack.result

    def _statustext(self, v: VehicleState, st: StatusText) -> None:
        whole = self._assemble(v, st)
        if whole is None:
            return
        v.statustext.append(whole.text)
        if self.on_statustext is not None:
            self.on_statustext(v, whole)

    @staticmethod
    def _assemble(v: VehicleState, st: StatusText) -> StatusText | None:
        """A chunked STATUSTEXT (non-zero id) once its last chunk (under 50 characters) is in;
        chunks are joined in chunk_seq order. An unchunked one as it is."""
        if st.chunk_id == 0:
            return st
        parts = v.text_chunks.setdefault(st.chunk_id, {})
        parts[st.chunk_seq] = st.text
        if len(st.text.encode()) >= 50:
            return None
        del v.text_chunks[st.chunk_id]
        text = "".join(parts[k] for k in sorted(parts))
        return StatusText(st.sysid, st.severity, text, st.t_recv_s)

    def _home(self, v: VehicleState, h: HomePosition) -> None:
        v.home = (h.lat_deg, h.lon_deg, h.alt_m)
        v.home_local = (h.x, h.y, h.z)

    def _origin(self, v: VehicleState, o: Origin) -> None:
        v.origin = (o.lat_deg, o.lon_deg, o.alt_m)

    def _global(self, v: VehicleState, g: GlobalPosition) -> None:
        v.global_position = (g.lat_deg, g.lon_deg, g.alt_m, g.relative_alt_m)

    def _extended(self, v: VehicleState, e: ExtendedState) -> None:
        v.landed_state = e.landed_state

    def _system_time(self, v: VehicleState, t: SystemTime) -> None:
        if t.time_unix_usec > 0:
            v.utc_minus_boot_ms = t.time_unix_usec // 1000 - t.time_boot_ms
