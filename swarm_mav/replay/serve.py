"""`replay --serve`: a flight record re-emitted as live MAVLink vehicles on UDP loopback.

Each recorded vehicle becomes one UDP endpoint on 127.0.0.1 (its own source port, like one SITL
instance) that sends, PX4 style, to 127.0.0.1:base_port + i - 1 (vehicle i in sysid order; PX4's
multi-vehicle SITL puts instance i's offboard link there) and, if given, to one ground-station
port (QGroundControl and MAVProxy listen on 14550):

- LOCAL_POSITION_NED at each recorded sample's log time, with its recorded time_boot_ms and
  position in the vehicle's own frame (velocity NaN: records hold positions only, as the
  coordinator uses them);
- GLOBAL_POSITION_INT (<= 10 Hz per vehicle) from that position about the vehicle's origin;
- HEARTBEAT at 1 Hz with the recorded mode (the latest recorded HEARTBEAT, else the mode events),
  and GPS_GLOBAL_ORIGIN / HOME_POSITION with it.

Origins, in order of preference: the recorded GPS_GLOBAL_ORIGIN / HOME_POSITION frames, the
mission origin plus control_start's offsets, the mission origin. Time: the record's log time,
scaled by 1 / speedup, on the wall clock (the only place wall time is used: this *is* the
live side). Stops at the end of the record, or cleanly on Ctrl-C / SIGTERM.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import json  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import struct  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from swarm_mav.errors import RecordError, SwarmMavError  # noqa: E402
from swarm_mav.link.frames import Geodetic, ned_to_geodetic  # noqa: E402
from swarm_mav.link.masks import (  # noqa: E402
    ARDUCOPTER_MODES,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_GENERIC,
    MAV_AUTOPILOT_PX4,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    PX4_MODES,
    flavour_of,
    px4_custom_mode,
)
from swarm_mav.mission import Mission, parse_mission_text  # noqa: E402
from swarm_mav.record import schema  # noqa: E402
from swarm_mav.record.control_start import CONTROL_START_EVENT  # noqa: E402
from swarm_mav.record.reader import open_record  # noqa: E402
from swarm_mav.replay.load import heartbeats_in  # noqa: E402

__all__ = ["ServePlan", "ServeStats", "load_serve_plan", "serve_record", "serve_plan"]

MAV_TYPE_QUADROTOR = 2
MAV_STATE_ACTIVE = 4
GLOBAL_PERIOD_NS = 100_000_000  # GLOBAL_POSITION_INT at most 10 Hz per vehicle
HEARTBEAT_PERIOD_NS = 1_000_000_000
_MODE_EVENT = re.compile(r"sysid\s+(\d+):\s*(\S+)\s*->\s*(\S+)")
_GPS_GLOBAL_ORIGIN = 49
_HOME_POSITION = 242


@dataclass(eq=False)
class ServePlan:
    """What to send. Samples (M,) in send order: t_ns, sysid, time_boot_ms, xyz (M, 3) vehicle frame.
    vehicles: sysids in order (vehicle i = index + 1). heartbeats[sysid]: (t_ns, fields) sorted."""

    path: Path
    t_ns: np.ndarray
    sysid: np.ndarray
    time_boot_ms: np.ndarray
    xyz: np.ndarray
    vehicles: list[int]
    flavour: dict[int, str]
    origin: dict[int, Geodetic]
    home: dict[int, tuple[Geodetic, tuple[float, float, float]]]
    heartbeats: dict[int, list[tuple[int, dict[str, int]]]]
    origin_source: str
    mode_source: str
    warnings: list[str] = field(default_factory=list)


@dataclass
class ServeStats:
    vehicles: int = 0
    positions: int = 0
    globals: int = 0
    heartbeats: int = 0
    send_errors: int = 0
    record_s: float = 0.0
    wall_s: float = 0.0
    speedup: float = 1.0
    max_late_s: float = 0.0
    stopped: str = "end of record"  # or "signal" / "stop requested"
    targets: list[str] = field(default_factory=list)

    def text(self) -> str:
        return (f"served {self.vehicles} vehicles: {self.positions} LOCAL_POSITION_NED, {self.globals} "
                f"GLOBAL_POSITION_INT, {self.heartbeats} HEARTBEAT; {self.record_s:.1f} s of record in "
                f"{self.wall_s:.1f} s wall (x{self.speedup:g}, at most {self.max_late_s * 1000:.0f} ms late); "
                f"{self.send_errors} send errors; stopped: {self.stopped}")


def _decode(frames: list[bytes], skipped: list[int]) -> Iterator[Any]:
    """The recorded frames pymavlink can decode; ``skipped[0]`` counts the damaged ones."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    for fr in frames:
        try:
            msg = mav.decode(bytearray(fr))
        except (mavlink.MAVError, struct.error, ValueError, TypeError, IndexError):  # a damaged recorded frame
            skipped[0] += 1
            continue
        if msg is not None:
            yield msg


