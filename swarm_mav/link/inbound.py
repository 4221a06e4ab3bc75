"""The link's receive path: every datagram of a poll checked, counted, decoded and routed.

Whole MAVLink 2 LOCAL_POSITION_NED datagrams (the hot path) are decoded in one batch by
``codec``; everything else (the cold path) is cut into frames, checked like pymavlink's decode
(length, known id, CRC with CRC_EXTRA, signature) from the header, counted, and decoded only when
a handler reads that message. Handlers turn messages into the link's events and keep the vehicle
table (``routes``) current.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import collections
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.link import codec
from swarm_mav.link.base import FrameTap
from swarm_mav.link.events import (
    CommandAck,
    Event,
    ExtendedState,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    LinkCounters,
    Malformed,
    Origin,
    ParamValue,
    PositionBatch,
    StatusText,
    SystemTime,
    Timesync,
)
from swarm_mav.link.masks import (
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_TYPE_GCS,
    decode_mode,
    flavour_of,
)
from swarm_mav.link.packing import decode_packed_positions, is_packed_positions
from swarm_mav.link.routes import Routes
from swarm_mav.link.transports import StreamTransport, Transport

__all__ = ["Inbound", "lite_decoder"]

# msgid -> (name, CRC_EXTRA as one byte): what a cold frame is checked and counted by, undecoded.
_MSG_SPEC = {mid: (cls.msgname, bytes((cls.crc_extra,))) for mid, cls in mavlink2.mavlink_map.items()}
_crc16 = codec._mcrf4xx if codec._mcrf4xx is not None else codec.x25_crc
_HOT = codec.MSG_ID_LOCAL_POSITION_NED


def lite_decoder(mid: int) -> Callable[[bytes, int, int], Any] | None:
    """A payload decoder for message ``mid`` that gives the same field values as pymavlink's
    decode, without building a pymavlink message: zero-extend a truncated payload, unpack, turn
    char arrays into text as pymavlink does (up to the first NUL, ASCII, errors replaced).
    None for messages with numeric arrays (their tuple does not map 1:1 to fields)."""
    cls = mavlink2.mavlink_map[mid]
    unpacker = cls.unpacker
    names = list(cls.ordered_fieldnames)
    if len(unpacker.unpack(bytes(unpacker.size))) != len(names):
        return None
    make = collections.namedtuple(f"{cls.msgname.lower()}_fields", names)._make  # type: ignore[attr-defined]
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


@dataclass
class PollState:
    events: list[Event] = field(default_factory=list)
    extra_pos: list[tuple[int, int, float, float, float, float]] = field(default_factory=list)
    malformed_events: int = 0


Handler = Callable[[Any, int, int, float, Any, bytes], "Event | None"]


def _packed_among_cold(datas: list[bytes], times: list[float], stats: codec.DecodeStats
                       ) -> tuple[PositionBatch, int, list[int], dict[int, codec.Split]] | None:
    """A poll of packed steps with other datagrams among them (in real time a tick's wait gathers a
    step's positions and its cold frames; whole, the poll would go frame by frame through the split
    path, ~2 ms a network at 250 vehicles): the packed datagrams in one numpy pass, the rest as
    decode_poll takes them. Same positions in the same (arrival) order, same counts; None (decode
    the whole poll) unless the rest hold no LOCAL_POSITION_NED."""
    is_hot = [is_packed_positions(d) for d in datas]
    hot = [i for i, h in enumerate(is_hot) if h]
    if not hot or len(hot) == len(datas):
        return None
    mine = codec.DecodeStats()  # (added to `stats` only when this answer stands: no count twice)
    packed = decode_packed_positions([datas[i] for i in hot], [times[i] for i in hot], mine)
    if packed is None:
        return None
    rest = [i for i, h in enumerate(is_hot) if not h]
    pb_rest, other, split = codec.decode_poll([datas[i] for i in rest], [times[i] for i in rest], stats=mine)
    if len(pb_rest):
        return None
    for f in fields(codec.DecodeStats):
        setattr(stats, f.name, getattr(stats, f.name) + getattr(mine, f.name))
    return packed[0], packed[1] - len(hot), [rest[j] for j in other], {rest[j]: v for j, v in split.items()}


class Inbound:
    """The receive path of one link. ``begin()``, then ``handle()`` the poll's datagrams, then
    ``end()`` returns the poll's events (``note()`` adds one of the link's own)."""

    def __init__(self, routes: Routes, counters: LinkCounters, *, signing_key: bytes | None,
                 accept_unsigned: bool, max_malformed_events: int) -> None:
        self.routes = routes
        self.counters = counters
        self._check_hot = codec.SignatureChecker(signing_key) if signing_key is not None else None
        self._check_cold = codec.SignatureChecker(signing_key) if signing_key is not None else None
        self._accept_unsigned = accept_unsigned
        self._max_malformed_events = max_malformed_events
        self.rx = mavlink2.MAVLink(None)  # decoder only; signatures are checked by codec
        self._poll: PollState | None = None
        self._current: Transport | None = None  # the transport whose datagrams are being handled
        self._tap: FrameTap | None = None
        handlers: dict[str, Handler] = {
            "HEARTBEAT": self._on_heartbeat, "GLOBAL_POSITION_INT": self._on_global,
            "HOME_POSITION": self._on_home, "GPS_GLOBAL_ORIGIN": self._on_origin,
            "COMMAND_ACK": self._on_ack, "STATUSTEXT": self._on_statustext,
            "EXTENDED_SYS_STATE": self._on_ext_state, "TIMESYNC": self._on_timesync,
            "PARAM_VALUE": self._on_param, "LOCAL_POSITION_NED": self._on_local_slow,
            "SYSTEM_TIME": self._on_system_time,
        }
        # msgid -> (handler, payload decoder; None: pymavlink's). Looked up from the header, so
        # messages nobody handles (ATTITUDE, SYS_STATUS ...) are CRC-checked and counted, never decoded.
        self._handlers: dict[int, tuple[Handler, Callable[[bytes, int, int], Any] | None]] = {}
        for name, h in handlers.items():
            mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            self._handlers[mid] = (h, lite_decoder(mid))

    def begin(self) -> None:
        self._poll = PollState()

    def note(self, event: Event) -> None:
        """An event of the link's own (e.g. a closed connection) among this poll's."""
        if self._poll is not None:
            self._poll.events.append(event)

    def end(self) -> list[Event]:
        poll, self._poll = self._poll, None
        return poll.events if poll is not None else []

    @property
    def checks_signatures(self) -> bool:
        return self._check_hot is not None

    def handle(self, datas: list[bytes], peers: list[Any], times: list[float],
               segments: list[tuple[Transport, int, int]], tap: FrameTap | None,
               decoded: int | None = None) -> PositionBatch:
        """Decode the poll's whole MAVLink 2 LOCAL_POSITION_NED datagrams in one batch, hand every
        other datagram to the cold path in arrival order, tap every frame in arrival order.
        decoded: the datagrams are packed positions only, this many frames, all good, decoded by the
        caller (``PymavlinkLink.finish_poll``): counted and tapped, not decoded (the answer: empty)."""
        poll = self._poll
        assert poll is not None, "handle() outside begin() / end()"
        self._tap = tap
        c = self.counters
        m = len(datas)
        c.bytes_in += sum(map(len, datas))
        stats = codec.DecodeStats()
        pb, packed_frames, cold, split = (self._decode(datas, times, stats) if decoded is None
                                          else (PositionBatch.empty(), decoded - m, [], {}))
        c.frames_in += packed_frames  # (each datagram is counted once below)
        c.frames_in += m - len(cold)
        tap = self._tap
        if tap is not None:
            is_cold = [False] * m
            for i in cold:
                is_cold[i] = True
            for tr, i0, i1 in segments:
                self._current = tr  # the transport whose datagrams are being handled
                for i in range(i0, i1):
                    if is_cold[i]:
                        self._on_datagram(datas[i], peers[i], times[i], split.get(i))
                    else:
                        d = datas[i]
                        tap("in", d[5], d, times[i])
        elif cold:
            k = 0
            for tr, _i0, i1 in segments:
                self._current = tr
                while k < len(cold) and cold[k] < i1:
                    i = cold[k]
                    self._on_datagram(datas[i], peers[i], times[i], split.get(i))
                    k += 1
        n_pos = len(pb) if decoded is None else decoded
        if n_pos:
            c.per_msg_in["LOCAL_POSITION_NED"] = c.per_msg_in.get("LOCAL_POSITION_NED", 0) + n_pos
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
        if poll.extra_pos:
            a = np.array(poll.extra_pos, dtype=np.float64)
            extra = PositionBatch(a[:, 0].astype(np.int64), a[:, 1].astype(np.int64), a[:, 2:5].copy(),
                                  a[:, 5].copy())
            pb = PositionBatch.concat([pb, extra])
        return pb

    def _decode(self, datas: list[bytes], times: list[float], stats: codec.DecodeStats
                ) -> tuple[PositionBatch, int, list[int], dict[int, codec.Split]]:
        """(positions, frames beyond one per packed datagram, indices of the cold datagrams, their splits)."""
        if self._check_hot is None:
            packed = decode_packed_positions(datas, times, stats)
            if packed is not None:  # a network's step: LOCAL_POSITION_NED frames only, packed (link.packing)
                return packed[0], packed[1] - len(datas), [], {}
            mixed = _packed_among_cold(datas, times, stats)
            if mixed is not None:
                return mixed
        pb, cold, split = codec.decode_poll(datas, times, checker=self._check_hot,
                                            accept_unsigned=self._accept_unsigned, stats=stats)
        return pb, 0, cold, split

    def _malformed(self, reason: str, nbytes: int, t: float) -> None:
        self.counters.malformed += 1
        poll = self._poll
        if poll is not None and poll.malformed_events < self._max_malformed_events:
            poll.malformed_events += 1
            poll.events.append(Malformed(reason, nbytes, t))

    def _on_datagram(self, data: bytes, peer: Any, t: float, split: codec.Split | None) -> None:
        """Anything but a whole MAVLink 2 LOCAL_POSITION_NED datagram (those are batched). split:
        its frames and garbage bytes when the decoder cut it (its LOCAL_POSITION_NED are decoded)."""
        c = self.counters
        if not data:  # a stream reported skipped garbage bytes
            self._malformed("garbage bytes in stream", peer[1], t)
            return
        if split is not None and not isinstance(peer, StreamTransport):
            frames, garbage = split
        else:
            frames, garbage = [data], 0  # one frame: a stream's, or a datagram of one frame
        if garbage:
            self._malformed("bytes outside any MAVLink frame", garbage, t)
        if len(frames) > 1 and not garbage:
            # several frames (a router's datagram): one count, one tap of the datagram as it came (the
            # record's reader cuts it into its frames), and only the cold frames into Python
            c.frames_in += len(frames)
            if self._tap is not None:
                self._tap("in", codec.frame_sysid(data), data, t)
            for fr in frames:
                if fr[0] != 0xFD or fr[7] != _HOT or fr[8] or fr[9]:  # a LOCAL_POSITION_NED here is decoded
                    self._cold(fr, peer, t)
            return
        for fr in frames:
            c.frames_in += 1
            if self._tap is not None:
                self._tap("in", codec.frame_sysid(fr), fr, t)
            if fr[0] != 0xFD or codec.frame_msgid(fr) != _HOT:  # a LOCAL_POSITION_NED here is decoded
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
        entry = self._handlers.get(mid)
        if entry is None:
            return  # checked and counted; nobody reads it, so it is never decoded
        h, lite = entry
        try:
            msg = lite(fr, hl, plen) if lite is not None else self.rx.decode(bytearray(fr))
        except Exception as e:  # pymavlink raises MAVError and, on odd input, struct/Unicode errors
            self._malformed(f"undecodable: {str(e)[:80]}", n, t)
            return
        ev = h(msg, sysid, compid, t, peer, fr)
        if ev is not None:
            self._poll.events.append(ev)  # type: ignore[union-attr]

    # -------------------------------------------------------------- cold handlers
    def _on_heartbeat(self, m, sysid, compid, t, peer, fr) -> Event | None:
        if m.autopilot == MAV_AUTOPILOT_INVALID or m.type == MAV_TYPE_GCS:
            return None  # another ground station or a router, not a vehicle
        flavour = flavour_of(m.autopilot)
        mode = decode_mode(flavour, m.base_mode, m.custom_mode)
        armed = bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        if compid == MAV_COMP_ID_AUTOPILOT1:
            v = self.routes.heard(sysid, self._current, peer)  # type: ignore[arg-type]
            v.autopilot, v.vehicle_type, v.mode, v.armed, v.last_heartbeat_s = (
                flavour, m.type, mode, armed, t)
        return Heartbeat(sysid, compid, flavour, m.type, m.base_mode, m.custom_mode, m.system_status,
                         armed, mode, t)

    def _on_global(self, m, sysid, compid, t, peer, fr):
        v = self.routes.vehicles.get(sysid)
        if v is not None:
            v.home_amsl_m = (m.alt - m.relative_alt) / 1000.0
        return GlobalPosition(sysid, m.time_boot_ms, m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0,
                              m.relative_alt / 1000.0, t)

    def _on_home(self, m, sysid, compid, t, peer, fr):
        v = self.routes.vehicles.get(sysid)
        if v is not None:
            v.home_amsl_m = m.altitude / 1000.0
        return HomePosition(sysid, m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0, m.x, m.y, m.z, t)

    def _on_origin(self, m, sysid, compid, t, peer, fr):
        return Origin(sysid, m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0, t)

    def _on_ack(self, m, sysid, compid, t, peer, fr):
        return CommandAck(sysid, m.command, m.result, t)

    def _on_statustext(self, m, sysid, compid, t, peer, fr):
        text = m.text.decode("utf-8", "replace") if isinstance(m.text, (bytes, bytearray)) else str(m.text)
        return StatusText(sysid, m.severity, text.rstrip("\x00"), t, int(getattr(m, "id", 0) or 0),
                          int(getattr(m, "chunk_seq", 0) or 0))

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

