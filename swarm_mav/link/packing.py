"""Several MAVLink frames to one datagram, for vehicles that share one address (a router, a network).

MAVLink over UDP is a byte stream cut into datagrams: PX4, ArduPilot, mavlink-router and pymavlink
parse every frame of a datagram. When a tick's setpoints all go to one address (every vehicle of a
network behind one router port), they go out back to back in datagrams of whole frames of at most
``MAX_DATAGRAM`` bytes, about 22 setpoints a datagram, instead of one datagram each: at 250 vehicles
and 50 Hz, 12 system calls and datagrams a tick rather than 250 on each side.
"""

from __future__ import annotations

import struct

import numpy as np

from swarm_mav.link.codec import (
    _LP_EXTRA,
    _LP_LEN,
    _LPN_FRAME_LEN,
    CRC_EXTRA_LOCAL_POSITION_NED,
    MSG_ID_LOCAL_POSITION_NED,
    DecodeStats,
    FrameBuffer,
    _ro,
)
from swarm_mav.link.events import PositionBatch
from swarm_mav.link.framing import STX_V2, _mcrf4xx, x25_crc_affine

__all__ = ["LOOPBACK_DATAGRAM", "MAX_DATAGRAM", "MAX_UDP_PAYLOAD", "PACKED_DECODE_MIN_FRAMES",
           "decode_packed_positions", "is_packed_positions", "pack_datagrams", "pack_frames"]

PACKED_DECODE_MIN_FRAMES = 32  # fewer: frame by frame in Python (the numpy pass's fixed cost is ~45 us here)
_LP_HEAD = struct.Struct("<Ifff")  # time_boot_ms, x, y, z
# the packed decode's header test: bytes 0, 1, 2 and 7 of a frame (a little-endian word), 8 and 9
_HEAD_MASK = np.uint64(0xFF00_0000_00FF_FFFF)
_HEAD_WANT = np.uint64(MSG_ID_LOCAL_POSITION_NED << 56 | _LP_LEN << 8 | STX_V2)
_MSGID_HIGH_MASK = np.uint64(0xFFFF)

MAX_DATAGRAM = 1472  # the UDP payload of one Ethernet frame (MTU 1500)
MAX_UDP_PAYLOAD = 65_507  # the largest UDP payload over IPv4
# The embedded mock's network on loopback (MTU 65,536): a step of 250 vehicles in one datagram each
# way instead of ~10. A loopback datagram costs the kernel some 6 us whatever its size: 16 KB as 12
# MTU datagrams took 83 us to send and receive, as one 10 us (docs/performance.md, seventh session).
LOOPBACK_DATAGRAM = 65_000


