"""Decentralised flight end to end: the built-in mock over real UDP, a Zenoh router on loopback
and one `swarm-mav agent` process per vehicle (`swarm_mav.agent.launch`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

os.environ.setdefault("MAVLINK20", "1")

from sitl_mock.ports import free_tcp_ports
from swarm_mav.agent.launch import LaunchOptions, launch_agents
from swarm_mav.coordinator.progress import KeptProgress
from swarm_mav.link.masks import decode_mode
from swarm_mav.mission import load_mission
from swarm_mav.record.reader import open_record

ROOT = Path(__file__).resolve().parents[2]
SQUARE = Path(__file__).resolve().parent / "data" / "square4.yaml"


_Quiet = KeptProgress  # the tests read what a flight said


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "swarm_mav.cli", *args], check=False, capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout)


def _agent(out: Path, v: int) -> dict:
    return json.loads((out / f"agent-{v}" / "agent.json").read_text())


def _heartbeats(rec, after_ns: int) -> list:
    """The vehicle's own HEARTBEATs (component 1) received at or after log time after_ns."""
    mav = mavlink2.MAVLink(None)
    out = []
    for direction, _sysid, t_ns, data in rec.raw_frames():
        if direction == "in" and t_ns >= after_ns:
            m = mav.decode(bytearray(data))
            if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_HEARTBEAT and m.get_srcComponent() == 1:
                out.append(m)
    return out


def _final_error(record: Path, report_dir: Path) -> float:
    r = cli("report", str(record), "--out", str(report_dir))
    assert r.returncode == 0, r.stderr
    return float(json.loads((report_dir / "metrics.json").read_text())["swarm"]["formation_error_m"]["end"])


@pytest.mark.slow
def test_lockstep_agents_reproduce_the_central_core_bit_for_bit(tmp_path: Path) -> None:
    out = tmp_path / "agents"
    summary = launch_agents(load_mission(SQUARE), LaunchOptions(out_dir=out, lockstep=True), _Quiet())
    assert summary.exit_code == 0, summary.text() + (out / "agent-1" / "agent.log").read_text()
    for v in range(1, 5):
        a = _agent(out, v)
        assert a["reason"] == "completed" and a["lost"] == [] and a["ticks"] == 201
        assert a["age_max_s"] == 0.0  # lockstep: every neighbour's state of the same tick
        with open_record(out / f"agent-{v}" / "run.mcap") as rec:
            assert rec.complete and rec.source == "agent"
    # the merged fleet record goes through the central FlightCore: every setpoint bit for bit
    r = cli("replay", str(summary.merged))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "201 ticks, 804 setpoints: identical (bit for bit" in r.stdout
    assert "estimates and controller state identical too" in r.stdout
    # and the fleet reaches the formation the central run reaches (its start differs by the barrier)
    e_agents = summary.final_formation_error_m
    assert e_agents is not None and (out / "report.html").is_file()
    c = cli("run", str(SQUARE), "--lockstep", "--out", str(tmp_path / "central"), "--no-figures")
    assert c.returncode == 0, c.stderr
    e_central = _final_error(tmp_path / "central" / "run.mcap", tmp_path / "report_central")
    assert e_agents < 0.5 and e_agents <= 2.0 * e_central + 0.02, (e_agents, e_central)


@pytest.mark.slow
def test_a_mission_file_mismatch_is_refused_before_arming(tmp_path: Path) -> None:
    other = tmp_path / "square4.yaml"
    other.write_text(SQUARE.read_text().replace("velocity: [0.3, 0.0]", "velocity: [0.4, 0.0]"))
    out = tmp_path / "agents"
    summary = launch_agents(load_mission(SQUARE), LaunchOptions(out_dir=out, lockstep=True,
                                                                vehicle_missions=((3, str(other)),)), _Quiet())
    assert summary.exit_code == 1
    for v in range(1, 5):
        a = _agent(out, v)
        log = (out / f"agent-{v}" / "agent.log").read_text()
        assert a["reason"] == "refused" and "mission mismatch" in a["fault"] and "nothing armed" in a["fault"], a
        assert "arming and taking off" not in log
        with open_record(out / f"agent-{v}" / "run.mcap") as rec:
            sent = [e for e in rec.topic("/events") if e["kind"] == "ack"]
            assert rec.complete and not sent  # no command ever acknowledged: none was sent
    assert summary.merged is None


