"""Lockstep: deterministic byte streams; PX4 offboard-loss failsafe timing on sim-time stamps."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from mock_helpers import RawGCS
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import MockConfig, MockFleet, free_udp_ports

m = mavlink
AUTO_LOITER, AUTO_RTL, AUTO_LAND, OFFBOARD = 0x03040000, 0x05040000, 0x06040000, 0x00060000


def _fly_offboard(gcs: RawGCS) -> None:
    # Commands go out while the mock waits on a step, before that step's tick (the lockstep protocol in
    # sitl_mock.cli): one sent after the tick races the next step, and its ACK lands before or after
    # that step's telemetry depending on scheduling.
    gcs.recv_until(lambda msg: msg.get_type() == "LOCAL_POSITION_NED")
    assert gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    assert gcs.command(m.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7) == m.MAV_RESULT_ACCEPTED
    gcs.tick()
    while gcs.step().z > -2.0:
        pass
    for _ in range(5):
        gcs.step(gcs.velocity_setpoint((0.0, 0.0, 0.0)))
    gcs.recv_until(lambda msg: msg.get_type() == "LOCAL_POSITION_NED")
    assert gcs.command(m.MAV_CMD_DO_SET_MODE, 129, 6, 0) == m.MAV_RESULT_ACCEPTED
    gcs.send(gcs.velocity_setpoint((0.0, 0.0, 0.0)))
    # the mode shows in the next step's heartbeat; keep ticking meanwhile
    gcs.recv_until(lambda h: (h.get_type() == "HEARTBEAT" and h.custom_mode == OFFBOARD)
                   or (gcs.send(gcs.velocity_setpoint((0.0, 0.0, 0.0))) if h.get_type() == "LOCAL_POSITION_NED" else False))


def _run_closed_loop(port: int, steps: int) -> list[bytes]:
    cfg = MockConfig(vehicles=1, base_port=port, prearm_s=0, lockstep=True, lockstep_timeout_s=5.0,
                     position_noise_m=0.05, seed=7)
    gcs = RawGCS(port)
    try:
        with MockFleet(cfg):
            _fly_offboard(gcs)
            for _ in range(steps):  # a deterministic controller on the noisy measurements
                lpn = gcs.recv_until(lambda msg: msg.get_type() == "LOCAL_POSITION_NED")
                v = (0.5 - 0.5 * lpn.x, 0.3 - 0.2 * lpn.y, -0.5 * (lpn.z + 3.0))
                gcs.send(gcs.velocity_setpoint(v))
            return list(gcs.datagrams)
    finally:
        gcs.close()


def test_two_lockstep_runs_are_byte_identical():
    a_port, b_port = free_udp_ports(2)
    a = _run_closed_loop(a_port, 300)
    b = _run_closed_loop(b_port, 300)
    assert len(a) > 700  # take-off + 300 closed-loop steps of telemetry
    assert a == b
    c = _run_closed_loop(a_port, 301)
    assert c[: len(a)] == a and len(c) > len(a)


@pytest.mark.parametrize(("params", "expected_mode"), [
    ((), AUTO_RTL),  # COM_OBL_RC_ACT 0 needs RC: falls back to NAV_RCL_ACT = Return
    ((("COM_OBL_RC_ACT", 5),), AUTO_LOITER),
    ((("COM_OBL_RC_ACT", 4),), AUTO_LAND),
])
def test_px4_offboard_loss_failsafe_timing(params, expected_mode):
    port = free_udp_ports(1)[0]
    cfg = MockConfig(vehicles=1, base_port=port, prearm_s=0, lockstep=True, lockstep_timeout_s=5.0, params=params)
    gcs = RawGCS(port)
    try:
        with MockFleet(cfg):
            _fly_offboard(gcs)
            for _ in range(20):
                lpn = gcs.step(gcs.velocity_setpoint((0.5, 0.0, 0.0)))
            last_sp_ms = lpn.time_boot_ms  # the last setpoint answered this sample's step
            text = gcs.recv_until(lambda msg: msg.get_type() == "STATUSTEXT" and msg.text == "Failsafe activated"
                                  or (gcs.tick() if msg.get_type() == "LOCAL_POSITION_NED" else False))
            t_text = (gcs.last_lpn_ms + 20 - last_sp_ms) / 1000  # stamped at the next step
            hb = gcs.recv_until(lambda msg: (msg.get_type() == "HEARTBEAT" and msg.custom_mode != OFFBOARD)
                                or (gcs.tick() if msg.get_type() == "LOCAL_POSITION_NED" else False))
            t_mode = (gcs.last_lpn_ms + 20 - last_sp_ms) / 1000
            assert text.severity == m.MAV_SEVERITY_CRITICAL
            assert 1.06 <= t_text <= 1.11, t_text  # measured on PX4 SIH: 1.07-1.09 s
            assert 1.15 <= t_mode <= 1.28, t_mode  # measured: 1.15-1.28 s
            assert hb.custom_mode == expected_mode
            assert hb.system_status == m.MAV_STATE_CRITICAL
    finally:
        gcs.close()
