"""Fault injection does what it says: measured loss, latency, duplicates, reordering, kill and reboot."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math
import time

from mock_helpers import RawGCS, adjacent_gcs

from sitl_mock import MockConfig, MockFleet, free_udp_ports


def _binomial_ok(k: int, n: int, p: float, sigmas: float = 4.5) -> bool:
    return abs(k - n * p) <= sigmas * math.sqrt(n * p * (1 - p)) + 1


def test_loss_both_directions_within_binomial_bounds():
    port = free_udp_ports(1)[0]
    p = 0.2
    gcs = RawGCS(port)
    try:
        with MockFleet(MockConfig(base_port=port, prearm_s=0, speedup=5.0, loss=p, seed=11)):
            stamps = []
            replies = set()
            sent = 0
            while len(stamps) < 600:
                lpn = gcs.recv_until(lambda msg: msg.get_type() in ("LOCAL_POSITION_NED", "TIMESYNC"))
                if lpn.get_type() == "TIMESYNC":
                    replies.add(lpn.ts1)
                    continue
                stamps.append(lpn.time_boot_ms)
                if sent < 400:
                    sent += 1
                    gcs.send(gcs.mavlink.MAVLink_timesync_message(0, sent))
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:  # late replies
                try:
                    msg = gcs.recv_until(lambda msg: msg.get_type() == "TIMESYNC", timeout_s=0.2)
                    replies.add(msg.ts1)
                except AssertionError:
                    break
        expected = (stamps[-1] - stamps[0]) // 20 + 1  # one LOCAL_POSITION_NED per 20 ms step
        assert _binomial_ok(len(set(stamps)), expected, 1 - p), (len(stamps), expected)
        # a TIMESYNC round trip survives two independent losses: (1 - p)²
        assert _binomial_ok(len(replies), sent, (1 - p) ** 2), (len(replies), sent)
    finally:
        gcs.close()


def test_latency_is_added_each_way():
    port = free_udp_ports(1)[0]
    gcs = RawGCS(port)
    try:
        with MockFleet(MockConfig(base_port=port, prearm_s=0, latency_ms=40.0, jitter_ms=10.0)):
            rtts = []
            gcs.recv_until(lambda msg: msg.get_type() == "HEARTBEAT")
            for k in range(15):
                t0 = time.monotonic()
                gcs.send(gcs.mavlink.MAVLink_timesync_message(0, 1000 + k))
                gcs.recv_until(lambda msg: msg.get_type() == "TIMESYNC" and msg.ts1 == 1000 + k)
                rtts.append(time.monotonic() - t0)
        rtts.sort()
        assert rtts[0] >= 0.080  # two one-way latencies of 40 ms
        assert rtts[len(rtts) // 2] < 0.080 + 0.020 + 0.030  # + jitter (2 x U(0, 10 ms)) + scheduling slack
    finally:
        gcs.close()


def test_duplicates_and_reordering_are_measured():
    port = free_udp_ports(1)[0]
    gcs = RawGCS(port)
    try:
        with MockFleet(MockConfig(base_port=port, prearm_s=0, speedup=5.0, duplicate=0.25, reorder=0.1, seed=3)):
            stamps = []
            while len(stamps) < 800:
                stamps.append(gcs.recv_until(lambda msg: msg.get_type() == "LOCAL_POSITION_NED").time_boot_ms)
        distinct = len(set(stamps))
        assert _binomial_ok(len(stamps) - distinct, distinct, 0.25)
        late = sum(1 for j in range(1, len(stamps)) if stamps[j] < max(stamps[:j]))
        assert late > 0.03 * distinct  # held-back datagrams arrive after newer ones
    finally:
        gcs.close()


def test_kill_and_reboot():
    g1, g2 = adjacent_gcs(2)
    try:
        cfg = MockConfig(vehicles=2, base_port=g1.sock.getsockname()[1], prearm_s=0, speedup=5.0,
                         kill=((2, 1.0),), reboot=((1, 1.0),))
        with MockFleet(cfg) as fleet:
            before = g1.recv_until(lambda msg: msg.get_type() == "LOCAL_POSITION_NED" and msg.time_boot_ms > 800)
            after = g1.recv_until(lambda msg: msg.get_type() == "LOCAL_POSITION_NED" and msg.time_boot_ms < 500)
            assert before.time_boot_ms > 800 and after.time_boot_ms < 500  # time_boot_ms restarted
            assert fleet.sim_time_s() > 2.0 - 0.1  # silent for 1 s, then booted again
            stamps2 = []
            try:
                while True:
                    stamps2.append(g2.recv_until(lambda msg: msg.get_type() == "LOCAL_POSITION_NED",
                                                 timeout_s=0.5).time_boot_ms)
            except AssertionError:
                pass
            assert stamps2 and 960 <= max(stamps2) <= 1000  # vehicle 2 went silent at 1 s
    finally:
        g1.close()
        g2.close()


def test_jump_steps_the_estimate_not_the_vehicle():
    """--jump 1@1:8,-3: LOCAL_POSITION_NED steps (8, -3, 0) m at sim time 1 s and stays there, as an EKF
    origin reset does; GLOBAL_POSITION_INT (where the vehicle really is) does not move."""
    from sitl_mock.faults import parse_jump

    port = free_udp_ports(1)[0]
    gcs = RawGCS(port)
    try:
        with MockFleet(MockConfig(base_port=port, prearm_s=0, speedup=5.0, jump=(parse_jump("1@1:8,-3"),))):
            lpn, gpi = [], []
            while len(lpn) < 100:
                msg = gcs.recv_until(lambda m: m.get_type() in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"))
                (lpn if msg.get_type() == "LOCAL_POSITION_NED" else gpi).append(msg)
    finally:
        gcs.close()
    before = [m for m in lpn if m.time_boot_ms < 1000]
    after = [m for m in lpn if m.time_boot_ms >= 1000]
    assert before and after
    assert all((m.x, m.y) == (0.0, 0.0) for m in before)
    assert all((m.x, m.y) == (8.0, -3.0) for m in after)
    assert len({(m.lat, m.lon) for m in gpi}) == 1  # the vehicle on the ground never moved
