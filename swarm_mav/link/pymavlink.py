"""The default backend: raw MAVLink 2 over our own sockets, pymavlink's parser for the cold
messages and the batched codec (``codec.py``) for the two hot ones.

Why not ``mavutil`` connections: one per vehicle costs 27-33 us per vehicle-tick and uses
``select``; one shared non-blocking socket with a batched codec costs a fraction of that
(docs/autopilots.md §7, benchmarks/bench_link.py). Sockets are registered with ``selectors``
(epoll on Linux), never ``select.select``.

Routing: the link is given connection strings (one per vehicle, or one shared). It discovers
vehicles by autopilot HEARTBEAT (component 1) and replies to each vehicle at the address that
vehicle sends from (``udpin``, ``tcpin``) or at the configured one (``udpout``, ``tcp``, serial).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import collections
import errno
import math
import selectors
import socket
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.errors import LinkError, LinkTimeout
from swarm_mav.link import codec, mmsg
from swarm_mav.link.base import FrameTap, VehicleInfo
from swarm_mav.link.endpoints import Endpoint, parse_endpoint
from swarm_mav.link.events import (CommandAck, Event, ExtendedState, GlobalPosition, Heartbeat, HomePosition,
                                   LinkCounters, Malformed, Origin, ParamValue, PollResult, PositionBatch,
                                   SetpointBatch, StatusText, SystemTime, Timesync)
from swarm_mav.link.masks import (MAV_CMD, MAV_COMP_ID_AUTOPILOT1, MAV_COMP_ID_MISSIONPLANNER,
                                  MAV_MODE_FLAG_SAFETY_ARMED, MAV_TYPE_GCS, decode_mode, encode_mode,
                                  flavour_of)

__all__ = ["PymavlinkLink"]

_MAV_AUTOPILOT_INVALID = 8
_MAV_STATE_ACTIVE = 4
_ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 to force (common.xml)
_CRC_EXTRA = {mid: cls.crc_extra for mid, cls in mavlink2.mavlink_map.items()}
# msgid -> (name, CRC_EXTRA as one byte): what a cold frame is checked and counted by, undecoded.
_MSG_SPEC = {mid: (cls.msgname, bytes((cls.crc_extra,))) for mid, cls in mavlink2.mavlink_map.items()}
_crc16 = codec._mcrf4xx if codec._mcrf4xx is not None else codec.x25_crc
_HOT = codec.MSG_ID_LOCAL_POSITION_NED
_MAX_DATAGRAMS_PER_POLL = 200_000
_BULK_MIN = 8  # datagrams per drain from which recvmmsg beats recvfrom (measured)
_BATCH_MIN = 40  # setpoints for fewer vehicles than this go out one sendto each (measured crossover)


def _lite_decoder(mid: int) -> Callable[[bytes, int, int], Any] | None:
    """A payload decoder for message ``mid`` that gives the same field values as pymavlink's
    decode, without building a pymavlink message: zero-extend a truncated payload, unpack, turn
    char arrays into text as pymavlink does (up to the first NUL, ASCII, errors replaced).
    None for messages with numeric arrays (their tuple does not map 1:1 to fields)."""
    cls = mavlink2.mavlink_map[mid]
    unpacker = cls.unpacker
    names = list(cls.ordered_fieldnames)
    if len(unpacker.unpack(bytes(unpacker.size))) != len(names):
        return None
    make = collections.namedtuple(f"{cls.msgname.lower()}_fields", names)._make
    size = unpacker.size
    zeros = bytes(size)
    text = [i for i, nm in enumerate(names) if cls.fieldtypes[cls.fieldnames.index(nm)] == "char"]
    unpack = unpacker.unpack

    def decode(fr: bytes, hl: int, plen: int) -> Any:
        pay = fr[hl:hl + plen]
        if plen < size:
            pay += zeros[:size - plen]
        elif plen > size:
            pay = pay[:size]
        t = unpack(pay)
        if text:
            t = list(t)
            for i in text:
                t[i] = t[i].split(b"\x00", 1)[0].decode("ascii", errors="replace")
        return make(t)

    return decode
_TCP_OUT_LIMIT = 1 << 20


# ------------------------------------------------------------------ transports ---------------------
class _Transport:
    """One socket or serial port. ``peer`` identifies where a frame came from / goes to."""
    endpoint: Endpoint
    fileobj: Any

    def collect(self, datas: list[bytes], peers: list[Any], times: list[float], budget: int) -> int:
        """Append what is readable now (at most ``budget`` items): datagrams or frames, where each
        came from, its monotonic receive time. Returns how many were appended."""
        raise NotImplementedError

    def send(self, peer: Any, data: bytes) -> bool:
        raise NotImplementedError

    def sendto(self, data: bytes, peer: Any) -> None:
        """``send`` in the socket's calling convention: raises OSError when nothing went out."""
        if not self.send(peer, data):
            raise OSError(errno.EIO, f"cannot send on {self.endpoint.text}")

    def default_peers(self) -> list[Any]:
        """Peers to send to before any vehicle has been heard from (udpout, tcp, serial)."""
        return []

    def describe(self, peer: Any) -> str:
        return self.endpoint.text

    def local_address(self) -> str:
        return self.endpoint.text

    def close(self) -> None:
        try:
            self.fileobj.close()
        except OSError:
            pass


