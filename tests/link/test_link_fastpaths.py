"""The link's fast paths against pymavlink: header-level cold checks, struct payload decoding,
the per-poll LOCAL_POSITION_NED scan, bound send targets (each checked by an independent decode)."""

import os

os.environ.setdefault("MAVLINK20", "1")

import hashlib
import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.link import Malformed, SetpointBatch, StatusText, codec, mmsg, wait_heartbeats
from swarm_mav.link.pymavlink import PymavlinkLink, lite_decoder

KEY = hashlib.sha256(b"fast path test key").digest()


def until(cond, step, timeout_s=5.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        step()


def _mav(sysid=1, key=None):
    m = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        m.signing.secret_key, m.signing.sign_outgoing = key, True
        m.signing.timestamp = codec.signing_timestamp_now()
    return m


def _lpn(mav, t_ms, x=1.0, y=2.0, z=-3.0, v=(0.5, 0.25, -0.125)):
    return mavlink2.MAVLink_local_position_ned_message(t_ms, x, y, z, *v).pack(mav)


@pytest.fixture
def vehicle_link():
    """A link on a udpin port and a raw socket 'vehicle' (sysid 1) already discovered."""
    link = PymavlinkLink(["udpin:127.0.0.1:0"]).open()
    port = int(link.local_addresses()[0].rsplit(":", 1)[1])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    dest = ("127.0.0.1", port)
    s.sendto(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 6 << 16, 4, 3).pack(_mav()), dest)
    wait_heartbeats(link, [1], 5.0)
    yield link, s, dest
    link.close()
    s.close()


def _poll_until(link, what, cond, step_timeout=0.05):
    got = {"events": [], "pos": []}

    def step():
        r = link.poll(step_timeout)
        got["events"].extend(r.events)
        got["pos"].extend(r.positions.to_events())
    until(lambda: cond(got), step, what=what)
    return got


# ------------------------------------------------------------ payload decoder vs pymavlink
HANDLED = ("HEARTBEAT", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN", "COMMAND_ACK", "STATUSTEXT",
           "EXTENDED_SYS_STATE", "TIMESYNC", "PARAM_VALUE", "SYSTEM_TIME")


@pytest.mark.parametrize("name", HANDLED)
def test_struct_payload_decoder_equals_pymavlink_on_random_and_truncated_payloads(name):
    mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
    cls = mavlink2.mavlink_map[mid]
    dec = lite_decoder(mid)
    assert dec is not None
    rng = np.random.default_rng(mid)
    rx = mavlink2.MAVLink(None)
    for k in range(40):
        pay = bytearray(rng.integers(0, 256, cls.unpacker.size, dtype=np.uint8).tobytes())
        if k % 3 == 0:  # trailing zeros, truncated on the wire as MAVLink 2 does
            cut = int(rng.integers(1, len(pay)))
            pay[cut:] = bytes(len(pay) - cut)
        plen = max(1, len(pay.rstrip(b"\x00")))
        hdr = bytes([0xFD, plen, 0, 0, k & 0xFF, 9, 1, mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16])
        body = hdr + bytes(pay[:plen])
        crc = codec.x25_crc(bytes([cls.crc_extra]), codec.x25_crc(body[1:]))
        fr = body + crc.to_bytes(2, "little")
        ref = rx.decode(bytearray(fr))
        got = dec(fr, 10, plen)
        for f in cls.fieldnames:
            a, b = getattr(ref, f), getattr(got, f)
            if isinstance(a, float) and math.isnan(a):
                assert math.isnan(b), f
            else:
                assert a == b, (name, f, a, b)


def test_numeric_array_messages_fall_back_to_pymavlink():
    assert lite_decoder(mavlink2.MAVLINK_MSG_ID_HOME_POSITION) is None  # q is float[4]


