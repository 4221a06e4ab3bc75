"""MAVLink 2 framing for the mock: a numpy-batched encoder for the hot streams, pymavlink for the rest.

The wire format is MAVLink 2 (mavlink.io "Packet Serialization"):
``FD len incompat compat seq sysid compid msgid[3] payload crc[2] (signature[13])``, with the payload
truncated of trailing zero bytes, the X.25 (CRC-16/MCRF4XX) checksum over everything after the
magic byte plus the message's CRC_EXTRA, and the optional signature
``link_id, timestamp[6], sha256(key + frame)[:6]``.

`BatchEncoder` packs one message type for many vehicles at once: payloads from a numpy structured
array whose dtype is derived from pymavlink's own struct format, the CRC from per-position lookup
tables (the CRC is affine in the message bytes, so crc(m) = crc(0) XOR sum_j T_j[m_j]). Its output is
byte-for-byte what pymavlink's ``msg.pack(mav)`` produces (tests/sitl_mock/test_mock_codec.py).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import hashlib
import re
import struct
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm_mav.link.framing import x25_crc_affine

_mcrf4xx: Callable[..., int]
try:  # pymavlink itself prefers fastcrc; fall back to its pure Python x25crc
    import fastcrc

    _mcrf4xx = fastcrc.crc16.mcrf4xx

    def crc16(data: bytes) -> int:
        return int(_mcrf4xx(bytes(data)))
except ImportError:  # pragma: no cover - fastcrc ships with pymavlink's deps here
    def crc16(data: bytes) -> int:
        return int(mavlink.x25crc(bytearray(data)).crc)

    _mcrf4xx = crc16

__all__ = [
    "mavlink",
    "crc16",
    "Frame",
    "split_frames",
    "BatchEncoder",
    "Signer",
    "verify_signature",
    "SIGNED",
]

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
SIGNED = 0x01  # MAVLINK_IFLAG_SIGNED
_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic len incompat compat seq sys comp msgid_lo16 msgid_hi8
_SIGN_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z, the MAVLink signing epoch


class Frame(NamedTuple):
    """One complete, CRC-checked MAVLink frame cut from a datagram or a TCP stream (immutable; a tuple
    because it is made once per received frame and a tuple is the cheapest object to build)."""

    msgid: int
    sysid: int
    compid: int
    seq: int
    payload: bytes
    signed: bool
    raw: bytes
    v1: bool = False


def _crc_extra(msgid: int) -> int | None:
    entry = mavlink.mavlink_map.get(msgid)
    return None if entry is None else int(entry.crc_extra)


_EXTRA_BYTE = {msgid: bytes((int(entry.crc_extra),)) for msgid, entry in mavlink.mavlink_map.items()}


def split_frames(buf: bytes | bytearray) -> tuple[list[Frame], int, int]:
    """Cut every valid frame out of ``buf``.

    Returns ``(frames, consumed, bad)``: ``consumed`` bytes may be dropped from a stream buffer
    (an incomplete frame at the end is left), ``bad`` counts bytes or frames skipped as garbage
    (wrong CRC, unknown message id, truncated junk). Never raises on any input.
    """
    n = len(buf)
    # the usual datagram: exactly one valid MAVLink 2 frame (anything else takes the general path)
    if n >= 12 and buf[0] == MAGIC_V2 and not buf[2] & ~SIGNED:
        plen = buf[1]
        if n == 12 + plen + (13 if buf[2] & SIGNED else 0):
            msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
            extra_byte = _EXTRA_BYTE.get(msgid)
            crc = buf[10 + plen] | (buf[11 + plen] << 8)
            if extra_byte is not None and _mcrf4xx(buf[1:10 + plen] + extra_byte) == crc:
                raw = bytes(buf)
                return [Frame(msgid, buf[5], buf[6], buf[4], raw[10:10 + plen], bool(buf[2] & SIGNED), raw)], n, 0
    frames: list[Frame] = []
    i = 0
    bad = 0
    while i < n:
        magic = buf[i]
        if magic == MAGIC_V2:
            if n - i < 12:
                break
            plen = buf[i + 1]
            incompat = buf[i + 2]
            if incompat & ~SIGNED:
                bad += 1
                i += 1
                continue
            total = 12 + plen + (13 if incompat & SIGNED else 0)
            if n - i < total:
                break
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            extra = _crc_extra(msgid)
            end_crc = i + 10 + plen
            if extra is None or crc16(bytes(buf[i + 1:end_crc]) + bytes((extra,))) != (
                buf[end_crc] | (buf[end_crc + 1] << 8)
            ):
                bad += 1
                i += 1
                continue
            raw = bytes(buf[i:i + total])
            frames.append(
                Frame(msgid, buf[i + 5], buf[i + 6], buf[i + 4], raw[10:10 + plen], bool(incompat & SIGNED), raw)
            )
            i += total
        elif magic == MAGIC_V1:
            if n - i < 8:
                break
            plen = buf[i + 1]
            total = 8 + plen
            if n - i < total:
                break
            msgid = buf[i + 5]
            extra = _crc_extra(msgid)
            end_crc = i + 6 + plen
            if extra is None or crc16(bytes(buf[i + 1:end_crc]) + bytes((extra,))) != (
                buf[end_crc] | (buf[end_crc + 1] << 8)
            ):
                bad += 1
                i += 1
                continue
            raw = bytes(buf[i:i + total])
            frames.append(Frame(msgid, buf[i + 3], buf[i + 4], buf[i + 2], raw[6:6 + plen], False, raw, True))
            i += total
        else:
            bad += 1
            i += 1
    return frames, i, bad


def verify_signature(frame: Frame, key: bytes, stream_timestamps: dict[tuple[int, int, int], int]) -> bool:
    """Check a signed frame's signature and its replay timestamp (as pymavlink's check_signature)."""
    if not frame.signed or frame.v1:
        return False
    raw = frame.raw
    link_id = raw[-13]
    timestamp = int.from_bytes(raw[-12:-6], "little")
    if hashlib.sha256(key + raw[:-6]).digest()[:6] != raw[-6:]:
        return False
    stream = (link_id, frame.sysid, frame.compid)
    last = stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False  # replayed or reordered-old frame
    stream_timestamps[stream] = timestamp
    return True


class Signer:
    """Outgoing MAVLink 2 signing state for one vehicle (link id, monotonic 10 us timestamp)."""

    __slots__ = ("key", "link_id", "timestamp")

    def __init__(self, key: bytes, link_id: int = 0, wall_time_s: float = 0.0) -> None:
        self.key = key
        self.link_id = link_id
        self.timestamp = max(1, int((wall_time_s - _SIGN_EPOCH_S) * 1e5))

    def sign(self, frame: bytearray) -> None:
        frame += struct.pack("<BQ", self.link_id, self.timestamp)[:7]
        frame += hashlib.sha256(self.key + frame).digest()[:6]
        self.timestamp += 1


_FMT_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")
_NP_CODE = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4", "Q": "<u8", "q": "<i8",
            "f": "<f4", "d": "<f8", "c": "S1"}


def payload_dtype(msg_cls: Any) -> np.dtype:
    """The wire-order numpy dtype of a pymavlink message class (from its struct format)."""
    fmt = msg_cls.native_format.decode() if isinstance(msg_cls.native_format, bytearray) else msg_cls.native_format
    tokens = _FMT_TOKEN.findall(fmt.lstrip("<"))
    fields: list[tuple[Any, ...]] = []
    for name, (_count, code), alen in zip(msg_cls.ordered_fieldnames, tokens, msg_cls.array_lengths, strict=True):
        if code in "sc" and alen:
            fields.append((name, f"S{alen}"))
        elif alen:
            fields.append((name, _NP_CODE[code], (int(alen),)))
        else:
            fields.append((name, _NP_CODE[code]))
    return np.dtype(fields)


def batch_crc(body: np.ndarray, crc_extra: int) -> np.ndarray:
    """X.25 CRC of each row of ``body`` (M, L) uint8 (bytes after the magic) with CRC_EXTRA appended
    (the link's per-position tables: one numpy pass, the same rule on both sides of the wire)."""
    return x25_crc_affine(body, crc_extra)


# Up to this many rows a per-frame loop (struct + the C CRC) beats the numpy batch, whose fixed cost is
# ~35 us a call (measured: 1.8 vs 40 us for 1 row, 51 vs 61 us for 64; the crossover is ~80 rows).
SMALL_BATCH_MAX_ROWS = 64


class BatchEncoder:
    """Encode one MAVLink message type for many senders at once.

    ``encode(payloads, sysids, compid, seqs)`` returns one ``bytes`` frame per row; ``seqs`` (uint8
    array, one per row) is read as the frames' sequence numbers. Signing (a list of `Signer` or None
    per row) is applied per frame with hashlib. Small batches are framed row by row (the same bytes).
    """

    def __init__(self, msg_cls: Any) -> None:
        self.msg_cls = msg_cls
        self.msgid = int(msg_cls.id)
        self.crc_extra = int(msg_cls.crc_extra)
        self.dtype = payload_dtype(msg_cls)
        self.size = self.dtype.itemsize
        self._extra = bytes((self.crc_extra,))

    def empty(self, m: int) -> np.ndarray:
        return np.zeros(m, dtype=self.dtype)

    def encode(self, payloads: np.ndarray, sysids: np.ndarray, compid: int, seqs: np.ndarray,
               signers: list[Signer | None] | None = None) -> list[bytes]:
        m = len(payloads)
        if m == 0:
            return []
        if m <= SMALL_BATCH_MAX_ROWS:
            return self._encode_small(payloads, sysids, compid, seqs, signers)
        raw, lengths = self._raw_lengths(payloads)
        out: list[bytes | None] = [None] * m
        for plen in np.unique(lengths):
            rows = np.nonzero(lengths == plen)[0]
            flags = [SIGNED if signers[r] is not None else 0 for r in rows] if signers is not None else 0
            frame = self._frames(raw[rows], int(plen), sysids[rows], compid, seqs[rows], flags)
            blob = frame.tobytes()
            width = frame.shape[1]
            for n_row, r in enumerate(rows):
                b = blob[n_row * width:(n_row + 1) * width]
                signer = signers[r] if signers is not None else None
                if signer is not None:
                    ba = bytearray(b)
                    signer.sign(ba)
                    b = bytes(ba)
                out[r] = b
        return out  # type: ignore[return-value]

    def encode_joined(self, payloads: np.ndarray, sysids: np.ndarray, compid: int,
                      seqs: np.ndarray) -> tuple[bytes, int] | None:
        """(``b"".join(encode(...))``, the frames' common length) for an unsigned batch of more than
        SMALL_BATCH_MAX_ROWS rows whose payloads all truncate to one length (a stream of the whole
        fleet, e.g. LOCAL_POSITION_NED with NaN velocities): the frames as one buffer, without the
        per-row bytes objects a router would join again. None otherwise (use `encode`)."""
        m = len(payloads)
        if m <= SMALL_BATCH_MAX_ROWS:
            return None
        raw, lengths = self._raw_lengths(payloads)
        plen = int(lengths[0])
        if np.count_nonzero(lengths != plen):
            return None
        frame = self._frames(raw, plen, sysids, compid, seqs, 0)
        return frame.tobytes(), frame.shape[1]

    def _raw_lengths(self, payloads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the payloads as (M, size) uint8, each one's MAVLink 2 length: trailing zeros stripped, at least 1)."""
        m = len(payloads)
        raw = payloads.view(np.uint8).reshape(m, self.size)
        nz = raw != 0
        last = self.size - np.argmax(nz[:, ::-1], axis=1)
        return raw, np.where(nz.any(axis=1), last, 1)

    def _frames(self, raw: np.ndarray, plen: int, sysids: np.ndarray, compid: int, seqs: np.ndarray,
                flags: Any) -> np.ndarray:
        """(k, 12 + plen) uint8: the unsigned-length frames of k payloads (their signature, if any, comes after)."""
        frame = np.empty((len(raw), 10 + plen + 2), dtype=np.uint8)
        frame[:, 0] = MAGIC_V2
        frame[:, 1] = plen
        frame[:, 2] = flags
        frame[:, 3] = 0
        frame[:, 4] = seqs
        frame[:, 5] = sysids
        frame[:, 6] = compid
        frame[:, 7] = self.msgid & 0xFF
        frame[:, 8] = (self.msgid >> 8) & 0xFF
        frame[:, 9] = (self.msgid >> 16) & 0xFF
        frame[:, 10:10 + plen] = raw[:, :plen]
        crc = batch_crc(frame[:, 1:10 + plen], self.crc_extra)
        frame[:, 10 + plen] = crc & 0xFF
        frame[:, 11 + plen] = crc >> 8
        return frame

    def _encode_small(self, payloads: np.ndarray, sysids: np.ndarray, compid: int, seqs: np.ndarray,
                      signers: list[Signer | None] | None) -> list[bytes]:
        size = self.size
        blob = np.ascontiguousarray(payloads).tobytes()
        lo16, hi8 = self.msgid & 0xFFFF, self.msgid >> 16
        extra = self._extra
        pack = _HEADER_V2.pack
        out = []
        for r, (sysid, seq) in enumerate(zip(sysids.tolist(), seqs.tolist())):
            payload = blob[r * size:(r + 1) * size].rstrip(b"\0") or b"\0"  # MAVLink 2 truncation
            signer = signers[r] if signers is not None else None
            head = pack(MAGIC_V2, len(payload), SIGNED if signer is not None else 0, 0, seq, sysid, compid, lo16,
                        hi8) + payload
            frame = head + _mcrf4xx(head[1:] + extra).to_bytes(2, "little")
            if signer is not None:
                ba = bytearray(frame)
                signer.sign(ba)
                frame = bytes(ba)
            out.append(frame)
        return out


class MessagePacker:
    """pymavlink packing for the rare messages, with the mock's own per-vehicle seq and signing."""

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)

    def pack(self, msg: Any, sysid: int, compid: int, seq: int, signer: Signer | None) -> bytes:
        mav = self._mav
        mav.srcSystem = sysid
        mav.srcComponent = compid
        mav.seq = seq
        if signer is not None:
            mav.signing.secret_key = signer.key
            mav.signing.link_id = signer.link_id
            mav.signing.timestamp = signer.timestamp
            mav.signing.sign_outgoing = True
            out = msg.pack(mav)
            signer.timestamp = mav.signing.timestamp
            return out
        mav.signing.sign_outgoing = False
        return msg.pack(mav)

    def decode(self, frame: Frame) -> Any:
        """A pymavlink message object for a CRC-checked frame (signature already judged by the caller)."""
        self._mav.signing.secret_key = None
        return self._mav.decode(bytearray(frame.raw))
