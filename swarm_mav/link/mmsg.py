"""Batched UDP with Linux ``sendmmsg(2)`` / ``recvmmsg(2)``: one system call for a tick's
setpoints on a socket, one for up to 32 datagrams received.

Why: at 250 vehicles on one socket, a ``sendto`` per datagram costs about 1.7 us (the call, the
address parsed from a tuple, a bytes object sliced out per frame); ``sendmmsg`` over iovecs that
point straight into the encoder's row matrix costs about 1.1 us per datagram, all in the kernel
(benchmarks/bench_link.py). The message headers are a ctypes array viewed as a numpy structured
array, so filling them for N datagrams is a few vectorised assignments.

Receiving, ``recvfrom`` costs about 1.2 us per datagram against 0.3 us inside one ``recvmmsg``
(plus a bytes copy per datagram, which the rest of the link wants anyway); all datagrams of one
call get the same receive time, as they were read at the same moment.

Only IPv4 UDP on 64-bit Linux with glibc's ``sendmmsg`` / ``recvmmsg``; ``BatchSender.create``
and ``BatchReceiver.create`` return None anywhere else and the caller keeps its per-datagram
path. Semantics are those of a loop of ``sendto`` / ``recvfrom``: a datagram that fails to go out
(full buffer, ICMP unreachable) is counted and skipped, the rest still go out, nothing raises.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import socket
import sys
import time

import numpy as np

__all__ = ["BatchReceiver", "BatchSender", "available", "sockaddr_in"]


class _iovec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _msghdr(ctypes.Structure):
    _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32),
                ("msg_iov", ctypes.c_void_p), ("msg_iovlen", ctypes.c_size_t),
                ("msg_control", ctypes.c_void_p), ("msg_controllen", ctypes.c_size_t),
                ("msg_flags", ctypes.c_int)]


class _mmsghdr(ctypes.Structure):
    _fields_ = [("msg_hdr", _msghdr), ("msg_len", ctypes.c_uint)]


_SOCKADDR_IN_LEN = 16


def _numpy_layout(struct_type: type, fields: dict[str, tuple[str, int]]) -> np.dtype:
    """A numpy dtype over a ctypes struct, field offsets taken from ctypes itself."""
    names, formats, offsets = [], [], []
    for name, (fmt, off) in fields.items():
        names.append(name)
        formats.append(fmt)
        offsets.append(off)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": ctypes.sizeof(struct_type)})


def _load():
    if not sys.platform.startswith("linux") or ctypes.sizeof(ctypes.c_void_p) != 8:
        return None, None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        snd, rcv = libc.sendmmsg, libc.recvmmsg
    except (OSError, AttributeError):
        return None, None
    snd.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int]
    snd.restype = ctypes.c_int
    rcv.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
    rcv.restype = ctypes.c_int
    return snd, rcv


_sendmmsg, _recvmmsg = _load()
_MSG_DONTWAIT = 0x40
_MMSG_DTYPE = _numpy_layout(_mmsghdr, {
    "name": ("<u8", _mmsghdr.msg_hdr.offset + _msghdr.msg_name.offset),
    "namelen": ("<u4", _mmsghdr.msg_hdr.offset + _msghdr.msg_namelen.offset),
    "iov": ("<u8", _mmsghdr.msg_hdr.offset + _msghdr.msg_iov.offset),
    "iovlen": ("<u8", _mmsghdr.msg_hdr.offset + _msghdr.msg_iovlen.offset),
    "flags": ("<i4", _mmsghdr.msg_hdr.offset + _msghdr.msg_flags.offset),
    "len": ("<u4", _mmsghdr.msg_len.offset),
})
_IOV_DTYPE = _numpy_layout(_iovec, {"base": ("<u8", _iovec.iov_base.offset), "len": ("<u8", _iovec.iov_len.offset)})


def available() -> bool:
    return _sendmmsg is not None


def sockaddr_in(addr: tuple) -> bytes:
    """struct sockaddr_in for an IPv4 (host, port), as the kernel reads it."""
    host, port = addr[0], addr[1]
    return (socket.AF_INET.to_bytes(2, sys.byteorder) + int(port).to_bytes(2, "big") + socket.inet_aton(host)
            + bytes(8))


class BatchSender:
    """sendmmsg on one socket. ``send(buf, start, lens, names)`` sends datagram i =
    buf[start[i]:start[i] + lens[i]] to names[i] (a (N, 16) uint8 array of sockaddr_in)."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._cap = 0
        self._grow(64)

    @staticmethod
    def create(sock: socket.socket) -> BatchSender | None:
        if _sendmmsg is None or sock.family != socket.AF_INET or sock.type != socket.SOCK_DGRAM:
            return None
        return BatchSender(sock.fileno())

    def _grow(self, n: int) -> None:
        cap = max(n, 2 * self._cap)
        self._msgs = (_mmsghdr * cap)()
        self._iovs = (_iovec * cap)()
        self._m = np.frombuffer(self._msgs, dtype=_MMSG_DTYPE)  # type: ignore[call-overload]
        self._v = np.frombuffer(self._iovs, dtype=_IOV_DTYPE)  # type: ignore[call-overload]
        self._m["iov"] = ctypes.addressof(self._iovs) + np.arange(cap, dtype=np.uint64) * ctypes.sizeof(_iovec)
        self._m["iovlen"] = 1
        self._m["namelen"] = _SOCKADDR_IN_LEN
        self._cap = cap

    def send(self, buf: np.ndarray, start: np.ndarray, lens: np.ndarray, names: np.ndarray) -> tuple[int, int]:
        """Returns (datagrams that failed, their bytes). ``buf`` and ``names`` must be
        C-contiguous and stay alive for the call (they do: the caller holds them)."""
        n = int(lens.shape[0])
        if n == 0:
            return 0, 0
        if n > self._cap:
            self._grow(n)
        assert buf.flags.c_contiguous and names.flags.c_contiguous and names.shape == (n, _SOCKADDR_IN_LEN)
        m, v = self._m[:n], self._v[:n]
        v["base"] = buf.ctypes.data + start.astype(np.uint64)
        v["len"] = lens
        m["name"] = names.ctypes.data + np.arange(n, dtype=np.uint64) * _SOCKADDR_IN_LEN
        base = ctypes.addressof(self._msgs)
        size = ctypes.sizeof(_mmsghdr)
        done = failed = failed_bytes = 0
        interrupted = 0
        while done < n:
            r = _sendmmsg(self._fd, base + done * size, n - done, _MSG_DONTWAIT)
            if r > 0:
                done += r
                continue
            if r < 0 and ctypes.get_errno() == errno.EINTR and interrupted < 8:
                interrupted += 1
                continue
            # datagram `done` failed (EAGAIN, ECONNREFUSED, ...): count it, go on with the next
            failed += 1
            failed_bytes += int(lens[done])
            done += 1
        return failed, failed_bytes