class _Udp(_Transport):
    def __init__(self, ep: Endpoint, rcvbuf: int) -> None:
        self.endpoint = ep
        fam = socket.AF_INET6 if ":" in ep.host else socket.AF_INET
        s = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, rcvbuf)
            if ep.kind == "udpin":
                s.bind((ep.host, ep.port))
                self._out: tuple | None = None
            else:
                self._out = socket.getaddrinfo(ep.host, ep.port, fam, socket.SOCK_DGRAM)[0][4]
                # Bind to loopback when talking to loopback, so nothing listens more widely.
                loop = self._out[0] in ("127.0.0.1", "::1")
                s.bind((("::1" if fam == socket.AF_INET6 else "127.0.0.1") if loop else "", 0))
        except OSError as e:
            s.close()
            raise LinkError(f"cannot open {ep.text!r}: {e.strerror or e}") from None
        s.setblocking(False)
        self.fileobj = s
        self._recvfrom = s.recvfrom
        self._sendto = s.sendto
        self.sendto = s.sendto  # raises OSError (BlockingIOError, ECONNREFUSED ...) itself
        self.batch = mmsg.BatchSender.create(s)
        self.batch_index = -1
        self.receiver: mmsg.BatchReceiver | None = None  # set by the link (one buffer per link)
        self._bulk = False  # read with the receiver (recvmmsg) next time
        self._fd = s.fileno()

    def collect(self, datas, peers, times, budget):
        # recvmmsg (one system call for up to 32 datagrams) pays off from about 8 datagrams per
        # drain; below, its fixed cost loses to recvfrom. The last drain's count picks the next.
        if self._bulk:
            n = self.receiver.recv(self._fd, datas, peers, times, budget)  # type: ignore[union-attr]
            if n < _BULK_MIN // 2:
                self._bulk = False
            return n
        recvfrom, mono = self._recvfrom, time.monotonic
        put_d, put_p, put_t = datas.append, peers.append, times.append
        n = 0
        while n < budget:
            try:
                data, addr = recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ECONNREFUSED from an ICMP port-unreachable: not fatal
                continue
            n += 1
            put_d(data)
            put_p(addr)
            put_t(mono())
        if n >= _BULK_MIN and self.receiver is not None:
            self._bulk = True
        return n

    def send(self, peer, data):
        try:
            self._sendto(data, peer)
            return True
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return False

    def default_peers(self):
        return [self._out] if self._out is not None else []

    def describe(self, peer):
        return f"{self.endpoint.text} <- {peer[0]}:{peer[1]}" if self.endpoint.kind == "udpin" else self.endpoint.text

    def local_address(self):
        h, p = self.fileobj.getsockname()[:2]
        return f"{self.endpoint.kind}:{h}:{p}" if self.endpoint.kind == "udpin" else self.endpoint.text


class _Stream(_Transport):
    """A TCP connection or a serial port: a byte stream cut into frames by ``StreamSplitter``."""

    def __init__(self, ep: Endpoint, fileobj: Any, reader: Callable[[], bytes], writer: Callable[[bytes], int],
                 parent: "_TcpServer | None" = None) -> None:
        self.endpoint = ep
        self.fileobj = fileobj
        self._read, self._write = reader, writer
        self.splitter = codec.StreamSplitter(_CRC_EXTRA)
        self._pending = bytearray()
        self.closed = False
        self.parent = parent

    def collect(self, datas, peers, times, budget):
        n = 0
        while n < budget:
            try:
                data = self._read()
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.closed = True
                break
            if not data:
                if isinstance(self.fileobj, socket.socket):
                    self.closed = True  # orderly TCP close
                break
            t = time.monotonic()
            g0 = self.splitter.garbage_bytes
            for fr in self.splitter.feed(data):
                datas.append(fr)
                peers.append(self)
                times.append(t)
                n += 1
            if self.splitter.garbage_bytes != g0:  # counted as malformed
                datas.append(b"")
                peers.append((self, self.splitter.garbage_bytes - g0))
                times.append(t)
        return n

    def send(self, peer, data):
        if self.closed:
            return False
        if self._pending:
            self._pending += data
            return self.flush()
        try:
            k = self._write(data)
        except (BlockingIOError, InterruptedError):
            k = 0
        except OSError:
            self.closed = True
            return False
        if k is None:
            k = len(data)
        if k < len(data):
            self._pending += data[k:]
            if len(self._pending) > _TCP_OUT_LIMIT:
                self._pending.clear()
                return False
        return True

    def flush(self) -> bool:
        while self._pending:
            try:
                k = self._write(bytes(self._pending))
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                self.closed = True
                return False
            if not k:
                return True
            del self._pending[:k]
        return True

    def default_peers(self):
        return [self] if self.parent is None else []

    def local_address(self):
        return self.endpoint.text


