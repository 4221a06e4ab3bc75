"""Sockets per vehicle, laid out as the real SITLs do (non-blocking, served by one selector).

- `UdpLink`: PX4 style. Bound to ``bind_host`` on an ephemeral port, it sends to a fixed remote
  (``127.0.0.1:14540 + i - 1``, or the shared ``--gcs-port``) and, like PX4's MAVLink instance,
  switches its remote to whatever address last sent it a valid (and, with signing, authentic) frame.
- `TcpServer`: ArduPilot style, SITL's SERIAL0 on 5760 + 10 (i - 1); any number of clients, each gets
  all telemetry. A client that does not read is dropped once 4 MiB are queued for it.
"""

from __future__ import annotations

import errno
import socket

__all__ = ["UdpLink", "TcpServer", "TcpClient"]

_MAX_QUEUE = 4 << 20


class UdpLink:
    kind = "udp"

    def __init__(self, vehicle: int, bind_host: str, remote: tuple[str, int], local_port: int = 0) -> None:
        self.vehicle = vehicle
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((bind_host, local_port))
        self.sock.setblocking(False)
        self.remote = remote
        self.send_errors = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.remote)
        except OSError:  # nobody listening yet (ECONNREFUSED), buffer full: a datagram link drops
            self.send_errors += 1

    def close(self) -> None:
        self.sock.close()


class TcpClient:
    kind = "tcp"

    def __init__(self, vehicle: int, sock: socket.socket) -> None:
        self.vehicle = vehicle
        self.sock = sock
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.closed = False

    def send(self, data: bytes) -> None:
        if self.closed:
            return
        if self.outbuf:
            self.outbuf += data
            self.flush()
            return
        try:
            sent = self.sock.send(data)
        except BlockingIOError:
            sent = 0
        except OSError:
            self.closed = True
            return
        if sent < len(data):
            self.outbuf += data[sent:]
            if len(self.outbuf) > _MAX_QUEUE:
                self.closed = True

    def flush(self) -> None:
        if not self.outbuf or self.closed:
            return
        try:
            sent = self.sock.send(self.outbuf)
            del self.outbuf[:sent]
        except BlockingIOError:
            pass
        except OSError:
            self.closed = True
        if len(self.outbuf) > _MAX_QUEUE:
            self.closed = True

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class TcpServer:
    kind = "tcp-server"

    def __init__(self, vehicle: int, bind_host: str, port: int) -> None:
        self.vehicle = vehicle
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((bind_host, port))
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise OSError(f"vehicle {vehicle + 1}: TCP port {bind_host}:{port} is already in use") from None
            raise
        self.sock.listen(8)
        self.sock.setblocking(False)
        self.port = port
        self.clients: list[TcpClient] = []

    def accept(self) -> TcpClient | None:
        try:
            sock, _ = self.sock.accept()
        except OSError:
            return None
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = TcpClient(self.vehicle, sock)
        self.clients.append(client)
        return client

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.sock.close()