# ------------------------------------------------------------ cold path from the header
def test_unhandled_messages_are_counted_not_decoded_and_bad_crc_is_malformed(vehicle_link, monkeypatch):
    link, s, dest = vehicle_link
    decoded = []
    real = link.inbound.rx.decode
    monkeypatch.setattr(link.inbound.rx, "decode", lambda b: decoded.append(b) or real(b))
    mav = _mav()
    att = mavlink2.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
    sys_status = mavlink2.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 100, 80, 0, 0, 0, 0, 0, 0).pack(mav)
    bad = bytearray(att); bad[12] ^= 0x01  # payload bit flip: the CRC no longer matches
    unknown = bytes([0xFD, 1, 0, 0, 0, 1, 1, 0x39, 0x30, 0x00, 7]) + b"\x00\x00"  # msgid 12345
    for d in (att, att, sys_status, bytes(bad), unknown):
        s.sendto(d, dest)
    s.sendto(_lpn(mav, 77), dest)  # sent last: once it is in, everything before it is too
    got = _poll_until(link, "the position after the cold frames", lambda g: any(p.time_boot_ms == 77 for p in g["pos"]))
    assert link.counters.per_msg_in.get("ATTITUDE") == 2
    assert link.counters.per_msg_in.get("SYS_STATUS") == 1
    reasons = [e.reason for e in got["events"] if isinstance(e, Malformed)]
    assert any("CRC" in r and "msgID 30" in r for r in reasons), reasons
    assert any("unknown message id 12345" in r for r in reasons), reasons
    assert decoded == []  # nothing went through pymavlink's decoder


def test_handled_cold_messages_v1_frames_and_a_wrong_length_byte(vehicle_link):
    link, s, dest = vehicle_link
    mav = _mav()
    txt = mavlink2.MAVLink_statustext_message(4, b"hello", 0, 0).pack(mav)
    wrong_len = bytearray(txt); wrong_len[1] -= 1  # header length disagrees with the frame
    v1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    v1_txt = mavlink2.MAVLink_statustext_message(5, b"from v1", 0, 0).pack(v1, force_mavlink1=True)
    assert v1_txt[0] == 0xFE
    for d in (bytes(wrong_len), v1_txt, txt):
        s.sendto(d, dest)
    got = _poll_until(link, "two STATUSTEXT", lambda g: sum(isinstance(e, StatusText) for e in g["events"]) >= 2)
    texts = [(e.severity, e.text) for e in got["events"] if isinstance(e, StatusText)]
    assert texts == [(5, "from v1"), (4, "hello")]  # the corrupted copy never became an event
    assert any(isinstance(e, Malformed) for e in got["events"])


# ------------------------------------------------------------ the per-poll position scan
def test_scan_splits_positions_from_the_rest_and_matches_the_plain_decoder():
    rng = np.random.default_rng(3)
    mavs = [_mav(s) for s in range(1, 9)]
    datas, want = [], []
    for k in range(60):
        m = mavs[k % 8]
        r = k % 5
        if r == 0:
            datas.append(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(m))
        elif r == 1:
            d = bytearray(_lpn(m, k)); d[14] ^= 0x10; datas.append(bytes(d))  # bad CRC, still "hot"
        else:
            v = (0.0, 0.0, 0.0) if r == 2 else tuple(rng.normal(0, 1, 3))  # r == 2: truncated payload
            datas.append(_lpn(m, k, *rng.normal(0, 10, 3), v=v))
            want.append(k)
    st = codec.DecodeStats()
    pb, other = codec.decode_lpn_datagrams(datas, [float(i) for i in range(60)], stats=st)
    assert other == list(range(0, 60, 5))
    assert st.crc_errors == 12 and st.length_errors == 0
    assert pb.time_boot_ms.tolist() == want and pb.t_recv_s.tolist() == [float(k) for k in want]
    ref = codec.decode_local_position_ned([d for i, d in enumerate(datas) if i % 5 >= 2], crc="vector")
    np.testing.assert_array_equal(pb.xyz, ref.xyz)
    rx = mavlink2.MAVLink(None)
    msgs = [rx.decode(bytearray(datas[k])) for k in want]
    np.testing.assert_array_equal(pb.xyz, [[m.x, m.y, m.z] for m in msgs])
    assert pb.sysid.tolist() == [m.get_srcSystem() for m in msgs]