@pytest.mark.slow
def test_sigkill_of_one_agent_its_neighbours_report_it_and_fly_on(tmp_path: Path) -> None:
    mission = load_mission(SQUARE)
    out = tmp_path / "agents"
    summary = launch_agents(mission, LaunchOptions(out_dir=out, kill=((4, 1.5),)), _Quiet())
    assert summary.codes[4] == -9
    with open_record(out / "agent-4" / "run.mcap") as rec:
        killed_at = max(float(r["t_ns"]) for r in rec.rows("setpoint")) / 1e9
        assert not rec.complete
    timeout = mission.safety.link_timeout_s
    for v in (1, 2, 3):
        a = _agent(out, v)
        assert summary.codes[v] == 0, (out / f"agent-{v}" / "agent.log").read_text()
        assert a["reason"] == "completed" and a["lost"] == [4], a
        with open_record(out / f"agent-{v}" / "run.mcap") as rec:
            assert rec.complete
            t_end = max(float(r["t_ns"]) for r in rec.rows("setpoint")) / 1e9
            t0 = next(e["t_ns"] for e in rec.topic("/events") if e["kind"] == "control_start") / 1e9
            lost_events = [e for e in rec.topic("/events") if e["kind"] == "link" and "sysid 4 lost" in e["text"]]
        assert lost_events
        assert t_end - t0 == pytest.approx(mission.duration_s, abs=0.05)  # flew the whole mission
        lost_at = a["lost_at_s"]["4"]
        assert 0.0 < lost_at - (killed_at - t0) <= timeout, (lost_at, killed_at - t0)
    assert np.isfinite(_final_error(summary.merged, tmp_path / "report"))


@pytest.mark.slow
@pytest.mark.parametrize("command", ["hold", "land"])
def test_fleet_command_over_zenoh_ends_every_agents_formation(tmp_path: Path, command: str) -> None:
    """`swarm-mav fleet hold|land` mid-flight: every agent acknowledges, leaves the formation, and
    puts its vehicle in the autopilot's mode for it (AUTO_LOITER / AUTO_LAND on PX4)."""
    long = tmp_path / "square4.yaml"
    long.write_text(SQUARE.read_text().replace("duration_s: 4.0", "duration_s: 600.0"))
    mission = load_mission(long)
    out = tmp_path / "agents"
    port = int(free_tcp_ports(1)[0])
    result: dict[str, object] = {}

    def fly() -> None:
        result["summary"] = launch_agents(mission, LaunchOptions(out_dir=out, lockstep=True, router_port=port,
                                                                 figures=False), _Quiet())

    th = threading.Thread(target=fly)
    th.start()
    try:
        deadline = time.monotonic() + 240
        while not all((out / f"agent-{v}" / "agent.log").is_file() and
                      "formation control starts" in (out / f"agent-{v}" / "agent.log").read_text()
                      for v in range(1, 5)):
            assert time.monotonic() < deadline and th.is_alive()
            time.sleep(0.2)  # watching other processes' logs, not synchronising data
        r = cli("fleet", command, str(long), "--zenoh", f"tcp/127.0.0.1:{port}", "--timeout", "30")
        assert r.returncode == 0, r.stdout + r.stderr
        assert r.stdout.count("acknowledged") == 4 and "every agent has it" in r.stdout
    finally:
        th.join(300)
    summary = result["summary"]
    assert summary.exit_code == 0  # type: ignore[attr-defined]
    for v in range(1, 5):
        a = _agent(out, v)
        assert a["reason"] == "operator" and a["t_s"] < 600.0, a
        assert f"the operator says {command}" in (out / f"agent-{v}" / "agent.log").read_text()
        with open_record(out / f"agent-{v}" / "run.mcap") as rec:
            t_op = next(e["t_ns"] for e in rec.topic("/events") if e["kind"] == "operator")
            modes = [decode_mode("px4", m.base_mode, m.custom_mode) for m in _heartbeats(rec, t_op)]
        want = "AUTO_LAND" if command == "land" else "AUTO_LOITER"
        assert modes and modes[-1] == want, modes  # what the vehicle itself said last