def load_serve_plan(path: str | Path) -> ServePlan:
    """Read a record's telemetry, origins and modes. RecordError if it has no telemetry."""
    with open_record(path) as rec:
        warnings = list(rec.warnings)
        rows = rec.telemetry_in_arrival_order()
        if not rows:
            raise RecordError(f"{rec.path} has no telemetry: nothing to serve")
        rows.sort(key=lambda r: (int(r["t_ns"]), int(r["seq"])))  # stable: arrival order within a time
        t_ns = np.array([int(r["t_ns"]) for r in rows], dtype=np.int64)
        sysid = np.array([int(r["sysid"]) for r in rows], dtype=np.int64)
        tb = np.array([int(r["time_boot_ms"]) for r in rows], dtype=np.int64)
        xyz = np.array([[np.nan if x is None else x for x in (list(r["position_vehicle"]) + [0.0])[:3]]
                        for r in rows], dtype=float)
        vehicles = sorted(set(sysid.tolist()))
        events = rec.topic(schema.EVENTS_TOPIC)
        mission_origin = _mission_origin(rec.mission_text)
        start = next((json.loads(e["text"]) for e in events if e.get("kind") == CONTROL_START_EVENT), None)

        hb: dict[int, list[tuple[int, dict[str, int]]]] = {s: [] for s in vehicles}
        origin: dict[int, Geodetic] = {}
        home: dict[int, tuple[Geodetic, tuple[float, float, float]]] = {}
        if schema.RAW_TOPIC in rec.topics:
            for t, sid, fields in heartbeats_in(rec):
                if sid in hb:
                    hb[sid].append((t, fields))
            wanted = []
            for direction, sid, _, data in rec.raw_frames():
                if direction == "in" and sid in hb and len(data) > 10 and data[0] == 0xFD and \
                        (data[7] | data[8] << 8 | data[9] << 16) in (_GPS_GLOBAL_ORIGIN, _HOME_POSITION):
                    wanted.append(data)
            skipped = [0]
            for msg in _decode(wanted, skipped):
                sid = msg.get_srcSystem()
                if msg.get_type() == "GPS_GLOBAL_ORIGIN" and sid not in origin:
                    origin[sid] = Geodetic(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
                elif msg.get_type() == "HOME_POSITION" and sid not in home:
                    home[sid] = (Geodetic(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0),
                                 (float(msg.x), float(msg.y), float(msg.z)))
            if skipped[0]:
                warnings.append(f"{skipped[0]} recorded GPS_GLOBAL_ORIGIN / HOME_POSITION frames are damaged "
                                "and were skipped")
    sources = {"recorded GPS_GLOBAL_ORIGIN"} if origin else set()
    for s in vehicles:
        if s in origin:
            continue
        if s in home:  # the origin is home moved back by home's local position
            g, (x, y, z) = home[s]
            lat, lon, alt = ned_to_geodetic(np.array([-x, -y, -z]), g)
            origin[s] = Geodetic(float(lat), float(lon), float(alt))
            sources.add("recorded HOME_POSITION")
        elif mission_origin is not None and start is not None and s in start.get("sysids", []):
            off = np.asarray(start["offsets"][start["sysids"].index(s)], dtype=float)
            lat, lon, alt = ned_to_geodetic(off, mission_origin)
            origin[s] = Geodetic(float(lat), float(lon), float(alt))
            sources.add("mission origin + control_start offsets")
        elif mission_origin is not None:
            origin[s] = mission_origin
            sources.add("mission origin")
    origin_source = ", ".join(sorted(sources)) or "none"
    missing = [s for s in vehicles if s not in origin]
    if missing:
        warnings.append(f"no origin known for vehicle sysid {missing}: no GLOBAL_POSITION_INT / HOME_POSITION for them")
    flavour = {s: flavour_of(hb[s][0][1]["autopilot"]) if hb[s] else _mission_autopilot(rec.mission_text)
               for s in vehicles}
    mode_source = "recorded HEARTBEAT"
    if not any(hb.values()):
        mode_source = _heartbeats_from_events(events, hb, flavour)
    return ServePlan(Path(path), t_ns, sysid, tb, xyz, vehicles, flavour, origin, home, hb,
                     origin_source, mode_source, warnings)


def _recorded_mission(text: str) -> Mission | None:
    """The recorded mission, or None when there is none or this version cannot read it."""
    if not text.strip():
        return None
    try:
        return parse_mission_text(text)
    except (SwarmMavError, ValueError, TypeError):
        return None


def _mission_origin(text: str) -> Geodetic | None:
    """vehicles.origin of the recorded mission (its default when absent), or None (a mission this
    version cannot read: origins must then come from the frames)."""
    m = _recorded_mission(text)
    if m is None:
        return None
    o = m.vehicles.origin
    return Geodetic(o.lat_deg, o.lon_deg, o.alt_m)


def _mission_autopilot(text: str) -> str:
    m = _recorded_mission(text)
    a = m.vehicles.autopilot if m is not None else "px4"
    return a if a in ("px4", "ardupilot") else "generic"


def _custom_mode(flavour: str, name: str) -> int | None:
    if flavour == "ardupilot":
        return ARDUCOPTER_MODES.get(name)
    ms = PX4_MODES.get(name)
    return None if ms is None else px4_custom_mode(*ms)


def _heartbeats_from_events(events: list[dict[str, Any]], hb: dict[int, list[tuple[int, dict[str, int]]]],
                            flavour: dict[int, str]) -> str:
    """Mode timelines from /events "sysid N: OLD -> NEW" (arming state unknown: not set)."""
    found = False
    for e in events:
        if e.get("kind") != "mode":
            continue
        m = _MODE_EVENT.search(str(e.get("text", "")))
        if not m or int(m.group(1)) not in hb:
            continue
        sid = int(m.group(1))
        pairs = [(0, m.group(2))] if not hb[sid] else []  # the mode before the first change
        pairs.append((int(e["t_ns"]), m.group(3)))
        for t, name in pairs:
            cm = _custom_mode(flavour[sid], name)
            if cm is not None:
                hb[sid].append((t, {"custom_mode": cm, "type": MAV_TYPE_QUADROTOR,
                                    "autopilot": _autopilot_id(flavour[sid]),
                                    "base_mode": MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                    "system_status": MAV_STATE_ACTIVE}))
                found = True
    for s in hb:
        hb[s].sort(key=lambda x: x[0])
    return "mode events" if found else "unknown (no HEARTBEAT or mode event recorded)"


def _autopilot_id(flavour: str) -> int:
    return {"px4": MAV_AUTOPILOT_PX4, "ardupilot": MAV_AUTOPILOT_ARDUPILOTMEGA}.get(flavour, MAV_AUTOPILOT_GENERIC)


@contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: object) -> None:
        stop.set()

    for sig in previous:
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


