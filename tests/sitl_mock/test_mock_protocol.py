"""Frames, homes, streams, parameters, mode refusals and the command line, each over real sockets."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mock_helpers import RawGCS
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import sitl_mock
from sitl_mock import MockConfig, MockFleet, free_tcp_ports, free_udp_ports
from sitl_mock.config import EARTH_RADIUS_M

m = mavlink
REPO = Path(__file__).resolve().parents[2]


def test_public_api():
    assert sitl_mock.__all__ == ["MockConfig", "MockFleet", "Endpoint", "free_udp_ports", "free_tcp_ports"]


def test_gcs_port_one_socket_homes_apart_local_frames_at_zero():
    gcs = RawGCS(free_udp_ports(1)[0])
    port = gcs.sock.getsockname()[1]
    try:
        with MockFleet(MockConfig(vehicles=3, gcs_port=port, prearm_s=0, speedup=4.0)) as fleet:
            assert fleet.endpoints == [f"udpin:127.0.0.1:{port}"] * 3
            senders: dict[int, set] = {}
            glob: dict[int, object] = {}
            homes: dict[int, object] = {}
            origins: dict[int, object] = {}
            while len(glob) < 3 or len(homes) < 3 or len(origins) < 3:
                gcs._recv(5.0)
                for msg in gcs.pending:
                    s = msg.get_srcSystem()
                    senders.setdefault(s, set()).add(gcs.addr)
                    kind = msg.get_type()
                    if kind == "LOCAL_POSITION_NED":
                        assert (msg.x, msg.y, msg.z) == (0.0, 0.0, 0.0)  # each in its own EKF frame
                    elif kind == "GLOBAL_POSITION_INT":
                        glob[s] = msg
                    elif kind == "HOME_POSITION":
                        homes[s] = msg
                    elif kind == "GPS_GLOBAL_ORIGIN":
                        origins[s] = msg
                    elif kind == "HEARTBEAT":
                        assert (msg.type, msg.autopilot, msg.base_mode, msg.system_status) == (2, 12, 0x1D, 3)
                        assert msg.custom_mode == 0x03040000
                gcs.pending.clear()
            assert len({next(iter(a)) for a in senders.values()}) == 3  # one socket per vehicle
            north = [(glob[s].lat * 1e-7 - glob[1].lat * 1e-7) * np.pi / 180 * EARTH_RADIUS_M for s in (1, 2, 3)]
            east = [(glob[s].lon - glob[1].lon) * 1e-7 * np.pi / 180 * EARTH_RADIUS_M
                    * np.cos(np.radians(glob[1].lat * 1e-7)) for s in (1, 2, 3)]
            mission = fleet.true_positions("mission")
            assert np.allclose(np.array(north), mission[:, 0] - mission[0, 0], atol=0.02)
            assert np.allclose(np.array(east), mission[:, 1] - mission[0, 1], atol=0.02)
            assert abs(east[1] - east[0]) == pytest.approx(5.0, abs=0.02)  # the default 5 m grid
            for s in (1, 2, 3):
                assert (homes[s].latitude, homes[s].longitude) == (glob[s].lat, glob[s].lon)
                assert (origins[s].latitude, origins[s].longitude) == (glob[s].lat, glob[s].lon)
    finally:
        gcs.close()


def test_px4_params_intervals_version_and_refusals():
    gcs = RawGCS(free_udp_ports(1)[0])
    port = gcs.sock.getsockname()[1]
    try:
        cfg = MockConfig(base_port=port, prearm_s=1.0, reject_offboard=True, params=(("COM_OF_LOSS_T", 0.5),))
        with MockFleet(cfg):
            gcs.step()
            gcs.send(m.MAVLink_param_request_list_message(1, 1))
            values = {}
            while len(values) < 7:
                pv = gcs.recv_until(lambda x: x.get_type() == "PARAM_VALUE")
                values[pv.param_id] = pv
            assert values["COM_OF_LOSS_T"].param_value == pytest.approx(0.5)
            # INT32 parameters travel bytewise in the float field, as PX4 sends them
            nav = values["NAV_RCL_ACT"]
            assert nav.param_type == m.MAV_PARAM_TYPE_INT32
            assert struct.unpack("<i", struct.pack("<f", nav.param_value))[0] == 2
            five = struct.unpack("<f", struct.pack("<i", 5))[0]
            gcs.send(m.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", five, m.MAV_PARAM_TYPE_INT32))
            pv = gcs.recv_until(lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "COM_OBL_RC_ACT")
            assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 5
            # arming during prearm is refused with PX4's text
            assert gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_TEMPORARILY_REJECTED
            assert gcs.recv_until(lambda x: x.get_type() == "STATUSTEXT").text.startswith("Arming denied")
            # SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED at 10 Hz
            assert gcs.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 100_000) == m.MAV_RESULT_ACCEPTED
            a = gcs.recv_until(lambda x: x.get_type() == "LOCAL_POSITION_NED")
            b = gcs.recv_until(lambda x: x.get_type() == "LOCAL_POSITION_NED")
            assert b.time_boot_ms - a.time_boot_ms == 100
            assert gcs.command(m.MAV_CMD_REQUEST_MESSAGE, 148) == m.MAV_RESULT_ACCEPTED
            ver = gcs.recv_until(lambda x: x.get_type() == "AUTOPILOT_VERSION")
            assert ver.capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            ext = gcs.recv_until(lambda x: x.get_type() == "EXTENDED_SYS_STATE")
            assert ext.landed_state == m.MAV_LANDED_STATE_ON_GROUND
            # --reject-offboard: refused even with a fresh setpoint
            gcs.send(gcs.velocity_setpoint((0, 0, 0)))
            assert gcs.command(m.MAV_CMD_DO_SET_MODE, 129, 6, 0) == m.MAV_RESULT_TEMPORARILY_REJECTED
            assert gcs.command(12345) == m.MAV_RESULT_UNSUPPORTED
    finally:
        gcs.close()


def test_ardupilot_sysid_alias_and_reject_guided():
    port = free_tcp_ports(1, stride=10)[0]
    from mock_helpers import command, connect

    with MockFleet(MockConfig(autopilot="ardupilot", base_port=port, prearm_s=0, reject_offboard=True,
                              sysids=(7,))) as fleet:
        conn = connect(fleet.endpoints[0])
        try:
            hb = conn.wait_heartbeat(timeout=10)
            assert hb.get_srcSystem() == 7 and hb.base_mode == 0x51  # STABILIZE disarmed
            conn.mav.param_request_read_send(7, 1, b"SYSID_THISMAV", -1)
            pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
            assert pv.param_id == "MAV_SYSID" and pv.param_value == 7.0
            conn.mav.param_set_send(7, 1, b"GUID_TIMEOUT", 1.5, m.MAV_PARAM_TYPE_REAL32)
            pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
            assert (pv.param_id, pv.param_value) == ("GUID_TIMEOUT", 1.5)
            assert command(conn, m.MAV_CMD_DO_SET_MODE, 1, 4, sysid=7) == m.MAV_RESULT_FAILED
            assert command(conn, m.MAV_CMD_DO_SET_MODE, 1, 5, sysid=7) == m.MAV_RESULT_ACCEPTED
        finally:
            conn.close()


def test_cli_mission_endpoints_and_one_line_errors(tmp_path):
    mission = REPO / "missions" / "paper_formation.yaml"
    if not mission.exists():
        pytest.skip("missions/paper_formation.yaml is absent")
    from swarm_mav.mission import load_mission

    veh = load_mission(mission).vehicles
    tcp = free_tcp_ports(veh.count, stride=10)[0]
    proc = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--mission", str(mission), "--autopilot",
                             "ardupilot", "--base-port", str(tcp)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        lines = [proc.stdout.readline().strip() for _ in range(veh.count + 1)]
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    assert lines[-1] == "READY"
    for k, line in enumerate(lines[:-1]):
        assert line == (f"vehicle {k + 1} sysid {veh.sysids[k]} connect tcp:127.0.0.1:{tcp + 10 * k} "
                        f"mavsdk tcpout://127.0.0.1:{tcp + 10 * k}")
    for bad, expected in ((["--loss", "1.5"], "loss must be a probability"),
                          (["--kill", "x@y"], "VEHICLE@SECONDS"),
                          (["--param", "NOPE=1"], "unknown parameter 'NOPE'"),
                          (["--mission", str(tmp_path / "missing.yaml")], "missing.yaml")):
        run = subprocess.run([sys.executable, "-m", "sitl_mock", *bad], capture_output=True, text=True, timeout=30)
        assert run.returncode == 2
        assert expected in run.stderr and "Traceback" not in run.stderr and len(run.stderr.splitlines()) == 1


def test_ardupilot_udp_out_like_sim_vehicle():
    tcp = free_tcp_ports(1, stride=10)[0]
    gcs = RawGCS(free_udp_ports(1)[0])
    out = gcs.sock.getsockname()[1]
    try:
        with MockFleet(MockConfig(autopilot="ardupilot", base_port=tcp, udp_out_port=out, prearm_s=0)) as fleet:
            assert fleet.endpoint_info[0].out == f"udpin:127.0.0.1:{out}"
            hb = gcs.recv_until(lambda x: x.get_type() == "HEARTBEAT")
            assert hb.autopilot == m.MAV_AUTOPILOT_ARDUPILOTMEGA
            gcs.send(m.MAVLink_command_long_message(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0))
            ack = gcs.recv_until(lambda x: x.get_type() == "COMMAND_ACK")
            assert ack.result == m.MAV_RESULT_ACCEPTED and fleet.modes()[0] == 4
    finally:
        gcs.close()
