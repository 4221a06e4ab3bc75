"""The batched codec against pymavlink's own encoder, decoder and signature check."""

import os

os.environ.setdefault("MAVLINK20", "1")

import hashlib

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.errors import LinkError
from swarm_mav.link import codec
from swarm_mav.link.events import SetpointBatch

KEY = hashlib.sha256(b"swarm-mav test key").digest()


def _mav(signing_key=None, ts=0, seq=0, src=255, comp=190):
    mav = mavlink2.MAVLink(None, srcSystem=src, srcComponent=comp)
    mav.seq = seq
    if signing_key is not None:
        mav.signing.secret_key = signing_key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 7
        mav.signing.timestamp = ts
    return mav


def _random_batch(rng, n, zero_tail=False):
    masks = rng.choice([0x0C3F, 0x0C07, 0x0807, 0x0DC7, 0x09F8, 0x0000], size=n)
    b = SetpointBatch.make(
        rng.integers(1, 256, n), masks,
        position=rng.normal(0, 50, (n, 3)), velocity=rng.normal(0, 3, (n, 3)),
        acceleration=rng.normal(0, 1, (n, 3)),
        yaw=np.zeros(n) if zero_tail else rng.normal(0, 1, n),
        yaw_rate=np.zeros(n) if zero_tail else rng.normal(0, 1, n),
        time_boot_ms=rng.integers(0, 2**32, n),
        # frame 0 with target_component 0 lets trailing zeros be truncated (frame 1 never is)
        coordinate_frame=rng.choice([0, 1], size=n) if zero_tail else 1)
    return b


def _pymavlink_frames(b, mav, target_component=1):
    out = []
    for i in range(len(b)):
        m = mavlink2.MAVLink_set_position_target_local_ned_message(
            int(b.time_boot_ms[i]), int(b.sysid[i]), target_component, int(b.coordinate_frame[i]), int(b.type_mask[i]),
            *map(float, b.position[i]), *map(float, b.velocity[i]), *map(float, b.acceleration[i]),
            float(b.yaw[i]), float(b.yaw_rate[i]))
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def test_x25_crc_vectorised_equals_scalar_and_reference():
    # CRC-16/MCRF4XX check value for "123456789" is 0x6F91 (the CRC catalogue).
    assert codec.x25_crc(b"123456789") == 0x6F91
    rng = np.random.default_rng(1)
    for L in (1, 2, 7, 40, 63):
        rows = rng.integers(0, 256, (50, L), dtype=np.uint8)
        vec = codec.x25_crc_rows(rows)
        ref = [codec.x25_crc(r.tobytes()) for r in rows]
        assert vec.tolist() == ref
    assert codec.x25_crc_rows(np.frombuffer(b"123456789", np.uint8)[None]).tolist() == [0x6F91]


def test_x25_crc_by_position_tables_equals_scalar_with_and_without_a_crc_extra():
    from swarm_mav.link.framing import x25_crc_affine

    assert x25_crc_affine(np.frombuffer(b"123456789", np.uint8)[None]).tolist() == [0x6F91]
    rng = np.random.default_rng(2)
    # both paths, and wide: 16-bit table indices up to 255 bytes (padding to 4 or none), 256 and more not
    for L, m in ((1, 30), (9, 30), (37, 30), (62, 30), (1, 300), (37, 300), (62, 300), (63, 64), (64, 70),
                 (255, 65), (256, 65), (300, 65)):
        rows = rng.integers(0, 256, (m, L + 3), dtype=np.uint8)[:, 1:L + 1]  # (a strided view, as the codec's)
        assert x25_crc_affine(rows).tolist() == [codec.x25_crc(r.tobytes()) for r in rows]
        assert x25_crc_affine(rows, 185).tolist() == [codec.x25_crc(r.tobytes() + bytes((185,))) for r in rows]


@pytest.mark.parametrize("crc", ["scalar", "vector", "rows"])
@pytest.mark.parametrize("zero_tail", [False, True])
def test_encode_setpoints_byte_equal_to_pymavlink(crc, zero_tail):
    rng = np.random.default_rng(2)
    b = _random_batch(rng, 300, zero_tail)
    # also rows that are all zero after the header fields (truncate to a single byte)
    b = SetpointBatch.make(np.r_[b.sysid, 3], np.r_[b.type_mask, 0xFFFF], position=np.r_[b.position, [[0, 0, 0]]],
                           velocity=np.r_[b.velocity, [[0, 0, 0]]], acceleration=np.r_[b.acceleration, [[0, 0, 0]]],
                           yaw=np.r_[b.yaw, 0.0], yaw_rate=np.r_[b.yaw_rate, 0.0],
                           time_boot_ms=np.r_[b.time_boot_ms, 0],
                           coordinate_frame=np.r_[b.coordinate_frame, 0])
    tc = 0 if zero_tail else 1
    ours = codec.encode_setpoints(b, seq0=250, src_system=255, src_component=190, crc=crc, target_component=tc)
    ref = _pymavlink_frames(b, _mav(seq=250), target_component=tc)
    assert ours.frames() == ref
    lens = {len(f) for f in ref}
    assert len(lens) > 1 and max(lens) == 65  # 10 + 53 + 2 untruncated, and truncated ones
    assert len(ref[-1]) < 65


