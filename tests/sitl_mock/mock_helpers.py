"""Helpers shared by the sitl_mock tests: a pymavlink ground station that waits on conditions."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil


def connect(endpoint: str, **kw: Any) -> Any:
    conn = mavutil.mavlink_connection(endpoint, source_system=255, source_component=190, **kw)
    return conn


def wait_msg(conn: Any, type_: str | list[str], cond: Callable[[Any], bool] = lambda m: True,
             timeout_s: float = 10.0) -> Any:
    """The first message of ``type_`` satisfying ``cond`` within ``timeout_s`` wall seconds, else AssertionError."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=type_, blocking=True, timeout=max(0.01, deadline - time.monotonic()))
        if msg is not None and cond(msg):
            return msg
    raise AssertionError(f"no {type_} satisfying the condition within {timeout_s} s")


def command(conn: Any, cmd: int, *params: float, sysid: int = 1, timeout_s: float = 5.0) -> int:
    """Send COMMAND_LONG and return the COMMAND_ACK result."""
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    ack = wait_msg(conn, "COMMAND_ACK", lambda m: m.command == cmd, timeout_s)
    return int(ack.result)


def send_setpoint(conn: Any, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                  sysid: int = 1, frame: int = 1, yaw: float = 0.0) -> None:
    conn.mav.set_position_target_local_ned_send(0, sysid, 1, frame, mask, *pos, *vel, *acc, yaw, 0.0)


class RawGCS:
    """A minimal ground station on one UDP port: records every datagram the vehicle sends, byte for byte.

    ``step()`` waits for the next LOCAL_POSITION_NED and answers it with a setpoint or a TIMESYNC tick
    (the lockstep protocol of `sitl_mock.cli`). ``seen`` holds (message, time_boot_ms of the last
    LOCAL_POSITION_NED before it).
    """

    def __init__(self, port: int, signing_key: bytes | None = None) -> None:
        import socket

        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self.mavlink = mavlink
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.addr: tuple[str, int] | None = None
        self.datagrams: list[bytes] = []
        self.seen: list[tuple[Any, int]] = []
        self.last_lpn_ms = -1
        self.pending: list[Any] = []

    def close(self) -> None:
        self.sock.close()

    def _recv(self, timeout_s: float) -> None:
        self.sock.settimeout(timeout_s)
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            raise AssertionError("RawGCS: nothing received in time") from None
        self.addr = addr
        self.datagrams.append(data)
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_type() == "LOCAL_POSITION_NED":
                self.last_lpn_ms = msg.time_boot_ms
            self.seen.append((msg, self.last_lpn_ms))
            self.pending.append(msg)

    def recv_until(self, pred: Callable[[Any], bool], timeout_s: float = 10.0, keep_others: bool = False) -> Any:
        """The first message satisfying ``pred``; the others are dropped unless ``keep_others``."""
        deadline = time.monotonic() + timeout_s
        scanned = 0
        while True:
            while scanned < len(self.pending):
                msg = self.pending[scanned]
                if pred(msg):
                    del self.pending[scanned]
                    return msg
                if keep_others:
                    scanned += 1
                else:
                    del self.pending[scanned]
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError("RawGCS: condition not met in time")
            self._recv(left)

    def send(self, msg: Any) -> None:
        assert self.addr is not None
        self.sock.sendto(msg.pack(self.mav), self.addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def tick(self) -> None:
        self.send(self.mavlink.MAVLink_timesync_message(0, 12345))

    def step(self, setpoint: Any = None) -> Any:
        lpn = self.recv_until(lambda msg: msg.get_type() == "LOCAL_POSITION_NED")
        self.send(setpoint) if setpoint is not None else self.tick()
        return lpn

    def command(self, cmd: int, *params: float, sysid: int = 1) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mavlink.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))
        ack = self.recv_until(lambda msg: msg.get_type() == "COMMAND_ACK" and msg.command == cmd, keep_others=True)
        return int(ack.result)

    def velocity_setpoint(self, v: tuple[float, float, float], sysid: int = 1) -> Any:
        return self.mavlink.MAVLink_set_position_target_local_ned_message(
            0, sysid, 1, 1, 0x0DC7, 0, 0, 0, *v, 0, 0, 0, 0, 0)


def adjacent_gcs(n: int) -> list[RawGCS]:
    """``n`` RawGCS on consecutive free ports (vehicle i sends to base + i - 1)."""
    from sitl_mock import free_udp_ports

    for _ in range(50):
        base = free_udp_ports(1)[0]
        if base + n > 65535:
            continue
        made: list[RawGCS] = []
        try:
            for k in range(n):
                made.append(RawGCS(base + k))
            return made
        except OSError:
            for g in made:
                g.close()
    raise OSError("no run of free UDP ports")
