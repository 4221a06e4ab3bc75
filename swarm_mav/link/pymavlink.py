"""The default backend: raw MAVLink 2 over our own sockets, pymavlink's parser for the cold
messages and the batched codec (``codec.py``) for the two hot ones.

Why not ``mavutil`` connections: one per vehicle costs 27-33 us per vehicle-tick and uses
``select``; one shared non-blocking socket with a batched codec costs a fraction of that
(docs/autopilots.md §7, benchmarks/bench_link.py). Sockets are registered with ``selectors``
(epoll on Linux), never ``select.select``.

The link is given connection strings (one per vehicle, or one shared). Its parts, by job:
``transports`` (UDP, TCP, serial), ``inbound`` (the receive path: check, count, decode, route),
``routes`` (the vehicle table and where each sysid's frames go) and, here, the lifecycle, the
commands and the send path. Per-autopilot differences come from the tables in ``masks``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math
import selectors
import socket
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.errors import LinkError, LinkTimeout
from swarm_mav.link import codec, mmsg
from swarm_mav.link.base import FrameTap, VehicleInfo
from swarm_mav.link.endpoints import Endpoint, parse_endpoint
from swarm_mav.link.events import LinkCounters, PollResult, PositionBatch, SetpointBatch, StatusText
from swarm_mav.link.inbound import Inbound, lite_decoder
from swarm_mav.link.masks import (
    ARM_FORCE_MAGIC,
    MAV_AUTOPILOT_INVALID,
    MAV_CMD,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_COMP_ID_MISSIONPLANNER,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    encode_mode,
    land_params,
    takeoff_params,
)
from swarm_mav.link.packing import MAX_DATAGRAM, MAX_UDP_PAYLOAD, pack_datagrams, pack_frames
from swarm_mav.link.routes import Routes, Vehicle
from swarm_mav.link.transports import StreamTransport, TcpServer, Transport, UdpTransport, open_tcp, open_transport

__all__ = ["Gathered", "PymavlinkLink", "lite_decoder"]

_MAX_DATAGRAMS_PER_POLL = 200_000
_BATCH_MIN = 40  # setpoints for fewer vehicles than this go out one sendto each (measured crossover)


# Re-dialling a lost TCP connection (MAVProxy style): first try after REDIAL_FIRST_S, then the wait
# doubles up to REDIAL_MAX_S; each attempt blocks at most REDIAL_CONNECT_TIMEOUT_S (loopback
# refusals return at once).
REDIAL_FIRST_S = 0.5
REDIAL_MAX_S = 8.0
REDIAL_CONNECT_TIMEOUT_S = 0.2


class Gathered(NamedTuple):
    """A poll's datagrams as read, before they are handled (`PymavlinkLink.gather`)."""
    datas: list[bytes]
    peers: list[Any]
    times: list[float]
    segments: list[tuple[Transport, int, int]]  # (transport, first, end) into datas


@dataclass
class _Redial:
    endpoint: Endpoint
    next_s: float
    backoff_s: float


