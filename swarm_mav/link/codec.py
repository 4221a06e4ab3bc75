"""A numpy-batched MAVLink 2 codec for the two hot messages, with signing.

- ``encode_setpoints``: SET_POSITION_TARGET_LOCAL_NED (#84, CRC_EXTRA 143, 53-byte payload) for N
  vehicles in one call: numpy packs the payloads, truncates trailing zero bytes per row (MAVLink 2,
  at least one byte kept, as pymavlink's ``_pack``), builds headers, and computes the X.25 CRC.
- ``decode_local_position_ned``: LOCAL_POSITION_NED (#32, CRC_EXTRA 185, 28 bytes) frames into
  arrays, zero-extending truncated payloads, checking CRC and signatures; bad frames are counted,
  never raised.

CRC (``framing.x25_crc`` / ``x25_crc_rows``): ``crc="auto"`` takes the vectorised one from
``VECTOR_CRC_MIN_ROWS`` frames (the crossover measured by benchmarks/bench_link.py). Signing is
``signing``; its names, and the framing ones, are re-exported here for the callers of the codec.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from functools import cache

import numpy as np

from swarm_mav.errors import LinkError
from swarm_mav.link.events import PositionBatch, SetpointBatch
from swarm_mav.link.framing import (
    _T8,
    HEADER_LEN_V2,
    IFLAG_SIGNED,
    SIGNATURE_LEN,
    STX_V1,
    STX_V2,
    StreamSplitter,
    _mcrf4xx,
    frame_msgid,
    frame_sysid,
    split_datagram,
    x25_crc,
    x25_crc_affine,
    x25_crc_rows,
)
from swarm_mav.link.masks import field_used
from swarm_mav.link.signing import (
    SignatureChecker,
    Signer,
    key_from_text,
    load_signing_key,
    signing_timestamp_now,
    verify_signature,
)

__all__ = [
    "STX_V1", "STX_V2", "IFLAG_SIGNED", "SIGNATURE_LEN", "HEADER_LEN_V2", "MSG_ID_SET_POSITION_TARGET_LOCAL_NED",
    "MSG_ID_LOCAL_POSITION_NED", "CRC_EXTRA_SET_POSITION_TARGET_LOCAL_NED", "CRC_EXTRA_LOCAL_POSITION_NED",
    "x25_crc", "x25_crc_rows", "Signer", "signing_timestamp_now", "load_signing_key", "key_from_text",
    "verify_signature", "check_setpoints", "encode_setpoints", "encode_setpoint_frames", "encode_setpoint_buffer",
    "EncodedFrames", "FrameBuffer", "decode_local_position_ned", "decode_lpn_datagrams", "decode_poll",
    "split_datagram", "StreamSplitter", "frame_msgid", "frame_sysid", "VECTOR_CRC_MIN_ROWS", "VECTOR_DECODE_MIN_ROWS",
]

MSG_ID_SET_POSITION_TARGET_LOCAL_NED = 84
CRC_EXTRA_SET_POSITION_TARGET_LOCAL_NED = 143
MSG_ID_LOCAL_POSITION_NED = 32
CRC_EXTRA_LOCAL_POSITION_NED = 185
VECTOR_CRC_MIN_ROWS = 256  # measured crossover (bench_link.py): scalar wins below
VECTOR_DECODE_MIN_ROWS = 320  # decode: the one-pass scan wins below (bench_link.py)
SMALL_BATCH_ROWS = 40  # below this, per-row struct packing beats numpy's fixed overhead (bench_link.py)


# --------------------------------------------------------- setpoints ------------------------
_SP_LEN = 53
_ROW_DTYPE = np.dtype([("head", "u1", (10,)), ("time_boot_ms", "<u4"), ("f", "<f4", (11,)), ("type_mask", "<u2"),
                       ("target_system", "u1"), ("target_component", "u1"), ("coordinate_frame", "u1"), ("crc", "<u2")])
_ROW_W = _ROW_DTYPE.itemsize  # a frame's row in the encoder: header, payload, CRC (65 bytes)
_SEQ = (np.arange(512) & 0xFF).astype(np.uint8)  # seq0 .. seq0 + n - 1 (mod 256) as one slice, n <= 256
_FIELD_NAMES = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")
_F32_MAX = float(np.finfo(np.float32).max)


def _floats(b: SetpointBatch) -> np.ndarray:
    n = len(b)
    f = np.empty((n, 11), dtype=np.float64)
    f[:, 0:3] = b.position
    f[:, 3:6] = b.velocity
    f[:, 6:9] = b.acceleration
    f[:, 9] = b.yaw
    f[:, 10] = b.yaw_rate
    return f


def _out_of_range(a: np.ndarray, lo: int, hi: int) -> bool:
    if a.ndim == 1 and a.strides == (0,):  # a broadcast scalar: one value to check
        v = int(a[0])
        return not lo <= v <= hi
    if a.shape[0] < 64:  # Python's min/max beat two numpy reductions on a few values
        vals = a.tolist()
        return min(vals) < lo or max(vals) > hi
    return bool(a.min() < lo or a.max() > hi)


def check_setpoints(batch: SetpointBatch) -> np.ndarray:
    """Refuse (LinkError) any used field that is NaN/Inf or overflows float32, or a bad id/mask.

    Returns the (N, 11) float64 field matrix (x y z vx vy vz afx afy afz yaw yaw_rate), with
    ignored non-finite fields replaced by 0."""
    n = len(batch)
    for name, arr, lo, hi in (("sysid", batch.sysid, 1, 255), ("type_mask", batch.type_mask, 0, 0xFFFF),
                              ("coordinate_frame", batch.coordinate_frame, 0, 255),
                              ("time_boot_ms", batch.time_boot_ms, 0, 0xFFFFFFFF)):
        a = np.asarray(arr)
        if a.shape != (n,) or (n and _out_of_range(a, lo, hi)):
            raise LinkError(f"setpoint {name} must be shape ({n},) within {lo}..{hi}")
    f = _floats(batch)
    # |NaN| <= max and |Inf| <= max are both False: one comparison finds every unsendable value.
    unsendable = ~(np.abs(f) <= _F32_MAX)
    if not np.count_nonzero(unsendable):
        return f
    bad = field_used(batch.type_mask) & unsendable
    if not bad.any():
        f[unsendable] = 0.0  # ignored by the mask: send zeros rather than NaN/Inf on the wire
        return f
    rows, cols = np.nonzero(bad)
    shown = ", ".join(f"sysid {int(batch.sysid[r])} {_FIELD_NAMES[c]}={float(f[r, c])!r}"
                      for r, c in list(zip(rows, cols))[:4])
    raise LinkError(f"refusing to send non-finite setpoint field(s) that type_mask uses: {shown}"
                    + (f" (+{len(rows) - 4} more)" if len(rows) > 4 else ""))


@dataclass(frozen=True)
class EncodedFrames:
    """N frames in one buffer: frame i is ``data[offsets[i]:offsets[i + 1]]``."""
    data: bytes
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def frame(self, i: int) -> bytes:
        return self.data[self.offsets[i]:self.offsets[i + 1]]

    def frames(self) -> list[bytes]:
        d, o = self.data, self.offsets.tolist()
        return [d[o[i]:o[i + 1]] for i in range(len(o) - 1)]


def encode_setpoints(batch: SetpointBatch, *, seq0: int, src_system: int, src_component: int,
                     signer: Signer | None = None, target_component: int = 1,
                     crc: str = "auto", checked: np.ndarray | None = None) -> EncodedFrames:
    """Encode SET_POSITION_TARGET_LOCAL_NED frames; sequence numbers seq0, seq0+1, ... (mod 256).

    Refuses non-finite used fields (see ``check_setpoints``). Byte-identical to pymavlink's
    encoder given the same seq / src / signing state.
    """
    frames = encode_setpoint_frames(batch, seq0=seq0, src_system=src_system, src_component=src_component,
                                    signer=signer, target_component=target_component, crc=crc, checked=checked)
    offsets = np.zeros(len(frames) + 1, dtype=np.int64)
    if frames:
        np.cumsum(np.fromiter(map(len, frames), dtype=np.int64, count=len(frames)), out=offsets[1:])
    return EncodedFrames(b"".join(frames), offsets)


def encode_setpoint_frames(batch: SetpointBatch, *, seq0: int, src_system: int, src_component: int,
                           signer: Signer | None = None, target_component: int = 1,
                           crc: str = "auto", checked: np.ndarray | None = None) -> list[bytes]:
    """``encode_setpoints`` as a list of frames (one bytes per vehicle, in batch order): what a
    sender hands to ``sendto`` without joining and slicing again."""
    out = _encode(batch, seq0, src_system, src_component, signer, target_component, crc, checked)
    if isinstance(out, list):
        return out
    rows, flen = out
    flat, w = rows.tobytes(), rows.shape[1]
    return [flat[i * w:i * w + L] for i, L in enumerate(flen.tolist())]


@dataclass(frozen=True)
class FrameBuffer:
    """N frames in one contiguous uint8 buffer: frame i is buf[start[i]:start[i] + lens[i]]
    (rows of a padded matrix, or packed back to back). What a batched sender points iovecs at."""
    buf: np.ndarray
    start: np.ndarray
    lens: np.ndarray

    def __len__(self) -> int:
        return int(self.lens.shape[0])

    def frames(self) -> list[bytes]:
        raw = self.buf.tobytes()
        return [raw[s:s + L] for s, L in zip(self.start.tolist(), self.lens.tolist())]


def encode_setpoint_buffer(batch: SetpointBatch, *, seq0: int, src_system: int, src_component: int,
                           signer: Signer | None = None, target_component: int = 1,
                           crc: str = "auto", checked: np.ndarray | None = None) -> FrameBuffer:
    """``encode_setpoints`` into a ``FrameBuffer``, without a bytes object per frame."""
    out = _encode(batch, seq0, src_system, src_component, signer, target_component, crc, checked)
    if isinstance(out, list):
        lens = np.fromiter(map(len, out), dtype=np.int64, count=len(out))
        start = np.zeros(len(out), dtype=np.int64)
        if len(out) > 1:
            np.cumsum(lens[:-1], out=start[1:])
        return FrameBuffer(np.frombuffer(b"".join(out), dtype=np.uint8), start, lens)
    rows, flen = out
    return FrameBuffer(rows.reshape(-1), np.arange(rows.shape[0], dtype=np.int64) * rows.shape[1], flen)


def _encode(batch: SetpointBatch, seq0: int, src_system: int, src_component: int, signer: Signer | None,
            target_component: int, crc: str, checked: np.ndarray | None) -> list[bytes] | tuple[np.ndarray, np.ndarray]:
    """Frames as a list of bytes, or, unsigned from the numpy encoder, as (rows, lengths): frame i
    is rows[i, :lengths[i]]."""
    f = check_setpoints(batch) if checked is None else checked
    n = len(batch)
    if n == 0:
        return []
    if crc == "rows" or (crc == "auto" and n < SMALL_BATCH_ROWS and _mcrf4xx is not None):
        return _encode_rows(batch, f, seq0, src_system, src_component, signer, target_component)
    signed = signer is not None
    # Row layout: header(10) | payload(53) | crc_extra(1) -- crc input is row[1 : 10 + plen] + extra.
    # The fields go straight into their place in the rows (a structured view of them).
    rows = np.zeros((n, _ROW_W), dtype=np.uint8)
    r = rows.view(_ROW_DTYPE)[:, 0]
    r["head"] = _header(signed, src_system, src_component)
    r["time_boot_ms"] = batch.time_boot_ms
    r["f"] = f  # float64 -> float32 rounding, as struct.pack("<f") does
    r["type_mask"] = batch.type_mask
    r["target_system"] = batch.sysid
    r["target_component"] = target_component
    r["coordinate_frame"] = batch.coordinate_frame
    rows[:, 4] = _SEQ[seq0 & 0xFF:(seq0 & 0xFF) + n] if n <= 256 else (seq0 + np.arange(n)) & 0xFF
    # MAVLink 2 truncation: drop trailing zero bytes, keep at least one. (A coordinate_frame, the last
    # byte, set in every row: nothing to drop, and every frame the same length, the usual tick.)
    whole = bool(rows[:, HEADER_LEN_V2 + _SP_LEN - 1].all())
    plen = np.full(n, _SP_LEN, dtype=np.int64)
    if not whole:
        nz = rows[:, HEADER_LEN_V2:HEADER_LEN_V2 + _SP_LEN] != 0
        plen = np.where(nz.any(axis=1), _SP_LEN - np.argmax(nz[:, ::-1], axis=1), 1).astype(np.int64)
        rows[:, 1] = plen
    _put_crcs(rows, plen, whole, crc)
    if not signed:
        return rows, plen + (HEADER_LEN_V2 + 2)
    assert signer is not None  # signed is True only with a signer
    flat, w, ts0 = rows.tobytes(), rows.shape[1], signer.take(n)
    key, lid = signer.key, bytes((signer.link_id,))
    sha = hashlib.sha256
    parts = []
    for i, L in enumerate(plen.tolist()):
        body = flat[i * w:i * w + HEADER_LEN_V2 + 2 + L] + lid + (ts0 + i).to_bytes(6, "little")
        parts.append(body + sha(key + body).digest()[:6])
    return parts


@cache
def _header(signed: bool, src_system: int, src_component: int) -> np.ndarray:
    """A SET_POSITION_TARGET_LOCAL_NED header of a whole payload (seq 0); shared: never written to."""
    return np.array([STX_V2, _SP_LEN, IFLAG_SIGNED if signed else 0, 0, 0, src_system, src_component,
                     MSG_ID_SET_POSITION_TARGET_LOCAL_NED, 0, 0], dtype=np.uint8)


def _put_crcs(rows: np.ndarray, plen: np.ndarray, whole: bool, crc: str) -> None:
    """Write each row's CRC_EXTRA and then its X.25 CRC right after its payload (`_encode`'s rows)."""
    n = rows.shape[0]
    ar = slice(None) if whole else np.arange(n)  # (with one length, columns are plain slices)
    at = HEADER_LEN_V2 + (_SP_LEN if whole else plen)
    # CRC_EXTRA sits right after each row's payload, so one CRC call covers header + payload + extra.
    rows[ar, at] = CRC_EXTRA_SET_POSITION_TARGET_LOCAL_NED
    w = rows.shape[1]
    use_vec = crc == "vector" or (crc == "auto" and (n >= VECTOR_CRC_MIN_ROWS or _mcrf4xx is None))
    if whole and crc == "auto":  # one length: per-position CRC tables, one gather (framing.x25_crc_affine)
        crcs = x25_crc_affine(rows[:, 1:HEADER_LEN_V2 + _SP_LEN + 1])
    elif use_vec:
        crcs = np.empty(n, dtype=np.uint16)
        for L in np.unique(plen):
            sel = np.nonzero(plen == L)[0]
            crcs[sel] = x25_crc_rows(rows[sel, 1:HEADER_LEN_V2 + L + 1])
    else:
        flat = rows.tobytes()
        one = _mcrf4xx if _mcrf4xx is not None else x25_crc
        crcs = np.array([one(flat[i * w + 1:i * w + HEADER_LEN_V2 + 1 + L]) for i, L in enumerate(plen.tolist())],
                        dtype=np.uint16)
    rows[ar, at] = crcs & 0xFF
    rows[ar, at + 1] = crcs >> 8


_SP_STRUCT = struct.Struct("<I11fHBBB")
_HDR = struct.Struct("<BBBBBBBHB")
_SP_EXTRA = bytes((CRC_EXTRA_SET_POSITION_TARGET_LOCAL_NED,))


def _encode_rows(batch: SetpointBatch, f: np.ndarray, seq0: int, src_system: int, src_component: int,
                 signer: Signer | None, target_component: int) -> list[bytes]:
    """The same frames, one struct.pack per row: cheaper than numpy for a handful of vehicles."""
    n = len(batch)
    crc16 = _mcrf4xx
    assert crc16 is not None  # chosen only with fastcrc installed
    flag = IFLAG_SIGNED if signer is not None else 0
    ts0 = signer.take(n) if signer is not None else 0
    rows = f.astype(np.float32).tolist()  # float32 rounding first, as numpy's path does
    tb, tm, sid, fr = (batch.time_boot_ms.tolist(), batch.type_mask.tolist(), batch.sysid.tolist(),
                       batch.coordinate_frame.tolist())
    parts: list[bytes] = []
    for i in range(n):
        pay = _SP_STRUCT.pack(tb[i], *rows[i], tm[i], sid[i], target_component, fr[i])
        if fr[i]:  # coordinate_frame, the payload's last byte, is set: nothing to truncate (the usual row)
            L = _SP_LEN
        else:
            L = len(pay.rstrip(b"\x00")) or 1
            pay = pay[:L]
        body = _HDR.pack(STX_V2, L, flag, 0, (seq0 + i) & 0xFF, src_system, src_component,
                         MSG_ID_SET_POSITION_TARGET_LOCAL_NED, 0) + pay
        body += crc16(body[1:] + _SP_EXTRA).to_bytes(2, "little")
        if signer is not None:
            body = signer.sign(body, ts0 + i)
        parts.append(body)
    return parts


# -------------------------------------------------------- LOCAL_POSITION_NED --------------------
_LP_LEN = 28
_LPN_FRAME_LEN = 12 + _LP_LEN  # bytes of an unsigned LOCAL_POSITION_NED frame with its whole payload
_LP_HEAD = struct.Struct("<Ifff")  # time_boot_ms, x, y, z: the fields a PositionBatch carries
_LP_HEAD_DTYPE = np.dtype([("time_boot_ms", "<u4"), ("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
_LP_EXTRA = bytes((CRC_EXTRA_LOCAL_POSITION_NED,))
_ZEROS = bytes(64)


@dataclass
class DecodeStats:
    crc_errors: int = 0
    length_errors: int = 0
    signature_failures: int = 0
    unsigned: int = 0


def decode_local_position_ned(frames: list[bytes], t_recv_s: list[float] | np.ndarray | None = None, *,
                              checker: SignatureChecker | None = None, accept_unsigned: bool = True,
                              stats: DecodeStats | None = None, crc: str = "auto") -> PositionBatch:
    """Decode MAVLink 2 LOCAL_POSITION_NED frames (msgid already known to be 32) into a batch.

    Frames with a bad length, CRC or signature are dropped and counted in ``stats``; the rest keep
    their arrival order. Velocity fields are decoded by nobody: the batch carries positions only.

    Below ``VECTOR_DECODE_MIN_ROWS`` frames (crc "auto", fastcrc installed) or with crc "scalar":
    one pass in Python with one CRC call per frame, then a few numpy calls for the batch. From
    there, crc "vector", or without fastcrc: numpy over all frames with the table CRC (the
    crossover measured by benchmarks/bench_link.py)."""
    st = stats if stats is not None else DecodeStats()
    m0 = len(frames)
    if m0 == 0:
        return PositionBatch.empty()
    if crc == "scalar" or (crc == "auto" and _mcrf4xx is not None and m0 < VECTOR_DECODE_MIN_ROWS):
        return _lpn_scan(frames, t_recv_s, checker, accept_unsigned, st, False)[0]
    buf, lens, start = _join_frames(frames)
    return _decode_lpn_joined(frames, buf, lens, start, t_recv_s, checker=checker, accept_unsigned=accept_unsigned,
                              stats=st)


def _join_frames(frames: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(buf, lens, start): every frame in one uint8 buffer, frame i at buf[start[i]:start[i] + lens[i]].

    The buffer is padded with zeros so that reading a LOCAL_POSITION_NED header, CRC and first 16
    payload bytes at any start stays inside it."""
    m = len(frames)
    lens = np.fromiter(map(len, frames), dtype=np.int64, count=m)
    buf = np.frombuffer(b"".join(frames) + _ZEROS[:HEADER_LEN_V2 + _LP_LEN + 2], dtype=np.uint8)
    start = np.zeros(m, dtype=np.int64)
    if m:
        np.cumsum(lens[:-1], out=start[1:])
    return buf, lens, start