class _Vehicle:
    def __init__(self, sysid: int, plan: ServePlan, targets: list[tuple[str, int]], host: str) -> None:
        self.sysid = sysid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setblocking(False)
        self.targets = targets
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.flavour = plan.flavour[sysid]
        self.origin = plan.origin.get(sysid)
        self.home = plan.home.get(sysid)
        self.hb = plan.heartbeats.get(sysid, [])
        self.hb_i = 0
        self.last_tb = 0
        self.next_global = -1
        self.errors = 0

    def send(self, msg: Any) -> None:
        data = msg.pack(self.mav)
        for t in self.targets:
            try:
                self.sock.sendto(data, t)
            except OSError:  # nobody listening (ICMP refused) or a full buffer: a live link loses it too
                self.errors += 1
        try:  # watchers (MAVProxy, QGC) talk back; we only watch, so drain and drop
            while self.sock.recv(65536):
                pass
        except OSError:
            pass

    def heartbeat(self, t_ns: int) -> None:
        while self.hb_i + 1 < len(self.hb) and self.hb[self.hb_i + 1][0] <= t_ns:
            self.hb_i += 1
        f = self.hb[self.hb_i][1] if self.hb else {
            "custom_mode": 0, "type": MAV_TYPE_QUADROTOR, "autopilot": _autopilot_id(self.flavour),
            "base_mode": 0, "system_status": MAV_STATE_ACTIVE}
        self.send(self.mav.heartbeat_encode(f["type"], f["autopilot"], f["base_mode"], f["custom_mode"],
                                            f["system_status"]))
        if self.origin is not None:
            o = self.origin
            self.send(self.mav.gps_global_origin_encode(round(o.lat_deg * 1e7), round(o.lon_deg * 1e7),
                                                        round(o.alt_m * 1000), 0))
            g, xyz = self.home if self.home is not None else (o, (0.0, 0.0, 0.0))
            self.send(self.mav.home_position_encode(round(g.lat_deg * 1e7), round(g.lon_deg * 1e7),
                                                    round(g.alt_m * 1000), *xyz, [1.0, 0.0, 0.0, 0.0],
                                                    0.0, 0.0, 0.0, 0))

    def position(self, t_ns: int, tb: int, xyz: np.ndarray) -> int:
        """LOCAL_POSITION_NED, and GLOBAL_POSITION_INT when due; returns how many globals were sent."""
        self.last_tb = tb
        nan = float("nan")
        x, y, z = (float(c) for c in xyz)
        self.send(self.mav.local_position_ned_encode(tb, x, y, z, nan, nan, nan))
        if self.origin is None or t_ns < self.next_global or not all(map(math.isfinite, (x, y, z))):
            return 0
        self.next_global = t_ns + GLOBAL_PERIOD_NS
        lat, lon, alt = ned_to_geodetic(np.array([x, y, z]), self.origin)
        home_alt = (self.home[0].alt_m if self.home is not None else self.origin.alt_m)
        self.send(self.mav.global_position_int_encode(
            tb, round(float(lat) * 1e7), round(float(lon) * 1e7), round(float(alt) * 1000),
            round((float(alt) - home_alt) * 1000), 0, 0, 0, 65535))
        return 1

    def close(self) -> None:
        self.sock.close()


