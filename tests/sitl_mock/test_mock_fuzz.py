"""10^5 random and mutated datagrams never crash the mock or stall another vehicle's stream."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
from mock_helpers import adjacent_gcs
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.codec import crc16

m = mavlink


def _corpus() -> list[bytes]:
    mav = m.MAVLink(None, 255, 190)
    msgs = [
        m.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 511, 0, 32, 1000, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0),
        m.MAVLink_command_int_message(1, 1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 0, 5.0),
        m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x0DC7, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0),
        m.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.0, 9),
        m.MAVLink_param_request_read_message(1, 1, b"NAV_RCL_ACT", -1),
        m.MAVLink_param_request_list_message(1, 1),
        m.MAVLink_set_mode_message(1, 1, 0x00060000),
        m.MAVLink_timesync_message(0, 5),
        m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
    ]
    return [msg.pack(mav) for msg in msgs]


def _reframe(frame: bytearray) -> bytes:
    """Fix length and CRC after a payload mutation, so the frame reaches the handlers."""
    plen = len(frame) - 12
    frame[1] = plen
    frame[2] = 0
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    entry = m.mavlink_map.get(msgid)
    extra = entry.crc_extra if entry is not None else 0
    crc = crc16(bytes(frame[1:10 + plen]) + bytes((extra,)))
    frame[10 + plen:12 + plen] = struct.pack("<H", crc)
    return bytes(frame)


def _mutants(n: int, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    corpus = _corpus()
    out = []
    for k in range(n):
        base = bytearray(corpus[k % len(corpus)])
        kind = k % 5
        if kind == 0:  # random bytes, sometimes starting with a magic byte
            data = rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8).tobytes()
            out.append((b"\xfd" if k % 2 else b"\xfe") + data if k % 3 == 0 else data)
        elif kind == 1:  # byte flips
            for _ in range(rng.integers(1, 4)):
                base[rng.integers(0, len(base))] = rng.integers(0, 256)
            out.append(bytes(base))
        elif kind == 2:  # random payload with a valid CRC: reaches the message handlers
            payload = rng.integers(0, 256, rng.integers(1, 60), dtype=np.uint8).tobytes()
            out.append(_reframe(bytearray(base[:10]) + payload + b"\0\0"))
        elif kind == 3:  # truncated or extended
            cut = rng.integers(0, len(base) + 20)
            out.append(bytes(base[:cut]) + rng.integers(0, 256, rng.integers(0, 20), dtype=np.uint8).tobytes())
        else:  # NaN / Inf / huge values in valid frames, several frames in one datagram
            payload = bytearray(base[10:-2])
            for j in range(0, len(payload) - 3, 4):
                payload[j:j + 4] = struct.pack("<f", float(rng.choice([np.nan, np.inf, -np.inf, 1e38, -0.0])))
            out.append(_reframe(bytearray(base[:10]) + payload + b"\0\0") * int(rng.integers(1, 4)))
    return out


def test_garbage_never_crashes_or_stalls():
    g1, g2 = adjacent_gcs(2)
    base = g1.sock.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--vehicles", "2", "--base-port", str(base),
                             "--prearm-s", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stamps2: list[tuple[float, int]] = []
    done = threading.Event()

    def drain_vehicle_2() -> None:
        while not done.is_set():
            try:
                msg = g2.recv_until(lambda x: x.get_type() == "LOCAL_POSITION_NED", timeout_s=1.0)
            except AssertionError:
                continue
            stamps2.append((time.monotonic(), msg.time_boot_ms))

    try:
        assert proc.stdout.readline().startswith("vehicle 1 sysid 1 connect udpin:127.0.0.1:")
        g1.recv_until(lambda msg: msg.get_type() == "HEARTBEAT")
        g2.recv_until(lambda msg: msg.get_type() == "HEARTBEAT")
        drainer = threading.Thread(target=drain_vehicle_2, daemon=True)
        drainer.start()
        mutants = _mutants(100_000)
        probe_mav = m.MAVLink(None, 255, 190)
        t0 = time.monotonic()
        for start in range(0, len(mutants), 2000):
            for data in mutants[start:start + 2000]:
                fuzz.sendto(data, g1.addr)
            # pace on the mock itself: the fuzzed vehicle must still answer a TIMESYNC request (sent from
            # the ground station's socket: valid fuzz frames make the vehicle answer the fuzz socket)
            g1.sock.sendto(m.MAVLink_timesync_message(0, 777_000 + start).pack(probe_mav), g1.addr)
            g1.recv_until(lambda x, s=start: x.get_type() == "TIMESYNC" and x.ts1 == 777_000 + s, timeout_s=10)
        wall = time.monotonic() - t0
        done.set()
        drainer.join(5)
        assert proc.poll() is None  # still running
        # vehicle 2 kept streaming at 50 Hz meanwhile: in order, no stall, about real time
        ms = [s for _, s in stamps2 if s > 0]
        assert ms == sorted(ms) and len(ms) > 10
        gaps = np.diff([t for t, _ in stamps2])
        assert gaps.max() < 0.5, gaps.max()
        assert (ms[-1] - ms[0]) / 1000 > 0.7 * wall - 0.5, ((ms[-1] - ms[0]) / 1000, wall)
        # and the fuzzed vehicle still answers as an autopilot
        g1.pending.clear()
        g1.tick()
        assert g1.command(m.MAV_CMD_REQUEST_MESSAGE, 148) == m.MAV_RESULT_ACCEPTED
    finally:
        done.set()
        proc.terminate()
        _, err = proc.communicate(timeout=10)
        fuzz.close()
        g1.close()
        g2.close()
    assert proc.returncode == 0, err
    garbage = int(err.split(" garbage bytes")[0].rsplit(" ", 1)[1])
    assert garbage > 1_000_000
