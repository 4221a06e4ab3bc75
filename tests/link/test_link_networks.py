"""NetworkLink: two mock processes, each a MAVLink network with sysids 1-3, behind one link keyed
by (network, sysid). Real UDP on loopback, the mock started as a ground station starts a SITL."""

import socket
import time

import numpy as np
import pytest

from swarm_mav.coordinator.mockproc import MockProcess
from swarm_mav.errors import LinkError
from swarm_mav.link import (
    CommandAck,
    Heartbeat,
    PollResult,
    PositionBatch,
    SetpointBatch,
    Timesync,
    codec,
    open_link,
    wait_heartbeats,
)
from swarm_mav.link.networks import NetworkLink
from swarm_mav.vehicle_key import describe_vehicle, vehicle_key

pytest.importorskip("sitl_mock", reason="sitl_mock is not available")

KEYS = [vehicle_key(net, sid) for net in (0, 1) for sid in (1, 2, 3)]
MSG_ID_LOCAL_POSITION_NED = 32


@pytest.fixture
def two_networks():
    link = NetworkLink([open_link("pymavlink", ["udpin:127.0.0.1:0"]) for _ in range(2)])
    taps: list[tuple[str, int]] = []
    link.on_frame = lambda direction, key, data, t: taps.append((direction, key))
    with link:
        ports = [int(a.rsplit(":", 1)[1]) for a in link.local_addresses()]
        mocks = [MockProcess(["--vehicles", "3", "--gcs-port", str(p), "--rate-hz", "20"]) for p in ports]
        try:
            for m in mocks:
                m.__enter__()
            yield link, taps
        finally:
            for m in mocks:
                m.stop()


def test_same_sysids_on_two_networks_are_six_vehicles(two_networks):
    link, taps = two_networks
    events, _ = wait_heartbeats(link, KEYS, 20.0)
    assert sorted(link.vehicles()) == KEYS
    assert all(info.sysid == key for key, info in link.vehicles().items())
    assert {e.sysid for e in events if isinstance(e, Heartbeat)} <= set(KEYS)
    seen: set[int] = set()
    deadline = time.monotonic() + 10.0
    while seen != set(KEYS):
        assert time.monotonic() < deadline, f"positions only from {sorted(seen)}"
        seen.update(link.poll(0.05).positions.sysid.tolist())
    assert {k for d, k in taps if d == "in"} >= set(KEYS)  # the tap names the network too

    # a command to sysid 2 on network 1 is answered by that vehicle, not by sysid 2 on network 0
    link.set_message_interval(vehicle_key(1, 2), MSG_ID_LOCAL_POSITION_NED, 20.0)
    acks: list[CommandAck] = []
    deadline = time.monotonic() + 5.0
    while not acks:
        assert time.monotonic() < deadline, "no COMMAND_ACK"
        acks += [e for e in link.poll(0.05).events if isinstance(e, CommandAck)]
    assert {a.sysid for a in acks} == {vehicle_key(1, 2)}
    assert ("out", vehicle_key(1, 2)) in taps

    batch = SetpointBatch.make(np.array(KEYS), 0b110111000111, velocity=np.zeros((6, 3)))
    assert link.send_setpoints(batch) == 6
    assert describe_vehicle(vehicle_key(1, 2)) == "net 1 sysid 2"


def test_unknown_network_is_refused_before_anything_is_sent(two_networks):
    link, _ = two_networks
    wait_heartbeats(link, KEYS, 20.0)
    with pytest.raises(Exception, match="only 2 networks"):
        link.arm(vehicle_key(2, 1))
    with pytest.raises(Exception, match="only 2 networks"):
        link.send_setpoints(SetpointBatch.make(np.array([1, vehicle_key(5, 1)]), 0b110111000111))


class _Recorder:
    """A network's link that keeps the sub-batches it is given (no sockets)."""

    def __init__(self) -> None:
        self.batches: list[SetpointBatch] = []

    def send_setpoints(self, batch: SetpointBatch) -> int:
        self.batches.append(batch)
        return len(batch)


