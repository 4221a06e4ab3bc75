"""MAVProxy (from PyPI) routes between the mock and a pymavlink client, both ways."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mock_helpers import command, connect, send_setpoint, wait_msg
from pymavlink import mavutil

from sitl_mock import MockConfig, MockFleet, free_tcp_ports, free_udp_ports

m = mavutil.mavlink


def _mavproxy() -> str:
    exe = Path(sys.executable).with_name("mavproxy.py")
    if exe.exists():
        return str(exe)
    found = shutil.which("mavproxy.py")
    if found is None:
        pytest.skip("mavproxy.py (the MAVProxy package) is not installed")
    return found


def test_mavproxy_forwards_telemetry_and_setpoints(tmp_path):
    tcp = free_tcp_ports(1, stride=10)[0]
    out_port = free_udp_ports(1)[0]
    cfg = MockConfig(autopilot="ardupilot", base_port=tcp, prearm_s=0, speedup=2.0)
    with MockFleet(cfg) as fleet:
        proxy = subprocess.Popen(
            [sys.executable, _mavproxy(), f"--master=tcp:127.0.0.1:{tcp}", f"--out=udpout:127.0.0.1:{out_port}",
             "--daemon", "--non-interactive", "--nowait", "--streamrate=-1", "--default-modules=link",
             f"--state-basedir={tmp_path}"],
            cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        conn = connect(f"udpin:127.0.0.1:{out_port}")
        try:
            hb = conn.wait_heartbeat(timeout=30)
            assert hb is not None and hb.get_srcSystem() == 1
            assert hb.autopilot == m.MAV_AUTOPILOT_ARDUPILOTMEGA
            wait_msg(conn, "LOCAL_POSITION_NED", timeout_s=10)
            # commands and setpoints go back through MAVProxy to the vehicle
            conn.target_system, conn.target_component = 1, 1
            conn.set_mode("GUIDED")
            wait_msg(conn, "HEARTBEAT", lambda h: h.custom_mode == 4, timeout_s=10)
            assert command(conn, m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
            assert command(conn, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == m.MAV_RESULT_ACCEPTED
            wait_msg(conn, "LOCAL_POSITION_NED", lambda p: p.z < -2.9, timeout_s=20)
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline:
                send_setpoint(conn, 0x0DC7, vel=(0.0, 1.0, 0.0))
                p = wait_msg(conn, "LOCAL_POSITION_NED")
                if abs(p.vy - 1.0) < 0.02:
                    break
            assert abs(p.vy - 1.0) < 0.02
            assert abs(fleet.true_velocities()[0, 1] - 1.0) < 0.05
        finally:
            conn.close()
            proxy.terminate()
            try:
                proxy.wait(10)
            except subprocess.TimeoutExpired:
                proxy.kill()
                proxy.wait()