def test_positions_in_multi_frame_datagrams_keep_arrival_order_with_signing():
    link = PymavlinkLink(["udpin:127.0.0.1:0"], signing_key=KEY, accept_unsigned=False).open()
    port = int(link.local_addresses()[0].rsplit(":", 1)[1])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    dest = ("127.0.0.1", port)
    try:
        mav = _mav(1, KEY)
        s.sendto(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 0, 4, 3).pack(mav), dest)
        wait_heartbeats(link, [1], 5.0)
        # one stream, increasing signing timestamps: t=1 alone, t=2 + t=3 bundled, t=4 alone
        f = [_lpn(mav, t) for t in (1, 2, 3, 4)]
        s.sendto(f[0], dest)
        s.sendto(f[1] + f[2], dest)
        s.sendto(f[3], dest)
        got = _poll_until(link, "4 positions", lambda g: len(g["pos"]) >= 4, step_timeout=0.2)
        assert [p.time_boot_ms for p in got["pos"]] == [1, 2, 3, 4]
        assert link.counters.signature_failures == 0
    finally:
        link.close()
        s.close()


# ------------------------------------------------------------ send through bound targets
def test_send_errors_are_counted_never_raised_and_the_tap_still_sees_every_frame(vehicle_link):
    link, s, _dest = vehicle_link
    seen = []
    link.on_frame = lambda d, sid, data, t: seen.append((d, sid, data))
    sendto, peer = link.routes.targets[1]

    def refuse(data, p):
        raise BlockingIOError("send buffer full")
    link.routes.targets[1] = (refuse, peer)
    before = link.counters.snapshot()
    assert link.send_setpoints(SetpointBatch.make([1], 0x0C3F, acceleration=[[0, 0, 1]])) == 0
    after = link.counters.snapshot()
    assert after["send_errors"] == before["send_errors"] + 1
    assert (after["frames_out"], after["bytes_out"]) == (before["frames_out"], before["bytes_out"])
    link.routes.targets[1] = (sendto, peer)
    assert link.send_setpoints(SetpointBatch.make([1], 0x0C3F, acceleration=[[0, 0, 2]])) == 1
    outs = [data for d, _, data in seen if d == "out"]
    assert len(outs) == 2
    assert [mavlink2.MAVLink(None).decode(bytearray(o)).afz for o in outs] == [1.0, 2.0]
    s.settimeout(2.0)
    data, _ = s.recvfrom(65535)
    assert data == outs[1]  # only the second one reached the vehicle, byte for byte what was tapped
    assert link.counters.bytes_out == before["bytes_out"] + len(outs[1])


def test_a_vehicle_that_moves_gets_its_setpoints_at_the_new_address(vehicle_link):
    link, _s, dest = vehicle_link
    s2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s2.bind(("127.0.0.1", 0))
    s2.settimeout(2.0)
    try:
        s2.sendto(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 6 << 16, 4, 3).pack(_mav()), dest)
        until(lambda: link.vehicles()[1].address.endswith(f":{s2.getsockname()[1]}"), lambda: link.poll(0.05),
              what="the route to follow the new port")
        link.send_setpoints(SetpointBatch.make([1], 0x0C3F, acceleration=[[0, 0, 3]]))
        data, _ = s2.recvfrom(65535)
        assert mavlink2.MAVLink(None).decode(bytearray(data)).afz == 3.0
    finally:
        s2.close()