@pytest.mark.parametrize("n", [40, 250, 300])
def test_encode_setpoints_of_one_length_byte_equal_to_pymavlink(n):
    """The usual tick (coordinate_frame set, so no frame is truncated): the encoder's one-length
    path (slices, per-position CRC tables) gives pymavlink's bytes, as a buffer too."""
    b = _random_batch(np.random.default_rng(n), n)
    ref = _pymavlink_frames(b, _mav(seq=7))
    assert {len(f) for f in ref} == {65}
    assert codec.encode_setpoints(b, seq0=7, src_system=255, src_component=190).frames() == ref
    fb = codec.encode_setpoint_buffer(b, seq0=7, src_system=255, src_component=190)
    assert fb.frames() == ref
    signer = codec.Signer(KEY, link_id=7)
    ours = codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190, signer=signer)
    assert ours.frames() == _pymavlink_frames(b, _mav(KEY, ts=signer.timestamp - len(b)))


@pytest.mark.parametrize("crc", ["scalar", "vector", "rows"])
def test_encode_setpoints_signed_equal_to_pymavlink_and_verifies(crc):
    rng = np.random.default_rng(3)
    b = _random_batch(rng, 64, zero_tail=True)
    signer = codec.Signer(KEY, link_id=7)
    ours = codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190, signer=signer, crc=crc,
                                  target_component=0)
    ts0 = signer.timestamp - len(b)
    ref = _pymavlink_frames(b, _mav(KEY, ts=ts0), target_component=0)
    assert ours.frames() == ref
    # pymavlink's own receiver with the same key accepts them; a different key rejects them.
    rx = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    msgs = [rx.decode(bytearray(f)) for f in ours.frames()]
    assert rx.signing.goodsig_count == len(b) and rx.signing.badsig_count == 0
    assert [m.target_system for m in msgs] == b.sysid.tolist()
    bad = mavlink2.MAVLink(None)
    bad.signing.secret_key = hashlib.sha256(b"other").digest()
    with pytest.raises(mavlink2.MAVError, match="signature"):
        bad.decode(bytearray(ours.frame(0)))


def test_signer_timestamps_strictly_increase():
    s = codec.Signer(KEY)
    a = s.take(5)
    b = s.take(1)
    assert b >= a + 5
    assert abs(a - codec.signing_timestamp_now()) < 100_000 * 5  # within 5 s of the signing clock


@pytest.mark.parametrize("field,idx", [("position", 0), ("velocity", 1), ("acceleration", 2)])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e39])
def test_guard_refuses_non_finite_used_fields(field, idx, bad):
    n = 4
    arrays = {k: np.zeros((n, 3)) for k in ("position", "velocity", "acceleration")}
    arrays[field][2, idx] = bad
    for mask, used in ((0x0C3F, field == "acceleration"), (0x0C07, field != "position"),
                       (0x09F8, field == "position"), (0x0DC7, field == "velocity")):
        b = SetpointBatch.make([1, 2, 3, 4], mask, **arrays)
        if used:
            with pytest.raises(LinkError, match="sysid 3"):
                codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190)
        else:  # the mask ignores the field: allowed
            assert len(codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190)) == n


def test_guard_refuses_nan_yaw_only_when_yaw_used():
    b = SetpointBatch.make([1], 0x0807, yaw=np.nan)
    with pytest.raises(LinkError, match="yaw"):
        codec.check_setpoints(b)
    codec.check_setpoints(SetpointBatch.make([1], 0x0C07, yaw=np.nan))


def _lpn_frames(rng, n, mav, zero_vel=False, nan_vel=False):
    frames, truth = [], []
    for _i in range(n):
        t = int(rng.integers(0, 2**32))
        x, y, z = (float(v) for v in rng.normal(0, 30, 3))
        v = [0.0, 0.0, 0.0] if zero_vel else ([float("nan")] * 3 if nan_vel else list(rng.normal(0, 2, 3)))
        mav.srcSystem = int(rng.integers(1, 256))
        m = mavlink2.MAVLink_local_position_ned_message(t, x, y, z, *v)
        frames.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        truth.append((mav.srcSystem, t, np.float32(x), np.float32(y), np.float32(z)))
    return frames, truth