def serve_plan(plan: ServePlan, *, speedup: float = 1.0, base_port: int | None = 14540,
               gcs_port: int | None = 14550, host: str = "127.0.0.1", stop: threading.Event | None = None,
               log: Callable[[str], None] | None = None) -> ServeStats:
    """Send the plan in (scaled) real time; returns when it ends or `stop` is set."""
    if not speedup > 0:
        raise RecordError(f"speedup must be > 0, got {speedup}")
    if base_port is None and gcs_port is None:
        raise RecordError("nowhere to send: give a base port or a ground-station port")
    if base_port is not None and base_port + len(plan.vehicles) - 1 > 65535:
        raise RecordError(f"base port {base_port} + {len(plan.vehicles)} vehicles exceeds 65535")
    stop = stop or threading.Event()
    stats = ServeStats(vehicles=len(plan.vehicles), speedup=speedup)
    vehicles: dict[int, _Vehicle] = {}
    try:
        for i, s in enumerate(plan.vehicles):
            targets = ([(host, base_port + i)] if base_port is not None else []) + \
                      ([(host, gcs_port)] if gcs_port is not None else [])
            vehicles[s] = _Vehicle(s, plan, targets, host)
            stats.targets.append(f"sysid {s} -> " + ", ".join(f"{h}:{p}" for h, p in targets))
        if log is not None:
            for w in plan.warnings:
                log(f"warning: {w}")
            log(f"serving {plan.path.name}: {len(plan.vehicles)} vehicles, {plan.t_ns.size} positions over "
                f"{(plan.t_ns[-1] - plan.t_ns[0]) / 1e9:.1f} s of record at x{speedup:g}; origins: "
                f"{plan.origin_source}; modes: {plan.mode_source}")
            for line in stats.targets:
                log(f"  {line}")
        with _stop_on_signals(stop):
            _pump(plan, vehicles, speedup, stop, stats)
    finally:
        for v in vehicles.values():
            stats.send_errors += v.errors
            v.close()
    return stats


def _pump(plan: ServePlan, vehicles: dict[int, _Vehicle], speedup: float, stop: threading.Event,
          stats: ServeStats) -> None:
    t = plan.t_ns
    M = t.size
    t0 = int(t[0])
    wall0 = time.monotonic()
    next_hb = t0
    i = 0
    while i < M:
        due_ns = min(int(t[i]), next_hb)
        due_wall = wall0 + (due_ns - t0) / 1e9 / speedup
        while True:  # short sleeps so that a signal or stop request is seen quickly
            if stop.is_set():
                stats.stopped = "signal or stop request"
                break
            now = time.monotonic()
            if now >= due_wall:
                break
            time.sleep(min(due_wall - now, 0.05))
        if stop.is_set():
            break
        stats.max_late_s = max(stats.max_late_s, time.monotonic() - due_wall)
        if next_hb <= t[i]:
            for v in vehicles.values():
                v.heartbeat(next_hb)
                stats.heartbeats += 1
            next_hb += HEARTBEAT_PERIOD_NS
            continue
        j = i
        while j < M and t[j] == t[i]:  # every sample of this instant
            v = vehicles[int(plan.sysid[j])]
            stats.globals += v.position(int(t[j]), int(plan.time_boot_ms[j]), plan.xyz[j])
            stats.positions += 1
            j += 1
        i = j
    stats.record_s = (int(t[min(i, M - 1)]) - t0) / 1e9
    stats.wall_s = time.monotonic() - wall0


def serve_record(path: str | Path, *, speedup: float = 1.0, base_port: int | None = 14540,
                 gcs_port: int | None = 14550, host: str = "127.0.0.1", stop: threading.Event | None = None,
                 log: Callable[[str], None] | None = None) -> ServeStats:
    """`replay --serve`: load the record and serve it (see the module docstring)."""
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise RecordError(f"serve sends on loopback only, not {host!r}")
    return serve_plan(load_serve_plan(path), speedup=speedup, base_port=base_port, gcs_port=gcs_port,
                      host=host, stop=stop, log=log)