def test_scan_and_vectorised_poll_decoders_agree_above_the_crossover():
    rng = np.random.default_rng(11)
    n = codec.VECTOR_DECODE_MIN_ROWS + 40
    datas = []
    for k in range(n):
        m = _mav(k % 255 + 1)
        if k % 7 == 0:
            datas.append(mavlink2.MAVLink_attitude_message(k, 0, 0, 0, 0, 0, 0).pack(m))
        elif k % 11 == 0:
            d = bytearray(_lpn(m, k)); d[20] ^= 0x04; datas.append(bytes(d))
        else:
            datas.append(_lpn(m, k, *rng.normal(0, 10, 3), v=(0.0, 0.0, 0.0) if k % 3 else (1.0, 2.0, 3.0)))
    t = [0.5 * k for k in range(n)]
    st_v, st_s = codec.DecodeStats(), codec.DecodeStats()
    pv, ov = codec.decode_lpn_datagrams(datas, t, stats=st_v)
    ps, os_ = codec._lpn_scan(datas, t, None, True, st_s, True)
    assert ov == os_ == [k for k in range(n) if k % 7 == 0]
    assert st_v == st_s and st_v.crc_errors == sum(1 for k in range(n) if k % 7 and k % 11 == 0)
    for f in ("sysid", "time_boot_ms", "xyz", "t_recv_s"):
        np.testing.assert_array_equal(getattr(pv, f), getattr(ps, f))


@pytest.fixture(params=[12, 48], ids=["rows-encoder", "numpy-encoder"])
def fleet_link(request, monkeypatch):
    """A link on one udpin socket and n raw-socket vehicles (sysids 1..n), each on its own port;
    the batched send is used from 1 vehicle (n = 12 exercises the row encoder's buffer)."""
    import swarm_mav.link.pymavlink as pm

    monkeypatch.setattr(pm, "_BATCH_MIN", 1)
    n = request.param
    link = PymavlinkLink(["udpin:127.0.0.1:0"]).open()
    port = int(link.local_addresses()[0].rsplit(":", 1)[1])
    socks = []
    for sid in range(1, n + 1):
        v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        v.bind(("127.0.0.1", 0))
        v.settimeout(2.0)
        v.sendto(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 6 << 16, 4, 3).pack(_mav(sid)), ("127.0.0.1", port))
        socks.append(v)
    wait_heartbeats(link, list(range(1, n + 1)), 5.0)
    yield link, socks
    link.close()
    for v in socks:
        v.close()


def _batch(n, k):
    sids = np.r_[5, 1, n, np.setdiff1d(np.arange(1, n + 1), [1, 5, n])]
    acc = np.column_stack([np.arange(n) * 0.1 + k, -np.arange(n, dtype=float), np.full(n, 0.5)])
    return sids, acc, SetpointBatch.make(sids, 0x0C3F, acceleration=acc, time_boot_ms=100 + k)


@pytest.mark.skipif(not mmsg.available(), reason="sendmmsg needs 64-bit Linux")
def test_batched_send_delivers_each_vehicle_exactly_the_per_datagram_frames(fleet_link):
    link, socks = fleet_link
    n = len(socks)
    assert link.routes.batch_index[1:n + 1].tolist() == [0] * n  # all behind the one batching socket
    seen = []
    link.on_frame = lambda d, sid, data, t: seen.append((sid, data)) if d == "out" else None
    sids, acc, b = _batch(n, 0)
    seq0 = link._seq
    want = codec.encode_setpoint_frames(b, seq0=seq0, src_system=255, src_component=190)
    before = link.counters.snapshot()
    assert link.send_setpoints(b) == n
    assert seen == list(zip(sids.tolist(), want))  # the tap: every frame, batch order
    for row, sid in enumerate(sids.tolist()):
        data, _ = socks[sid - 1].recvfrom(65535)
        assert data == want[row]
        m = mavlink2.MAVLink(None).decode(bytearray(data))
        assert m.target_system == sid and (m.afx, m.afy, m.afz) == pytest.approx(tuple(acc[row]))
    after = link.counters.snapshot()
    assert after["frames_out"] - before["frames_out"] == n
    assert after["bytes_out"] - before["bytes_out"] == sum(map(len, want))


