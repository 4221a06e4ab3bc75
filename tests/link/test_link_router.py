"""The link and a router (every vehicle of a network behind one address, several frames a datagram).

A raw UDP socket plays the router: it sends HEARTBEATs and LOCAL_POSITION_NED of many sysids packed
into datagrams; the link decodes them exactly as it decodes the same frames one per datagram, sends a
tick's setpoints to them packed into datagrams of at most an Ethernet MTU (pymavlink parses them back),
and taps one raw entry per datagram that the record's reader cuts back into the vehicles' frames."""

import os

os.environ.setdefault("MAVLINK20", "1")

import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.errors import LinkError
from swarm_mav.link import SetpointBatch, codec, mmsg, wait_heartbeats
from swarm_mav.link.packing import MAX_DATAGRAM
from swarm_mav.link.pymavlink import PymavlinkLink
from swarm_mav.link.targets import target_system_of
from swarm_mav.record.reader import open_record
from swarm_mav.record.writer import FlightRecorder

N = 60


def _mav(sysid):
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _heartbeat(s):
    return mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 6 << 16, 4, 3).pack(_mav(s))


def _lpn(s, k):
    return mavlink2.MAVLink_local_position_ned_message(20 * k + s, s + 0.5 * k, -s, -10.0 - k, 0, 0, 0).pack(_mav(s))


def _attitude(s, k):
    return mavlink2.MAVLink_attitude_message(20 * k, 0.1, 0.2, 0.3, 0, 0, 0).pack(_mav(s))


def _pack(frames, size=MAX_DATAGRAM):
    out, cur = [], b""
    for f in frames:
        if cur and len(cur) + len(f) > size:
            out.append(cur)
            cur = b""
        cur += f
    return out + [cur]


def _loopback_router_link() -> tuple[PymavlinkLink, socket.socket, tuple[str, int]]:
    """A link with room for a whole tick in one datagram (the embedded mock's loopback), a socket
    playing the router, and the link's address for it."""
    link = PymavlinkLink(["udpin:127.0.0.1:0"], max_datagram_bytes=65000).open()
    router = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    router.bind(("127.0.0.1", 0))
    router.settimeout(2.0)
    return link, router, ("127.0.0.1", int(link.local_addresses()[0].rsplit(":", 1)[1]))


def _drain(link, want, timeout_s=5.0):
    pos, events = [], []
    deadline = time.monotonic() + timeout_s
    while sum(map(len, pos)) < want:
        assert time.monotonic() < deadline, "the link did not deliver every sample"
        r = link.poll(0.05)
        pos.append(r.positions)
        events += r.events
    return pos, events


def _positions(frames_by_datagram, router, dest, link):
    for d in frames_by_datagram:
        router.sendto(d, dest)
    want = sum(f[7] == 32 for d in frames_by_datagram for f in _cut(d))
    pos, _ = _drain(link, want)
    sid = np.concatenate([p.sysid for p in pos])
    tb = np.concatenate([p.time_boot_ms for p in pos])
    xyz = np.concatenate([p.xyz for p in pos])
    return sid, tb, xyz


def _cut(d):
    from swarm_mav.link.framing import split_datagram

    return split_datagram(d)[0]


