"""The mock's event loop: one thread, one selector (epoll), the fleet core, clocks, faults, signing.

Clock modes (sim time t_k = k · dt, dt = 1 / rate_hz, stamped into time_boot_ms / time_usec):
  - real time: step k is taken at wall time t0 + k · dt / speedup (``speedup`` 1 is real time); if
    the loop falls behind it catches up step by step (counted in ``late_steps``);
  - lockstep: see `sitl_mock.cli` for the protocol. After step k's telemetry the loop waits until
    every live vehicle has received a SET_POSITION_TARGET_LOCAL_NED or a TIMESYNC request (tc1 = 0)
    since then, or until ``lockstep_timeout_s`` of wall time, then advances one step. Each pass
    drains every readable socket before that check.
Per step the work is fixed numpy overhead at small N (benchmarks/bench_mock_lockstep.py) and
per-datagram Python at large N (benchmarks/bench_mock_realtime.py); the hot paths (one-setpoint
datagrams, per-row framing of small batches, one setpoint batch per step) are written for both.
Commands, parameters and setpoints are handled as they arrive; setpoints are applied in one batch just
before each physics step (their effect starts at that step either way, and they are stamped with the
same sim time), or earlier when a command arrives after them (a mode change sees the setpoints sent
before it).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import functools
import heapq
import itertools
import selectors
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sitl_mock.ardupilot import ArduPilot
from sitl_mock.codec import Frame, MessagePacker, Signer, crc16, mavlink, payload_dtype, split_frames, verify_signature
from sitl_mock.config import MockConfig
from sitl_mock.faults import FaultPlan
from sitl_mock.flavour import Flavour
from sitl_mock.fleet import ORIGIN_MSGS, FleetCore
from sitl_mock.ports import UdpClaim
from sitl_mock.px4 import PX4
from sitl_mock.router import MAX_DATAGRAM, RouterLink, looks_like_setpoints, setpoint_frames
from sitl_mock.transport import TcpClient, TcpServer, UdpLink

__all__ = ["MockServer", "Endpoint"]

m = mavlink
_SP_DTYPE = payload_dtype(m.MAVLink_set_position_target_local_ned_message)
_SP_SIZE = _SP_DTYPE.itemsize
# an unsigned SET_POSITION_TARGET_LOCAL_NED frame with its whole 53-byte payload: header prefix and msgid bytes
# (a payload ending in zeros, e.g. coordinate_frame 0, arrives truncated and takes the general path)
_SP_FRAME_LEN = 12 + _SP_SIZE
_SP_PREFIX = bytes((0xFD, _SP_SIZE, 0))
_SP_MSGID = m.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED.to_bytes(3, "little")
_SP_CRC_EXTRA = bytes((m.MAVLink_set_position_target_local_ned_message.crc_extra,))
_SP_FLOATS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")
assert _SP_DTYPE.fields is not None
_SP_FLOAT_OFFSET = _SP_DTYPE.fields["x"][1]
assert [_SP_DTYPE.fields[f][1] for f in _SP_FLOATS] == [_SP_FLOAT_OFFSET + 4 * k for k in range(len(_SP_FLOATS))]
_TIMESYNC = struct.Struct("<qqBB")
_UNSIGNED_OK = {m.MAVLINK_MSG_ID_RADIO_STATUS}  # GCS_Signing.cpp accept_unsigned_callback
_REBOOT_SILENCE_S = 1.0


class Endpoint:
    """Connection strings for one vehicle (what a ground station should open)."""

    def __init__(self, vehicle: int, sysid: int, connect: str, mavsdk: str, out: str | None = None) -> None:
        self.vehicle, self.sysid, self.connect, self.mavsdk, self.out = vehicle, sysid, connect, mavsdk, out

    def line(self) -> str:
        s = f"vehicle {self.vehicle} sysid {self.sysid} connect {self.connect} mavsdk {self.mavsdk}"
        return s + (f" out {self.out}" if self.out else "")

    def __repr__(self) -> str:
        return f"Endpoint({self.line()!r})"


def make_flavour(cfg: MockConfig) -> Flavour:
    cls = PX4 if cfg.autopilot == "px4" else ArduPilot
    return cls(reject_guided=cfg.reject_offboard, prearm_s=cfg.prearm_s)


class MockServer:
    """Binds every socket in the constructor (so errors surface before READY); `run()` serves."""

    def __init__(self, cfg: MockConfig) -> None:
        self.cfg = cfg
        self._truth: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self.core = FleetCore(cfg, make_flavour(cfg))
        core = self.core
        self.lock = threading.RLock()
        self.sel = selectors.DefaultSelector()
        self._stop = False
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self.sel.register(self._wake_r, selectors.EVENT_READ, ("wake", -1, None))
        self._sleep_sel: selectors.BaseSelector | None = None  # --read-at-steps (below)
        self.packer = MessagePacker()
        self.faults = FaultPlan(cfg.loss, cfg.latency_ms, cfg.jitter_ms, cfg.duplicate, cfg.reorder, cfg.seed)
        self._delayed: list[tuple[float, int, Callable[[], None]]] = []
        self._counter = itertools.count()
        self.signers: list[Signer | None] = [None] * core.n
        self.stream_ts: list[dict[tuple[int, int, int], int]] = [{} for _ in range(core.n)]
        if cfg.signing_key is not None:
            now = time.time()
            self.signers = [Signer(cfg.signing_key, 0, now) for _ in range(core.n)]
        self.rejected_unsigned = np.zeros(core.n, dtype=np.int64)
        self.rejected_bad_signature = np.zeros(core.n, dtype=np.int64)
        self._last_reject_text_us = np.full(core.n, -(1 << 62), dtype=np.int64)
        self.garbage_bytes = 0
        self.late_steps = 0
        self.steps_taken = 0
        # told while it happens (the CLI prints to stderr): steps late in each LATENESS_WINDOW_S of wall time
        self.on_warning: Callable[[str], None] | None = None
        self.lateness_window_s = LATENESS_WINDOW_S
        self._late_window: tuple[float, int, int] | None = None  # (wall start, late_steps, steps_taken)
        self.ticked: set[int] = set()  # vehicles that sent this step's "step done" (lockstep)
        self._n_alive = core.n
        core.pending_once = []  # type: ignore[attr-defined]
        core.epoch_unix_us = int((cfg.epoch_unix_s if cfg.epoch_unix_s is not None  # type: ignore[attr-defined]
                                  else (0.0 if cfg.lockstep else time.time())) * 1e6)
        self._sp_rows: list[int] = []
        self._sp_payloads: list[bytes] = []
        self._sp_blocks: list[tuple[np.ndarray, np.ndarray]] = []  # (rows, payload bytes (k, _SP_SIZE)), in order
        self._kills = sorted((round(t * 1e6), v - 1) for v, t in cfg.kill)
        self._reboots = sorted((round(t * 1e6), v - 1) for v, t in cfg.reboot)
        self._jumps = sorted((round(t * 1e6), v - 1, d) for v, t, d in cfg.jump)
        self._resume: dict[int, int] = {}
        self.links: list[list[Any]] = [[] for _ in range(core.n)]  # everything vehicle i sends to
        self.udp: list[UdpLink | None] = [None] * core.n
        self.tcp: list[TcpServer | None] = [None] * core.n
        self._tcp_servers: list[TcpServer] = []  # the non-None entries of tcp
        self.endpoints: list[Endpoint] = []
        self.router: RouterLink | None = None
        self._claim: UdpClaim | None = None
        self._handlers: dict[int, Callable[[int, Frame, Any], None]] = {
            m.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_setpoint,
            m.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            m.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            m.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            m.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            m.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            m.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            m.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
        }
        try:
            self._bind_all()
        except BaseException:
            self.close()
            raise
        self._cmd_handlers = core.flavour.command_handlers()
        # no faults, no signing: a whole unsigned setpoint datagram can skip the general frame path, and
        # PX4 vehicles (one UDP link each) can send without the per-link loop
        self._plain = not self.faults.active and cfg.signing_key is None
        self._plain_udp = not self.faults.active and cfg.autopilot == "px4"
        self._reads_per_wake = 64 if cfg.lockstep or cfg.read_at_steps else 4
        if cfg.read_at_steps:  # the loop sleeps on the wake-up socket alone, then reads every socket once
            self._sleep_sel = selectors.DefaultSelector()
            self._sleep_sel.register(self._wake_r, selectors.EVENT_READ, ("wake", -1, None))

    # ---- sockets ---------------------------------------------------------------------------------
    def _bind_all(self) -> None:
        cfg, core = self.cfg, self.core
        _raise_fd_limit(4 * core.n + 64)
        base = cfg.resolved_base_port()
        host = cfg.gcs_host
        self._claim = UdpClaim(host, [(port, int(core.sysids[i])) for i, port in enumerate(cfg.udp_ports())])
        router = None
        if cfg.router:  # one socket for the whole network (sitl_mock.router)
            router = RouterLink(cfg.bind_host, (host, cfg.gcs_port), core.sysids.tolist(),  # type: ignore[arg-type]
                                cfg.max_datagram)
            self.sel.register(router.sock, selectors.EVENT_READ, ("router", -1, router))
            self.router = router
        for i in range(core.n):
            sysid = int(core.sysids[i])
            out = None
            if router is not None:
                self.udp[i] = router
                self.links[i].append(router)
                self.endpoints.append(Endpoint(i + 1, sysid, f"udpin:{host}:{cfg.gcs_port}",
                                               f"udpin://{host}:{cfg.gcs_port}"))
                continue
            if cfg.autopilot == "px4":
                port = cfg.gcs_port if cfg.gcs_port is not None else base + i
                link = UdpLink(i, cfg.bind_host, (host, port))
                self._add_udp(i, link)
                self.endpoints.append(Endpoint(i + 1, sysid, f"udpin:{host}:{port}", f"udpin://{host}:{port}"))
                continue
            server = TcpServer(i, cfg.bind_host, base + 10 * i)
            self.tcp[i] = server
            self._tcp_servers.append(server)
            self.sel.register(server.sock, selectors.EVENT_READ, ("accept", i, server))
            if cfg.udp_out_port is not None or cfg.gcs_port is not None:
                port = cfg.gcs_port if cfg.gcs_port is not None else cfg.udp_out_port + i  # type: ignore[operator]
                self._add_udp(i, UdpLink(i, cfg.bind_host, (host, port)))
                out = f"udpin:{host}:{port}"
            self.endpoints.append(Endpoint(i + 1, sysid, f"tcp:{cfg.bind_host}:{base + 10 * i}",
                                           f"tcpout://{cfg.bind_host}:{base + 10 * i}", out))

    def _add_udp(self, i: int, link: UdpLink) -> None:
        self.udp[i] = link
        self.links[i].append(link)
        self.sel.register(link.sock, selectors.EVENT_READ, ("udp", i, link))

    def close(self) -> None:
        if self._claim is not None:
            self._claim.close()
        for link in self.udp:
            if link is not None:
                link.close()
        for server in self.tcp:
            if server is not None:
                server.close()
        self.sel.close()
        if self._sleep_sel is not None:
            self._sleep_sel.close()
        self._wake_r.close()
        self._wake_w.close()

    def stop(self) -> None:
        self._stop = True
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    # ---- sending -------------------------------------------------------------------------------------
    def _send(self, i: int, data: bytes) -> None:
        if not self.faults.active:
            for link in self.links[i]:
                link.send(data)
            return
        now = time.monotonic()
        for link in self.links[i]:
            for d in self.faults.plan():
                if d <= 0:
                    link.send(data)
                else:
                    send: Callable[[], None] = functools.partial(link.send, data)
                    heapq.heappush(self._delayed, (now + d, next(self._counter), send))

    def _send_message(self, i: int, msg: Any) -> None:
        core = self.core
        data = self.packer.pack(msg, int(core.sysids[i]), 1, int(core.seq[i]), self.signers[i])
        core.seq[i] = (int(core.seq[i]) + 1) & 0xFF
        self._send(i, data)

    def _flush_outbox(self) -> None:
        core = self.core
        if core.pending_once:  # type: ignore[attr-defined]
            pending, core.pending_once = core.pending_once, []  # type: ignore[attr-defined]
            for msgid, i in pending:
                rows = np.array([i])
                if msgid in ORIGIN_MSGS and not core.origin_known(rows)[0]:
                    continue  # no EKF origin yet: nothing to answer with (as ArduPilot)
                self._send_rows(msgid, rows)
        if core.outbox:
            outbox, core.outbox = core.outbox, []
            for i, msg in outbox:
                if core.alive[i]:
                    self._send_message(i, msg)

    def _encode_rows(self, msgid: int, rows: np.ndarray, datagram: int = 0) -> list[bytes]:
        """The rows' frames of one message, in row order. `datagram` > 0 (a --router link's largest
        datagram): when they fit in one datagram they may come joined as a single chunk, which a
        router sends as the same one datagram (codec.BatchEncoder.encode_joined)."""
        core = self.core
        rec = core.build_payloads(msgid, rows)
        signers = [self.signers[r] for r in rows] if self.cfg.signing_key is not None else None
        everyone = len(rows) == core.n  # every vehicle (rows ascend, each once): the arrays themselves, no gathers
        sysids, seqs = (core.sysids, core.seq) if everyone else (core.sysids[rows], core.seq[rows])
        joined = core.encoders[msgid].encode_joined(rec, sysids, 1, seqs) if datagram and signers is None else None
        if joined is not None:
            blob, width = joined
            frames = [blob] if len(blob) <= datagram else [blob[o:o + width] for o in range(0, len(blob), width)]
        else:
            frames = core.encoders[msgid].encode(rec, sysids, 1, seqs, signers)
        if everyone:
            core.seq += 1
        else:
            core.seq[rows] += 1
        return frames

    def _send_rows(self, msgid: int, rows: np.ndarray) -> None:
        router = self.router
        if router is not None and not self.faults.active:  # (what _send_each does with them)
            router.send_packed(self._encode_rows(msgid, rows, router.max_datagram))
            return
        self._send_each(zip(rows.tolist(), self._encode_rows(msgid, rows)))

    def _send_each(self, items: Any) -> None:
        """Send (vehicle, bytes) pairs."""
        if self.router is not None and not self.faults.active:
            self.router.send_packed(data for _, data in items)
            return
        if self._plain_udp:  # the same as _send: one UDP link per vehicle, no faults
            udp = self.udp
            for r, data in items:
                link = udp[r]
                try:
                    link.sock.sendto(data, link.remote)
                except OSError:
                    link.send_errors += 1
            return
        send = self._send
        for r, data in items:
            send(r, data)

    def send_telemetry(self) -> None:
        """Every stream due at the current step, one datagram (or TCP write) per vehicle."""
        core = self.core
        due = core.due_streams(core.alive.copy())
        if not due:
            return
        if len(due) == 1:
            self._send_rows(*due[0])
            return
        if self.router is not None and not self.faults.active:  # one socket: frames packed, in stream order
            if self.router.max_datagram > MAX_DATAGRAM:  # loopback: a datagram per stream, so that the
                for d in due:  # positions stay whole-LOCAL_POSITION_NED datagrams (the GCS's one-pass decode)
                    self.router.send_packed(self._encode_rows(*d, self.router.max_datagram))
                return
            self.router.send_packed(itertools.chain.from_iterable(self._encode_rows(*d) for d in due))
            return
        encoded = [(rows.tolist(), self._encode_rows(msgid, rows)) for msgid, rows in due]
        # vehicles in order of first appearance, each with its frames in stream order
        per_vehicle = dict.fromkeys(itertools.chain.from_iterable(rows for rows, _ in encoded), b"")
        for rows, frames in encoded:
            for r, f in zip(rows, frames):
                per_vehicle[r] += f
        self._send_each(per_vehicle.items())

    # ---- receiving --------------------------------------------------------------------------------
    def _on_readable(self, kind: str, i: int, obj: Any) -> None:
        if kind == "udp":
            # lockstep: drain what is queued (up to 64), everything a ground station sent before the
            # step-done check must count for this step, not leak into the next one. Real time: up to 4
            # datagrams per readiness (the selector is level-triggered, so a socket with more queued is
            # reported again at the next pass). Not one: a mock that runs late does a step per pass,
            # so reading one datagram per pass let senders of slightly more than one per step (a
            # setpoint, a heartbeat, a re-send) queue commands seconds old in the socket
            datagram = self._datagram
            for _ in range(self._reads_per_wake):
                try:
                    data, addr = obj.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:  # e.g. ECONNREFUSED from an earlier send: nothing to read
                    continue
                datagram(i, data, obj, addr)
        elif kind == "router":
            run: list[bytes] = []  # setpoint datagrams in a row: their frames checked in one pass
            for _ in range(self._reads_per_wake * 4):
                try:
                    data, addr = obj.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    continue
                if self._plain and looks_like_setpoints(data):
                    if obj.remote != addr:
                        obj.remote = addr
                    run.append(data)
                    continue
                if run:
                    self._routed_setpoints(run, obj)
                    run = []
                self._routed(data, obj, addr)
            if run:
                self._routed_setpoints(run, obj)
        elif kind == "accept":
            client = obj.accept()
            if client is not None:
                self.links[i].append(client)
                self.sel.register(client.sock, selectors.EVENT_READ, ("tcp", i, client))
        elif kind == "tcp":
            try:
                data = obj.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:
                self._drop_client(i, obj)
                return
            self._incoming(i, data, obj, None)
        elif kind == "wake":
            try:
                self._wake_r.recv(4096)
            except OSError:
                pass

    def _datagram(self, i: int, data: bytes, link: UdpLink, addr: tuple[str, int]) -> None:
        """One UDP datagram for vehicle i."""
        if (self._plain and len(data) == _SP_FRAME_LEN and data[:3] == _SP_PREFIX and data[7:10] == _SP_MSGID
                and crc16(data[1:-2] + _SP_CRC_EXTRA) == data[-2] | (data[-1] << 8) and self.core.alive[i]):
            # the usual datagram, one whole unsigned setpoint: what _process does with it, minus the
            # general path (frame splitting, a Frame, the handler lookup)
            if link.remote != addr:
                link.remote = addr
            self._on_setpoint(i, data[10:-2])
            return
        self._incoming(i, data, link, addr)

    def _routed(self, data: bytes, link: RouterLink, addr: tuple[str, int]) -> None:
        """One datagram on a --router socket: each frame to the vehicle(s) it is for."""
        if link.remote != addr:
            link.remote = addr
        frames, _, bad = split_frames(data)
        self.garbage_bytes += bad
        alive = self.core.alive
        for fr in frames:
            if fr.msgid == m.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED and self._plain and not fr.signed:
                for i in link.rows_for(fr.msgid, fr.payload):
                    if alive[i]:
                        self._on_setpoint(i, fr.payload)
                continue
            rows = link.rows_for(fr.msgid, fr.payload)
            if fr.msgid == m.MAVLINK_MSG_ID_TIMESYNC and len(rows) > 1 and not any(fr.payload[:8]):  # tc1 = 0
                # a request for the network (this dialect's TIMESYNC has no target): every vehicle's
                # step is done, and one answers (they share the mock's clock), not N for each of N
                self.ticked.update(i for i in rows if alive[i])
                rows = [i for i in rows if alive[i]][:1]
            for i in rows:
                self._incoming(i, fr.raw, link, addr)

    def _routed_setpoints(self, run: list[bytes], link: RouterLink) -> None:
        """Router datagrams in a row that look like a tick's setpoints: in a few numpy calls what the
        per-frame path does with them, or, when a frame is not that (bad CRC, a target not here, 0),
        each datagram through the per-frame path."""
        block = setpoint_frames(run[0] if len(run) == 1 else b"".join(run))
        rows = None if block is None else link.setpoint_rows(block)
        if rows is None or block is None:
            for data in run:
                self._routed(data, link, link.remote)
            return
        alive = self.core.alive[rows]
        if np.count_nonzero(alive) == len(alive):
            self._on_setpoints(rows, block[:, 10:-2])
        elif np.count_nonzero(alive):
            self._on_setpoints(rows[alive], block[alive, 10:-2])

    def _drop_client(self, i: int, client: TcpClient) -> None:
        try:
            self.sel.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.close()
        if client in self.links[i]:
            self.links[i].remove(client)
        server = self.tcp[i]
        if server is not None and client in server.clients:
            server.clients.remove(client)

    def _incoming(self, i: int, data: bytes, link: Any, addr: tuple[str, int] | None) -> None:
        if not self.faults.active:
            self._process(i, data, link, addr)
            return
        for d in self.faults.plan():
            if d <= 0:
                self._process(i, data, link, addr)
            else:
                heapq.heappush(self._delayed, (time.monotonic() + d, next(self._counter),
                                               lambda: self._process(i, data, link, addr)))

    def _process(self, i: int, data: bytes, link: Any, addr: tuple[str, int] | None) -> None:
        core = self.core
        if not core.alive[i]:
            return
        if link.kind == "tcp":
            link.inbuf += data
            frames, consumed, bad = split_frames(link.inbuf)
            del link.inbuf[:consumed]
            if len(link.inbuf) > 1 << 16:  # no frame can be this long: garbage
                self.garbage_bytes += len(link.inbuf)
                link.inbuf.clear()
        else:
            frames, _, bad = split_frames(data)
        self.garbage_bytes += bad
        key = self.cfg.signing_key
        sysid = int(core.sysids[i])
        for frame in frames:
            if key is not None and frame.msgid not in _UNSIGNED_OK:
                if not verify_signature(frame, key, self.stream_ts[i]):
                    self._reject(i, frame)
                    continue
            if addr is not None and link.remote != addr and frame.msgid != m.MAVLINK_MSG_ID_RADIO_STATUS:
                link.remote = addr  # answer whoever talks to this vehicle (PX4 mavlink instance behaviour)
            handler = self._handlers.get(frame.msgid)
            if handler is not None:
                if (self._sp_rows or self._sp_blocks) and frame.msgid != m.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                    self._flush_setpoints()  # keep arrival order: a mode change sees the setpoints before it
                try:
                    handler(i, frame, sysid)
                except (struct.error, ValueError, IndexError, TypeError, KeyError, OverflowError, m.MAVError):
                    self.garbage_bytes += len(frame.raw)  # a well-framed but meaningless message

    def _reject(self, i: int, frame: Frame) -> None:
        if frame.signed:
            self.rejected_bad_signature[i] += 1
        else:
            self.rejected_unsigned[i] += 1
        core = self.core
        if core.t_us - self._last_reject_text_us[i] >= 5_000_000:
            self._last_reject_text_us[i] = core.t_us
            total = int(self.rejected_unsigned[i] + self.rejected_bad_signature[i])
            core.statustext(i, m.MAV_SEVERITY_WARNING, f"Signing: rejected {total} unsigned or bad frames")

    # ---- handlers ---------------------------------------------------------------------------------
    @staticmethod
    def _for_me(target_system: int, target_component: int, sysid: int) -> bool:
        return target_system in (0, sysid) and target_component in (0, 1)

    def _on_setpoint(self, i: int, frame: Frame | bytes, sysid: int = 0) -> None:
        self.ticked.add(i)
        self._sp_rows.append(i)
        self._sp_payloads.append(frame if isinstance(frame, bytes) else frame.payload)

    def _on_setpoints(self, rows: np.ndarray, payloads: np.ndarray) -> None:
        """Whole setpoint payloads (k, _SP_SIZE) for vehicle rows (k,), from one router datagram."""
        self.ticked.update(rows.tolist())
        self._close_singles()  # single setpoints before it go first
        self._sp_blocks.append((rows, payloads))

    def _close_singles(self) -> None:
        """The single setpoints received so far as one block, after the blocks before them."""
        if self._sp_rows:
            blob = b"".join(p[:_SP_SIZE].ljust(_SP_SIZE, b"\0") for p in self._sp_payloads)
            self._sp_blocks.append((np.array(self._sp_rows, dtype=np.int64),
                                    np.frombuffer(blob, dtype=np.uint8).reshape(-1, _SP_SIZE)))
            self._sp_rows, self._sp_payloads = [], []

    def _flush_setpoints(self) -> None:
        self._close_singles()
        if not self._sp_blocks:
            return
        blocks, self._sp_blocks = self._sp_blocks, []
        rows = np.concatenate([r for r, _ in blocks]) if len(blocks) > 1 else blocks[0][0]
        blob = np.concatenate([p for _, p in blocks]).tobytes() if len(blocks) > 1 else blocks[0][1].tobytes()
        k = len(rows)
        rec = np.frombuffer(blob, dtype=_SP_DTYPE)
        core = self.core
        ts = rec["target_system"]
        keep = ((ts == 0) | (ts == core.sysids[rows])) & (rec["target_component"] <= 1)
        # Inf targets are refused (NaN means "not set"): the 11 float32 fields x .. yaw_rate are contiguous
        floats = np.ndarray((k, len(_SP_FLOATS)), dtype="<f4", buffer=blob, offset=_SP_FLOAT_OFFSET,
                            strides=(_SP_SIZE, 4))
        inf = np.isinf(floats)
        if np.count_nonzero(inf):
            keep &= ~inf.any(axis=1)
        if np.count_nonzero(keep) == k:
            core.flavour.handle_setpoints(core, rows, rec)
        elif np.count_nonzero(keep):
            core.flavour.handle_setpoints(core, rows[keep], rec[keep])

    def _on_timesync(self, i: int, frame: Frame, sysid: int) -> None:
        tc1, ts1, tsys, tcomp = _TIMESYNC.unpack(frame.payload[:18].ljust(18, b"\0"))
        if tc1 != 0 or tsys not in (0, sysid):
            return  # a reply to someone's request, or not for us
        self.ticked.add(i)
        now_ns = self.core.t_us * 1000
        # pymavlink's dialect has no target_* extension fields yet: reply tc1 = our clock (ns), ts1 echoed
        self.core.outbox.append((i, m.MAVLink_timesync_message(now_ns, ts1)))

    def _ack(self, i: int, command: int, result: int, frame: Frame) -> None:
        self.core.outbox.append((i, m.MAVLink_command_ack_message(command, result, 0, 0, frame.sysid, frame.compid)))

    def _run_command(self, i: int, frame: Frame, command: int, params: tuple[float, ...]) -> None:
        result = self.core.flavour.handle_command(self.core, i, command, params)
        self._ack(i, command, result, frame)

    def _on_command_long(self, i: int, frame: Frame, sysid: int) -> None:
        msg = self.packer.decode(frame)
        if not self._for_me(msg.target_system, msg.target_component, sysid):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._run_command(i, frame, msg.command, params)

    def _on_command_int(self, i: int, frame: Frame, sysid: int) -> None:
        msg = self.packer.decode(frame)
        if not self._for_me(msg.target_system, msg.target_component, sysid):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._run_command(i, frame, msg.command, params)

    def _on_set_mode(self, i: int, frame: Frame, sysid: int) -> None:
        msg = self.packer.decode(frame)
        if msg.target_system != sysid:
            return
        result = self.core.flavour.handle_set_mode(self.core, i, msg.base_mode, msg.custom_mode)
        self._ack(i, m.MAV_CMD_DO_SET_MODE, result, frame)  # ArduPilot answers SET_MODE with a COMMAND_ACK

    def _param_value(self, i: int, name: str) -> Any:
        core = self.core
        names = list(core.params)
        ptype = core.param_types[name]
        wire = core.flavour.encode_param(float(core.params[name][i]), ptype)
        return m.MAVLink_param_value_message(name.encode(), wire, ptype, len(names), names.index(name))

    def _on_param_request_list(self, i: int, frame: Frame, sysid: int) -> None:
        msg = self.packer.decode(frame)
        if not self._for_me(msg.target_system, msg.target_component, sysid):
            return
        for name in self.core.params:
            self.core.outbox.append((i, self._param_value(i, name)))

    def _param_name(self, raw: Any) -> str:
        name = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
        return self.core.flavour.param_alias(name.split("\0")[0])

    def _on_param_request_read(self, i: int, frame: Frame, sysid: int) -> None:
        msg = self.packer.decode(frame)
        if not self._for_me(msg.target_system, msg.target_component, sysid):
            return
        names = list(self.core.params)
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self.core.outbox.append((i, self._param_value(i, names[msg.param_index])))
            return
        name = self._param_name(msg.param_id)
        if name in self.core.params:
            self.core.outbox.append((i, self._param_value(i, name)))

    def _on_param_set(self, i: int, frame: Frame, sysid: int) -> None:
        msg = self.packer.decode(frame)
        if not self._for_me(msg.target_system, msg.target_component, sysid):
            return
        name = self._param_name(msg.param_id)
        core = self.core
        if name not in core.params:
            return  # unknown parameters are not answered (both autopilots)
        ptype = core.param_types[name]
        value = core.flavour.decode_param(float(msg.param_value), ptype)
        if np.isfinite(value):
            core.params[name][i] = value
            core.flavour.on_param(core, i, name)
        core.outbox.append((i, self._param_value(i, name)))

    # ---- stepping -----------------------------------------------------------------------------------
    def _vehicle_events(self) -> None:
        core = self.core
        t = core.t_us
        while self._kills and self._kills[0][0] <= t:
            _, i = self._kills.pop(0)
            core.alive[i] = False
        while self._reboots and self._reboots[0][0] <= t:
            _, i = self._reboots.pop(0)
            if core.alive[i]:
                core.alive[i] = False
                self._resume[i] = t + round(_REBOOT_SILENCE_S * 1e6)
        while self._jumps and self._jumps[0][0] <= t:
            _, i, d = self._jumps.pop(0)
            core.estimate_offset[i] += d
        for i, resume in list(self._resume.items()) if self._resume else ():
            if resume <= t:
                del self._resume[i]
                core.reset_vehicle(i)
                core.alive[i] = True
        self._n_alive = int(np.count_nonzero(core.alive))

    def _log_truth(self) -> None:
        core = self.core
        rows = np.arange(core.n)
        self._truth.append((core.t_us // 1000, core.time_boot_ms(rows).astype(np.int64),
                            core.home_offset + core.plant.p, core.plant.v.copy()))

    def write_truth(self) -> None:
        """The true state of every step, for scoring a ground station (--truth-out)."""
        path = self.cfg.truth_path
        if not path or not self._truth:
            return
        t, boot, p, v = zip(*self._truth)
        np.savez_compressed(path, t_ms=np.array(t), time_boot_ms=np.stack(boot),
                            position_mission=np.stack(p), velocity=np.stack(v))

    def do_step(self) -> None:
        with self.lock:
            self._flush_setpoints()
            if self.cfg.truth_path:
                self._log_truth()
            self.core.advance()
            self._vehicle_events()
            self._flush_outbox()
            self.send_telemetry()
            self.ticked.clear()
            self.steps_taken += 1

    def _step_done(self) -> bool:
        # only live vehicles are ticked (_process drops what reaches a dead one), and liveness changes
        # only in _vehicle_events, which recounts
        return len(self.ticked) >= self._n_alive

    def run(self, ready: Callable[[], None] | None = None) -> None:
        cfg, core = self.cfg, self.core
        dt_wall = core.dt_s / cfg.speedup
        with self.lock:
            self._vehicle_events()
            self.send_telemetry()  # step 0
        if ready is not None:
            ready()
        t0 = time.monotonic()
        step_wall = t0
        while not self._stop:
            now = time.monotonic()
            if cfg.lockstep:
                deadline = step_wall + cfg.lockstep_timeout_s
            else:
                deadline = t0 + (self.steps_taken + 1) * dt_wall
            timeout = deadline - now
            if self._delayed:
                timeout = min(timeout, self._delayed[0][0] - now)
            if self._sleep_sel is not None:  # (woken early only by stop() or a delayed send)
                self._sleep_sel.select(max(0.0, timeout))
                events = self.sel.select(0)
            else:
                events = self.sel.select(max(0.0, timeout))
            with self.lock:
                for key, _ in events:
                    kind, i, obj = key.data
                    self._on_readable(kind, i, obj)
                if self._delayed:
                    now = time.monotonic()
                    while self._delayed and self._delayed[0][0] <= now:
                        heapq.heappop(self._delayed)[2]()
                self._flush_outbox()  # setpoints wait for the step (do_step applies them first)
                for server in self._tcp_servers:
                    for c in server.clients:
                        c.flush()
            if self._stop:
                break
            now = time.monotonic()
            if cfg.lockstep:
                if self._step_done() or now >= deadline:
                    self.do_step()
                    step_wall = time.monotonic()
            else:
                behind = 0
                while now >= t0 + (self.steps_taken + 1) * dt_wall and not self._stop:
                    self.do_step()
                    behind += 1
                    if behind > 1:
                        self.late_steps += 1
                    if behind > 50:  # more than a second behind: re-anchor rather than burst
                        t0 = now - self.steps_taken * dt_wall
                        break
                self._watch_lateness(now)

    def _watch_lateness(self, now: float) -> None:
        """Every lateness_window_s of wall time, warn if steps were late in it (real-time mode)."""
        window = self._late_window
        if window is None or self.on_warning is None:
            self._late_window = (now, self.late_steps, self.steps_taken)
            return
        start, late0, steps0 = window
        if now - start < self.lateness_window_s:
            return
        self._late_window = (now, self.late_steps, self.steps_taken)
        late, steps = self.late_steps - late0, self.steps_taken - steps0
        if late:
            cfg = self.cfg
            self.on_warning(f"sitl-mock: warning: {late} of the last {steps} steps were late: this machine does not "
                            f"keep {cfg.vehicles} vehicles at {cfg.rate_hz:g} Hz x {cfg.speedup:g} in real time "
                            f"(lower --speedup, use --lockstep, or fewer vehicles per process)")

    def report(self) -> str:
        """One line for the exit report (signing rejections, garbage)."""
        return (f"sitl-mock: {self.steps_taken} steps, {int(self.rejected_unsigned.sum())} unsigned and "
                f"{int(self.rejected_bad_signature.sum())} wrongly signed frames rejected, "
                f"{self.garbage_bytes} garbage bytes skipped, {self.late_steps} late steps")


LATENESS_WINDOW_S = 5.0


def _raise_fd_limit(want: int) -> None:
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        if soft < want:
            resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, max(want, soft)), hard))
    except (ImportError, ValueError, OSError):  # pragma: no cover
        print("sitl-mock: could not raise the open-file limit", file=sys.stderr)
