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
