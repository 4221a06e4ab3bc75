"""The numpy-batched MAVLink 2 encoder is byte-for-byte pymavlink; the frame splitter survives anything."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.codec import SMALL_BATCH_MAX_ROWS, BatchEncoder, Signer, batch_crc, crc16, split_frames, verify_signature

m = mavlink


def _pymavlink_frames(cls, rec, sysids, seqs, key=None, ts=None):
    out = []
    for j in range(len(rec)):
        mav = m.MAVLink(None, int(sysids[j]), 1)
        mav.seq = int(seqs[j])
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = ts
            mav.signing.link_id = 0
        values = []
        for name in cls.fieldnames:
            v = rec[name][j]
            values.append(v.tolist() if isinstance(v, np.ndarray) else v.item())
        out.append(cls(*values).pack(mav))
    return out


@pytest.mark.parametrize("cls", [m.MAVLink_local_position_ned_message, m.MAVLink_global_position_int_message,
                                 m.MAVLink_heartbeat_message, m.MAVLink_attitude_message,
                                 m.MAVLink_home_position_message, m.MAVLink_extended_sys_state_message])
@pytest.mark.parametrize("n", [300, SMALL_BATCH_MAX_ROWS + 1, SMALL_BATCH_MAX_ROWS, 7, 1])  # batched and per-row
def test_batch_encoder_matches_pymavlink_byte_for_byte(cls, n):
    rng = np.random.default_rng(3)
    enc = BatchEncoder(cls)
    rec = enc.empty(n)
    for name in rec.dtype.names:
        field = rec[name]
        if field.dtype.kind == "f":
            field[...] = rng.normal(0, 50, field.shape)
        else:
            info = np.iinfo(field.dtype)
            field[...] = rng.integers(info.min, min(info.max, 2**62), field.shape, endpoint=True, dtype=field.dtype)
    rec[: n // 3] = np.zeros(1, dtype=rec.dtype)  # all-zero payloads: truncated to one byte
    if "vz" in rec.dtype.names:
        rec["vz"][n // 3: n // 2] = 0  # trailing zeros: MAVLink 2 truncation
        if rec["vz"].dtype.kind == "f":
            rec["vx"][n // 2: n // 2 + 10] = np.nan
    sysids = rng.integers(1, 256, n).astype(np.uint8)
    seqs = rng.integers(0, 256, n).astype(np.uint8)
    assert enc.encode(rec, sysids, 1, seqs) == _pymavlink_frames(cls, rec, sysids, seqs)


@pytest.mark.parametrize("n", [5, SMALL_BATCH_MAX_ROWS + 15])  # per-row and batched framing
def test_batch_encoder_signs_like_pymavlink(n):
    cls = m.MAVLink_local_position_ned_message
    enc = BatchEncoder(cls)
    rec = enc.empty(n)
    rec["x"] = np.arange(n)
    key = bytes(range(32))
    signers = [Signer(key, 0, 1.8e9) for _ in range(n)]
    ts = signers[0].timestamp
    sysids = (np.arange(n) % 255 + 1).astype(np.uint8)
    seqs = np.zeros(n, dtype=np.uint8)
    assert enc.encode(rec, sysids, 1, seqs, signers) == _pymavlink_frames(cls, rec, sysids, seqs, key, ts)
    rec = rec[:5]
    sysids, seqs = sysids[:5], seqs[:5]
    frames, _, bad = split_frames(b"".join(enc.encode(rec, sysids, 1, seqs, [Signer(key, 0, 1.8e9)] * 5)))
    assert bad == 0 and len(frames) == 5
    streams: dict = {}
    assert all(verify_signature(f, key, streams) for f in frames)
    assert not verify_signature(frames[0], key, streams)  # a replayed timestamp is refused
    assert not verify_signature(frames[1], bytes(32), {})  # the wrong key is refused


def test_vectorised_crc_equals_x25():
    rng = np.random.default_rng(0)
    body = rng.integers(0, 256, (64, 37), dtype=np.uint8)
    expected = [m.x25crc(bytearray(row.tobytes()) + bytearray([185])).crc for row in body]
    assert batch_crc(body, 185).tolist() == expected
    assert [crc16(row.tobytes() + bytes([185])) for row in body] == expected


def test_split_frames_never_raises_and_finds_frames_in_noise():
    rng = np.random.default_rng(1)
    mav = m.MAVLink(None, 1, 1)
    good = [m.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav) for _ in range(50)]
    for _ in range(2000):
        noise = rng.integers(0, 256, rng.integers(0, 300), dtype=np.uint8).tobytes()
        split_frames(noise)
        split_frames(b"\xfd" + noise)
    blob = b"".join(g + rng.integers(0, 256, 7, dtype=np.uint8).tobytes().replace(b"\xfd", b"\x00").replace(
        b"\xfe", b"\x00") for g in good)
    frames, consumed, bad = split_frames(blob)
    assert len(frames) == 50 and bad >= 50 * 7 - 7


def test_one_frame_datagram_shortcut_matches_the_general_splitter():
    mav = m.MAVLink(None, 3, 1)
    key = bytes(range(32))
    msgs = [m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x0DC7, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0),
            m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), m.MAVLink_timesync_message(0, 0),
            m.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)]
    datagrams = [msg.pack(mav) for msg in msgs]
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, 10**9
    datagrams += [msg.pack(mav) for msg in msgs]
    for d in datagrams:
        one, consumed, bad = split_frames(d)  # a datagram holding exactly one frame
        general, consumed2, bad2 = split_frames(d + b"\x00")  # the trailing byte forces the byte-wise path
        assert (consumed, bad, consumed2, bad2) == (len(d), 0, len(d) + 1, 1)
        assert one == general and one[0].raw == d and one[0].signed == (d[2] == 1)
        broken = d[:-1] + bytes([d[-1] ^ 0xFF]) if d[2] == 0 else d[:-14] + bytes([d[-14] ^ 0xFF]) + d[-13:]
        frames, _, bad = split_frames(broken)
        assert frames == [] and bad > 0  # a wrong CRC is refused on the shortcut too


@pytest.mark.parametrize("n", [SMALL_BATCH_MAX_ROWS + 1, 250])
def test_batch_encoder_joined_is_the_frames_back_to_back_or_none(n):
    """encode_joined: the same bytes as `encode`'s frames joined when every payload truncates to one
    length (LOCAL_POSITION_NED with NaN velocities), with that frame length; None when the lengths
    differ or the batch is small (the caller then takes `encode`)."""
    cls = m.MAVLink_local_position_ned_message
    enc = BatchEncoder(cls)
    rec = enc.empty(n)
    rec["x"] = np.random.default_rng(5).normal(0, 50, n)
    rec["vz"] = np.nan  # a nonzero last field: every payload whole
    sysids = (np.arange(n) % 250 + 1).astype(np.uint8)
    seqs = (np.arange(n) * 7 % 256).astype(np.uint8)
    frames = enc.encode(rec, sysids, 1, seqs)
    assert enc.encode_joined(rec, sysids, 1, seqs) == (b"".join(frames), len(frames[0]))
    rec["vz"][3] = 0.0  # one frame truncated: two lengths
    assert enc.encode_joined(rec, sysids, 1, seqs) is None
    assert enc.encode_joined(rec[:SMALL_BATCH_MAX_ROWS], sysids[:SMALL_BATCH_MAX_ROWS], 1,
                             seqs[:SMALL_BATCH_MAX_ROWS]) is None