@pytest.mark.skipif(not mmsg.available(), reason="sendmmsg needs 64-bit Linux")
def test_batched_send_counts_a_failed_datagram_and_still_sends_the_rest(fleet_link, monkeypatch):
    import ctypes
    import errno

    link, socks = fleet_link
    n = len(socks)
    real = mmsg._sendmmsg
    size = ctypes.sizeof(mmsg._mmsghdr)
    calls = []

    def flaky(fd, addr, count, flags):  # at most 4 per call, and the 7th datagram of the batch fails
        first = (addr - ctypes.addressof(link.routes.batchers[0].batch._msgs)) // size
        calls.append(first)
        if first == 6:
            ctypes.set_errno(errno.EAGAIN)
            return -1
        return real(fd, addr, min(count, 4, 6 - first if first < 6 else count), flags)
    monkeypatch.setattr(mmsg, "_sendmmsg", flaky)
    sids, _acc, b = _batch(n, 1)
    want = codec.encode_setpoint_frames(b, seq0=link._seq, src_system=255, src_component=190)
    before = link.counters.snapshot()
    assert link.send_setpoints(b) == n - 1
    after = link.counters.snapshot()
    assert after["send_errors"] - before["send_errors"] == 1
    assert after["bytes_out"] - before["bytes_out"] == sum(map(len, want)) - len(want[6])
    assert calls == [0, 4, 6] + list(range(7, n, 4))
    for row, sid in enumerate(sids.tolist()):
        if row == 6:
            continue
        data, _ = socks[sid - 1].recvfrom(65535)
        assert data == want[row]
    socks[sids[6] - 1].settimeout(0.05)
    with pytest.raises(TimeoutError):
        socks[sids[6] - 1].recvfrom(65535)


@pytest.mark.skipif(not mmsg.available(), reason="sendmmsg needs 64-bit Linux")
def test_batched_send_signs_every_frame(monkeypatch):
    import swarm_mav.link.pymavlink as pm

    monkeypatch.setattr(pm, "_BATCH_MIN", 1)
    link = PymavlinkLink(["udpin:127.0.0.1:0"], signing_key=KEY).open()
    port = int(link.local_addresses()[0].rsplit(":", 1)[1])
    socks = []
    try:
        for sid in (1, 2, 3):
            v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            v.bind(("127.0.0.1", 0))
            v.settimeout(2.0)
            v.sendto(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 0, 4, 3).pack(_mav(sid, KEY)), ("127.0.0.1", port))
            socks.append(v)
        wait_heartbeats(link, [1, 2, 3], 5.0)
        assert link.routes.batch_index[1:4].tolist() == [0, 0, 0]
        three = SetpointBatch.make([3, 1, 2], 0x0C3F, acceleration=[[0, 0, 3], [0, 0, 1], [0, 0, 2]])
        assert link.send_setpoints(three) == 3
        stamps = []
        for sid, v in zip((1, 2, 3), socks):
            data, _ = v.recvfrom(65535)
            assert codec.verify_signature(KEY, data)
            rx = mavlink2.MAVLink(None)  # fresh per frame: they were signed in batch order 3, 1, 2
            rx.signing.secret_key = KEY  # pymavlink checks the signature (and raises on a bad one)
            m = rx.decode(bytearray(data))
            assert (m.target_system, m.afz) == (sid, float(sid))
            stamps.append(int.from_bytes(data[-12:-6], "little"))
        assert len(set(stamps)) == 3  # one signing timestamp per frame
    finally:
        link.close()
        for v in socks:
            v.close()