@pytest.mark.parametrize("crc", ["scalar", "vector"])
@pytest.mark.parametrize("kind", ["plain", "zero_vel", "nan_vel", "signed"])
def test_decode_local_position_ned_equals_pymavlink(crc, kind):
    rng = np.random.default_rng(4)
    mav = _mav(KEY if kind == "signed" else None, ts=codec.signing_timestamp_now())
    frames, truth = _lpn_frames(rng, 100, mav, zero_vel=kind == "zero_vel", nan_vel=kind == "nan_vel")
    if kind == "zero_vel":
        assert all(len(f) < 40 for f in frames)  # truncated payloads
    checker = codec.SignatureChecker(KEY) if kind == "signed" else None
    st = codec.DecodeStats()
    pb = codec.decode_local_position_ned(frames, np.arange(100.0), checker=checker, stats=st, crc=crc)
    rx = mavlink2.MAVLink(None)
    ref = [rx.decode(bytearray(f)) for f in frames]
    assert pb.sysid.tolist() == [r.get_srcSystem() for r in ref]
    assert pb.time_boot_ms.tolist() == [r.time_boot_ms for r in ref]
    np.testing.assert_array_equal(pb.xyz, np.array([[r.x, r.y, r.z] for r in ref]))
    assert [t[0] for t in truth] == pb.sysid.tolist()
    assert pb.t_recv_s.tolist() == list(np.arange(100.0))
    assert st.crc_errors == st.length_errors == st.signature_failures == 0


def test_decode_drops_and_counts_corrupt_and_badly_signed():
    rng = np.random.default_rng(5)
    mav = _mav(KEY, ts=codec.signing_timestamp_now())
    frames, _ = _lpn_frames(rng, 60, mav)
    corrupt = bytearray(frames[3]); corrupt[15] ^= 0x40
    short = frames[4][:-3]
    wrongkey_mav = _mav(hashlib.sha256(b"x").digest(), ts=codec.signing_timestamp_now())
    wrong, _ = _lpn_frames(rng, 1, wrongkey_mav)
    replay = frames[0]  # same stream timestamp again -> rejected as a replay
    batch = frames[:3] + [bytes(corrupt), short] + frames[5:] + wrong + [replay]
    st = codec.DecodeStats()
    pb = codec.decode_local_position_ned(batch, checker=codec.SignatureChecker(KEY), stats=st)
    assert (st.crc_errors, st.length_errors) == (1, 1)
    assert st.signature_failures == 2
    assert len(pb) == 58


def test_split_datagram_and_stream_splitter():
    mav = _mav()
    rng = np.random.default_rng(6)
    frames, _ = _lpn_frames(rng, 5, mav)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    fr, g = codec.split_datagram(b"\x00\x01" + frames[0] + hb + frames[1][:5])
    assert fr == [frames[0], hb] and g == 2 + 5
    for tail in (b"\xfd", b"\xfd\x05", b"\xfe"):  # a marker with too little header left: garbage
        assert codec.split_datagram(frames[0] + hb + tail) == ([frames[0], hb], len(tail))
    extra = {mid: cls.crc_extra for mid, cls in mavlink2.mavlink_map.items()}
    sp = codec.StreamSplitter(extra)
    stream = b"junk" + frames[0] + b"\xfd\x05" + hb + frames[1] + frames[2]
    got = []
    for k in range(0, len(stream), 7):  # arbitrary chunking
        got += sp.feed(stream[k:k + 7])
    assert got == [frames[0], hb, frames[1], frames[2]]
    assert sp.garbage_bytes == 6


def test_load_signing_key_forms(tmp_path):
    raw = bytes(range(200, 232))
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex() + "\n")
    (tmp_path / "pass").write_text("correct horse battery staple\n")
    assert codec.load_signing_key(str(tmp_path / "raw")) == raw
    assert codec.load_signing_key(str(tmp_path / "hex")) == raw
    assert codec.load_signing_key(str(tmp_path / "pass")) == hashlib.sha256(b"correct horse battery staple").digest()
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(LinkError, match="empty"):
        codec.load_signing_key(str(tmp_path / "empty"))
    with pytest.raises(LinkError, match="cannot read"):
        codec.load_signing_key(str(tmp_path / "missing"))
