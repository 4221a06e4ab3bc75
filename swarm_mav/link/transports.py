"""The link's transports: UDP sockets, TCP connections and listeners, serial ports.

Each gives the link what is readable now (datagrams, or frames cut from a byte stream), where each
came from and when, and sends a frame to a peer. Sockets are non-blocking and registered with
``selectors`` by the link; nothing here decodes MAVLink beyond cutting a stream into frames.
"""

from __future__ import annotations

import errno
import functools
import socket
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.errors import LinkError, LinkTimeout
from swarm_mav.link import framing, mmsg
from swarm_mav.link.endpoints import Endpoint

__all__ = ["Transport", "UdpTransport", "StreamTransport", "TcpServer", "open_transport", "BULK_MIN"]

BULK_MIN = 8  # datagrams per drain from which recvmmsg beats recvfrom (measured)
TCP_OUT_LIMIT = 1 << 20
CRC_EXTRA = {mid: cls.crc_extra for mid, cls in mavlink2.mavlink_map.items()}


class Transport:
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


class UdpTransport(Transport):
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
        self.sendto = s.sendto  # type: ignore[method-assign,assignment]  # raises OSError itself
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
            if n < BULK_MIN // 2:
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
        if n >= BULK_MIN and self.receiver is not None:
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


class StreamTransport(Transport):
    """A TCP connection or a serial port: a byte stream cut into frames by ``StreamSplitter``."""

    def __init__(self, ep: Endpoint, fileobj: Any, reader: Callable[[], bytes], writer: Callable[[bytes], int],
                 parent: TcpServer | None = None) -> None:
        self.endpoint = ep
        self.fileobj = fileobj
        self._read, self._write = reader, writer
        self.splitter = framing.StreamSplitter(CRC_EXTRA)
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
            if len(self._pending) > TCP_OUT_LIMIT:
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


class TcpServer(Transport):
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

    def accept(self) -> list[StreamTransport]:
        out: list[StreamTransport] = []
        while True:
            try:
                c, _ = self.fileobj.accept()
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            c.setblocking(False)
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            out.append(StreamTransport(self.endpoint, c, functools.partial(c.recv, 65536), c.send, parent=self))

    def local_address(self):
        h, p = self.fileobj.getsockname()[:2]
        return f"tcpin:{h}:{p}"


def open_tcp(ep: Endpoint, timeout_s: float) -> StreamTransport:
    try:
        c = socket.create_connection((ep.host, ep.port), timeout=timeout_s)
    except TimeoutError:
        raise LinkTimeout(f"no answer from {ep.text!r} within {timeout_s:g} s (TCP connect)") from None
    except OSError as e:
        raise LinkError(f"cannot connect to {ep.text!r}: {e.strerror or e}") from None
    c.setblocking(False)
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return StreamTransport(ep, c, lambda: c.recv(65536), c.send)


def open_serial(ep: Endpoint) -> StreamTransport:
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

    return StreamTransport(ep, port, read, write)


def open_transport(ep: Endpoint, socket_buffer_bytes: int, connect_timeout_s: float) -> Transport:
    """Open the transport a connection string names (udpin / udpout, tcp, tcpin, serial)."""
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep, socket_buffer_bytes)
    if ep.kind == "tcp":
        return open_tcp(ep, connect_timeout_s)
    if ep.kind == "tcpin":
        return TcpServer(ep)
    return open_serial(ep)
