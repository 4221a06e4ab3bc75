"""With --signing-key the mock obeys only frames signed with that key, counts and reports the rest."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import subprocess
import sys
import time

from mock_helpers import command, connect, wait_msg
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import MockConfig, MockFleet, free_udp_ports

KEY = bytes(range(1, 33))


def test_signing_rejects_unsigned_and_wrongly_signed(tmp_path):
    port = free_udp_ports(1)[0]
    with MockFleet(MockConfig(base_port=port, prearm_s=0, speedup=2.0, signing_key=KEY)) as fleet:
        conn = connect(fleet.endpoints[0])
        try:
            conn.setup_signing(KEY, sign_outgoing=True)
            hb = conn.wait_heartbeat(timeout=10)  # pymavlink with a key accepts only signed telemetry
            assert hb is not None and conn.mav.signing.goodsig_count > 0
            # unsigned and wrongly signed setpoints / commands: no effect, counted
            plain = mavlink.MAVLink(None, 255, 190)
            wrong = mavlink.MAVLink(None, 255, 190)
            wrong.signing.secret_key = bytes(32)
            wrong.signing.sign_outgoing = True
            wrong.signing.timestamp = conn.mav.signing.timestamp + 10
            for mav in (plain, wrong):
                arm = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
                sp = mavlink.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, 1, 0x0DC7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0).pack(mav)
                for data in (arm, sp) * 5:
                    conn.write(data)
            wait_msg(conn, "STATUSTEXT", lambda s: s.text.startswith("Signing: rejected"))
            deadline = time.monotonic() + 5
            while fleet.rejected_frames() != (10, 10) and time.monotonic() < deadline:
                conn.recv_match(blocking=True, timeout=0.05)
            assert not fleet.armed()[0]
            unsigned, bad = fleet.rejected_frames()
            assert unsigned == 10 and bad == 10
            # the properly signed command works
            assert command(conn, 400, 1) == mavlink.MAV_RESULT_ACCEPTED
            assert fleet.armed()[0]
        finally:
            conn.close()


def test_cli_reports_rejections_on_exit(tmp_path):
    port = free_udp_ports(1)[0]
    key_file = tmp_path / "key.txt"
    key_file.write_text(KEY.hex() + "\n")
    proc = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--base-port", str(port), "--signing-key",
                             str(key_file), "--prearm-s", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line.strip())
            if line.strip() == "READY":
                break
        assert lines[0] == f"vehicle 1 sysid 1 connect udpin:127.0.0.1:{port} mavsdk udpin://127.0.0.1:{port}"
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        conn.setup_signing(KEY, sign_outgoing=True)
        conn.wait_heartbeat(timeout=10)
        plain = mavlink.MAVLink(None, 255, 190)
        for _ in range(3):
            conn.write(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(plain))
        wait_msg(conn, "STATUSTEXT", lambda s: s.text.startswith("Signing: rejected"))
        conn.close()
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0
    assert "3 unsigned and 0 wrongly signed frames rejected" in err