def _decode_lpn_joined(frames: list[bytes], buf: np.ndarray, lens: np.ndarray, start: np.ndarray,
                       t_recv_s: list[float] | np.ndarray | None = None, *, checker: SignatureChecker | None = None,
                       accept_unsigned: bool = True, stats: DecodeStats | None = None) -> PositionBatch:
    """The vectorised-CRC decode, on frames joined by ``_join_frames`` (frames[i] is
    buf[start[i]:start[i] + lens[i]])."""
    st = stats if stats is not None else DecodeStats()
    m0 = len(frames)
    if m0 == 0:
        return PositionBatch.empty()
    plen = buf[start + 1].astype(np.int64)
    signed = (buf[start + 2] & IFLAG_SIGNED) != 0
    good = ((lens >= 12) & (buf[start] == STX_V2) & (lens == 12 + plen + SIGNATURE_LEN * signed)
            & (plen >= 1) & (plen <= _LP_LEN))
    keep = np.nonzero(good)[0]
    st.length_errors += m0 - len(keep)
    m = len(keep)
    if m == 0:
        return PositionBatch.empty()
    s0, pl = start[keep], plen[keep]
    wire = buf[s0 + HEADER_LEN_V2 + pl].astype(np.uint16) | (buf[s0 + HEADER_LEN_V2 + 1 + pl].astype(np.uint16) << 8)
    calc = np.empty(m, dtype=np.uint16)
    for L in np.unique(pl).tolist():
        sel = np.nonzero(pl == L)[0]
        c = x25_crc_rows(buf[s0[sel, None] + np.arange(1, HEADER_LEN_V2 + L)])
        calc[sel] = (c >> 8) ^ _T8[(c ^ CRC_EXTRA_LOCAL_POSITION_NED) & 0xFF]  # the CRC_EXTRA byte
    ok = calc == wire
    st.crc_errors += int(m - np.count_nonzero(ok))
    if checker is not None:  # signatures: per frame (SHA-256), in arrival order (replay window)
        for k, i in enumerate(keep.tolist()):
            if not ok[k]:
                continue
            fr = frames[i]
            if fr[2] & IFLAG_SIGNED:
                if not checker.check(fr):
                    st.signature_failures += 1
                    ok[k] = False
            else:
                st.unsigned += 1
                if not accept_unsigned:
                    ok[k] = False
    s0, pl, idx = s0[ok], pl[ok], keep[ok]
    # Only time_boot_ms, x, y, z (the first 16 payload bytes) are used; bytes past a truncated
    # payload belong to the CRC or the next frame and are zeroed (MAVLink 2 zero-extension).
    pay = buf[s0[:, None] + np.arange(HEADER_LEN_V2, HEADER_LEN_V2 + 16)]
    pay[np.arange(16) >= pl[:, None]] = 0
    rec = pay.view(_LP_HEAD_DTYPE)[:, 0]
    xyz = np.empty((len(idx), 3))
    xyz[:, 0], xyz[:, 1], xyz[:, 2] = rec["x"], rec["y"], rec["z"]
    tr = np.zeros(len(idx)) if t_recv_s is None else np.asarray(t_recv_s, dtype=np.float64)[idx]
    return PositionBatch(_ro(buf[s0 + 5].astype(np.int64)), _ro(rec["time_boot_ms"].astype(np.int64)), _ro(xyz),
                         _ro(tr))