@pytest.mark.skipif(not mmsg.available(), reason="recvmmsg needs 64-bit Linux")
def test_recvmmsg_and_recvfrom_polls_give_the_same_result():
    rng = np.random.default_rng(8)
    vehicles = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    for v in vehicles:
        v.bind(("127.0.0.1", 0))
    script = []  # (vehicle index, datagram): more than one recvmmsg call's worth, all kinds mixed
    for k in range(150):
        i = k % 3
        m = _mav(i + 1)
        r = (k // 3) % 6  # every vehicle sends every kind
        if r == 0:
            script.append((i, mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 6 << 16, 4, 3).pack(m)))
        elif r == 1:
            script.append((i, rng.integers(0, 256, int(rng.integers(1, 90)), dtype=np.uint8).tobytes()))
        elif r == 2:
            script.append((i, mavlink2.MAVLink_attitude_message(k, 0, 0, 0, 0, 0, 0).pack(m)))
        else:
            script.append((i, _lpn(m, k, *rng.normal(0, 5, 3))))
    results = []
    for batch_receive in (True, False):
        link = PymavlinkLink(["udpin:127.0.0.1:0"], batch_receive=batch_receive).open()
        assert (link._receiver is not None) == batch_receive
        dest = ("127.0.0.1", int(link.local_addresses()[0].rsplit(":", 1)[1]))
        calls = []
        if batch_receive:
            tr = link._transports[0]
            tr._bulk = True  # as after a drain of 8 or more: read with recvmmsg from the start
            real_recv = link._receiver.recv
            link._receiver.recv = lambda *a: calls.append(real_recv(*a)) or calls[-1]
        try:
            for i, d in script:
                vehicles[i].sendto(d, dest)
            vehicles[0].sendto(_lpn(_mav(1), 10_000), dest)  # the marker: last datagram sent
            events, pos = [], []

            def step():
                r = link.poll(0.05)
                events.extend(r.events)
                pos.extend(r.positions.to_events())
            until(lambda: any(p.time_boot_ms == 10_000 for p in pos), step, what="the marker position")
            strip = [type(e).__name__ + repr({f: getattr(e, f) for f in e.__slots__ if f != "t_recv_s"})
                     for e in events]
            if batch_receive:
                assert sum(calls) >= len(script) and max(calls) > 1  # recvmmsg read them, several per call
            results.append((strip, [(p.sysid, p.time_boot_ms, p.x, p.y, p.z) for p in pos],
                            {s: v.address for s, v in link.vehicles().items()},
                            {k: v for k, v in link.counters.snapshot().items() if k != "frames_out"}))
        finally:
            link.close()
    for v in vehicles:
        v.close()
    (ev_a, pos_a, addr_a, cnt_a), (ev_b, pos_b, addr_b, cnt_b) = results
    n_lpn = sum(d[7] == 32 for _, d in script if len(d) > 12 and d[0] == 0xFD)
    assert pos_a == pos_b and len(pos_a) == n_lpn + 1
    assert addr_a.keys() == addr_b.keys() == {1, 2, 3}
    assert [a.split(" <- ")[1] for a in addr_a.values()] == [a.split(" <- ")[1] for a in addr_b.values()]
    assert ev_a == ev_b
    n_att = sum(d[7] == 30 for _, d in script if len(d) > 12 and d[0] == 0xFD)
    assert cnt_a == cnt_b and cnt_a["per_msg_in"]["ATTITUDE"] == n_att > 0


@pytest.mark.skipif(not mmsg.available(), reason="recvmmsg needs 64-bit Linux")
def test_udp_drain_switches_to_recvmmsg_on_bursts_and_back_when_traffic_is_thin():
    from swarm_mav.link.endpoints import parse_endpoint
    from swarm_mav.link.transports import BULK_MIN, UdpTransport

    u = UdpTransport(parse_endpoint("udpin:127.0.0.1:0"), 1 << 20)
    u.receiver = mmsg.BatchReceiver()
    used = []
    real = u.receiver.recv
    u.receiver.recv = lambda *a: used.append(real(*a)) or used[-1]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    dest = u.fileobj.getsockname()
    try:
        def burst(k):
            for i in range(k):
                tx.sendto(bytes([i]) * (i + 1), dest)
            d, p, t = [], [], []
            deadline = time.monotonic() + 2.0
            while len(d) < k and time.monotonic() < deadline:
                u.collect(d, p, t, 10_000)
            assert d == [bytes([i]) * (i + 1) for i in range(k)] and set(p) == {tx.getsockname()}
            return d
        burst(BULK_MIN)  # read by recvfrom; big enough to switch
        assert used == [] and u._bulk
        burst(3 * BULK_MIN)
        assert sum(used) == 3 * BULK_MIN  # read by recvmmsg
        burst(1)  # thin: back to recvfrom for the next drain
        assert not u._bulk
        n = len(used)
        burst(2)
        assert len(used) == n
    finally:
        tx.close()
        u.close()
