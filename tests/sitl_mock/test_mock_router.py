"""`sitl-mock --router`: a network of vehicles behind one UDP socket, as a MAVLink router serves one.

A ground station (pymavlink's own parser) sees every vehicle from one address, several frames to a
datagram, none over an Ethernet MTU; a datagram of frames for several vehicles reaches exactly the
vehicles its frames name (target_system), and a bad --router is a one-line error."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_mock import MockConfig, MockFleet, free_udp_ports
from sitl_mock.router import MAX_DATAGRAM
from tests.sitl_mock.mock_helpers import RawGCS

N = 40
ARM = 400  # MAV_CMD_COMPONENT_ARM_DISARM


def _collect(gcs: RawGCS, until, timeout_s: float = 10.0) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while not until():
        assert time.monotonic() < deadline, "the router mock did not send what was expected in time"
        gcs._recv(5.0)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_router_packs_a_network_behind_one_socket_and_routes_by_target(autopilot: str) -> None:
    gcs = RawGCS(free_udp_ports(1)[0])
    port = gcs.sock.getsockname()[1]
    try:
        with MockFleet(MockConfig(vehicles=N, autopilot=autopilot, gcs_port=port, router=True, prearm_s=0,
                                  speedup=2.0)):
            senders: dict[int, set] = {}

            def heard_all() -> bool:
                for msg in gcs.pending:
                    senders.setdefault(msg.get_srcSystem(), set()).add(gcs.addr)
                gcs.pending.clear()
                return len(senders) == N
            _collect(gcs, heard_all)
            assert sorted(senders) == list(range(1, N + 1))
            assert len(set().union(*senders.values())) == 1  # one socket for the whole network
            sizes = [len(d) for d in gcs.datagrams]
            assert max(sizes) <= MAX_DATAGRAM
            per_datagram = [len({m.get_srcSystem() for m in gcs.mav.parse_buffer(d) or []}) for d in gcs.datagrams]
            assert max(per_datagram) > 10  # many vehicles' frames in one datagram, parsed by pymavlink

            # one datagram, two commands for two vehicles: each answers, and only those two
            mav = gcs.mav
            blob = b"".join(mav.command_long_encode(s, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav) for s in (3, 17))
            gcs.sock.sendto(blob, gcs.addr)
            acks: set[int] = set()

            def acked() -> bool:
                for msg in gcs.pending:
                    if msg.get_type() == "COMMAND_ACK" and msg.command == ARM:
                        acks.add(msg.get_srcSystem())
                gcs.pending.clear()
                return len(acks) >= 2
            _collect(gcs, acked)
            armed: dict[int, bool] = {}

            def beats() -> bool:
                for msg in gcs.pending:
                    if msg.get_type() == "HEARTBEAT":
                        armed[msg.get_srcSystem()] = bool(msg.base_mode & 0x80)
                gcs.pending.clear()
                return len(armed) == N
            _collect(gcs, beats)
            assert acks == {3, 17}
            assert sorted(s for s, a in armed.items() if a) == [3, 17]
    finally:
        gcs.close()


def test_router_setpoints_for_many_vehicles_in_one_datagram_each_reach_their_vehicle() -> None:
    gcs = RawGCS(free_udp_ports(1)[0])
    port = gcs.sock.getsockname()[1]
    n = 6
    try:
        with MockFleet(MockConfig(vehicles=n, gcs_port=port, router=True, lockstep=True)) as fleet:
            _collect(gcs, lambda: gcs.addr is not None)
            mav = gcs.mav
            # a position target per vehicle, all in one datagram: PX4 takes it as the vehicle's target
            targets = {s: (float(s), -2.0 * s, -5.0) for s in range(1, n + 1)}
            blob = b"".join(mav.set_position_target_local_ned_encode(
                0, s, 1, 1, 0b110111111000, *targets[s], 0, 0, 0, 0, 0, 0, 0, 0).pack(mav) for s in targets)
            assert len(blob) <= MAX_DATAGRAM
            gcs.sock.sendto(blob, gcs.addr)
            server = fleet.server
            assert server is not None

            def stepped() -> bool:  # the setpoints are applied at the next step
                return server.steps_taken >= 2
            _collect(gcs, stepped)
            with server.lock:
                np.testing.assert_allclose(server.core.sp_pos, np.array([targets[s] for s in range(1, n + 1)]),
                                           atol=1e-5)
    finally:
        gcs.close()


def test_router_on_loopback_sends_a_step_of_the_whole_network_in_one_datagram() -> None:
    """--max-datagram 65000 (what `run` asks of its embedded mock): a step's LOCAL_POSITION_NED of all
    200 vehicles (over an MTU even in step 0's shortest frames) arrive in one datagram of those frames only
    (a stream a datagram: the ground station decodes whole-position datagrams in one pass), parsed by
    pymavlink; a --max-datagram without --router, or beyond a UDP payload, is a one-line error."""
    gcs = RawGCS(free_udp_ports(1)[0])
    port = gcs.sock.getsockname()[1]

    def types(d: bytes) -> list[str]:
        return [m.get_type() for m in gcs.mav.parse_buffer(d) or []]
    try:
        n = 200
        with MockFleet(MockConfig(vehicles=n, gcs_port=port, router=True, lockstep=True, max_datagram=65000)):
            _collect(gcs, lambda: any("LOCAL_POSITION_NED" in types(d) for d in gcs.datagrams))
            first = next(d for d in gcs.datagrams if "LOCAL_POSITION_NED" in types(d))
            msgs = gcs.mav.parse_buffer(first) or []
            assert [m.get_srcSystem() for m in msgs] == list(range(1, n + 1)) and len(first) > MAX_DATAGRAM
            assert set(types(first)) == {"LOCAL_POSITION_NED"}
            assert all(len(set(types(d))) == 1 for d in gcs.datagrams)  # one stream a datagram
    finally:
        gcs.close()
    with pytest.raises(ValueError, match="--max-datagram sizes --router's"):
        MockConfig(vehicles=3, gcs_port=port, max_datagram=65000).validate()
    with pytest.raises(ValueError, match="--max-datagram must be 64..65507"):
        MockConfig(vehicles=3, gcs_port=port, router=True, max_datagram=70000).validate()


def test_router_needs_a_gcs_port() -> None:
    for autopilot in ("px4", "ardupilot"):
        with pytest.raises(ValueError, match="--router .*--gcs-port"):
            MockConfig(vehicles=3, autopilot=autopilot, router=True).validate()


def test_router_setpoint_datagrams_with_a_bad_frame_or_a_foreign_target_take_the_per_frame_path() -> None:
    """Setpoint datagrams are checked in one pass (sitl_mock.router.setpoint_frames): a frame with a
    broken CRC is skipped as garbage and its neighbours still land; a frame for a system that is not
    behind the socket is dropped; target 0 reaches every vehicle."""
    gcs = RawGCS(free_udp_ports(1)[0])
    port = gcs.sock.getsockname()[1]
    n = 4
    try:
        with MockFleet(MockConfig(vehicles=n, gcs_port=port, router=True, lockstep=True)) as fleet:
            _collect(gcs, lambda: gcs.addr is not None)
            mav = gcs.mav

            def sp(target: int, x: float) -> bytes:
                return mav.set_position_target_local_ned_encode(
                    0, target, 1, 1, 0b110111111000, x, -x, -5.0, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
            bad = bytearray(sp(2, 20.0))
            bad[-1] ^= 0xFF  # its CRC
            gcs.sock.sendto(sp(1, 10.0) + bytes(bad) + sp(3, 30.0) + sp(99, 99.0), gcs.addr)
            server = fleet.server
            assert server is not None
            _collect(gcs, lambda: server.steps_taken >= 2)
            with server.lock:
                got = server.core.sp_pos.copy()
                garbage = server.garbage_bytes
            np.testing.assert_allclose(got[[0, 2]], [[10.0, -10.0, -5.0], [30.0, -30.0, -5.0]], atol=1e-5)
            assert np.isnan(got[[1, 3]]).all() and garbage > 0
            steps = server.steps_taken
            gcs.sock.sendto(sp(0, 7.0), gcs.addr)  # target 0: every vehicle behind the router
            _collect(gcs, lambda: server.steps_taken >= steps + 2)
            with server.lock:
                np.testing.assert_allclose(server.core.sp_pos, [[7.0, -7.0, -5.0]] * n, atol=1e-5)
    finally:
        gcs.close()


@pytest.mark.parametrize("max_datagram", [65000, 6000, MAX_DATAGRAM])
def test_router_sends_the_same_datagrams_with_joined_frames_as_frame_by_frame(max_datagram: int,
                                                                              monkeypatch) -> None:
    """A step's stream of the whole network is encoded as one buffer when it fits in a datagram
    (codec.BatchEncoder.encode_joined): the datagrams a router mock sends over steps 0-59 (heartbeats,
    positions, the slower streams) are byte for byte those of the frame-by-frame path, whether a
    stream fits one datagram (65000), is split at frame boundaries (6000) or shares them (1472)."""
    from sitl_mock.codec import BatchEncoder
    from sitl_mock.server import MockServer

    def sent(joined: bool) -> list[bytes]:
        cfg = MockConfig(vehicles=250, gcs_port=free_udp_ports(1)[0], router=True, lockstep=True,
                         max_datagram=max_datagram, reuse_sysids=True, no_velocity=True)
        cfg.validate()
        with monkeypatch.context() as patch:
            if not joined:
                patch.setattr(BatchEncoder, "encode_joined", lambda *a, **k: None)
            server = MockServer(cfg)
            try:
                out: list[bytes] = []
                assert server.router is not None
                server.router.send = out.append  # type: ignore[method-assign]
                server.send_telemetry()
                for _ in range(59):
                    server.do_step()
                return out
            finally:
                server.close()

    frame_by_frame, joined = sent(False), sent(True)
    assert len(frame_by_frame) > 60 and joined == frame_by_frame


def test_read_at_steps_sleeps_on_its_wake_up_socket_alone_and_still_applies_the_setpoints() -> None:
    """--read-at-steps (real time): the loop sleeps until the step's time on the wake-up socket only
    (a datagram does not wake it), then reads every socket: setpoints sent meanwhile reach their
    vehicles, and a TIMESYNC is answered. A lockstep mock cannot have it."""
    gcs = RawGCS(free_udp_ports(1)[0])
    port = gcs.sock.getsockname()[1]
    n = 6
    try:
        with MockFleet(MockConfig(vehicles=n, gcs_port=port, router=True, read_at_steps=True, speedup=4.0)) as fleet:
            server = fleet.server
            assert server is not None and server._sleep_sel is not None
            assert [key.fileobj for key in server._sleep_sel.get_map().values()] == [server._wake_r]
            watched = {key.fileobj for key in server.sel.get_map().values()}
            assert server.router is not None and server.router.sock in watched
            _collect(gcs, lambda: gcs.addr is not None)
            mav = gcs.mav
            targets = {s: (float(s), -2.0 * s, -5.0) for s in range(1, n + 1)}
            blob = b"".join(mav.set_position_target_local_ned_encode(
                0, s, 1, 1, 0b110111111000, *targets[s], 0, 0, 0, 0, 0, 0, 0, 0).pack(mav) for s in targets)
            blob += mav.timesync_encode(0, 77).pack(mav)
            gcs.sock.sendto(blob, gcs.addr)
            steps = server.steps_taken

            def answered() -> bool:
                return server.steps_taken >= steps + 2 and any(
                    msg.get_type() == "TIMESYNC" and msg.ts1 == 77 for d in gcs.datagrams
                    for msg in gcs.mav.parse_buffer(d) or [])
            _collect(gcs, answered)
            with server.lock:
                np.testing.assert_allclose(server.core.sp_pos, np.array([targets[s] for s in range(1, n + 1)]),
                                           atol=1e-5)
    finally:
        gcs.close()
    with pytest.raises(ValueError, match="--read-at-steps is for real time"):
        MockConfig(vehicles=3, gcs_port=port, router=True, lockstep=True, read_at_steps=True).validate()


def test_router_in_real_time_sends_a_1hz_stream_a_phase_group_at_a_time() -> None:
    """Behind --router in real time a 1 Hz stream comes PHASE_GROUPS groups at a time: each step's
    HEARTBEAT datagram holds at most n / PHASE_GROUPS vehicles, on PHASE_GROUPS steps a second, and
    every vehicle still heartbeats once a second (all n in one step made a ground station decode a
    whole network's slow frames in one tick). Lockstep stays aligned (test_mock_lockstep)."""
    from sitl_mock.fleet import PHASE_GROUPS

    gcs = RawGCS(free_udp_ports(1)[0])
    port = gcs.sock.getsockname()[1]
    n = 50
    try:
        with MockFleet(MockConfig(vehicles=n, gcs_port=port, router=True, prearm_s=0, max_datagram=65000)):
            _collect(gcs, lambda: gcs.last_lpn_ms >= 3100)
    finally:
        gcs.close()
    per_datagram: list[list[int]] = []
    last_ms = -1
    for d in gcs.datagrams:
        msgs = gcs.mav.parse_buffer(d) or []
        last_ms = next((m.time_boot_ms for m in reversed(msgs) if m.get_type() == "LOCAL_POSITION_NED"), last_ms)
        beats = [m.get_srcSystem() for m in msgs if m.get_type() == "HEARTBEAT"]
        if beats and 1000 <= last_ms < 3000:
            per_datagram.append(beats)
    assert max(map(len, per_datagram)) <= n // PHASE_GROUPS
    assert len(per_datagram) >= 2 * PHASE_GROUPS - 1  # two seconds, a group a datagram
    counts = np.bincount(np.concatenate(per_datagram), minlength=n + 1)[1:]
    assert counts.min() >= 1 and counts.max() <= 3  # once a second each (the window's edges: 1-3)