Split = tuple[list[bytes], int]  # a datagram cut into frames, and its bytes outside any frame


def decode_lpn_datagrams(datagrams: list[bytes], t_recv_s: list[float] | None = None, *,
                         checker: SignatureChecker | None = None, accept_unsigned: bool = True,
                         stats: DecodeStats | None = None) -> tuple[PositionBatch, list[int]]:
    """Decode every datagram that is exactly one MAVLink 2 LOCAL_POSITION_NED frame (by marker,
    message id and length) and return (positions, indices of all other datagrams).

    Below ``VECTOR_DECODE_MIN_ROWS`` one pass in Python with one CRC call per frame, from there numpy
    over all of them with the table CRC."""
    st = stats if stats is not None else DecodeStats()
    if len(datagrams) < VECTOR_DECODE_MIN_ROWS and _mcrf4xx is not None:
        return _lpn_scan(datagrams, t_recv_s, checker, accept_unsigned, st, True)
    joined = _join_frames(datagrams)
    hot, _single = _classify(*joined)
    return _decode_hot(datagrams, joined, hot, t_recv_s, checker, accept_unsigned, st)


def decode_poll(datagrams: list[bytes], t_recv_s: list[float] | None = None, *,
                checker: SignatureChecker | None = None, accept_unsigned: bool = True,
                stats: DecodeStats | None = None) -> tuple[PositionBatch, list[int], dict[int, Split]]:
    """A poll's LOCAL_POSITION_NED, every frame decoded once and in arrival order (the signing
    window needs the order): whole datagrams in one batch, and the ones inside multi-frame
    datagrams, which are split here, once. Returns (positions, indices of the datagrams that are
    not one LOCAL_POSITION_NED frame, {index: (its frames, garbage bytes)} for those split)."""
    st = stats if stats is not None else DecodeStats()
    expanded: dict[int, Split] = {}
    if len(datagrams) >= VECTOR_DECODE_MIN_ROWS or _mcrf4xx is None:
        joined = _join_frames(datagrams)
        hot, single = _classify(*joined)
        if (hot | single).all():  # the usual poll: nothing to split, numpy over all of it
            pb, other = _decode_hot(datagrams, joined, hot, t_recv_s, checker, accept_unsigned, st)
            return pb, other, expanded
    if checker is None and (len(datagrams) >= VECTOR_DECODE_MIN_ROWS
                            or sum(map(len, datagrams)) >= VECTOR_DECODE_MIN_ROWS * _LPN_FRAME_LEN):
        pb, other = _decode_split(datagrams, t_recv_s, st, expanded)
        return pb, other, expanded
    pb, other = _lpn_scan(datagrams, t_recv_s, checker, accept_unsigned, st, True, expanded)
    return pb, other, expanded


