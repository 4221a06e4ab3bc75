"""`run --connect`: the same coordinator against vehicles it did not start, the way it flies real
SITL or hardware: a separate `sitl-mock` process, ArduPilot-style TCP servers (tcp:127.0.0.1:5760+10i),
homes 10 m apart with every LOCAL_POSITION_NED starting at (0, 0)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import _Quiet

from swarm_mav.coordinator.mockproc import MockProcess
from swarm_mav.coordinator.run import RunOptions, run_mission
from swarm_mav.errors import LinkTimeout, PreflightError
from swarm_mav.mission import load_mission


def _free_tcp_base(n: int) -> int:
    from sitl_mock.ports import free_tcp_ports

    return free_tcp_ports(n, stride=10)[0]


@pytest.fixture
def ardupilot_fleet(mission_file) -> Iterator[tuple[Path, MockProcess]]:
    """Three ArduPilot-flavoured vehicles in their own process, homes on a 10 m line."""
    base = _free_tcp_base(3)
    positions = [[0.0, 0.0], [0.0, 10.0], [0.0, 20.0]]
    path = mission_file("paper_formation", {
        "name": "three_apm", "duration_s": 8.0,
        "vehicles.count": 3, "vehicles.autopilot": "ardupilot", "vehicles.initial_positions": positions,
        "vehicles.connections": [f"tcp:127.0.0.1:{base + 10 * i}" for i in range(3)],
        "formation": {"type": "constant", "shape": {"kind": "line", "spacing_m": 4.0}},
        "graph": {"topology": "ring"}, "reference": {"type": "zero"},
        "observer": {"type": "kalman"}, "setpoint.max_accel_mps2": 4.0,
    })
    with MockProcess(["--mission", str(path), "--base-port", str(base), "--prearm-s", "4",
                      "--no-velocity"]) as mock:
        yield path, mock


def test_connect_asks_before_arming_and_a_no_arms_nothing(ardupilot_fleet) -> None:
    path, mock = ardupilot_fleet
    asked: list[str] = []

    def decline(question: str) -> bool:
        asked.append(question)
        return False

    progress = _Quiet()
    with pytest.raises(PreflightError, match="not confirmed: nothing armed"):
        run_mission(load_mission(path), RunOptions(connect=True, confirm=decline, record=False), progress)
    assert asked == ["Arm and fly these vehicles?"]
    summary = next(line for line in progress.lines if line.startswith("Pre-flight summary"))
    # the three vehicles each report (0, 0) in their own frame; the summary shows them 10 m apart
    east = sorted(float(line.split(" E ")[1].split()[0]) for line in summary.splitlines()[1:4])
    assert east == pytest.approx([0.0, 10.0, 20.0], abs=0.05)
    assert mock.running


def test_connect_flies_ardupilot_over_tcp(ardupilot_fleet, tmp_path: Path) -> None:
    """With --yes: GUIDED retried until the heartbeat confirms it (the mock, like ArduCopter during
    boot, ACKs it and does not apply it while its EKF settles), take-off, the formation in one
    mission frame, BRAKE at the end."""
    path, _ = ardupilot_fleet
    progress = _Quiet()
    summary = run_mission(load_mission(path), RunOptions(connect=True, yes=True, out_dir=tmp_path / "o",
                                                         figures=False), progress)
    assert summary.reason == "completed", summary.text() + "\n".join(progress.lines)
    m = summary.metrics
    assert m["velocity_source"] == "estimate"  # not our embedded mock: no truth file
    final = np.array(m["final_positions"])
    # a 4 m line along east, wherever the consensus put it; the mission frame spans the 10 m homes
    assert np.ptp(final[:, 1]) == pytest.approx(8.0, abs=0.1)
    assert m["formation_error"][-1] < 0.1


def test_cli_connect_without_a_terminal_refuses(ardupilot_fleet, tmp_path: Path) -> None:
    path, _ = ardupilot_fleet
    proc = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "run", str(path), "--connect",
                           "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "pass --yes" in proc.stderr


def _slow_ekf_fleet(mission_file, origin_s: float) -> tuple[Path, list[str]]:
    base = _free_tcp_base(2)
    path = mission_file("paper_formation", {
        "name": "slow_ekf", "duration_s": 3.0, "vehicles.count": 2, "vehicles.autopilot": "ardupilot",
        "vehicles.initial_positions": [[0.0, 0.0], [0.0, 10.0]],
        "vehicles.connections": [f"tcp:127.0.0.1:{base + 10 * i}" for i in range(2)],
        "formation": {"type": "constant", "shape": {"kind": "line", "spacing_m": 4.0}},
        "graph": {"topology": "ring"}, "reference": {"type": "zero"},
        "observer": {"type": "kalman"}, "setpoint.max_accel_mps2": 4.0,
    })
    return path, ["--mission", str(path), "--base-port", str(base), "--origin-s", str(origin_s),
                  "--prearm-s", str(origin_s), "--no-velocity"]


def test_connect_waits_for_a_slow_ekf_while_it_heartbeats(mission_file, tmp_path: Path) -> None:
    """ArduCopter gives its EKF origin 20-45 s after boot. The mock withholds HOME_POSITION /
    GPS_GLOBAL_ORIGIN for 6 s (then says 'EKF3 IMU0 origin set'), beyond --connect-timeout 2: the
    vehicles keep heartbeating, so the wait goes on, saying what each still waits for, and flies.
    (Before: 'no confirmation within 2 s'.)"""
    path, args = _slow_ekf_fleet(mission_file, 6.0)
    progress = _Quiet()
    with MockProcess(args):
        summary = run_mission(load_mission(path), RunOptions(connect=True, yes=True, out_dir=tmp_path / "o",
                                                             figures=False, connect_timeout_s=2.0), progress)
    assert summary.reason == "completed", summary.text() + "\n".join(progress.lines)
    waiting = [line for line in progress.lines if line.startswith("still waiting for HOME_POSITION")]
    assert waiting and "vehicle sysid" in waiting[0], progress.lines


def test_connect_gives_up_at_wait_max_and_names_the_flag(mission_file, tmp_path: Path) -> None:
    path, args = _slow_ekf_fleet(mission_file, 60.0)
    progress = _Quiet()
    with MockProcess(args), pytest.raises(LinkTimeout, match="raise it with --wait-max") as info:
        run_mission(load_mission(path), RunOptions(connect=True, yes=True, out_dir=tmp_path / "o",
                                                   figures=False, connect_timeout_s=2.0, wait_max_s=4.0), progress)
    assert "HOME_POSITION" in str(info.value) and "vehicle sysid 1" in str(info.value)