class _CheckedRecorder(_Recorder):
    """One that takes the batch checked by the multi-network link (as PymavlinkLink does)."""

    def __init__(self) -> None:
        super().__init__()
        self.checked: list[np.ndarray] = []

    def send_checked(self, batch: SetpointBatch, checked: np.ndarray) -> int:
        self.checked.append(checked)
        return self.send_setpoints(batch)


@pytest.mark.parametrize("checked", [False, True], ids=["sub-links check", "checked once"])
@pytest.mark.parametrize("order", ["by network", "interleaved"])
def test_each_network_gets_its_rows_in_batch_order(order, checked):
    keys = [vehicle_key(net, sid) for net in (0, 2, 3) for sid in (4, 1, 7)]
    if order == "interleaved":
        keys = keys[::3] + keys[1::3] + keys[2::3]
    n = len(keys)
    vel = np.arange(3 * n, dtype=float).reshape(n, 3)
    batch = SetpointBatch.make(np.array(keys), np.arange(n) + 100, velocity=vel, time_boot_ms=5)
    subs = [_CheckedRecorder() if checked else _Recorder() for _ in range(4)]
    assert NetworkLink(subs).send_setpoints(batch) == n
    assert [len(s.batches) for s in subs] == [1, 0, 1, 1]
    for net in (0, 2, 3):
        rows = [i for i, k in enumerate(keys) if k // 256 == net]
        got = subs[net].batches[0]
        assert got.sysid.tolist() == [keys[i] % 256 for i in rows]
        assert got.type_mask.tolist() == [100 + i for i in rows]
        assert got.velocity.tolist() == vel[rows].tolist()
        assert got.time_boot_ms.tolist() == [5] * len(rows)
        if checked:  # each network's rows of the whole batch's check: what its own check gives
            np.testing.assert_array_equal(subs[net].checked[0], codec.check_setpoints(got))


def test_a_refused_field_on_one_network_refuses_the_whole_tick_before_any_is_sent():
    keys = [vehicle_key(net, sid) for net in (0, 1, 2) for sid in (1, 2)]
    vel = np.ones((6, 3))
    vel[5, 1] = np.nan  # network 2's second vehicle: vy is used by this mask
    subs = [_CheckedRecorder() for _ in range(3)]
    with pytest.raises(LinkError, match="non-finite"):
        NetworkLink(subs).send_setpoints(SetpointBatch.make(np.array(keys), 0b110111000111, velocity=vel))
    assert [s.batches for s in subs] == [[], [], []]


def _positions(sysids, t0):
    n = len(sysids)
    return PositionBatch(np.array(sysids, dtype=np.int64), np.arange(n, dtype=np.int64) + t0,
                         np.arange(3 * n, dtype=float).reshape(n, 3) + t0, np.full(n, t0 / 10))


def test_a_poll_of_some_networks_merges_into_keys_network_by_network():
    from swarm_mav.link.networks import _merge

    results = [(1, PollResult([Timesync(4, 0, 7, 0.5)], _positions([4, 2], 100))),
               (2, PollResult([], PositionBatch.empty())),
               (3, PollResult([], _positions([9], 300)))]
    got = _merge(results)
    assert [(type(e), e.sysid) for e in got.events] == [(Timesync, vehicle_key(1, 4))]
    assert got.positions.sysid.tolist() == [vehicle_key(1, 4), vehicle_key(1, 2), vehicle_key(3, 9)]
    assert got.positions.time_boot_ms.tolist() == [100, 101, 300]
    np.testing.assert_array_equal(got.positions.xyz, [[100, 101, 102], [103, 104, 105], [300, 301, 302]])
    assert got.positions.t_recv_s.tolist() == [10.0, 10.0, 30.0]
    one = _merge([(2, PollResult([], _positions([5, 6], 0)))]).positions
    assert one.sysid.tolist() == [vehicle_key(2, 5), vehicle_key(2, 6)] and not one.sysid.flags.writeable
    mine = PollResult([], _positions([1], 0))
    assert _merge([(0, mine)]) is mine and len(_merge([]).positions) == 0


def _router_networks(k: int, n: int):
    """k PymavlinkLinks behind one NetworkLink, each network's n vehicles behind one raw socket of
    ours (a router): (link, [(socket, the link's address)])."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    link = NetworkLink([open_link("pymavlink", ["udpin:127.0.0.1:0"]) for _ in range(k)]).open()
    routers = []
    for a in link.local_addresses():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        dest = ("127.0.0.1", int(a.rsplit(":", 1)[1]))
        s.sendto(b"".join(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 6 << 16, 4, 3).pack(
            mavlink2.MAVLink(None, srcSystem=sid, srcComponent=1)) for sid in range(1, n + 1)), dest)
        routers.append((s, dest))
    wait_heartbeats(link, [vehicle_key(j, sid) for j in range(k) for sid in range(1, n + 1)], 5.0)
    return link, routers


def _step(j: int, n: int, k: int, bad: int | None = None) -> bytes:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    frames = [bytearray(mavlink2.MAVLink_local_position_ned_message(20 * k, j + 0.25 * sid, -sid, -5.0 - k, 0.5, 0.5,
                                                                    0.5).pack(mavlink2.MAVLink(None, srcSystem=sid)))
              for sid in range(1, n + 1)]
    if bad is not None:
        frames[bad - 1][-1] ^= 0xFF  # that vehicle's CRC
    return b"".join(map(bytes, frames))


def _poll_all(link, want: int):
    got = []
    deadline = time.monotonic() + 5.0
    while sum(len(r.positions) for r in got) < want:
        assert time.monotonic() < deadline, "the link did not deliver every sample"
        got.append(link.poll(0.05))
    return got


@pytest.mark.parametrize("case", ["packed steps", "a bad frame", "a heartbeat among them"])
def test_several_networks_polled_at_once_give_what_each_network_gives_alone(case):
    """Packed steps of three networks in one poll decode in one pass (networks._poll_joint): the
    samples, their order and keys, the counters and the taps are those of the same steps polled one
    network at a time; a bad frame or a cold frame among them is handled network by network (the
    bad one counted and reported by its own network, its neighbours kept)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    n, k = 40, 3
    link, routers = _router_networks(k, n)
    taps = []
    link.on_frame = lambda d, key, data, t: taps.append((d, key, data)) if d == "in" else None
    try:
        bad = (1, 7) if case == "a bad frame" else (None, None)
        want = k * n - (1 if bad[0] is not None else 0)
        singles = []
        for j, (s, dest) in enumerate(routers):  # one network at a time
            s.sendto(_step(j, n, 1, bad[1] if j == bad[0] else None), dest)
            singles += _poll_all(link, n - (1 if j == bad[0] else 0))
        one_taps, taps[:] = list(taps), []
        before = link.counters
        for j, (s, dest) in enumerate(routers):  # all at once
            if case == "a heartbeat among them" and j == 2:
                s.sendto(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 6 << 16, 4, 3).pack(
                    mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)), dest)
            s.sendto(_step(j, n, 1, bad[1] if j == bad[0] else None), dest)
        joint = _poll_all(link, want)
        assert len(joint) == 1  # (loopback delivers at once: one poll sees every network's datagram)
        after = link.counters
        for f in ("sysid", "time_boot_ms", "xyz"):
            np.testing.assert_array_equal(np.concatenate([getattr(r.positions, f) for r in joint]),
                                          np.concatenate([getattr(r.positions, f) for r in singles]))
        assert [t for t in taps if t[2][7] == 32] == one_taps
        assert after.frames_in - before.frames_in == k * n + (case == "a heartbeat among them")
        assert after.per_msg_in["LOCAL_POSITION_NED"] - before.per_msg_in["LOCAL_POSITION_NED"] == want
        assert after.malformed - before.malformed == (case == "a bad frame")
        if case == "a bad frame":
            assert vehicle_key(1, 7) not in np.concatenate([r.positions.sysid for r in joint])
    finally:
        link.close()
        for s, _ in routers:
            s.close()