class PymavlinkLink:
    """MAVLink 2 link over UDP / TCP / serial with batched hot-path codec and optional signing.

    connections : connection strings (``endpoints.parse_endpoint`` syntax) or Endpoints.
    signing_key : 32-byte key (``codec.load_signing_key``); every outgoing frame is then signed.
    accept_unsigned : with a key, still accept unsigned incoming frames (counted as unsigned_in).
    on_frame : optional tap ``(direction, sysid, data, t_s)`` for every frame in and out.
    batch_receive : read IPv4 UDP sockets with recvmmsg where available (``mmsg``); False keeps
        one recvfrom per datagram (each with its own receive time).
    max_datagram_bytes : the longest datagram of packed frames (vehicles behind one address): an
        Ethernet MTU's 1,472 by default, ``packing.LOOPBACK_DATAGRAM`` for the embedded mock on loopback.
    """

    def __init__(self, connections: Sequence[str | Endpoint] | str, *, signing_key: bytes | None = None,
                 link_id: int = 0, accept_unsigned: bool = True, src_system: int = 255,
                 src_component: int = MAV_COMP_ID_MISSIONPLANNER, on_frame: FrameTap | None = None,
                 connect_timeout_s: float = 5.0, socket_buffer_bytes: int = 4 << 20,
                 max_malformed_events: int = 16, batch_receive: bool = True,
                 max_datagram_bytes: int = MAX_DATAGRAM) -> None:
        if isinstance(connections, (str, Endpoint)):
            connections = [connections]
        eps = [c if isinstance(c, Endpoint) else parse_endpoint(c) for c in connections]
        if not eps:
            raise LinkError("no connection strings given")
        if not 1 <= max_datagram_bytes <= MAX_UDP_PAYLOAD:
            raise LinkError(f"max_datagram_bytes must be 1..{MAX_UDP_PAYLOAD} (a UDP payload), "
                            f"got {max_datagram_bytes}")
        self._max_datagram = int(max_datagram_bytes)
        # The same string for several vehicles means one shared socket.
        self._endpoints: list[Endpoint] = list(dict.fromkeys(eps))
        self.counters = LinkCounters()
        self.on_frame = on_frame
        self._signer = codec.Signer(signing_key, link_id) if signing_key is not None else None
        self._src_system, self._src_component = src_system, src_component
        self._connect_timeout_s = connect_timeout_s
        self._bufsize = socket_buffer_bytes
        self._mav = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self._mav.robust_parsing = False
        self._seq = 0
        self._transports: list[Transport] = []
        self._redial: list[_Redial] = []  # TCP connections to re-establish, with backoff
        self._sel: selectors.BaseSelector | None = None
        self.routes = Routes()
        self.inbound = Inbound(self.routes, self.counters, signing_key=signing_key, accept_unsigned=accept_unsigned,
                               max_malformed_events=max_malformed_events)
        self._receiver: mmsg.BatchReceiver | None = None
        self._batch_receive = batch_receive
        self._t0 = time.monotonic()

    # -------------------------------------------------------------- lifecycle
    def open(self) -> PymavlinkLink:
        if self._sel is not None:
            return self
        sel = selectors.DefaultSelector()
        try:
            for ep in self._endpoints:
                t = open_transport(ep, self._bufsize, self._connect_timeout_s)
                self._transports.append(t)
                sel.register(t.fileobj, selectors.EVENT_READ, t)
        except BaseException:
            for t in self._transports:
                t.close()
            self._transports.clear()
            sel.close()
            raise
        self._sel = sel
        self.routes.use_batchers(self._transports)
        udp4 = [t for t in self._transports if isinstance(t, UdpTransport) and t.fileobj.family == socket.AF_INET]
        if udp4 and self._batch_receive:
            if self._receiver is None:
                self._receiver = mmsg.BatchReceiver.create()
            for t in udp4:
                t.receiver = self._receiver
        # Vehicles that listen (udpout, tcp, serial) learn of us from our first heartbeat.
        self.send_heartbeat()
        return self

    def close(self) -> None:
        if self._sel is None:
            return
        for t in self._transports:
            try:
                self._sel.unregister(t.fileobj)
            except (KeyError, ValueError):
                pass
            t.close()
        self._transports.clear()
        self._sel.close()
        self._sel = None

    def __enter__(self) -> PymavlinkLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def local_addresses(self) -> list[str]:
        """The addresses actually bound (a listener given port 0 reports its real port)."""
        return [t.local_address() for t in self._transports]

    def vehicles(self) -> dict[int, VehicleInfo]:
        return {s: v.info() for s, v in self.routes.vehicles.items()}

    def time_boot_ms(self) -> int:
        """Milliseconds since this link was created (our own time_boot_ms for outgoing messages)."""
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    # -------------------------------------------------------------- receive
    @property
    def redialling(self) -> bool:
        """A TCP connection waits to be re-established: `poll` must run even with nothing to read."""
        return bool(self._redial)

    def poll(self, timeout_s: float = 0.0) -> PollResult:
        return self.finish_poll(self.gather(timeout_s))

    def gather(self, timeout_s: float = 0.0) -> Gathered:
        """`poll`'s first half: every datagram readable now (with a timeout: once one is), not yet
        handled. `finish_poll` must follow (a multi-network link gathers every network first)."""
        if self._sel is None:
            raise LinkError("link is not open")
        self.inbound.begin()
        if self._redial:
            self._redial_due()
        ready = self._sel.select(max(0.0, timeout_s))
        budget = _MAX_DATAGRAMS_PER_POLL
        g = Gathered([], [], [], [])
        for key, _ in ready:
            t = key.data
            if isinstance(t, TcpServer):
                for c in t.accept():
                    self._transports.append(c)
                    self._sel.register(c.fileobj, selectors.EVENT_READ, c)
                continue
            i0 = len(g.datas)
            budget -= t.collect(g.datas, g.peers, g.times, budget)
            g.segments.append((t, i0, len(g.datas)))
        return g

    def finish_poll(self, g: Gathered, decoded: int | None = None) -> PollResult:
        """`poll`'s second half: handle what `gather` read. decoded: every datagram is whole unsigned
        LOCAL_POSITION_NED frames back to back (``packing.is_packed_positions``), this many, and the
        caller has decoded them all, every CRC good (a multi-network link, every network's in one
        pass): they are counted and tapped here, not decoded again, and the positions left empty."""
        inbound = self.inbound
        try:
            positions = (inbound.handle(g.datas, g.peers, g.times, g.segments, self.on_frame, decoded)
                         if g.datas else PositionBatch.empty())
            for t, _, _ in g.segments:
                if isinstance(t, StreamTransport) and t.closed:
                    self._drop_stream(t)
        finally:
            events = inbound.end()
        return PollResult(events, positions)

    def _drop_stream(self, t: StreamTransport) -> None:
        try:
            self._sel.unregister(t.fileobj)  # type: ignore[union-attr]
        except (KeyError, ValueError):
            pass
        t.close()
        if t in self._transports:
            self._transports.remove(t)
        again = t.endpoint.kind == "tcp"  # one we dialled (not one a vehicle dialled into us)
        if again:
            self._redial.append(_Redial(t.endpoint, time.monotonic() + REDIAL_FIRST_S, REDIAL_FIRST_S))
        self.inbound.note(StatusText(0, 4, f"link: connection closed on {t.endpoint.text}"
                                     + ("; reconnecting" if again else ""), time.monotonic()))

    def _redial_due(self) -> None:
        """Re-establish lost TCP connections whose time has come; back off (doubling, up to
        REDIAL_MAX_S) while the other end refuses, as MAVProxy does. The vehicle's route follows
        its next heartbeat on the new connection; whether it is lost is the watch's call."""
        now = time.monotonic()
        for r in [r for r in self._redial if r.next_s <= now]:
            try:
                t = open_tcp(r.endpoint, REDIAL_CONNECT_TIMEOUT_S)
            except (LinkError, LinkTimeout):
                r.backoff_s = min(2.0 * r.backoff_s, REDIAL_MAX_S)
                r.next_s = now + r.backoff_s
                continue
            self._redial.remove(r)
            self._transports.append(t)
            self._sel.register(t.fileobj, selectors.EVENT_READ, t)  # type: ignore[union-attr]
            self.inbound.note(StatusText(0, 5, f"link: reconnected to {r.endpoint.text}", now))
            self._emit_heartbeat_on(t)

    def _emit_heartbeat_on(self, t: Transport) -> None:
        """Our GCS heartbeat on a fresh connection, so the vehicle knows us again at once."""
        msg = mavlink2.MAVLink_heartbeat_message(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3)
        frame = self._pack(msg)
        for peer in t.default_peers():
            t.send(peer, frame)

    # -------------------------------------------------------------- send
    def _emit(self, v: Vehicle, frame: bytes, sysid: int) -> None:
        ok = v.transport.send(v.peer, frame)
        c = self.counters
        if ok:
            c.frames_out += 1
            c.bytes_out += len(frame)
        else:
            c.send_errors += 1
        if self.on_frame is not None:
            self.on_frame("out", sysid, frame, time.monotonic())

    def _pack(self, msg: Any) -> bytes:
        mav = self._mav
        mav.seq = self._seq
        self._seq = (self._seq + 1) & 0xFF
        if self._signer is not None:
            mav.signing.secret_key = self._signer.key
            mav.signing.link_id = self._signer.link_id
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = self._signer.take(1)
        return msg.pack(mav)

    def _vehicle(self, sysid: int) -> Vehicle:
        return self.routes.vehicle(sysid)

    def send_message(self, sysid: int, msg: Any) -> None:
        """Send any pymavlink message object to one vehicle (an escape hatch for tools, not the
        coordinator)."""
        if self._sel is None:
            raise LinkError("link is not open")
        self._emit(self._vehicle(sysid), self._pack(msg), sysid)

    def send_command_long(self, sysid: int, command: int, params: Sequence[float] = (),
                          confirmation: int = 0) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise LinkError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        self.send_message(sysid, mavlink2.MAVLink_command_long_message(
            sysid, MAV_COMP_ID_AUTOPILOT1, int(command), int(confirmation) & 0xFF, *p))

    def set_mode(self, sysid: int, mode_name: str) -> None:
        """DO_SET_MODE, encoded for the vehicle's flavour (from its heartbeat).

        PX4: p1 = CUSTOM_MODE_ENABLED (| SAFETY_ARMED when armed, as MAVSDK sends 129), p2 main,
        p3 sub. ArduPilot: p1 = CUSTOM_MODE_ENABLED, p2 = mode number. Confirm from the heartbeat."""
        v = self._vehicle(sysid)
        base, p2, p3 = encode_mode(v.autopilot, mode_name)
        if v.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        self.send_command_long(sysid, MAV_CMD["DO_SET_MODE"], (base, p2, p3))

    def arm(self, sysid: int, force: bool = False) -> None:
        self.send_command_long(sysid, MAV_CMD["COMPONENT_ARM_DISARM"], (1, ARM_FORCE_MAGIC if force else 0))

    def disarm(self, sysid: int, force: bool = False) -> None:
        self.send_command_long(sysid, MAV_CMD["COMPONENT_ARM_DISARM"], (0, ARM_FORCE_MAGIC if force else 0))

    def takeoff(self, sysid: int, alt_m: float) -> None:
        """NAV_TAKEOFF to ``alt_m`` above home. ArduPilot reads param7 as altitude above home;
        PX4 reads it as AMSL, so home's AMSL altitude (HOME_POSITION / GLOBAL_POSITION_INT) is
        added; before that is known PX4 gets NaN (its MIS_TAKEOFF_ALT)."""
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise LinkError(f"takeoff altitude must be a finite number > 0, got {alt_m!r}")
        v = self._vehicle(sysid)
        params = takeoff_params(v.autopilot, alt_m, v.home_amsl_m)
        self.send_command_long(sysid, MAV_CMD["NAV_TAKEOFF"], params)

    def land(self, sysid: int) -> None:
        self.send_command_long(sysid, MAV_CMD["NAV_LAND"], land_params(self._vehicle(sysid).autopilot))

    def set_message_interval(self, sysid: int, msg_id: int, rate_hz: float) -> None:
        """SET_MESSAGE_INTERVAL: rate_hz > 0 sets 1e6 / rate_hz us; 0 or less disables (-1)."""
        interval = 1e6 / rate_hz if rate_hz > 0 else -1.0
        self.send_command_long(sysid, MAV_CMD["SET_MESSAGE_INTERVAL"], (msg_id, interval))

    def request_message(self, sysid: int, msg_id: int) -> None:
        self.send_command_long(sysid, MAV_CMD["REQUEST_MESSAGE"], (msg_id,))

    def send_param_set(self, sysid: int, name: str, value: float, param_type: int = 9) -> None:
        self.send_message(sysid, mavlink2.MAVLink_param_set_message(
            sysid, MAV_COMP_ID_AUTOPILOT1, name.encode(), float(value), param_type))

    def send_heartbeat(self) -> None:
        """GCS HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) to every vehicle and every
        configured outgoing address, once per distinct destination."""
        if self._sel is None:
            raise LinkError("link is not open")
        msg = mavlink2.MAVLink_heartbeat_message(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3)
        frame = self._pack(msg)
        done: set[tuple[int, Any]] = set()
        for v in self.routes.vehicles.values():
            k = (id(v.transport), v.peer if not isinstance(v.peer, StreamTransport) else id(v.peer))
            if k not in done:
                done.add(k)
                self._emit(v, frame, v.sysid)
        for t in self._transports:
            for p in t.default_peers():
                k = (id(t), p if not isinstance(p, StreamTransport) else id(p))
                if k not in done:
                    done.add(k)
                    self._emit(Vehicle(0, t, p), frame, 0)

    def send_timesync(self, sysid: int, ts1_ns: int | None = None) -> None:
        """TIMESYNC request (tc1 = 0, ts1 = our monotonic ns unless given) to one vehicle.

        Also the lockstep tick for sitl_mock (see its documentation)."""
        ts1 = time.monotonic_ns() if ts1_ns is None else int(ts1_ns)
        self.send_message(sysid, mavlink2.MAVLink_timesync_message(0, ts1))  # 2.4.50's TIMESYNC has no target fields

    def send_timesyncs(self, sysids: Iterable[int]) -> None:
        """The lockstep tick for these vehicles: one TIMESYNC request per address they sit behind.
        A TIMESYNC has no target, so one request reaches every vehicle behind one address (a router
        forwards it to each; sitl-mock --router takes it as every vehicle's step done): one per
        vehicle there would mark several steps done at once."""
        done: set[tuple[int, Any]] = set()
        vehicles = self.routes.vehicles
        for sid in sysids:
            v = vehicles.get(sid)
            if v is not None:
                k = (id(v.transport), v.peer if not isinstance(v.peer, StreamTransport) else id(v.peer))
                if k in done:
                    continue
                done.add(k)
            self.send_timesync(sid)

    def _send_each(self, frames: list[bytes], sids: list[int]) -> tuple[list[bytes], list[int], int, int]:
        """Send each vehicle's frame through its bound target, or, when every vehicle sits behind one
        address (a router, the mock's network), the frames packed into datagrams (link.packing).
        (datagrams sent, the sysid each is tapped under, frames failed, bytes failed)."""
        tg = self.routes.targets
        routes = [tg[s] for s in sids]
        counts: list[int] | None = None
        if len(routes) > 1 and routes.count(routes[0]) == len(routes):
            frames, first = pack_datagrams(frames, self._max_datagram)
            counts = [b - a for a, b in zip(first, first[1:] + [len(sids)])]
            sids = [sids[f] for f in first]
            routes = routes[:len(frames)]
        failed = failed_bytes = 0
        for k, (fr, (sendto, peer)) in enumerate(zip(frames, routes)):
            try:
                sendto(fr, peer)
            except OSError:  # full buffer, ICMP unreachable, closed stream: counted, never raised
                failed += 1 if counts is None else counts[k]
                failed_bytes += len(fr)
        return frames, sids, failed, failed_bytes

    def send_setpoints(self, batch: SetpointBatch) -> int:
        """SET_POSITION_TARGET_LOCAL_NED to every vehicle in the batch, encoded in one numpy pass.

        Refuses (LinkError, nothing sent) a used non-finite field or an undiscovered sysid.
        Vehicles that all sit behind one IPv4 UDP socket get the batch in one ``sendmmsg``
        (``mmsg.BatchSender``); otherwise one send per vehicle through its bound target."""
        if self._sel is None:
            raise LinkError("link is not open")
        return self.send_checked(batch, codec.check_setpoints(batch))  # (also: every sysid is within 1..255)

    def send_checked(self, batch: SetpointBatch, checked: np.ndarray) -> int:
        """`send_setpoints` of a batch already checked: ``checked`` is ``codec.check_setpoints(batch)``
        (a multi-network link checks its whole tick at once, then sends each network its rows)."""
        if self._sel is None:
            raise LinkError("link is not open")
        n = len(batch)
        if n == 0:
            return 0
        sid_a = np.asarray(batch.sysid)
        if np.count_nonzero(self.routes.known[sid_a]) < n:
            missing = sorted({int(s) for s in sid_a[~self.routes.known[sid_a]]})
            raise LinkError(f"vehicle sysid {missing} has not been discovered; no setpoint sent")
        enc: dict[str, Any] = dict(seq0=self._seq, src_system=self._src_system, src_component=self._src_component,
                                   signer=self._signer, checked=checked)
        self._seq = (self._seq + n) & 0xFF
        tix = self.routes.batch_index[sid_a]
        if n >= _BATCH_MIN and tix[0] >= 0 and (tix == tix[0]).all():
            fb = codec.encode_setpoint_buffer(batch, **enc)
            total = int(fb.lens.sum())
            frames, tap_sids, failed, failed_bytes = self._send_batched(fb, total, sid_a, int(tix[0]))
        else:
            frames = codec.encode_setpoint_frames(batch, **enc)
            total = sum(map(len, frames))
            frames, tap_sids, failed, failed_bytes = self._send_each(frames, sid_a.tolist())
        c = self.counters
        sent = n - failed
        c.bytes_out += total - failed_bytes
        c.send_errors += failed
        c.frames_out += sent
        tap = self.on_frame
        if tap is not None:
            t = time.monotonic()
            for s, fr in zip(tap_sids, frames):  # type: ignore[arg-type]
                tap("out", s, fr, t)
        return sent

    def _send_batched(self, fb: codec.FrameBuffer, total: int, sid_a: np.ndarray, batcher: int
                      ) -> tuple[list[bytes] | None, list[int] | None, int, int]:
        """The batch on the one socket all its vehicles sit behind: `_send_each`'s answer (the frames
        and sysids only when tapped). Behind one address too (a router, the mock's network), packed
        into datagrams (link.packing); a tick that fits one (frames back to back, the buffer no
        longer than a datagram: the embedded mock's on loopback) goes in one sendto, else sendmmsg."""
        n, tap = len(fb), self.on_frame is not None
        addr = self.routes.address[sid_a]
        shared = bool((addr == addr[0]).all())  # one address: frames packed (link.packing)
        if shared and fb.buf.shape[0] == total <= self._max_datagram:  # (all back to back from 0)
            sendto, peer = self.routes.targets[int(sid_a[0])]
            try:
                sendto(fb.buf.data, peer)  # type: ignore[arg-type]  # (any buffer: the socket's sendto)
                failed = failed_bytes = 0
            except OSError:  # full buffer, ICMP unreachable: counted, never raised
                failed, failed_bytes = n, total
            return ([fb.buf.tobytes()], [int(sid_a[0])], failed, failed_bytes) if tap else (None, None, failed,
                                                                                         failed_bytes)
        names = self.routes.sockaddr[sid_a]
        out, first = pack_frames(fb, self._max_datagram) if shared else (fb, None)
        failed, failed_bytes = self.routes.batchers[batcher].batch.send(  # type: ignore[union-attr]
            out.buf, out.start, out.lens, names[:len(out)] if shared else names)
        if shared and failed:  # a lost datagram loses the frames in it (by bytes: near enough)
            failed = int(round(n * failed_bytes / max(int(out.lens.sum()), 1)))
        if not tap:
            return None, None, failed, failed_bytes
        return out.frames(), (sid_a[first] if first is not None else sid_a).tolist(), failed, failed_bytes
