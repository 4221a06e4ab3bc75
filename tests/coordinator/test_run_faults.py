"""Faults: lossy links, a vehicle that dies, a vehicle that refuses, Ctrl-C, and what goes on the wire."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from conftest import MISSIONS
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.record.reader import open_record

SET_POSITION_TARGET_LOCAL_NED = 84
HEARTBEAT = 0
COMMAND_LONG = 76


def _decode(frames):
    mav = mavlink2.MAVLink(None)
    for direction, _sysid, _t_ns, data in frames:
        try:
            yield direction, mav.decode(bytearray(data))
        except Exception:  # noqa: BLE001 - a frame pymavlink cannot decode is counted by the caller
            yield direction, None


def test_lossy_link_still_converges(fly, mission_file) -> None:
    """20% loss both ways and 20 ms of jitter, in real time. Tolerance: formation error below
    0.02 m after 10 s (measured about 1e-3 m; the observer bridges the missing samples)."""
    path = mission_file("paper_formation", {"duration_s": 12.0})
    summary, progress, _ = fly(path, mock_args=("--loss=0.2", "--jitter-ms=20", "--seed=7"))
    assert summary.reason == "completed", summary.text() + "\n" + "\n".join(progress.lines)
    assert summary.lost == []
    m = summary.metrics
    t, err = np.array(m["t"]), np.array(m["formation_error"])
    assert err[t >= 10].max() < 0.02


def test_vehicle_killed_mid_mission(fly, mission_file) -> None:
    """Vehicle 3 of 6 goes silent mid-mission: it is reported lost, the others carry on (the
    directed ring without it is a path, which still has a spanning tree) and converge."""
    path = mission_file("paper_formation", {"duration_s": 14.0})
    # sim time since boot: PX4 take-off ends near 9 s, so this is about 4 s into the mission
    summary, progress, out = fly(path, lockstep=True, mock_args=("--kill=3@13",))
    assert summary.reason == "completed", summary.text()
    assert summary.lost == [3]
    assert any("sysid 3 lost" in line for line in progress.lines), progress.lines
    with open_record(out / "run.mcap") as rec:
        assert any(e.get("kind") == "link" and e.get("sysid") == 3 for e in rec.topic("/events"))
        last_tick = max(r["tick"] for r in rec.rows("setpoint"))
        last = {r["sysid"] for r in rec.rows("setpoint") if r["tick"] == last_tick}
    assert last == {1, 2, 4, 5, 6}  # no setpoints for the lost vehicle
    assert summary.metrics["formation_error"][-1] < 0.05  # measured over the remaining five


def test_offboard_refused_arms_nothing(fly, mission_file) -> None:
    path = mission_file("paper_formation", {"duration_s": 5.0})
    summary, progress, out = fly(path, lockstep=True, mock_args=("--reject-offboard",), mode_timeout_s=3.0)
    assert summary.reason == "refused"
    assert "switching to offboard" in summary.fault
    assert "Switching to Offboard is currently not possible" in summary.fault
    assert summary.exit_code == 1
    with open_record(out / "run.mcap") as rec:
        msgs = list(_decode(rec.raw_frames()))
    arms = [m for d, m in msgs if d == "out" and m is not None and m.get_msgId() == COMMAND_LONG
            and m.command == 400 and m.param1 == 1]
    armed_heartbeats = [m for d, m in msgs if d == "in" and m is not None and m.get_msgId() == HEARTBEAT
                        and m.base_mode & 128]
    assert arms == [] and armed_heartbeats == []


def test_setpoints_on_the_wire_are_finite_and_saturated(fly, mission_file) -> None:
    """Decode every SET_POSITION_TARGET_LOCAL_NED that left the coordinator in a run: each field
    its type_mask uses is finite, and the acceleration is within the mission's limit."""
    limit = 8.0  # well below the paper's 66 m/s^2 peak, so saturation really happens
    path = mission_file("paper_formation", {"duration_s": 4.0, "setpoint.max_accel_mps2": limit})
    summary, _, out = fly(path, lockstep=True)
    assert summary.reason == "completed"
    with open_record(out / "run.mcap") as rec:
        sent = [m for d, m in _decode(rec.raw_frames()) if d == "out" and m is not None
                and m.get_msgId() == SET_POSITION_TARGET_LOCAL_NED]
    assert len(sent) >= 6 * 200
    acc = np.array([[m.afx, m.afy, m.afz] for m in sent if m.type_mask == 0x0C3F])
    assert len(acc) >= 6 * 200 and np.isfinite(acc).all()
    norms = np.linalg.norm(acc, axis=1)
    assert norms.max() <= limit * (1 + 1e-6)  # float32 on the wire
    assert (norms > 0.99 * limit).any()  # the limit was reached, so the check is not vacuous


