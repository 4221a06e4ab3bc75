"""Free loopback ports for tests and demos, so parallel runs never collide."""

from __future__ import annotations

import socket

__all__ = ["free_udp_ports", "free_tcp_ports", "UdpClaim"]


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
    for _ in range(200):
        base = _free_ports(socket.SOCK_STREAM, 1, host)[0]
        if base + stride * (n - 1) > 65535:
            continue
        socks: list[socket.socket] = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind((host, base + stride * i))
            return [base + stride * i for i in range(n)]
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no free TCP port layout of {n} ports with stride {stride} on {host}")


class UdpClaim:
    """This process's claim on (GCS port, sysid) pairs, so a second mock cannot send as the same vehicle.

    Real PX4 SITL binds a fixed local port per instance, so a second instance with the same number
    fails to start; the mock's UDP sockets are ephemeral, so it claims instead: one open-file-
    description byte-range lock per pair, at offset port * 256 + sysid, on a per-user lock file in
    the temporary directory. Vehicles with distinct sysids may share a port (as PX4 instances >= 10
    all send to 14549). The kernel drops the locks when the process ends, however it ends.
    """

    def __init__(self, host: str, pairs: list[tuple[int, int]]) -> None:
        import fcntl
        import os
        import struct
        import tempfile

        self._fd: int | None = None
        if not hasattr(fcntl, "F_OFD_SETLK") or not pairs:  # not Linux: no claim, as before
            return
        path = os.path.join(tempfile.gettempdir(), f"sitl-mock-udp-{os.getuid()}-{host}.lock")
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            for port, sysid in pairs:
                # struct flock: l_type, l_whence, l_start, l_len, l_pid (0 for OFD locks)
                lock = struct.pack("hhqqi4x", fcntl.F_WRLCK, os.SEEK_SET, port * 256 + sysid, 1, 0)
                try:
                    fcntl.fcntl(self._fd, fcntl.F_OFD_SETLK, lock)
                except OSError:
                    raise OSError(f"UDP port {host}:{port} already has a sitl-mock vehicle with sysid {sysid} "
                                  f"sending to it: stop that mock, or choose another --base-port / --gcs-port "
                                  f"(or other sysids)") from None
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        import os

        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