class _TcpServer(_Transport):
    def __init__(self, ep: Endpoint) -> None:
        self.endpoint = ep
        fam = socket.AF_INET6 if ":" in ep.host else socket.AF_INET
        s = socket.socket(fam, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((ep.host, ep.port))
            s.listen(64)
        except OSError as e:
            s.close()
            raise LinkError(f"cannot listen on {ep.text!r}: {e.strerror or e}") from None
        s.setblocking(False)
        self.fileobj = s

    def accept(self) -> list[_Stream]:
        out = []
        while True:
            try:
                c, _ = self.fileobj.accept()
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            c.setblocking(False)
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            out.append(_Stream(self.endpoint, c, lambda c=c: c.recv(65536), c.send, parent=self))

    def local_address(self):
        h, p = self.fileobj.getsockname()[:2]
        return f"tcpin:{h}:{p}"


def _open_tcp(ep: Endpoint, timeout_s: float) -> _Stream:
    try:
        c = socket.create_connection((ep.host, ep.port), timeout=timeout_s)
    except TimeoutError:
        raise LinkTimeout(f"no answer from {ep.text!r} within {timeout_s:g} s (TCP connect)") from None
    except OSError as e:
        raise LinkError(f"cannot connect to {ep.text!r}: {e.strerror or e}") from None
    c.setblocking(False)
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return _Stream(ep, c, lambda: c.recv(65536), c.send)


def _open_serial(ep: Endpoint) -> _Stream:
    try:
        import serial  # pyserial, installed with pymavlink's tooling
    except ImportError:  # pragma: no cover
        raise LinkError(f"{ep.text!r}: serial ports need pyserial (pip install pyserial)") from None
    try:
        port = serial.Serial(ep.device, ep.baud, timeout=0, write_timeout=0)
    except (serial.SerialException, OSError, ValueError) as e:
        raise LinkError(f"cannot open serial port {ep.text!r}: {e}") from None

    def read() -> bytes:
        return port.read(port.in_waiting or 1)

    def write(b: bytes) -> int:
        try:
            return port.write(b) or 0
        except serial.SerialTimeoutException:
            return 0

    return _Stream(ep, port, read, write)


# ------------------------------------------------------------------ per-vehicle state -------------
@dataclass
class _Vehicle:
    sysid: int
    transport: _Transport
    peer: Any
    autopilot: str = "generic"
    vehicle_type: int = 0
    mode: str = ""
    armed: bool = False
    last_heartbeat_s: float = 0.0
    home_amsl_m: float = math.nan

    def target(self) -> tuple[Callable[[bytes, Any], Any], Any]:
        """(sendto, peer): how a frame reaches this vehicle, bound once per route change."""
        return self.transport.sendto, self.peer

    def info(self) -> VehicleInfo:
        return VehicleInfo(self.sysid, self.autopilot, self.vehicle_type, self.mode, self.armed,
                           self.last_heartbeat_s, self.transport.describe(self.peer))


@dataclass
class _PollState:
    events: list[Event] = field(default_factory=list)
    # LOCAL_POSITION_NED frames found inside multi-frame datagrams: datagram index -> frames
    split_hot: dict[int, list[bytes]] = field(default_factory=dict)
    extra_pos: list[tuple[int, int, float, float, float, float]] = field(default_factory=list)
    malformed_events: int = 0
    index: int = 0  # the datagram being handled


class PymavlinkLink:
    """MAVLink 2 link over UDP / TCP / serial with batched hot-path codec and optional signing.

    connections : connection strings (``endpoints.parse_endpoint`` syntax) or Endpoints.
    signing_key : 32-byte key (``codec.load_signing_key``); every outgoing frame is then signed.
    accept_unsigned : with a key, still accept unsigned incoming frames (counted as unsigned_in).
    on_frame : optional tap ``(direction, sysid, data, t_s)`` for every frame in and out.
    batch_receive : read IPv4 UDP sockets with recvmmsg where available (``mmsg``); False keeps
        one recvfrom per datagram (each with its own receive time).
    """

    def __init__(self, connections: Sequence[str | Endpoint] | str, *, signing_key: bytes | None = None,
                 link_id: int = 0, accept_unsigned: bool = True, src_system: int = 255,
                 src_component: int = MAV_COMP_ID_MISSIONPLANNER, on_frame: FrameTap | None = None,
                 connect_timeout_s: float = 5.0, socket_buffer_bytes: int = 4 << 20,
                 max_malformed_events: int = 16, batch_receive: bool = True) -> None:
        if isinstance(connections, (str, Endpoint)):
            connections = [connections]
        eps = [c if isinstance(c, Endpoint) else parse_endpoint(c) for c in connections]
        if not eps:
            raise LinkError("no connection strings given")
        # The same string for several vehicles means one shared socket.
        self._endpoints: list[Endpoint] = list(dict.fromkeys(eps))
        self.counters = LinkCounters()
        self.on_frame = on_frame
        self._signer = codec.Signer(signing_key, link_id) if signing_key is not None else None
        self._check_hot = codec.SignatureChecker(signing_key) if signing_key is not None else None
        self._check_cold = codec.SignatureChecker(signing_key) if signing_key is not None else None
        self._accept_unsigned = accept_unsigned
        self._src_system, self._src_component = src_system, src_component
        self._connect_timeout_s = connect_timeout_s
        self._bufsize = socket_buffer_bytes
        self._max_malformed_events = max_malformed_events
        self._mav = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self._mav.robust_parsing = False
        self._rx = mavlink2.MAVLink(None)  # decoder only; signatures are checked by codec
        self._seq = 0
        self._transports: list[_Transport] = []
        self._sel: selectors.BaseSelector | None = None
        self._vehicles: dict[int, _Vehicle] = {}
        self._targets: dict[int, tuple[Callable[[bytes, Any], Any], Any]] = {}  # sysid -> (sendto, peer)
        self._known = np.zeros(256, dtype=bool)  # sysid discovered
        self._tix = np.full(256, -1, dtype=np.int64)  # sysid -> index in _batchers, -1: per-datagram send
        self._sa = np.zeros((256, 16), dtype=np.uint8)  # sysid -> its peer as struct sockaddr_in
        self._batchers: list[_Udp] = []
        self._receiver: mmsg.BatchReceiver | None = None
        self._batch_receive = batch_receive
        self._t0 = time.monotonic()
        self._poll: _PollState | None = None
        self._current: _Transport | None = None
        handlers: dict[str, Callable[[Any, int, int, float, Any, Any], Event | None]] = {
            "HEARTBEAT": self._on_heartbeat, "GLOBAL_POSITION_INT": self._on_global,
            "HOME_POSITION": self._on_home, "GPS_GLOBAL_ORIGIN": self._on_origin,
            "COMMAND_ACK": self._on_ack, "STATUSTEXT": self._on_statustext,
            "EXTENDED_SYS_STATE": self._on_ext_state, "TIMESYNC": self._on_timesync,
            "PARAM_VALUE": self._on_param, "LOCAL_POSITION_NED": self._on_local_slow,
            "SYSTEM_TIME": self._on_system_time,
        }
        # msgid -> (handler, payload decoder; None: pymavlink's). Looked up from the header, so
        # messages nobody handles (ATTITUDE, SYS_STATUS ...) are CRC-checked and counted, never decoded.
        self._handlers: dict[int, tuple[Callable[..., Event | None], Callable[[bytes, int, int], Any] | None]] = {}
        for name, h in handlers.items():
            mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            self._handlers[mid] = (h, _lite_decoder(mid))

    # -------------------------------------------------------------- lifecycle
    def open(self) -> "PymavlinkLink":
        if self._sel is not None:
            return self
        sel = selectors.DefaultSelector()
        try:
            for ep in self._endpoints:
                if ep.kind in ("udpin", "udpout"):
                    t: _Transport = _Udp(ep, self._bufsize)
                elif ep.kind == "tcp":
                    t = _open_tcp(ep, self._connect_timeout_s)
                elif ep.kind == "tcpin":
                    t = _TcpServer(ep)
                else:
                    t = _open_serial(ep)
                self._transports.append(t)
                sel.register(t.fileobj, selectors.EVENT_READ, t)
        except BaseException:
            for t in self._transports:
                t.close()
            self._transports.clear()
            sel.close()
            raise
        self._sel = sel
        # sockets that can take a tick's setpoints in one sendmmsg; routes bound before are stale
        self._batchers = [t for t in self._transports if isinstance(t, _Udp) and t.batch is not None]
        udp4 = [t for t in self._transports if isinstance(t, _Udp) and t.fileobj.family == socket.AF_INET]
        if udp4 and self._batch_receive:
            if self._receiver is None:
                self._receiver = mmsg.BatchReceiver.create()
            for t in udp4:
                t.receiver = self._receiver
        for i, t in enumerate(self._batchers):
            t.batch_index = i
        self._tix[:] = -1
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

    def __enter__(self) -> "PymavlinkLink":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def local_addresses(self) -> list[str]:
        """The addresses actually bound (a listener given port 0 reports its real port)."""
        return [t.local_address() for t in self._transports]

    def vehicles(self) -> dict[int, VehicleInfo]:
        return {s: v.info() for s, v in self._vehicles.items()}

    def time_boot_ms(self) -> int:
        """Milliseconds since this link was created (our own time_boot_ms for outgoing messages)."""
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    # -------------------------------------------------------------- receive
    def poll(self, timeout_s: float = 0.0) -> PollResult:
        if self._sel is None:
            raise LinkError("link is not open")
        st = _PollState()
        self._poll = st
        ready = self._sel.select(max(0.0, timeout_s))
        budget = _MAX_DATAGRAMS_PER_POLL
        datas: list[bytes] = []
        peers: list[Any] = []
        times: list[float] = []
        segments: list[tuple[_Transport, int, int]] = []  # (transport, first, end) into datas
        for key, _ in ready:
            t = key.data
            if isinstance(t, _TcpServer):
                for c in t.accept():
                    self._transports.append(c)
                    self._sel.register(c.fileobj, selectors.EVENT_READ, c)
                continue
            i0 = len(datas)
            budget -= t.collect(datas, peers, times, budget)
            segments.append((t, i0, len(datas)))
        try:
            positions = self._handle(datas, peers, times, segments, st) if datas else PositionBatch.empty()
            for t, _, _ in segments:
                if isinstance(t, _Stream) and t.closed:
                    self._drop_stream(t)
        finally:
            self._poll = None
        return PollResult(st.events, positions)

    def _handle(self, datas: list[bytes], peers: list[Any], times: list[float],
                segments: list[tuple[_Transport, int, int]], st: _PollState) -> PositionBatch:
        """Decode the poll's whole MAVLink 2 LOCAL_POSITION_NED datagrams in one batch, hand every
        other datagram to the cold path in arrival order, tap every frame in arrival order."""
        c = self.counters
        m = len(datas)
        c.bytes_in += sum(map(len, datas))
        chk = self._check_hot
        saved = dict(chk.stream_ts) if chk is not None else None  # to redo the rare split case in order
        stats = codec.DecodeStats()
        pb, cold = codec.decode_lpn_datagrams(datas, times, checker=chk, accept_unsigned=self._accept_unsigned,
                                              stats=stats)
        c.frames_in += m - len(cold)
        tap = self.on_frame
        if tap is not None:
            is_cold = [False] * m
            for i in cold:
                is_cold[i] = True
            for tr, i0, i1 in segments:
                self._current = tr  # the transport whose datagrams are being handled
                for i in range(i0, i1):
                    if is_cold[i]:
                        st.index = i
                        self._on_datagram(datas[i], peers[i], times[i])
                    else:
                        d = datas[i]
                        tap("in", d[5], d, times[i])
        elif cold:
            k = 0
            for tr, i0, i1 in segments:
                self._current = tr
                while k < len(cold) and cold[k] < i1:
                    i = cold[k]
                    st.index = i
                    self._on_datagram(datas[i], peers[i], times[i])
                    k += 1
        if st.split_hot:  # rare: frames inside multi-frame datagrams; decode again, all in arrival order
            if chk is not None:
                chk.stream_ts = saved  # type: ignore[assignment]
            cold_set = set(cold)
            fl, tl = [], []
            for i in range(m):
                if i not in cold_set:
                    fl.append(datas[i])
                    tl.append(times[i])
                for fr in st.split_hot.get(i, ()):
                    fl.append(fr)
                    tl.append(times[i])
            stats = codec.DecodeStats()
            pb = codec.decode_local_position_ned(fl, tl, checker=chk, accept_unsigned=self._accept_unsigned,
                                                 stats=stats)
        if len(pb):
            c.per_msg_in["LOCAL_POSITION_NED"] = c.per_msg_in.get("LOCAL_POSITION_NED", 0) + len(pb)
        if stats.signature_failures or stats.unsigned or stats.crc_errors or stats.length_errors:
            c.signature_failures += stats.signature_failures
            c.unsigned_in += stats.unsigned
            t0 = times[0]
            for _ in range(stats.crc_errors):
                self._malformed("bad CRC (LOCAL_POSITION_NED)", 0, t0)
            for _ in range(stats.length_errors):
                self._malformed("bad length (LOCAL_POSITION_NED)", 0, t0)
            for _ in range(stats.signature_failures):
                self._malformed("bad signature (LOCAL_POSITION_NED)", 0, t0)
        if st.extra_pos:
            a = np.array(st.extra_pos, dtype=np.float64)
            extra = PositionBatch(a[:, 0].astype(np.int64), a[:, 1].astype(np.int64), a[:, 2:5].copy(),
                                  a[:, 5].copy())
            pb = PositionBatch.concat([pb, extra])
        return pb

    def _drop_stream(self, t: _Stream) -> None:
        try:
            self._sel.unregister(t.fileobj)  # type: ignore[union-attr]
        except (KeyError, ValueError):
            pass
        t.close()
        if t in self._transports:
            self._transports.remove(t)
        st = self._poll
        if st is not None:
            st.events.append(StatusText(0, 4, f"link: connection closed on {t.endpoint.text}", time.monotonic()))

    def _malformed(self, reason: str, nbytes: int, t: float) -> None:
        self.counters.malformed += 1
        st = self._poll
        if st is not None and st.malformed_events < self._max_malformed_events:
            st.malformed_events += 1
            st.events.append(Malformed(reason, nbytes, t))

    def _on_datagram(self, data: bytes, peer: Any, t: float) -> None:
        """Anything but a whole MAVLink 2 LOCAL_POSITION_NED datagram (those are batched)."""
        c = self.counters
        if not data:  # a stream reported skipped garbage bytes
            self._malformed("garbage bytes in stream", peer[1], t)
            return
        if isinstance(peer, _Stream):
            frames, garbage = [data], 0
        else:
            frames, garbage = codec.split_datagram(data)
        if garbage:
            self._malformed("bytes outside any MAVLink frame", garbage, t)
        for fr in frames:
            c.frames_in += 1
            if self.on_frame is not None:
                self.on_frame("in", codec.frame_sysid(fr), fr, t)
            if fr[0] == 0xFD and codec.frame_msgid(fr) == _HOT:
                st = self._poll
                st.split_hot.setdefault(st.index, []).append(fr)  # type: ignore[union-attr]
            else:
                self._cold(fr, peer, t)

    def _cold(self, fr: bytes, peer: Any, t: float) -> None:
        c = self.counters
        v2 = fr[0] == 0xFD
        if v2 and fr[2] & codec.IFLAG_SIGNED:
            if self._check_cold is not None and not self._check_cold.check(fr):
                c.signature_failures += 1
                self._malformed("bad signature", len(fr), t)
                return
        elif self._check_cold is not None:
            c.unsigned_in += 1
            if not self._accept_unsigned:
                self._malformed("unsigned frame rejected", len(fr), t)
                return
        # pymavlink's decode checks (length, known id, CRC with CRC_EXTRA), made from the header.
        n = len(fr)
        if v2:
            hl, sig = 10, (codec.SIGNATURE_LEN if fr[2] & codec.IFLAG_SIGNED else 0)
        else:
            hl, sig = 6, 0
        plen = n - hl - 2 - sig
        if n < hl + 2 or fr[1] != plen:
            self._malformed(f"undecodable: invalid MAVLink message length {plen} (header says {fr[1]})", n, t)
            return
        if v2:
            mid, sysid, compid = fr[7] | fr[8] << 8 | fr[9] << 16, fr[5], fr[6]
        else:
            mid, sysid, compid = fr[5], fr[3], fr[4]
        spec = _MSG_SPEC.get(mid)
        if spec is None:
            self._malformed(f"unknown message id {mid}", n, t)
            return
        name, extra = spec
        if _crc16(fr[1:hl + plen] + extra) != fr[hl + plen] | fr[hl + plen + 1] << 8:
            self._malformed(f"undecodable: invalid MAVLink CRC in msgID {mid}", n, t)
            return
        c.per_msg_in[name] = c.per_msg_in.get(name, 0) + 1
        hd = self._handlers.get(mid)
        if hd is None:
            return  # checked and counted; nobody reads it, so it is never decoded
        h, lite = hd
        try:
            msg = lite(fr, hl, plen) if lite is not None else self._rx.decode(bytearray(fr))
        except Exception as e:  # pymavlink raises MAVError and, on odd input, struct/Unicode errors
            self._malformed(f"undecodable: {str(e)[:80]}", n, t)
            return
        ev = h(msg, sysid, compid, t, peer, fr)
        if ev is not None:
            self._poll.events.append(ev)  # type: ignore[union-attr]

    # -------------------------------------------------------------- cold handlers
    def _on_heartbeat(self, m, sysid, compid, t, peer, fr) -> Event | None:
        if m.autopilot == _MAV_AUTOPILOT_INVALID or m.type == MAV_TYPE_GCS:
            return None  # another ground station or a router, not a vehicle
        flavour = flavour_of(m.autopilot)
        mode = decode_mode(flavour, m.base_mode, m.custom_mode)
        armed = bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        if compid == MAV_COMP_ID_AUTOPILOT1:
            v = self._vehicles.get(sysid)
            tr = peer if isinstance(peer, _Stream) else self._current
            pr = peer
            if v is None:
                v = _Vehicle(sysid, tr, pr)
                self._vehicles[sysid] = v
                self._bind(v)
            elif v.transport is not tr or v.peer != pr:
                v.transport, v.peer = tr, pr  # follow a vehicle that moved (reboot, new port)
                self._bind(v)
            v.autopilot, v.vehicle_type, v.mode, v.armed, v.last_heartbeat_s = (
                flavour, m.type, mode, armed, t)
        return Heartbeat(sysid, compid, flavour, m.type, m.base_mode, m.custom_mode, m.system_status,
                         armed, mode, t)

    def _on_global(self, m, sysid, compid, t, peer, fr):
        v = self._vehicles.get(sysid)
        if v is not None:
            v.home_amsl_m = (m.alt - m.relative_alt) / 1000.0
        return GlobalPosition(sysid, m.time_boot_ms, m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0,
                              m.relative_alt / 1000.0, t)

    def _on_home(self, m, sysid, compid, t, peer, fr):
        v = self._vehicles.get(sysid)
        if v is not None:
            v.home_amsl_m = m.altitude / 1000.0
        return HomePosition(sysid, m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0, m.x, m.y, m.z, t)

    def _on_origin(self, m, sysid, compid, t, peer, fr):
        return Origin(sysid, m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0, t)

    def _on_ack(self, m, sysid, compid, t, peer, fr):
        return CommandAck(sysid, m.command, m.result, t)

    def _on_statustext(self, m, sysid, compid, t, peer, fr):
        text = m.text.decode("utf-8", "replace") if isinstance(m.text, (bytes, bytearray)) else str(m.text)
        return StatusText(sysid, m.severity, text.rstrip("\x00"), t)

    def _on_ext_state(self, m, sysid, compid, t, peer, fr):
        return ExtendedState(sysid, m.landed_state, t)

    def _on_timesync(self, m, sysid, compid, t, peer, fr):
        return Timesync(sysid, m.tc1, m.ts1, t)

    def _on_system_time(self, m, sysid, compid, t, peer, fr):
        return SystemTime(sysid, int(m.time_unix_usec), int(m.time_boot_ms), t)

    def _on_param(self, m, sysid, compid, t, peer, fr):
        pid = m.param_id.decode("utf-8", "replace") if isinstance(m.param_id, (bytes, bytearray)) else str(m.param_id)
        return ParamValue(sysid, pid.rstrip("\x00"), float(m.param_value), m.param_type, m.param_index,
                          m.param_count, t)

    def _on_local_slow(self, m, sysid, compid, t, peer, fr):
        # MAVLink 1 LOCAL_POSITION_NED: rare; joins the batch.
        self._poll.extra_pos.append((sysid, m.time_boot_ms, m.x, m.y, m.z, t))  # type: ignore[union-attr]
        return None

    # -------------------------------------------------------------- send
    def _emit(self, v: _Vehicle, frame: bytes, sysid: int) -> None:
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

    def _bind(self, v: _Vehicle) -> None:
        """Route setpoints to v where it now is: its bound (sendto, peer) and, behind an IPv4 UDP
        socket that can batch, its sockaddr for sendmmsg."""
        self._targets[v.sysid] = v.target()
        self._known[v.sysid] = True
        tr = v.transport
        if isinstance(tr, _Udp) and tr.batch is not None and tr.batch_index >= 0 and isinstance(v.peer, tuple):
            self._sa[v.sysid] = np.frombuffer(mmsg.sockaddr_in(v.peer), dtype=np.uint8)
            self._tix[v.sysid] = tr.batch_index
        else:
            self._tix[v.sysid] = -1

    def _vehicle(self, sysid: int) -> _Vehicle:
        v = self._vehicles.get(sysid)
        if v is None:
            raise LinkError(f"vehicle sysid {sysid} has not been discovered (no HEARTBEAT from it yet)")
        return v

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
        self.send_command_long(sysid, MAV_CMD["COMPONENT_ARM_DISARM"], (1, _ARM_FORCE_MAGIC if force else 0))

    def disarm(self, sysid: int, force: bool = False) -> None:
        self.send_command_long(sysid, MAV_CMD["COMPONENT_ARM_DISARM"], (0, _ARM_FORCE_MAGIC if force else 0))

    def takeoff(self, sysid: int, alt_m: float) -> None:
        """NAV_TAKEOFF to ``alt_m`` above home. ArduPilot reads param7 as altitude above home;
        PX4 reads it as AMSL, so home's AMSL altitude (HOME_POSITION / GLOBAL_POSITION_INT) is
        added; before that is known PX4 gets NaN (its MIS_TAKEOFF_ALT)."""
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise LinkError(f"takeoff altitude must be a finite number > 0, got {alt_m!r}")
        v = self._vehicle(sysid)
        nan = math.nan
        if v.autopilot == "px4":
            p7 = v.home_amsl_m + alt_m if math.isfinite(v.home_amsl_m) else nan
            params = (nan, 0.0, 0.0, nan, nan, nan, p7)
        else:
            params = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(alt_m))
        self.send_command_long(sysid, MAV_CMD["NAV_TAKEOFF"], params)

    def land(self, sysid: int) -> None:
        v = self._vehicle(sysid)
        nan = math.nan
        params = (0.0, 0.0, 0.0, nan, nan, nan, nan) if v.autopilot == "px4" else (0.0,) * 7
        self.send_command_long(sysid, MAV_CMD["NAV_LAND"], params)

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
        msg = mavlink2.MAVLink_heartbeat_message(MAV_TYPE_GCS, _MAV_AUTOPILOT_INVALID, 0, 0, _MAV_STATE_ACTIVE, 3)
        frame = self._pack(msg)
        done: set[tuple[int, Any]] = set()
        for v in self._vehicles.values():
            k = (id(v.transport), v.peer if not isinstance(v.peer, _Stream) else id(v.peer))
            if k not in done:
                done.add(k)
                self._emit(v, frame, v.sysid)
        for t in self._transports:
            for p in t.default_peers():
                k = (id(t), p if not isinstance(p, _Stream) else id(p))
                if k not in done:
                    done.add(k)
                    self._emit(_Vehicle(0, t, p), frame, 0)

    def send_timesync(self, sysid: int, ts1_ns: int | None = None) -> None:
        """TIMESYNC request (tc1 = 0, ts1 = our monotonic ns unless given) to one vehicle.

        Also the lockstep tick for sitl_mock (see its documentation)."""
        ts1 = time.monotonic_ns() if ts1_ns is None else int(ts1_ns)
        self.send_message(sysid, mavlink2.MAVLink_timesync_message(0, ts1))  # 2.4.50's TIMESYNC has no target fields

    def send_setpoints(self, batch: SetpointBatch) -> int:
        """SET_POSITION_TARGET_LOCAL_NED to every vehicle in the batch, encoded in one numpy pass.

        Refuses (LinkError, nothing sent) a used non-finite field or an undiscovered sysid.
        Vehicles that all sit behind one IPv4 UDP socket get the batch in one ``sendmmsg``
        (``mmsg.BatchSender``); otherwise one send per vehicle through its bound target."""
        if self._sel is None:
            raise LinkError("link is not open")
        n = len(batch)
        if n == 0:
            return 0
        checked = codec.check_setpoints(batch)  # also: every sysid is within 1..255
        sid_a = np.asarray(batch.sysid)
        if not self._known[sid_a].all():
            missing = sorted({int(s) for s in sid_a[~self._known[sid_a]]})
            raise LinkError(f"vehicle sysid {missing} has not been discovered; no setpoint sent")
        enc = dict(seq0=self._seq, src_system=self._src_system, src_component=self._src_component,
                   signer=self._signer, checked=checked)
        self._seq = (self._seq + n) & 0xFF
        tix = self._tix[sid_a]
        frames: list[bytes] | None = None
        if n >= _BATCH_MIN and tix[0] >= 0 and (tix == tix[0]).all():
            fb = codec.encode_setpoint_buffer(batch, **enc)
            failed, failed_bytes = self._batchers[int(tix[0])].batch.send(fb.buf, fb.start, fb.lens,  # type: ignore[union-attr]
                                                                          self._sa[sid_a])
            total = int(fb.lens.sum())
            if self.on_frame is not None:
                frames = fb.frames()
        else:
            frames = codec.encode_setpoint_frames(batch, **enc)
            tg = self._targets
            failed = failed_bytes = 0
            for fr, s in zip(frames, sid_a.tolist()):
                sendto, peer = tg[s]
                try:
                    sendto(fr, peer)
                except OSError:  # full buffer, ICMP unreachable, closed stream: counted, never raised
                    failed += 1
                    failed_bytes += len(fr)
            total = sum(map(len, frames))
        c = self.counters
        sent = n - failed
        c.bytes_out += total - failed_bytes
        c.send_errors += failed
        c.frames_out += sent
        tap = self.on_frame
        if tap is not None:
            t = time.monotonic()
            for s, fr in zip(sid_a.tolist(), frames):  # type: ignore[arg-type]
                tap("out", s, fr, t)
        return sent