def test_ctrl_c_holds_every_vehicle_and_exits_0(tmp_path: Path) -> None:
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "swarm_mav.cli", "run", str(MISSIONS / "paper_flocking.yaml"), "--lockstep",
           "--out", str(out), "--no-figures", "--mock-arg=--prearm-s=0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    deadline = time.monotonic() + 120
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        if "formation error" in line:  # control has started
            proc.send_signal(signal.SIGINT)
            break
        assert time.monotonic() < deadline, "".join(lines)
    rest, _ = proc.communicate(timeout=60)
    lines.append(rest)
    text = "".join(lines)
    assert proc.returncode == 0, text
    assert "paper_flocking: interrupted" in text
    with open_record(out / "run.mcap") as rec:
        modes = [e["text"] for e in rec.topic("/events") if e.get("kind") == "mode"]
    held = {int(t.split()[1].rstrip(":")) for t in modes if t.endswith("-> AUTO_LOITER")}
    assert held == {1, 2, 3, 4, 5, 6}, modes


def test_flight_core_never_outputs_nan() -> None:
    from swarm_mav.flight import FlightCore, Samples
    from swarm_mav.mission import load_mission
    from swarm_mav.scenario import build_scenario

    scenario = build_scenario(load_mission(MISSIONS / "paper_formation.yaml"))
    core = FlightCore(scenario, z_ref_m=-5.0)
    p = np.zeros((6, 3))
    p[:, :2] = scenario.p0
    core.tick(0.0, Samples(np.ones(6, bool), np.zeros(6), p))
    p[2] = np.nan  # a corrupt sample from vehicle 3
    for k in range(1, 50):
        cmd = core.tick(0.02 * k, Samples(np.ones(6, bool), np.full(6, 0.02 * k), p))
        assert np.isfinite(cmd.acceleration).all() and np.isfinite(cmd.velocity).all()
        # it never reaches the controller's state, which would poison every later tick
        assert np.isfinite(cmd.phi).all() and np.isfinite(cmd.p_hat).all()


@pytest.mark.parametrize("what", ["nothing answers"])
def test_connect_to_nothing_names_the_vehicle(mission_file, what: str, tmp_path: Path) -> None:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    path = mission_file("paper_formation", {"vehicles.connections": [f"udpin:127.0.0.1:{port}"] * 6})
    proc = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "run", str(path), "--connect", "--yes",
                           "--out", str(tmp_path / "o"), "--connect-timeout", "2"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert "no HEARTBEAT within 2 s from vehicle 1 (sysid 1)" in proc.stderr


def test_failing_certificate_never_arms(mission_file, tmp_path: Path) -> None:
    # gamma this high is Hurwitz in continuous time but the 50 Hz tick diverges (sampled check)
    path = mission_file("paper_formation", {"controller.gamma": 150.0})
    proc = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "run", str(path), "--lockstep",
                           "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert "certificate fails, nothing will be armed" in proc.stderr
    assert not (tmp_path / "o" / "run.mcap").exists()  # refused before any link or mock was opened


def test_ctrl_c_during_take_off_lands_and_disarms(tmp_path: Path) -> None:
    """Ctrl-C while the vehicles climb: the take-off wait stops, what flies lands, all disarm."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "swarm_mav.cli", "run", str(MISSIONS / "paper_formation.yaml"),
           "--lockstep", "--out", str(out), "--no-figures", "--mock-arg=--prearm-s=0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "taking off" in line:
            proc.send_signal(signal.SIGINT)
            break
    rest, _ = proc.communicate(timeout=120)
    text = "".join(lines) + rest
    assert proc.returncode == 0, text
    assert "paper_formation: interrupted" in text and "formation control starts" not in text
    with open_record(out / "run.mcap") as rec:
        msgs = [m for d, m in _decode(rec.raw_frames()) if d == "in" and m is not None
                and m.get_msgId() == HEARTBEAT and m.get_srcComponent() == 1]
    last = {}
    for m in msgs:
        last[m.get_srcSystem()] = m
    assert sorted(last) == [1, 2, 3, 4, 5, 6]
    assert all(not m.base_mode & 128 for m in last.values())  # every vehicle disarmed at the end