def test_a_router_network_decodes_sends_packed_and_records_each_vehicle(tmp_path) -> None:
    taps = []
    link = PymavlinkLink(["udpin:127.0.0.1:0"]).open()
    link.on_frame = lambda d, s, data, t: taps.append((d, s, data))
    router = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    router.bind(("127.0.0.1", 0))
    router.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    dest = ("127.0.0.1", int(link.local_addresses()[0].rsplit(":", 1)[1]))
    try:
        for d in _pack([_heartbeat(s) for s in range(1, N + 1)]):
            router.sendto(d, dest)
        wait_heartbeats(link, list(range(1, N + 1)), 5.0)

        # 8 steps of every vehicle's position and attitude, packed: the same samples, in the same
        # order, as the same frames one per datagram
        frames = [f for k in range(8) for s in range(1, N + 1) for f in (_lpn(s, k), _attitude(s, k))]
        taps.clear()
        packed = _positions(_pack(frames), router, dest, link)
        assert len(taps) == len(_pack(frames))  # one raw entry per datagram, not per frame
        single = _positions(frames, router, dest, link)
        for a, b in zip(packed, single):
            np.testing.assert_array_equal(a, b)
        assert len(packed[0]) == 8 * N
        np.testing.assert_array_equal(packed[1], [20 * k + s for k in range(8) for s in range(1, N + 1)])

        # a tick's setpoints to the 60 vehicles behind the router: 3 datagrams, every frame for its vehicle
        taps.clear()
        vel = np.column_stack([np.arange(N), -np.arange(N), np.ones(N)]).astype(float)
        sent = link.send_setpoints(SetpointBatch.make(list(range(1, N + 1)), [0b110111000111] * N, velocity=vel))
        assert sent == N
        router.settimeout(2.0)
        datagrams = [router.recv(65535) for _ in range(-(-N // 22))]
        assert all(len(d) <= MAX_DATAGRAM for d in datagrams)
        gcs = mavlink2.MAVLink(None)
        msgs = [m for d in datagrams for m in gcs.parse_buffer(d) or []]
        assert [m.target_system for m in msgs] == list(range(1, N + 1))
        np.testing.assert_allclose([[m.vx, m.vy, m.vz] for m in msgs], vel)
        out = [t for t in taps if t[0] == "out"]
        assert [data for _, _, data in out] == datagrams

        # the record keeps each datagram as one entry, and its reader gives every vehicle's frame
        rec = FlightRecorder(tmp_path / "r.mcap", "version: 1\n")
        rec.raw_batch("out", 0, [s for _, s, _ in out], [d for _, _, d in out])
        rec.raw_batch("in", 1, [frames[0][5]], [_pack(frames)[0]])
        rec.close()
        with open_record(tmp_path / "r.mcap", require_swarm_mav=False) as reader:
            got = list(reader.raw_frames())
        outs = [(s, f) for d, s, _, f in got if d == "out"]
        assert [s for s, _ in outs] == list(range(1, N + 1))
        assert [target_system_of(f) for _, f in outs] == list(range(1, N + 1))
        ins = [(s, f) for d, s, _, f in got if d == "in"]
        first = _cut(_pack(frames)[0])
        assert [f for _, f in ins] == first and [s for s, _ in ins] == [f[5] for f in first]
    finally:
        link.close()
        router.close()


def test_a_small_fleet_behind_one_address_gets_its_tick_in_one_datagram() -> None:
    """Six vehicles behind one address (the embedded mock's network): one datagram of six setpoints
    (the per-vehicle path, under the sendmmsg batch size, packs too), tapped once under the first."""
    n = 6
    taps = []
    link = PymavlinkLink(["udpin:127.0.0.1:0"]).open()
    link.on_frame = lambda d, s, data, t: taps.append((d, s, data))
    router = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    router.bind(("127.0.0.1", 0))
    router.settimeout(2.0)
    dest = ("127.0.0.1", int(link.local_addresses()[0].rsplit(":", 1)[1]))
    try:
        router.sendto(b"".join(_heartbeat(s) for s in range(1, n + 1)), dest)
        wait_heartbeats(link, list(range(1, n + 1)), 5.0)
        acc = np.column_stack([np.arange(n), 2.0 * np.arange(n), -np.ones(n)])
        taps.clear()
        assert link.send_setpoints(SetpointBatch.make(list(range(1, n + 1)), [0b110000111111] * n,
                                                      acceleration=acc)) == n
        datagram = router.recv(65535)
        router.setblocking(False)
        try:
            extra = router.recv(65535)
        except BlockingIOError:
            extra = None
        assert extra is None  # nothing more: the whole tick was one datagram
        msgs = mavlink2.MAVLink(None).parse_buffer(datagram) or []
        assert [m.target_system for m in msgs] == list(range(1, n + 1))
        np.testing.assert_allclose([[m.afx, m.afy, m.afz] for m in msgs], acc)
        assert [(d, s, data) for d, s, data in taps if d == "out"] == [("out", 1, datagram)]
        assert link.counters.frames_out >= n
    finally:
        link.close()
        router.close()


def test_a_network_on_loopback_gets_its_tick_in_one_datagram_of_up_to_max_datagram_bytes() -> None:
    """max_datagram_bytes (the embedded mock's loopback): 250 setpoints (16 KB) in one datagram rather
    than 12 of at most an MTU; every frame parsed back in order. A size beyond a UDP payload is refused."""
    n = 250
    link, router, dest = _loopback_router_link()
    try:
        for d in _pack([_heartbeat(s) for s in range(1, n + 1)]):
            router.sendto(d, dest)
        wait_heartbeats(link, list(range(1, n + 1)), 5.0)
        vel = np.column_stack([np.arange(n), -np.ones(n), np.zeros(n)])
        assert link.send_setpoints(SetpointBatch.make(list(range(1, n + 1)), [0b110111000111] * n,
                                                      velocity=vel)) == n
        datagram = router.recv(65535)
        router.setblocking(False)
        with pytest.raises(BlockingIOError):
            router.recv(65535)  # nothing more: the whole tick was one datagram
        msgs = mavlink2.MAVLink(None).parse_buffer(datagram) or []
        assert [m.target_system for m in msgs] == list(range(1, n + 1)) and len(datagram) > 10 * MAX_DATAGRAM
        np.testing.assert_allclose([[m.vx, m.vy, m.vz] for m in msgs], vel)
    finally:
        link.close()
        router.close()
    with pytest.raises(LinkError, match="max_datagram_bytes must be 1..65507"):
        PymavlinkLink(["udpin:127.0.0.1:0"], max_datagram_bytes=65508)


@pytest.mark.parametrize("frame", [1, 0], ids=["whole frames: one sendto", "truncated frames: packed"])
def test_a_tick_for_one_address_is_the_encoders_frames_back_to_back_and_a_failure_is_counted(frame, monkeypatch):
    """Behind one address with room for the tick in one datagram: the datagram (and the tap) is the
    encoder's frames back to back, whether the frames are whole rows (sent as the buffer, one sendto)
    or some truncated (coordinate_frame 0: packed first); a send that fails counts every frame lost."""
    n = 60
    link, router, dest = _loopback_router_link()
    tapped = []
    link.on_frame = lambda d, sid, data, t: tapped.append((sid, data)) if d == "out" else None
    try:
        router.sendto(b"".join(_heartbeat(s) for s in range(1, n + 1)), dest)
        wait_heartbeats(link, list(range(1, n + 1)), 5.0)
        sids = list(range(n, 0, -1))
        vel = np.column_stack([np.arange(n) % 3, -np.ones(n), np.zeros(n)])
        batch = SetpointBatch.make(sids, [0b110111000111] * n, velocity=vel, coordinate_frame=frame)
        want = b"".join(codec.encode_setpoint_frames(batch, seq0=link._seq, src_system=255, src_component=190))
        assert (len(want) == 65 * n) == (frame == 1)
        assert link.send_setpoints(batch) == n
        assert router.recv(65535) == want and tapped == [(n, want)]
        assert link.counters.bytes_out >= len(want) and link.counters.send_errors == 0

        def refused(*args):
            raise OSError(111, "refused")
        for s in sids:  # (the routes' bound sendto: the socket's own)
            monkeypatch.setitem(link.routes.targets, s, (refused, link.routes.targets[s][1]))
        monkeypatch.setattr(mmsg, "_sendmmsg", lambda fd, addr, count, flags: -1)
        out_before = link.counters.bytes_out
        assert link.send_setpoints(batch) == 0
        assert link.counters.send_errors == n and link.counters.bytes_out == out_before
    finally:
        link.close()
        router.close()


def _lpn_whole(s, k):  # position-only, as the mock sends it: NaN velocities, so no payload truncation
    nan = float("nan")
    msg = mavlink2.MAVLink_local_position_ned_message(20 * k + s, s + 0.5 * k, -s, -10.0 - k, nan, nan, nan)
    return msg.pack(_mav(s))


@pytest.mark.parametrize("n", [100, 6])
@pytest.mark.parametrize("byte", [0, 1, 2, 3, 4, 6, 7, 8, 9])
def test_the_packed_decode_takes_only_whole_unsigned_position_frames_by_their_header(n: int, byte: int) -> None:
    """One frame's header byte changed (its CRC made good again): a marker, length, flags or message id
    byte (0, 1, 2, 7, 8, 9) that is not a LOCAL_POSITION_NED's turns the poll away from the packed decode
    (None: the general path takes it); compat flags, seq and component (3, 4, 6) are not its to check,
    and the frame decodes with the rest. Frame by frame (6) and in one numpy pass (100) alike."""
    from swarm_mav.link.codec import CRC_EXTRA_LOCAL_POSITION_NED, DecodeStats, x25_crc
    from swarm_mav.link.packing import decode_packed_positions

    frames = [bytearray(_lpn_whole(s, 1)) for s in range(1, n + 1)]
    f = frames[n // 2]
    f[byte] ^= 0x01 if byte != 1 else 0x04
    f[-2:] = x25_crc(bytes(f[1:-2]) + bytes((CRC_EXTRA_LOCAL_POSITION_NED,))).to_bytes(2, "little")
    stats = DecodeStats()
    got = decode_packed_positions([b"".join(bytes(f) for f in frames)], [2.5], stats)
    if byte in (3, 4, 6):
        assert got is not None and got[1] == n and stats.crc_errors == 0
        pb = got[0]
        assert pb.sysid.tolist() == list(range(1, n + 1)) and pb.t_recv_s.tolist() == [2.5] * n
        assert pb.time_boot_ms.tolist() == [20 + s for s in range(1, n + 1)]
        np.testing.assert_array_equal(pb.xyz, [[s + 0.5, -s, -11.0] for s in range(1, n + 1)])
    else:
        assert got is None


@pytest.mark.parametrize("n", [100, 6])
def test_a_network_step_of_whole_positions_decodes_in_one_pass_as_frame_by_frame(n: int) -> None:
    """A poll of datagrams that are only whole LOCAL_POSITION_NED frames (a 100-vehicle network's
    steps, packed; or the 6 of a small fleet's, decoded frame by frame below PACKED_DECODE_MIN_FRAMES)
    takes the packed decode (link.packing.decode_packed_positions): the samples, order, counters and
    taps are those of the same frames one per datagram, and a frame with a bad CRC is dropped and
    reported, its neighbours kept."""
    from swarm_mav.link.codec import DecodeStats
    from swarm_mav.link.packing import decode_packed_positions

    taps = []
    link = PymavlinkLink(["udpin:127.0.0.1:0"]).open()
    link.on_frame = lambda d, s, data, t: taps.append((d, s, data))
    router = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    router.bind(("127.0.0.1", 0))
    dest = ("127.0.0.1", int(link.local_addresses()[0].rsplit(":", 1)[1]))
    try:
        for d in _pack([_heartbeat(s) for s in range(1, n + 1)]):
            router.sendto(d, dest)
        wait_heartbeats(link, list(range(1, n + 1)), 5.0)
        frames = [_lpn_whole(s, k) for k in range(3) for s in range(1, n + 1)]
        assert decode_packed_positions(_pack(frames), None, DecodeStats()) is not None  # the path under test
        taps.clear()
        frames_in = link.counters.frames_in
        packed = _positions(_pack(frames), router, dest, link)
        assert link.counters.frames_in - frames_in == len(frames)
        assert len(taps) == len(_pack(frames))  # one raw entry per datagram
        single = _positions(frames, router, dest, link)
        for a, b in zip(packed, single):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(packed[1], [20 * k + s for k in range(3) for s in range(1, n + 1)])

        broken = [bytearray(f) for f in frames[:n]]
        bad = 8 if n >= 8 else 4
        broken[bad - 1][-1] ^= 0xFF  # that vehicle's CRC
        for d in _pack([bytes(f) for f in broken]):
            router.sendto(d, dest)
        pos, events = _drain(link, n - 1)
        sid = np.concatenate([p.sysid for p in pos])
        assert bad not in sid and len(sid) == n - 1
        assert any("CRC" in getattr(ev, "reason", "") for ev in events)
    finally:
        link.close()
        router.close()


def test_packing_frames_of_one_length_back_to_back_cuts_as_the_general_rule() -> None:
    """pack_frames' shortcut (frames of one length, already contiguous) gives the datagrams and first
    frames of its general rule, which the same frames laid out with gaps take; and pack_datagrams,
    for frames as bytes, the same again."""
    from swarm_mav.link.codec import FrameBuffer
    from swarm_mav.link.packing import pack_datagrams, pack_frames

    rng = np.random.default_rng(3)
    for n, size in ((1, 65), (22, 65), (23, 65), (250, 65), (40, 40)):
        buf = rng.integers(0, 256, n * size, dtype=np.uint8)
        fast, first = pack_frames(FrameBuffer(buf, np.arange(n) * size, np.full(n, size)))
        gaps = np.zeros(n * (size + 3), dtype=np.uint8)
        for i in range(n):
            gaps[i * (size + 3):i * (size + 3) + size] = buf[i * size:(i + 1) * size]
        general, first_g = pack_frames(FrameBuffer(gaps, np.arange(n) * (size + 3), np.full(n, size)))
        assert fast.frames() == general.frames() and first.tolist() == first_g.tolist()
        assert all(len(d) <= MAX_DATAGRAM for d in fast.frames())
        frames = [buf[i * size:(i + 1) * size].tobytes() for i in range(n)]
        assert pack_datagrams(frames) == (fast.frames(), first.tolist())


def _lpn_full(s, k):
    """A LOCAL_POSITION_NED of full length (no trailing zero bytes to trim): the packed fast path's frame."""
    return mavlink2.MAVLink_local_position_ned_message(20 * k + 1, s + 0.5 * k, -s, -10.0 - k, 0.25, -0.5, 0.125
                                                       ).pack(_mav(s))


def _mixed_poll():
    """Two packed steps of 120 vehicles with a router's datagram of cold frames between them and after
    them, one step frame with a bad CRC: what a real-time tick's wait gathers."""
    step0, step1 = _pack([_lpn_full(s, 0) for s in range(1, 121)]), _pack([_lpn_full(s, 1) for s in range(1, 121)])
    bad = bytearray(step1[1])
    bad[-1] ^= 0xFF  # the last frame's CRC
    step1[1] = bytes(bad)
    cold = _pack([_heartbeat(s) for s in range(1, 9)] + [_attitude(s, 0) for s in range(1, 9)])
    return step0 + cold + step1 + cold


def test_packed_steps_among_cold_datagrams_decode_as_the_whole_poll_does() -> None:
    from swarm_mav.link import codec
    from swarm_mav.link.inbound import _packed_among_cold

    datas = _mixed_poll()
    times = [1.0 + 0.001 * i for i in range(len(datas))]
    ref_stats, stats = codec.DecodeStats(), codec.DecodeStats()
    ref_pb, ref_cold, ref_split = codec.decode_poll(datas, times, stats=ref_stats)
    got = _packed_among_cold(datas, times, stats)
    assert got is not None
    pb, extra_frames, cold, split = got
    assert len(pb) == 239 and len(ref_pb) == 239  # the bad CRC dropped and counted either way
    for f in ("sysid", "time_boot_ms", "xyz", "t_recv_s"):
        assert np.array_equal(getattr(pb, f), getattr(ref_pb, f)), f
    assert stats == ref_stats and stats.crc_errors == 1
    cold_idx = [i for i, d in enumerate(datas) if d[7] != 32]
    assert cold == cold_idx and set(split) == set(cold_idx) <= set(ref_cold)
    assert extra_frames == 240 - (len(datas) - len(cold_idx))
    only_cold = [datas[i] for i in cold_idx]  # no packed step: the whole poll's path
    assert _packed_among_cold(only_cold, [1.0] * len(only_cold), codec.DecodeStats()) is None
    one_lpn = datas + [_lpn(3, 2)]  # a position outside the packed datagrams: the whole poll's path keeps the order
    assert _packed_among_cold(one_lpn, [1.0] * len(one_lpn), codec.DecodeStats()) is None


def test_a_mixed_poll_gives_the_same_samples_events_and_counts_as_one_datagram_at_a_time() -> None:
    """The link reads the mixed poll in one poll, and the same datagrams one poll each: same samples
    in the same order, the same heartbeats, frame counts and the bad CRC counted once."""
    results = []
    for one_poll in (True, False):
        router = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        router.bind(("127.0.0.1", 0))
        link = PymavlinkLink([f"udpout:127.0.0.1:{router.getsockname()[1]}"])
        tapped = []
        link.on_frame = lambda d, s, fr, t: tapped.append(fr)
        with link:
            link.send_heartbeat()
            _, dest = router.recvfrom(4096)
            pos, events = [], []
            for d in _mixed_poll():
                router.sendto(d, dest)
                if not one_poll:
                    r = link.poll(1.0)
                    pos.append(r.positions)
                    events += r.events
            if one_poll:  # loopback delivers on sendto: every datagram is queued by now
                r = link.poll(1.0)
                pos.append(r.positions)
                events += r.events
            sid = np.concatenate([p.sysid for p in pos])
            tb = np.concatenate([p.time_boot_ms for p in pos])
            beats = sorted(e.sysid for e in events if type(e).__name__ == "Heartbeat")
            c = link.counters
            results.append((sid, tb, beats, c.frames_in, c.malformed, len(tapped)))
        router.close()
    (sid1, tb1, *rest1), (sid2, tb2, *rest2) = results
    assert np.array_equal(sid1, sid2) and np.array_equal(tb1, tb2) and len(sid1) == 239
    assert rest1 == rest2 and rest1[0] == sorted(list(range(1, 9)) * 2) and rest1[2] == 1