def pack_frames(fb: FrameBuffer, max_bytes: int = MAX_DATAGRAM) -> tuple[FrameBuffer, np.ndarray]:
    """(datagrams, first): the frames of ``fb`` back to back in one buffer, cut into datagrams of
    whole frames, each at most ``max_bytes`` long (a frame longer than that goes alone). Datagram j
    is buf[start[j]:start[j] + lens[j]] and begins with frame first[j]; the frames keep their order."""
    lens = fb.lens.astype(np.int64)
    n = len(lens)
    size = int(lens[0]) if n else 0
    if n and (lens == size).all() and (fb.start == np.arange(n) * size).all():
        # the usual tick: whole frames of one length, already back to back (the numpy encoder's rows)
        per = max(1, max_bytes // size)
        heads = np.arange(0, n, per, dtype=np.int64)
        return FrameBuffer(fb.buf[:n * size], heads * size, np.minimum(per, n - heads) * size), heads
    total = int(lens.sum())
    packed_start = np.zeros(len(lens), dtype=np.int64)
    if len(lens) > 1:
        np.cumsum(lens[:-1], out=packed_start[1:])
    # byte k of the packed buffer is byte (k - packed_start[f]) of frame f
    src = np.repeat(fb.start.astype(np.int64) - packed_start, lens) + np.arange(total, dtype=np.int64)
    buf = np.ascontiguousarray(fb.buf[src])
    starts: list[int] = []
    sizes: list[int] = []
    first: list[int] = []
    at = size = 0
    for f, L in enumerate(lens.tolist()):
        if size and size + L > max_bytes:
            starts.append(at)
            sizes.append(size)
            at, size = at + size, 0
        if size == 0:
            first.append(f)
        size += L
    if size:
        starts.append(at)
        sizes.append(size)
    return (FrameBuffer(buf, np.array(starts, dtype=np.int64), np.array(sizes, dtype=np.int64)),
            np.array(first, dtype=np.int64))


def pack_datagrams(frames: list[bytes], max_bytes: int = MAX_DATAGRAM) -> tuple[list[bytes], list[int]]:
    """(datagrams, first): `pack_frames` for a few frames as bytes (a small fleet's tick, where the
    numpy pass costs more than it saves). Datagram j begins with frame first[j]."""
    out: list[bytes] = []
    first: list[int] = []
    size = 0
    for f, fr in enumerate(frames):
        if not first or size + len(fr) > max_bytes:
            if first:
                out.append(b"".join(frames[first[-1]:f]))
            first.append(f)
            size = 0
        size += len(fr)
    if first:
        out.append(b"".join(frames[first[-1]:]))
    return out, first


def is_packed_positions(d: bytes) -> bool:
    """The datagram looks like whole LOCAL_POSITION_NED frames of full length back to back (by its
    first header and its length; decode_packed_positions checks every frame)."""
    n = len(d)
    return (bool(n) and not n % _LPN_FRAME_LEN and d[0] == STX_V2 and d[1] == _LP_LEN
            and d[7] == MSG_ID_LOCAL_POSITION_NED)


def decode_packed_positions(datagrams: list[bytes], t_recv_s: list[float] | None,
                            stats: DecodeStats) -> tuple[PositionBatch, int] | None:
    """(positions, frames) when every datagram of the poll is whole unsigned LOCAL_POSITION_NED frames
    of full length back to back (a network's step, packed by its router or mock): every frame's CRC
    checked and its fields decoded, in arrival order, a bad one counted in ``stats`` and dropped. From
    PACKED_DECODE_MIN_FRAMES frames in a few numpy calls; below, a small fleet's step, frame by frame
    with the C CRC (the same checks and values). None for any other poll."""
    size = _LPN_FRAME_LEN
    counts: list[int] = []
    for d in datagrams:
        if not is_packed_positions(d):
            return None
        counts.append(len(d) // size)
    m = sum(counts)
    if m < PACKED_DECODE_MIN_FRAMES:
        return None if _mcrf4xx is None else _decode_packed_few(datagrams, counts, t_recv_s, stats)
    a = np.frombuffer(datagrams[0] if len(datagrams) == 1 else b"".join(datagrams), dtype=np.uint8).reshape(m, size)
    # header bytes 0, 1, 2, 7 (STX, length, incompat flags, msgid low) and 8, 9 (msgid high) by two
    # masked 64-bit words; CRC, time_boot_ms, x, y, z by little-endian word views of the rows
    w = a.view("<u8")
    if not (((w[:, 0] & _HEAD_MASK) == _HEAD_WANT) & ((w[:, 1] & _MSGID_HIGH_MASK) == 0)).all():
        return None
    end = size - 2
    crc = x25_crc_affine(a[:, 1:end], CRC_EXTRA_LOCAL_POSITION_NED)
    ok = crc == a.view("<u2")[:, end // 2]
    if t_recv_s is None:
        tr = np.zeros(m)
    elif len(counts) == 1:
        tr = np.full(m, t_recv_s[0])
    else:
        tr = np.repeat(np.asarray(t_recv_s, dtype=np.float64), counts)
    if not ok.all():
        stats.crc_errors += int(m - np.count_nonzero(ok))
        a, tr = a[ok], tr[ok]
    body = a[:, 2:end]  # from byte 2: time_boot_ms, x, y, z are its 4-byte words 2, 3, 4, 5
    return PositionBatch(_ro(a[:, 5].astype(np.int64)), _ro(body.view("<u4")[:, 2].astype(np.int64)),
                         _ro(body.view("<f4")[:, 3:6].astype(np.float64)), _ro(tr)), m


def _decode_packed_few(datagrams: list[bytes], counts: list[int], t_recv_s: list[float] | None,
                       stats: DecodeStats) -> tuple[PositionBatch, int] | None:
    """`decode_packed_positions` frame by frame: the same header checks (None if one fails), CRCs
    (a bad frame counted and dropped) and values (float32 fields widened exactly)."""
    size, end = _LPN_FRAME_LEN, _LPN_FRAME_LEN - 2
    crc, unpack, extra = _mcrf4xx, _LP_HEAD.unpack_from, _LP_EXTRA
    assert crc is not None
    sids: list[int] = []
    tbs: list[int] = []
    xyz: list[float] = []
    tr: list[float] = []
    bad = 0
    for j, (d, k) in enumerate(zip(datagrams, counts)):
        t = 0.0 if t_recv_s is None else t_recv_s[j]
        for o in range(0, k * size, size):
            if (d[o] != STX_V2 or d[o + 1] != _LP_LEN or d[o + 2] or d[o + 7] != MSG_ID_LOCAL_POSITION_NED
                    or d[o + 8] or d[o + 9]):
                return None
            if crc(d[o + 1:o + end] + extra) != d[o + end] | d[o + end + 1] << 8:
                bad += 1
                continue
            tb, x, y, z = unpack(d, o + 10)
            sids.append(d[o + 5])
            tbs.append(tb)
            xyz += (x, y, z)
            tr.append(t)
    stats.crc_errors += bad
    return PositionBatch(_ro(np.array(sids, dtype=np.int64)), _ro(np.array(tbs, dtype=np.int64)),
                         _ro(np.array(xyz, dtype=np.float64).reshape(-1, 3)), _ro(np.array(tr, dtype=np.float64))), \
        sum(counts)
