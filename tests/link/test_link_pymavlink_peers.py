"""PymavlinkLink against real pymavlink peers (mavutil connections on 127.0.0.1 acting as vehicles)."""

import os

os.environ.setdefault("MAVLINK20", "1")

import hashlib
import math
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

import swarm_mav.link as link_api
from swarm_mav.errors import LinkError, LinkTimeout
from swarm_mav.link import (
    CommandAck,
    ExtendedState,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    Malformed,
    Origin,
    ParamValue,
    SetpointBatch,
    StatusText,
    Timesync,
    wait_heartbeats,
)
from swarm_mav.link.masks import px4_custom_mode
from swarm_mav.link.pymavlink import PymavlinkLink

KEY = hashlib.sha256(b"peer test key").digest()


def until(cond, timeout_s=5.0, what="condition", step=None):
    """Wait on a condition with a deadline (step() is called between checks, e.g. link.poll)."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        if step is not None:
            step()
        else:
            time.sleep(0.002)


class Peer:
    """A pymavlink 'vehicle' on its own socket."""

    def __init__(self, conn_str, sysid, autopilot="px4", key=None):
        self.c = mavutil.mavlink_connection(conn_str, source_system=sysid, source_component=1)
        self.sysid = sysid
        self.inbox = []
        self.autopilot = {"px4": 12, "ardupilot": 3}[autopilot]
        if key is not None:
            self.c.setup_signing(key, sign_outgoing=True)

    def hb(self, custom_mode=0, base_mode=0x1D):
        self.c.mav.heartbeat_send(2, self.autopilot, base_mode, custom_mode, 3)

    def pos(self, t_ms, x, y, z, v=(0.5, -0.5, 0.1)):
        self.c.mav.local_position_ned_send(t_ms, x, y, z, *v)

    def pump(self):
        """Move every received message into the inbox (recv_match with a type drops the others)."""
        while True:
            m = self.c.recv_match(blocking=False)
            if m is None:
                return
            self.inbox.append(m)

    def take(self, typ):
        got = [m for m in self.inbox if m.get_type() == typ]
        self.inbox = [m for m in self.inbox if m.get_type() != typ]
        return got

    def recv(self, typ, timeout_s=3.0, step=None):
        def cond():
            self.pump()
            return self.take(typ)
        return until(cond, timeout_s, f"{typ} at sysid {self.sysid}", step)

    def close(self):
        self.c.close()


@pytest.fixture
def shared():
    """One link on one udpin port with three vehicles sending to it (PX4 SITL style)."""
    link = PymavlinkLink(["udpin:127.0.0.1:0"]).open()
    port = int(link.local_addresses()[0].rsplit(":", 1)[1])
    peers = [Peer(f"udpout:127.0.0.1:{port}", s, "px4" if s != 3 else "ardupilot") for s in (1, 2, 3)]
    for p in peers:
        p.hb(px4_custom_mode(4, 3) if p.autopilot == 12 else 4)
    wait_heartbeats(link, [1, 2, 3], 5.0)
    yield link, peers
    link.close()
    for p in peers:
        p.close()


def test_public_api_is_pinned():
    assert set(link_api.__all__) >= {"open_link", "Link", "PollResult", "PositionBatch", "SetpointBatch",
                                     "Heartbeat", "MissionFrame", "parse_endpoint", "link_budget"}
    for name in link_api.__all__:
        assert hasattr(link_api, name), name
    link = link_api.open_link("pymavlink", ["udpin:127.0.0.1:0"])
    assert isinstance(link, link_api.Link)
    with pytest.raises(LinkError, match="unknown link backend"):
        link_api.open_link("dronekit", [])


def test_discovery_flavours_modes_and_positions(shared):
    link, peers = shared
    v = link.vehicles()
    assert sorted(v) == [1, 2, 3]
    assert (v[1].autopilot, v[1].mode, v[3].autopilot, v[3].mode) == ("px4", "AUTO_LOITER", "ardupilot", "GUIDED")
    assert not v[1].armed
    truth = {}
    for k, p in enumerate(peers):
        for j in range(4):
            truth[(p.sysid, 1000 + j)] = (k + 0.25 * j, -k, -5.0 - j)
            p.pos(1000 + j, *truth[(p.sysid, 1000 + j)])
    got = []
    until(lambda: len(got) >= 12, step=lambda: got.extend(link.poll(0.05).positions.to_events()), what="12 positions")
    for e in got:
        np.testing.assert_allclose((e.x, e.y, e.z), truth[(e.sysid, e.time_boot_ms)], rtol=1e-6)
    assert not hasattr(got[0], "vx")  # velocity is deliberately not carried
    # latest(): the newest sample per vehicle
    peers[0].pos(2000, 9.0, 9.0, -9.0)
    peers[0].pos(1500, 1.0, 1.0, -1.0)  # arrives later but is older
    batch = until(lambda: (lambda r: r if len(r.positions) == 2 else None)(link.poll(0.05)), what="two samples")
    last = batch.positions.latest()
    assert last.time_boot_ms.tolist() == [2000] and last.xyz[0].tolist() == [9.0, 9.0, -9.0]


def test_heartbeat_mode_and_armed_decoding(shared):
    link, peers = shared
    peers[0].hb(px4_custom_mode(6), base_mode=0x91)  # armed in OFFBOARD, as PX4 SIH reports
    peers[2].hb(17, base_mode=0x89)  # ArduCopter BRAKE, armed
    hbs = {}
    until(lambda: {1, 3} <= set(hbs), step=lambda: hbs.update(
        {e.sysid: e for e in link.poll(0.05).events if isinstance(e, Heartbeat)}), what="heartbeats")
    assert (hbs[1].mode, hbs[1].armed, hbs[1].autopilot) == ("OFFBOARD", True, "px4")
    assert (hbs[3].mode, hbs[3].armed) == ("BRAKE", True)
    assert link.vehicles()[1].armed and link.vehicles()[1].mode == "OFFBOARD"


def test_commands_are_encoded_per_flavour_and_acks_come_back(shared):
    link, peers = shared
    px4, apm = peers[0], peers[2]
    link.set_mode(1, "OFFBOARD")
    m = px4.recv("COMMAND_LONG")[0]
    assert (m.command, m.param1, m.param2, m.param3, m.target_system) == (176, 1, 6, 0, 1)
    link.set_mode(3, "GUIDED")
    m = apm.recv("COMMAND_LONG")[0]
    assert (m.command, m.param1, m.param2) == (176, 1, 4)
    # PX4 armed -> base_mode 129, as MAVSDK sends it
    px4.hb(px4_custom_mode(4, 3), base_mode=0x9D)
    until(lambda: link.vehicles()[1].armed, step=lambda: link.poll(0.05), what="armed heartbeat")
    link.set_mode(1, "OFFBOARD")
    assert px4.recv("COMMAND_LONG")[0].param1 == 129
    link.arm(3)
    m = apm.recv("COMMAND_LONG")[0]
    assert (m.command, m.param1, m.param2) == (400, 1, 0)
    link.takeoff(3, 5.0)
    assert apm.recv("COMMAND_LONG")[0].param7 == 5.0
    # PX4 takeoff altitude is AMSL: NaN until home is known, then home + alt
    link.takeoff(1, 2.5)
    assert math.isnan(px4.recv("COMMAND_LONG")[0].param7)
    px4.c.mav.home_position_send(-353632610, 1491652300, 584000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
    until(lambda: any(isinstance(e, HomePosition) for e in link.poll(0.05).events), what="HOME_POSITION")
    link.takeoff(1, 2.5)
    assert px4.recv("COMMAND_LONG")[0].param7 == pytest.approx(586.5)
    link.set_message_interval(2, 32, 50.0)
    m = peers[1].recv("COMMAND_LONG")[0]
    assert (m.command, m.param1, m.param2) == (511, 32, 20000)
    link.request_message(2, 242)
    assert peers[1].recv("COMMAND_LONG")[0].param1 == 242
    with pytest.raises(LinkError, match="unknown ArduCopter mode"):
        link.set_mode(3, "OFFBOARD")
    with pytest.raises(LinkError, match="sysid 9 has not been discovered"):
        link.arm(9)
    apm.c.mav.command_ack_send(400, 4)
    acks = until(lambda: [e for e in link.poll(0.05).events if isinstance(e, CommandAck)], what="ack")
    assert (acks[0].sysid, acks[0].command, acks[0].result) == (3, 400, 4)


def test_setpoints_are_routed_to_each_vehicle_and_nan_is_refused(shared):
    link, peers = shared
    sids = np.array([3, 1, 2])
    acc = np.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0], [-1.0, -2.0, -3.0]])
    b = SetpointBatch.make(sids, 0x0C3F, acceleration=acc, time_boot_ms=1234)
    assert link.send_setpoints(b) == 3
    for p in peers:
        got = p.recv("SET_POSITION_TARGET_LOCAL_NED")
        assert len(got) == 1  # each vehicle gets only its own
        m = got[0]
        row = int(np.nonzero(sids == p.sysid)[0][0])
        assert (m.target_system, m.type_mask, m.coordinate_frame, m.time_boot_ms) == (p.sysid, 0x0C3F, 1, 1234)
        np.testing.assert_allclose((m.afx, m.afy, m.afz), acc[row], rtol=1e-6)
    before = link.counters.frames_out
    bad = acc.copy()
    bad[1, 2] = np.nan
    with pytest.raises(LinkError, match="sysid 1 afz=nan"):
        link.send_setpoints(SetpointBatch.make(sids, 0x0C3F, acceleration=bad))
    with pytest.raises(LinkError, match=r"sysid \[7\]"):
        link.send_setpoints(SetpointBatch.make([1, 7], 0x0C3F))
    assert link.counters.frames_out == before  # nothing went out
    link.send_heartbeat()
    for p in peers:  # the next thing each vehicle sees is the heartbeat, not a stray setpoint
        assert p.recv("HEARTBEAT")
        assert p.take("SET_POSITION_TARGET_LOCAL_NED") == []


def test_cold_messages_become_typed_events(shared):
    link, peers = shared
    p = peers[1]
    p.c.mav.global_position_int_send(777, -353632610, 1491652300, 589000, 5000, 0, 0, 0, 0)
    p.c.mav.gps_global_origin_send(-353632000, 1491650000, 584000)
    p.c.mav.statustext_send(3, b"PreArm: Need Position Estimate")
    p.c.mav.extended_sys_state_send(0, 2)
    p.c.mav.timesync_send(55, 66)
    p.c.mav.param_value_send(b"COM_OF_LOSS_T", 1.0, 9, 100, 7)
    want = {GlobalPosition, Origin, StatusText, ExtendedState, Timesync, ParamValue}
    ev = {}
    until(lambda: want <= set(ev), step=lambda: ev.update({type(e): e for e in link.poll(0.05).events}),
          what="all cold events")
    g = ev[GlobalPosition]
    assert (g.sysid, g.time_boot_ms, g.lat_deg, g.alt_m, g.relative_alt_m) == (2, 777, -35.363261, 589.0, 5.0)
    assert ev[Origin].lon_deg == pytest.approx(149.165)
    assert ev[StatusText].text == "PreArm: Need Position Estimate" and ev[StatusText].severity == 3
    assert ev[ExtendedState].landed_state == 2
    assert (ev[Timesync].tc1, ev[Timesync].ts1) == (55, 66)
    assert (ev[ParamValue].name, ev[ParamValue].value, ev[ParamValue].count) == ("COM_OF_LOSS_T", 1.0, 100)


def test_garbage_never_raises_and_is_counted(shared):
    link, peers = shared
    port = int(link.local_addresses()[0].rsplit(":", 1)[1])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(0)
    good = mavlink2.MAVLink_local_position_ned_message(5, 1.0, 2.0, 3.0, 0, 0, 0).pack(
        mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))
    sent = 0
    for k in range(300):
        kind = k % 4
        if kind == 0:
            d = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        elif kind == 1:
            d = bytearray(good); d[int(rng.integers(1, len(d)))] ^= 0xFF; d = bytes(d)
        elif kind == 2:
            d = bytearray(hb); d[int(rng.integers(10, len(d)))] ^= 0x55; d = bytes(d)
        else:
            d = b"\xfd" + rng.integers(0, 256, 20, dtype=np.uint8).tobytes()
        s.sendto(d, ("127.0.0.1", port))
        sent += 1
    s.sendto(good, ("127.0.0.1", port))
    got = []
    until(lambda: any(e.time_boot_ms == 5 for e in got), step=lambda: got.extend(link.poll(0.05).positions.to_events()),
          what="the good frame after the garbage")
    assert link.counters.malformed >= 200  # nearly every mutated datagram is caught
    r = link.poll(0)
    assert sum(isinstance(e, Malformed) for e in r.events) <= 16
    s.close()


def test_frame_tap_sees_every_frame_in_and_out(shared):
    link, peers = shared
    seen = []
    link.on_frame = lambda d, sid, data, t: seen.append((d, sid, data))
    link.send_setpoints(SetpointBatch.make([1, 2], 0x0C3F))
    peers[0].pos(1, 0.0, 0.0, 0.0)
    peers[2].hb(4)
    until(lambda: sum(d == "in" for d, _, _ in seen) >= 2, step=lambda: link.poll(0.05), what="2 frames in")
    outs = [x for x in seen if x[0] == "out"]
    assert [sid for _, sid, _ in outs] == [1, 2]
    assert mavlink2.MAVLink(None).decode(bytearray(outs[1][2])).target_system == 2
    ins = {sid: data for d, sid, data in seen if d == "in"}
    assert mavlink2.MAVLink(None).decode(bytearray(ins[1])).get_type() == "LOCAL_POSITION_NED"
    assert link.counters.frames_out >= 2 and link.counters.bytes_in > 0


def test_signing_outgoing_verified_by_pymavlink_and_bad_incoming_dropped():
    link = PymavlinkLink(["udpin:127.0.0.1:0"], signing_key=KEY, link_id=3).open()
    port = int(link.local_addresses()[0].rsplit(":", 1)[1])
    good = Peer(f"udpout:127.0.0.1:{port}", 1, key=KEY)
    wrong = Peer(f"udpout:127.0.0.1:{port}", 2, key=hashlib.sha256(b"wrong").digest())
    try:
        good.hb()
        wait_heartbeats(link, [1], 5.0)
        # pymavlink with the same key accepts our signed setpoints and commands
        good.c.mav.signing.allow_unsigned_callback = lambda mav, msgid: False
        link.send_setpoints(SetpointBatch.make([1], 0x0C3F, acceleration=[[0, 0, 1]]))
        link.arm(1)
        assert good.recv("SET_POSITION_TARGET_LOCAL_NED")[0].afz == 1.0
        assert good.recv("COMMAND_LONG")[0].command == 400
        assert good.c.mav.signing.goodsig_count >= 2 and good.c.mav.signing.badsig_count == 0
        # a vehicle signing with the wrong key is never discovered and its positions are dropped
        for k in range(5):
            wrong.hb()
            wrong.pos(k, 1.0, 1.0, 1.0)
        good.pos(99, 2.0, 2.0, 2.0)
        got = []
        until(lambda: any(e.time_boot_ms == 99 for e in got),
              step=lambda: got.extend(link.poll(0.05).positions.to_events()), what="good position")
        until(lambda: link.counters.signature_failures >= 10, step=lambda: link.poll(0.05), what="10 bad signatures")
        assert 2 not in link.vehicles() and all(e.sysid == 1 for e in got)
    finally:
        link.close(); good.close(); wrong.close()


def test_udpout_tcp_and_tcpin_transports():
    # udpout: the vehicle listens; our first heartbeat tells it where we are
    veh = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=4, source_component=1)
    vport = veh.port.getsockname()[1]
    with PymavlinkLink([f"udpout:127.0.0.1:{vport}"]) as link:
        until(lambda: veh.recv_match(type="HEARTBEAT", blocking=False), what="GCS heartbeat at vehicle")
        veh.mav.heartbeat_send(2, 3, 1, 5, 3)
        wait_heartbeats(link, [4], 5.0)
        assert link.vehicles()[4].mode == "LOITER"
        link.send_setpoints(SetpointBatch.make([4], 0x0DC7, velocity=[[1, 0, 0]]))
        assert until(lambda: veh.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=False)).vx == 1.0
    veh.close()
    # tcp: ArduPilot SITL style, the vehicle is the server
    srv = socket.create_server(("127.0.0.1", 0))
    sport = srv.getsockname()[1]
    with PymavlinkLink([f"tcp:127.0.0.1:{sport}"]) as link:
        conn, _ = srv.accept()
        mav = mavlink2.MAVLink(None, srcSystem=5, srcComponent=1)
        stream = mavlink2.MAVLink_heartbeat_message(2, 3, 1, 4, 3, 3).pack(mav)
        for k in range(3):
            mav.seq = k + 1
            stream += mavlink2.MAVLink_local_position_ned_message(k, float(k), 0.0, -1.0, 0, 0, 0).pack(mav)
        for k in range(0, len(stream), 9):  # dribble the stream in odd-sized pieces
            conn.sendall(stream[k:k + 9])
        _, early = wait_heartbeats(link, [5], 5.0)  # positions polled while waiting come back too
        got = early.to_events()
        until(lambda: len(got) == 3 or got.extend(link.poll(0.05).positions.to_events()), what="tcp positions")
        assert [e.x for e in got] == [0.0, 1.0, 2.0]
        link.send_setpoints(SetpointBatch.make([5], 0x0C3F, acceleration=[[0, 1, 0]]))
        conn.settimeout(3.0)
        rx = mavlink2.MAVLink(None)
        msgs = []
        until(lambda: [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
              or msgs.extend(rx.parse_buffer(conn.recv(4096)) or []), what="tcp setpoint")
        conn.close()
    srv.close()
    # tcpin: we listen, the vehicle connects (mavutil tcp client)
    with PymavlinkLink(["tcpin:127.0.0.1:0"]) as link:
        port = int(link.local_addresses()[0].rsplit(":", 1)[1])
        veh = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=6, source_component=1)
        veh.mav.heartbeat_send(2, 12, 0x1D, px4_custom_mode(6), 3)
        wait_heartbeats(link, [6], 5.0)
        link.disarm(6)
        assert until(lambda: veh.recv_match(type="COMMAND_LONG", blocking=False)).param1 == 0
        veh.close()


def test_wait_heartbeats_names_the_silent_vehicle_and_bad_connect():
    with PymavlinkLink(["udpin:127.0.0.1:0"]) as link:
        with pytest.raises(LinkTimeout, match=r"vehicle alpha \(sysid 7\)"):
            wait_heartbeats(link, [7], 0.2, names={7: "alpha"})
        assert len(link.poll(0)) == 0  # non-blocking at 0 with nothing there
    s = socket.create_server(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(LinkError, match=f"tcp:127.0.0.1:{port}"):
        PymavlinkLink([f"tcp:127.0.0.1:{port}"]).open()
