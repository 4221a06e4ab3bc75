"""MAVLink frames by structure: the start markers and header sizes, the X.25 checksum, a
datagram or a byte stream cut into frames.

The X.25 (CRC-16/MCRF4XX) CRC has two implementations giving identical results: ``x25_crc``
per frame (``fastcrc``'s C routine when installed, as pymavlink itself uses; else a table loop)
and ``x25_crc_rows``, vectorised over frames of one length with a 65,536-entry table that takes
two bytes per step; ``x25_crc_affine`` gives the same in one gather, for many rows of one length:
the CRC is affine in the message bits, so crc(m) = crc(0) XOR (XOR_j T[j, m_j]) with a table T per
position (L x 256 entries, built once per length).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np

_mcrf4xx: Callable[..., int] | None
try:  # the same C routine pymavlink's mavcrc uses when present
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is an optional speed-up
    _mcrf4xx = None

__all__ = ["STX_V1", "STX_V2", "IFLAG_SIGNED", "SIGNATURE_LEN", "HEADER_LEN_V2", "x25_crc", "x25_crc_rows",
           "x25_crc_affine", "frame_msgid", "frame_sysid", "split_datagram", "StreamSplitter"]

STX_V1 = 0xFE
STX_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
HEADER_LEN_V2 = 10


# ---------------------------------------------------------------- CRC -----------------------
def _make_tables() -> tuple[np.ndarray, np.ndarray]:
    t8 = np.zeros(256, dtype=np.uint16)
    for b in range(256):
        tmp = b
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        t8[b] = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    # Two bytes per step: crc' = T16[crc ^ (b0 | b1 << 8)] (the CRC is 16 bits wide, so a 16-bit
    # chunk replaces the whole register).
    w = np.arange(65536, dtype=np.uint32)
    c = (w >> 8) ^ t8[w & 0xFF].astype(np.uint32)
    c = (c >> 8) ^ t8[c & 0xFF].astype(np.uint32)
    return t8, c.astype(np.uint16)


_T8, _T16 = _make_tables()
_T8_LIST = [int(v) for v in _T8]


def x25_crc(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of one buffer (MAVLink's X.25 checksum)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(bytes(data) if isinstance(data, memoryview) else data, crc)
    t = _T8_LIST
    for b in bytes(data):
        crc = (crc >> 8) ^ t[(crc ^ b) & 0xFF]
    return crc


def x25_crc_rows(rows: np.ndarray) -> np.ndarray:
    """Vectorised CRC of each row of a (M, L) uint8 array (all rows the same length L)."""
    rows = np.ascontiguousarray(rows, dtype=np.uint8)
    m, n = rows.shape
    crc = np.full(m, 0xFFFF, dtype=np.uint16)
    even = n - (n & 1)
    if even:
        words = rows[:, :even].view("<u2")  # little-endian pairs: b0 | b1 << 8
        for j in range(even // 2):
            crc = _T16[crc ^ words[:, j]]
    if n & 1:
        crc = (crc >> 8) ^ _T8[(crc ^ rows[:, -1]) & 0xFF]
    return crc


@cache
def _affine_tables(length: int, extra: int | None) -> tuple[int, np.ndarray]:
    """crc(length zero bytes [+ extra]) and T[j, v] = crc(e_j(v)) XOR crc(0), e_j(v): zeros but byte j = v."""
    tail = b"" if extra is None else bytes((extra,))
    c0 = x25_crc(bytes(length) + tail)
    table = np.empty((length, 256), dtype=np.uint16)
    row = bytearray(bytes(length) + tail)
    for j in range(length):
        for v in range(256):
            row[j] = v
            table[j, v] = x25_crc(row) ^ c0
        row[j] = 0
    return c0, table


@cache
def _flat_tables(length: int, extra: int | None) -> tuple[int, np.ndarray, np.ndarray, int]:
    """_affine_tables flattened for np.take: (c0, table (L * 256,), row offsets j * 256, L rounded up to 4)."""
    c0, table = _affine_tables(length, extra)
    return c0, table.reshape(-1), np.arange(length, dtype=np.intp) * 256, -(-length // 4) * 4


@cache
def _narrow_tables(length: int, extra: int | None) -> tuple[np.ndarray, np.ndarray]:
    """For lengths up to 255, where a table index fits 16 bits: (the flat table and one zero entry after
    it, each position's offset into it with the padding up to a multiple of 4 pointing at that zero)."""
    c0, flat, offsets, width = _flat_tables(length, extra)
    pad = np.full(width - length, flat.shape[0], dtype=np.intp)
    return np.append(flat, np.uint16(0)), np.concatenate([offsets, pad]).astype(np.uint16)


AFFINE_WIDE_MIN_ROWS = 64  # from here one flat take and a 64-bit XOR beat the 2-D gather (~30% at 250 rows)


def x25_crc_affine(rows: np.ndarray, extra: int | None = None) -> np.ndarray:
    """``x25_crc_rows`` by per-position tables: one gather and one XOR reduction, (M, L) uint8 -> (M,);
    ``extra``: a byte that follows every row (a message's CRC_EXTRA). CRC is linear over XOR, so the
    contributions may be XOR-ed four at a time as 64-bit words and folded at the end."""
    m, n = rows.shape
    if m < AFFINE_WIDE_MIN_ROWS:
        c0, table = _affine_tables(n, extra)
        return np.bitwise_xor.reduce(table[np.arange(n), rows], axis=1) ^ np.uint16(c0)
    c0, flat, offsets, width = _flat_tables(n, extra)
    if n <= 255:  # 16-bit indices, widened and offset in place, the padding's at a zero entry: a third
        flat, offsets16 = _narrow_tables(n, extra)  # cheaper than a uint8 + intp add and a strided take
        index = np.zeros((m, width), dtype=np.uint16)
        np.copyto(index[:, :n], rows)
        index += offsets16
        parts = np.take(flat, index)
    else:
        parts = np.zeros((m, width), dtype=np.uint16)  # (zero padding: XOR-neutral)
        np.take(flat, rows + offsets, out=parts[:, :n])
    x = np.bitwise_xor.reduce(parts.view(np.uint64), axis=1)
    x ^= x >> np.uint64(32)
    x ^= x >> np.uint64(16)
    return x.astype(np.uint16) ^ np.uint16(c0)



# ------------------------------------------------------------ framing ------------------------
def frame_msgid(frame: bytes) -> int:
    if frame[0] == STX_V2:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


def frame_sysid(frame: bytes) -> int:
    return frame[5] if frame[0] == STX_V2 else frame[3]


def _frame_len(data: bytes | bytearray, i: int) -> int:
    """Total length of the frame starting at data[i], or 0 if the header is incomplete."""
    stx = data[i]
    if stx == STX_V2:
        if len(data) - i < 3:
            return 0
        return 12 + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
    if len(data) - i < 2:
        return 0
    return 8 + data[i + 1]


def split_datagram(data: bytes) -> tuple[list[bytes], int]:
    """Split one datagram into candidate frames by structure (CRC is checked by the decoders).

    Returns (frames, garbage_bytes): bytes before a start marker, or a frame cut short, are garbage."""
    n = len(data)
    if n >= 12 and data[0] == STX_V2:  # the common case: exactly one MAVLink 2 frame
        L = 12 + data[1] + (SIGNATURE_LEN if data[2] & IFLAG_SIGNED else 0)
        if n == L:
            return [data], 0
    frames: list[bytes] = []
    garbage = 0
    i = 0
    while i < n:
        b = data[i]
        if b == STX_V2 and n - i >= 3:  # _frame_len's answer, inline (a router's datagram: a frame each time)
            L = 12 + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        elif b != STX_V2 and b != STX_V1:
            j1, j2 = data.find(b"\xfd", i), data.find(b"\xfe", i)
            j = min(x for x in (j1, j2, n) if x >= 0)
            garbage += j - i
            i = j
            continue
        else:
            L = _frame_len(data, i)
        if L == 0 or i + L > n:
            garbage += n - i
            break
        frames.append(data[i:i + L])
        i += L
    return frames, garbage


class StreamSplitter:
    """Frames from a byte stream (TCP, serial). A candidate frame whose CRC fails is skipped one
    byte at a time so a corrupted length byte cannot desynchronise the stream.

    crc_extra : msgid -> CRC_EXTRA (pymavlink's ``mavlink_map``); unknown ids count as garbage."""

    def __init__(self, crc_extra: dict[int, int], max_buffer: int = 1 << 20) -> None:
        self._buf = bytearray()
        self._crc_extra = crc_extra
        self._max = max_buffer
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        out: list[bytes] = []
        i = 0
        n = len(buf)
        while i < n:
            b = buf[i]
            if b != STX_V2 and b != STX_V1:
                i += 1
                self.garbage_bytes += 1
                continue
            L = _frame_len(buf, i)
            if L == 0 or i + L > n:
                break
            fr = bytes(buf[i:i + L])
            if self._crc_ok(fr):
                out.append(fr)
                i += L
            else:
                i += 1
                self.garbage_bytes += 1
        del buf[:i]
        if len(buf) > self._max:
            self.garbage_bytes += len(buf)
            buf.clear()
        return out

    def _crc_ok(self, fr: bytes) -> bool:
        if fr[0] == STX_V2:
            mid, hl = frame_msgid(fr), HEADER_LEN_V2
            plen = fr[1]
        else:
            mid, hl, plen = fr[5], 6, fr[1]
        extra = self._crc_extra.get(mid)
        if extra is None:  # cannot be verified, and could not be decoded anyway
            return False
        c = x25_crc(bytes((extra,)), x25_crc(fr[1:hl + plen]))
        return c == (fr[hl + plen] | fr[hl + plen + 1] << 8)
