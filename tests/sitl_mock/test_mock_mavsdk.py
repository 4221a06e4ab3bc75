"""MAVSDK 4.x (sync API) flies the PX4-flavoured mock: arm, takeoff, offboard velocity and acceleration."""

from __future__ import annotations

import time

import numpy as np
import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import AccelerationNed, Offboard, VelocityNedYaw  # noqa: E402

from sitl_mock import MockConfig, MockFleet, free_udp_ports  # noqa: E402

OFFBOARD = 0x00060000
AUTO_LOITER = 0x03040000


def _wait(cond, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def test_mavsdk_offboard_velocity_then_acceleration():
    port = free_udp_ports(1)[0]
    cfg = MockConfig(vehicles=1, autopilot="px4", base_port=port, prearm_s=0, speedup=2.0)
    with MockFleet(cfg) as fleet:
        assert fleet.endpoint_info[0].mavsdk == f"udpin://127.0.0.1:{port}"
        drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            drone.add_any_connection(fleet.endpoint_info[0].mavsdk)
            system = drone.first_autopilot(10.0)
            assert system is not None
            action, offboard = Action(system), Offboard(system)  # keep both referenced
            action.arm()
            assert fleet.armed()[0]
            action.takeoff()
            # PX4 SIH-like climb: spool-up and ramp, then Hold (AUTO_LOITER) near MIS_TAKEOFF_ALT 2.5 m
            t0 = fleet.sim_time_s()
            _wait(lambda: fleet.true_positions()[0, 2] < -2.0, 20, "2 m altitude")
            climb_s = fleet.sim_time_s() - t0
            assert 5.0 < climb_s < 9.0, climb_s
            _wait(lambda: fleet.modes()[0] == AUTO_LOITER, 10, "Hold after takeoff")

            offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.5, 0.0, 0.0))
            offboard.start()
            _wait(lambda: fleet.modes()[0] == OFFBOARD, 5, "OFFBOARD")
            _wait(lambda: np.allclose(fleet.true_velocities()[0], [1.0, 0.5, 0.0], atol=0.03), 10, "velocity")

            offboard.set_acceleration_ned(AccelerationNed(-0.5, 0.0, 0.0))
            v0, ts0 = fleet.true_velocities()[0], fleet.sim_time_s()
            _wait(lambda: fleet.sim_time_s() > ts0 + 1.0, 10, "1 s of acceleration")
            v1, ts1 = fleet.true_velocities()[0], fleet.sim_time_s()
            measured = (v1 - v0) / (ts1 - ts0)
            assert np.allclose(measured, [-0.5, 0.0, 0.0], atol=0.08), measured
            assert np.allclose(fleet.true_accelerations()[0], [-0.5, 0.0, 0.0], atol=1e-9)

            offboard.stop()
            _wait(lambda: fleet.modes()[0] == AUTO_LOITER, 5, "Hold after offboard stop")
            action.land()
            _wait(lambda: fleet.true_positions()[0, 2] > -0.01 and not fleet.armed()[0], 30, "landed and auto-disarmed")
            action.arm()
            action.disarm()
            assert not fleet.armed()[0]
            del offboard, action, system
        finally:
            drone.destroy()
