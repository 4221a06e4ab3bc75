"""pymavlink mavutil as an ArduPilot ground station against the mock, over TCP like SITL's SERIAL0."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from mock_helpers import command, connect, send_setpoint, wait_msg
from pymavlink import mavutil

from sitl_mock import MockConfig, MockFleet, free_tcp_ports

m = mavutil.mavlink
GUIDED = 4


def _flying_guided(fleet, conn, alt=5.0):
    conn.wait_heartbeat(timeout=10)
    assert conn.messages["HEARTBEAT"].autopilot == m.MAV_AUTOPILOT_ARDUPILOTMEGA
    # takeoff is refused outside GUIDED and disarmed (result 4, MAV_RESULT_FAILED)
    assert command(conn, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == m.MAV_RESULT_FAILED
    conn.set_mode("GUIDED")
    wait_msg(conn, "HEARTBEAT", lambda h: h.custom_mode == GUIDED)
    conn.arducopter_arm()
    wait_msg(conn, "HEARTBEAT", lambda h: h.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
    assert command(conn, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == m.MAV_RESULT_ACCEPTED
    wait_msg(conn, "LOCAL_POSITION_NED", lambda p: p.z < -(alt - 0.15), timeout_s=20)


def _velocity(conn):
    p = wait_msg(conn, "LOCAL_POSITION_NED")
    return np.array([p.vx, p.vy, p.vz]), p


def test_guided_masks_move_the_vehicle_as_arducopter_does():
    port = free_tcp_ports(1, stride=10)[0]
    cfg = MockConfig(vehicles=1, autopilot="ardupilot", base_port=port, prearm_s=0, speedup=4.0)
    with MockFleet(cfg) as fleet:
        assert fleet.endpoints == [f"tcp:127.0.0.1:{port}"]
        conn = connect(fleet.endpoints[0])
        try:
            _flying_guided(fleet, conn)
            hb = conn.messages["HEARTBEAT"]
            assert hb.base_mode == 0xD9  # STABILIZE|MANUAL_INPUT|GUIDED|CUSTOM|ARMED, as GCS_Mavlink.cpp
            # velocity only (0x0DC7): it reaches the commanded velocity
            for _ in range(40):
                send_setpoint(conn, 0x0DC7, vel=(1.0, -0.5, 0.0))
                v, _ = _velocity(conn)
            assert np.allclose(v, [1.0, -0.5, 0.0], atol=0.05)
            # acceleration only (0x0C3F): velocity changes at the commanded rate
            for k in range(35):  # measure between two samples taken well inside the acceleration phase
                send_setpoint(conn, 0x0C3F, acc=(0.0, 1.0, 0.0))
                v1, p1 = _velocity(conn)
                if k == 5:
                    v0, p0 = v1, p1
            dt = (p1.time_boot_ms - p0.time_boot_ms) / 1000
            accel = (v1 - v0) / dt
            assert dt > 0.3
            assert np.allclose(accel, [0.0, 1.0, 0.0], atol=0.1)
            # velocity + acceleration (0x0807): tracks the velocity with the feed-forward
            for _ in range(60):
                send_setpoint(conn, 0x0807, vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0))
                v, _ = _velocity(conn)
            assert np.linalg.norm(v) < 0.05
            # a rejected combination (pos + acc without vel, 0x0C38) makes it hold where it is
            for _ in range(3):
                send_setpoint(conn, 0x0807, vel=(2.0, 0.0, 0.0))
                _velocity(conn)
            send_setpoint(conn, 0x0C38, pos=(50.0, 50.0, -5.0), acc=(3.0, 3.0, 0.0))
            _velocity(conn)
            held = fleet.true_positions()[0].copy()
            for _ in range(75):
                v, p = _velocity(conn)
            assert np.linalg.norm(v) < 0.05
            assert np.linalg.norm(fleet.true_positions()[0] - held) < 1.0  # did not fly to (50, 50)
            assert conn.messages["HEARTBEAT"].custom_mode == GUIDED
        finally:
            conn.close()


def test_guid_timeout_stops_a_velocity_target_after_3_s():
    port = free_tcp_ports(1, stride=10)[0]
    cfg = MockConfig(vehicles=1, autopilot="ardupilot", base_port=port, prearm_s=0, speedup=5.0)
    with MockFleet(cfg) as fleet:
        conn = connect(fleet.endpoints[0])
        try:
            _flying_guided(fleet, conn, alt=3.0)
            for _ in range(80):
                send_setpoint(conn, 0x0DC7, vel=(1.5, 0.0, 0.0))
                _, p = _velocity(conn)
            last = wait_msg(conn, "LOCAL_POSITION_NED")
            last_ms = last.time_boot_ms  # the last setpoint went out before this sample
            samples = []
            while True:
                p = wait_msg(conn, "LOCAL_POSITION_NED")
                samples.append(((p.time_boot_ms - last_ms) / 1000, p.vx))
                if samples[-1][0] > 4.5:
                    break
            before = [vx for t, vx in samples if t < 2.9]
            after = [vx for t, vx in samples if t > 4.0]
            assert min(before) > 1.4  # keeps the velocity target until GUID_TIMEOUT ...
            assert max(abs(v) for v in after) < 0.1  # ... then stops
            t_stop = next(t for t, vx in samples if vx < 1.3)
            assert 2.9 < t_stop < 3.4
        finally:
            conn.close()


def test_prearm_refuses_arming_and_reverts_guided():
    port = free_tcp_ports(1, stride=10)[0]
    cfg = MockConfig(vehicles=1, autopilot="ardupilot", base_port=port, prearm_s=3.0, speedup=2.0)
    with MockFleet(cfg) as fleet:
        conn = connect(fleet.endpoints[0])
        try:
            conn.wait_heartbeat(timeout=10)
            assert command(conn, m.MAV_CMD_DO_SET_MODE, 1, GUIDED) == m.MAV_RESULT_ACCEPTED
            hb = wait_msg(conn, "HEARTBEAT")
            assert hb.custom_mode == 0  # ACKed, but still STABILIZE
            assert command(conn, m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_FAILED
            text = conn.messages["STATUSTEXT"]  # it came just before the ACK
            assert text.text == "Arm: Need Position Estimate"
            assert text.severity == m.MAV_SEVERITY_CRITICAL
            wait_msg(conn, "SYSTEM_TIME", lambda s: s.time_boot_ms > 3000)
            assert command(conn, m.MAV_CMD_DO_SET_MODE, 1, GUIDED) == m.MAV_RESULT_ACCEPTED
            wait_msg(conn, "HEARTBEAT", lambda h: h.custom_mode == GUIDED)
            assert command(conn, m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
        finally:
            conn.close()
