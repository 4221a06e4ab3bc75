"""The agents' Zenoh shell on loopback (a router in this process, client sessions), the fault
injector, and the roster's agreement rules."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sitl_mock.ports import free_tcp_ports
from swarm_mav.agent.bus import Bus, Faults, mission_key, open_router, zenoh_config
from swarm_mav.agent.message import StateMessage, mission_hash
from swarm_mav.agent.roster import Roster, Status, StatusError
from swarm_mav.errors import LinkError

KEY = mission_key("test mission/1")
H = mission_hash("m")


def _msg(sysid: int, seq: int) -> StateMessage:
    return StateMessage(sysid, seq, seq * 0.02, np.array([1.0, 2.0, -3.0]), np.zeros(2), np.zeros(2), 0, H)


def _until(bus: Bus, want, publish, timeout_s: float = 20.0) -> list:
    """Publish and drain until `want(events so far)`: routes take a moment to establish."""
    got: list = []
    deadline = time.monotonic() + timeout_s
    while not want(got):
        assert time.monotonic() < deadline, f"not received: {got[-5:]}"
        publish()
        got += bus.events(0.05)
    return got


@pytest.fixture
def router():
    port = int(free_tcp_ports(1)[0])
    r = open_router(port)
    yield f"tcp/127.0.0.1:{port}"
    r.close()


def test_key_and_endpoint_checks() -> None:
    assert KEY == "swarm-mav/test_mission_1"
    with pytest.raises(LinkError, match="tcp/HOST:PORT"):
        zenoh_config(["127.0.0.1:7447"])
    with pytest.raises(ValueError, match="drop"):
        Faults(drop=1.0)


def test_state_reaches_in_neighbours_only_and_liveliness_tells_who_left(router: str) -> None:
    conf = lambda: zenoh_config([router])
    a = Bus(conf(), KEY, 1, [])
    b = Bus(conf(), KEY, 2, [1])  # listens to 1
    c = Bus(conf(), KEY, 3, [2])  # listens to 2 only
    try:
        seq = iter(range(10**6))
        got = _until(b, lambda g: any(e.kind == "state" and e.sysid == 1 for e in g),
                     lambda: a.publish_state(_msg(1, next(seq))))
        m = next(e.payload for e in got if e.kind == "state")
        assert m.p.tolist() == [1.0, 2.0, -3.0] and m.mission == H
        got_c = _until(c, lambda g: any(e.kind == "status" and e.sysid == 1 for e in g),
                       lambda: (a.publish_state(_msg(1, next(seq))), a.publish_status(Status(1, "h", "waiting"))))
        assert not [e for e in got_c if e.kind == "state"]  # 3 does not listen to 1
        assert any(e.kind == "alive" and e.sysid == 1 and e.payload for e in got_c)
        a.close()
        got_c = _until(c, lambda g: any(e.kind == "alive" and e.sysid == 1 and not e.payload for e in g), lambda: None)
    finally:
        b.close()
        c.close()


def test_fault_injection_drops_and_delays_received_states(router: str) -> None:
    a = Bus(zenoh_config([router]), KEY, 1, [])
    b = Bus(zenoh_config([router]), KEY, 2, [1], faults=Faults(drop=0.5, delay_s=0.15, seed=3))
    try:
        seq = iter(range(10**6))
        sent: dict[int, float] = {}

        def publish() -> None:
            k = next(seq)
            sent[k] = time.monotonic()
            a.publish_state(_msg(1, k))

        delivered: list[tuple[StateMessage, float]] = []
        deadline = time.monotonic() + 30.0
        while len(delivered) < 60:
            assert time.monotonic() < deadline
            publish()
            evs = b.events(0.02)
            now = time.monotonic()
            delivered += [(e.payload, now) for e in evs if e.kind == "state"]
        assert all(at - sent[m.seq] >= 0.15 for m, at in delivered)  # never early
        n = b.faults.dropped + len(delivered) + len(b._late)
        assert 0.35 < b.faults.dropped / n < 0.65  # about half dropped, by the seeded injector
    finally:
        a.close()
        b.close()


def test_roster_agreement_barrier_and_lost_set() -> None:
    r = Roster([1, 2, 3], 1, "aaa")
    assert r.missing() == [2, 3] and not r.all_ready()
    r.saw_status(Status(2, "aaa", "waiting"))
    r.saw_status(Status(3, "bbb", "waiting"))
    r.saw_status(Status(9, "aaa", "waiting"))  # not of this mission's fleet
    assert r.missing() == [] and r.mismatches() == {3: "bbb"}
    r.saw_status(Status(2, "aaa", "airborne", start_ms=5000))
    r.saw_status(Status(3, "aaa", "airborne", start_ms=5200))
    assert r.all_ready() and r.start_ms(5100) == 5200 and r.start_ms(6000) == 6000
    r.saw_liveliness(2, True)
    r.saw_liveliness(3, False)  # never seen alive: not "gone"
    assert r.lost() == set()
    r.saw_status(Status(3, "aaa", "formation", lost=(2,)))
    assert r.lost() == {2}
    r.saw_liveliness(2, False)
    assert r.token_gone == {2}
    r.saw_status(Status(2, "aaa", "refused", reason="PreArm"))
    assert r.out() == {2: "PreArm"} and r.finished() == set()
    r.saw_status(Status(3, "aaa", "holding", reason="completed"))  # flew the whole mission: leaving, not lost
    assert r.finished() == {3}
    assert Status.decode(Status(3, "h", "holding", 7, (1, 2), "op", "why").encode()) == \
        Status(3, "h", "holding", 7, (1, 2), "op", "why")
    with pytest.raises(StatusError):
        Status.decode(b'{"v": 2, "phase": "waiting"}')
    with pytest.raises(StatusError):
        Status.decode(b"not json")