def _decode_split(datagrams: list[bytes], t_recv_s: list[float] | None, st: DecodeStats,
                  expanded: dict[int, Split]) -> tuple[PositionBatch, list[int]]:
    """``_lpn_scan(..., split=True, expanded)`` without signing, for a poll of datagrams that carry
    several frames each (a router's, a network's mock): the datagrams are cut into frames here, and
    every LOCAL_POSITION_NED among them, whole datagrams and frames inside others alike, is decoded
    in one numpy pass, in arrival order."""
    hot: list[bytes] = []
    owner: list[int] = []
    other: list[int] = []
    lpn = MSG_ID_LOCAL_POSITION_NED
    for i, fr in enumerate(datagrams):
        n = len(fr)
        if (n >= 12 and fr[7] == lpn and fr[0] == STX_V2 and fr[8] == 0 and fr[9] == 0
                and n == 12 + fr[1] + (SIGNATURE_LEN if fr[2] & IFLAG_SIGNED else 0)):
            hot.append(fr)
            owner.append(i)
            continue
        other.append(i)
        if n and not _one_frame(fr, n):
            expanded[i] = parts = split_datagram(fr)
            for f in parts[0]:
                if f[0] == STX_V2 and f[7] == lpn and f[8] == 0 and f[9] == 0:
                    hot.append(f)
                    owner.append(i)
    if not hot:
        return PositionBatch.empty(), other
    tr = None if t_recv_s is None else np.asarray(t_recv_s, dtype=np.float64)[np.array(owner, dtype=np.int64)]
    buf, lens, start = _join_frames(hot)
    return _decode_lpn_joined(hot, buf, lens, start, tr, stats=st), other


