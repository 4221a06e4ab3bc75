"""Free loopback ports for tests and demos (``swarm_mav.link.ports``, the one port finder), and the
mock's claim on the (GCS port, sysid) pairs it sends as."""

from __future__ import annotations

from swarm_mav.link.ports import free_port_block, free_tcp_ports, free_udp_ports

__all__ = ["free_udp_ports", "free_tcp_ports", "free_port_block", "UdpClaim"]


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