class BatchReceiver:
    """recvmmsg into one buffer of ``slots`` x 64 KiB (a UDP datagram over IPv4 is at most
    65,507 bytes, so nothing is ever cut). One receiver can serve every socket of a link, one
    socket at a time (it is not thread-safe)."""

    SLOT = 65536

    def __init__(self, slots: int = 32) -> None:
        self.slots = slots
        self._buf = (ctypes.c_char * (self.SLOT * slots))()
        self._mv = memoryview(self._buf).cast("B")
        self._msgs = (_mmsghdr * slots)()
        self._iovs = (_iovec * slots)()
        self._names = (ctypes.c_char * (_SOCKADDR_IN_LEN * slots))()
        self._m = np.frombuffer(self._msgs, dtype=_MMSG_DTYPE)  # type: ignore[call-overload]
        v = np.frombuffer(self._iovs, dtype=_IOV_DTYPE)  # type: ignore[call-overload]
        v["base"] = ctypes.addressof(self._buf) + np.arange(slots, dtype=np.uint64) * self.SLOT
        v["len"] = self.SLOT
        self._m["iov"] = ctypes.addressof(self._iovs) + np.arange(slots, dtype=np.uint64) * ctypes.sizeof(_iovec)
        self._m["iovlen"] = 1
        self._m["name"] = ctypes.addressof(self._names) + np.arange(slots, dtype=np.uint64) * _SOCKADDR_IN_LEN
        self._namelen = self._m["namelen"]  # field views made once: each costs a numpy call
        self._len = self._m["len"]
        self._used = slots  # slots whose namelen the kernel may have rewritten
        self._peers: dict[bytes, tuple[str, int]] = {}  # sin_port + sin_addr -> (host, port)

    @staticmethod
    def create() -> BatchReceiver | None:
        return BatchReceiver() if _recvmmsg is not None else None

    def recv(self, fd: int, datas: list[bytes], peers: list, times: list[float], budget: int) -> int:
        """Append every datagram readable now (at most ``budget``), its sender (host, port) and
        the time it was read. Returns how many."""

        got = errors = 0
        mv, slot, slots = self._mv, self.SLOT, self.slots
        base = ctypes.addressof(self._msgs)
        cache = self._peers
        while got < budget:
            want = min(slots, budget - got)
            self._namelen[:min(self._used, want)] = _SOCKADDR_IN_LEN  # the kernel writes back what it used
            self._used = 0
            r = _recvmmsg(fd, base, want, _MSG_DONTWAIT, None)
            if r <= 0:
                e = ctypes.get_errno() if r < 0 else errno.EAGAIN
                if e in (errno.EAGAIN, errno.EWOULDBLOCK) or errors >= 8:
                    break
                errors += 1  # EINTR, or ECONNREFUSED from an ICMP port-unreachable: not fatal
                continue
            self._used = r
            t = time.monotonic()
            lens = self._len[:r].tolist()
            datas.extend([mv[i * slot:i * slot + L].tobytes() for i, L in enumerate(lens)])
            raw = self._names.raw  # sockaddr_in per slot: sin_port (big-endian) at 2, sin_addr at 4
            for i in range(0, _SOCKADDR_IN_LEN * r, _SOCKADDR_IN_LEN):
                k = raw[i + 2:i + 8]
                p = cache.get(k)
                if p is None:
                    p = cache[k] = (socket.inet_ntoa(k[2:]), int.from_bytes(k[:2], "big"))
                peers.append(p)
            times.extend([t] * r)
            got += r
            if r < want:
                break
        return got