def _classify(buf: np.ndarray, lens: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hot, single) : (M,) bool over joined datagrams: exactly one MAVLink 2 LOCAL_POSITION_NED
    frame; exactly one MAVLink 2 frame of another message."""
    plen = buf[start + 1].astype(np.int64)
    signed = (buf[start + 2] & IFLAG_SIGNED) != 0
    whole = (lens >= 12) & (buf[start] == STX_V2) & (lens == 12 + plen + SIGNATURE_LEN * signed)
    lpn = (buf[start + 7] == MSG_ID_LOCAL_POSITION_NED) & (buf[start + 8] == 0) & (buf[start + 9] == 0)
    return whole & lpn, whole & ~lpn


def _decode_hot(datagrams: list[bytes], joined: tuple[np.ndarray, np.ndarray, np.ndarray], hot: np.ndarray,
                t_recv_s: list[float] | None, checker: SignatureChecker | None, accept_unsigned: bool,
                st: DecodeStats) -> tuple[PositionBatch, list[int]]:
    buf, lens, start = joined
    sel = np.nonzero(hot)[0]
    other = np.nonzero(~hot)[0].tolist()
    tr = None if t_recv_s is None else np.asarray(t_recv_s, dtype=np.float64)[sel]
    hot_frames = datagrams if not other else [datagrams[i] for i in sel.tolist()]
    return _decode_lpn_joined(hot_frames, buf, lens[sel], start[sel], tr, checker=checker,
                              accept_unsigned=accept_unsigned, stats=st), other


def _one_frame(fr: bytes, n: int) -> bool:
    """The datagram is exactly one MAVLink frame, by its start marker and length field."""
    b = fr[0]
    if b == STX_V2:
        return n >= 3 and n == 12 + fr[1] + (SIGNATURE_LEN if fr[2] & IFLAG_SIGNED else 0)
    return b == STX_V1 and n >= 2 and n == 8 + fr[1]


def _lpn_scan(frames: list[bytes], t_recv_s, checker: SignatureChecker | None, accept_unsigned: bool,
              st: DecodeStats, split: bool,
              expanded: dict[int, Split] | None = None) -> tuple[PositionBatch, list[int]]:
    """split: leave datagrams that are not LOCAL_POSITION_NED frames to the caller (their indices);
    otherwise every frame is taken to be one and counted as a length error when it is not whole.
    expanded (with split): also cut every datagram that is not one frame into its frames
    (``expanded[i] = split_datagram(...)``) and decode the LOCAL_POSITION_NED among them, in place."""
    one = _mcrf4xx if _mcrf4xx is not None else x25_crc
    extra, zeros = _LP_EXTRA, _ZEROS
    pays: list[bytes] = []
    sids: list[int] = []
    keep: list[int] = []
    other: list[int] = []
    errors = [0, 0]  # length, CRC

    def take(fr: bytes, i: int) -> None:
        L = fr[1]
        if not 1 <= L <= _LP_LEN:
            errors[0] += 1
            return
        if one(fr[1:HEADER_LEN_V2 + L] + extra) != fr[HEADER_LEN_V2 + L] | fr[HEADER_LEN_V2 + 1 + L] << 8:
            errors[1] += 1
            return
        if checker is not None:  # signatures: per frame (SHA-256), in arrival order (replay window)
            if fr[2] & IFLAG_SIGNED:
                if not checker.check(fr):
                    st.signature_failures += 1
                    return
            else:
                st.unsigned += 1
                if not accept_unsigned:
                    return
        # time_boot_ms, x, y, z: the first 16 payload bytes, zero-extended when truncated
        pays.append(fr[10:26] if L >= 16 else fr[10:10 + L] + zeros[:16 - L])
        sids.append(fr[5])
        keep.append(i)

    for i, fr in enumerate(frames):
        n = len(fr)
        if split:  # structure as the poll's classifier sees it: whole, marker, message id
            if not (n >= 12 and fr[7] == MSG_ID_LOCAL_POSITION_NED and fr[0] == STX_V2 and fr[8] == 0
                    and fr[9] == 0 and n == 12 + fr[1] + (SIGNATURE_LEN if fr[2] & IFLAG_SIGNED else 0)):
                other.append(i)
                if expanded is not None and n and not _one_frame(fr, n):
                    expanded[i] = parts = split_datagram(fr)
                    for f in parts[0]:
                        if f[0] == STX_V2 and f[7] == MSG_ID_LOCAL_POSITION_NED and f[8] == 0 and f[9] == 0:
                            take(f, i)
                continue
        elif n < 12 or fr[0] != STX_V2 or n != 12 + fr[1] + (SIGNATURE_LEN if fr[2] & IFLAG_SIGNED else 0):
            errors[0] += 1
            continue
        take(fr, i)
    st.length_errors += errors[0]
    st.crc_errors += errors[1]
    k = len(keep)
    if k == 0:
        return PositionBatch.empty(), other
    rec = np.frombuffer(b"".join(pays), dtype=_LP_HEAD_DTYPE)
    xyz = np.empty((k, 3))
    xyz[:, 0], xyz[:, 1], xyz[:, 2] = rec["x"], rec["y"], rec["z"]
    if t_recv_s is None:
        tr = np.zeros(k)
    elif k == len(frames) and not expanded:
        tr = np.array(t_recv_s, dtype=np.float64)
    else:
        tr = np.array([t_recv_s[i] for i in keep], dtype=np.float64)
    return PositionBatch(_ro(np.array(sids, dtype=np.int64)), _ro(rec["time_boot_ms"].astype(np.int64)), _ro(xyz),
                         _ro(tr)), other


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a
