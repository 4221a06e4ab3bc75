"""Free loopback ports for tests and demos, so parallel runs never collide."""

from __future__ import annotations

import socket

__all__ = ["free_udp_ports", "free_tcp_ports", "free_port_block"]


def _free_ports(kind: int, n: int, host: str) -> list[int]:
    socks: list[socket.socket] = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, kind)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_udp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct UDP ports that were free on ``host`` a moment ago (held together, then released)."""
    return _free_ports(socket.SOCK_DGRAM, n, host)


def free_tcp_ports(n: int, host: str = "127.0.0.1", stride: int = 1) -> list[int]:
    """``n`` free TCP ports; with ``stride`` > 1 a base port whose base + stride·i are all free.

    ``free_tcp_ports(3, stride=10)`` finds an ArduPilot-style layout (5760, 5770, 5780 ...).
    """
    if stride == 1:
        return _free_ports(socket.SOCK_STREAM, n, host)
    return free_port_block(socket.SOCK_STREAM, n, host, stride)


def free_port_block(kind: int, n: int, host: str = "127.0.0.1", stride: int = 1, tries: int = 200) -> list[int]:
    """Ports base + stride·i (i < n) that are all free on ``host`` for sockets of ``kind``
    (SOCK_DGRAM, SOCK_STREAM): PX4-style consecutive UDP ports, ArduPilot-style TCP ports."""
    name = "UDP" if kind == socket.SOCK_DGRAM else "TCP"
    for _ in range(tries):
        base = _free_ports(kind, 1, host)[0]
        if base + stride * (n - 1) > 65535:
            continue
        socks: list[socket.socket] = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind((host, base + stride * i))
            return [base + stride * i for i in range(n)]
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no free {name} port layout of {n} ports with stride {stride} on {host}")
