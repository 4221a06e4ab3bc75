"""Twelve agents in real time on this machine (missions/flocking12.yaml), against the central `run`
of the same mission in the same test: the built-in mock over real UDP, a loopback Zenoh router
and one `swarm-mav agent` process per vehicle.

What is compared is the formation error at the end of the mission, which both flights measure
the same way (the report of their run.mcap). The margin is the issue's: the agents' final error
within a factor of 2 of the central run's. Central run and agents fly the whole mission; nothing
here depends on how fast the machine is, only on the agents keeping up with their own vehicle's
telemetry (each ticks on at least 95% of its samples) and so never losing a neighbour.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm_mav.agent.launch import LaunchOptions, launch_agents
from swarm_mav.coordinator.progress import KeptProgress
from swarm_mav.coordinator.run import RunOptions, run_mission
from swarm_mav.mission import load_mission

FLOCKING12 = Path(__file__).resolve().parents[2] / "missions" / "flocking12.yaml"

pytestmark = pytest.mark.slow  # about two minutes per flight


@pytest.fixture(scope="module")
def central(tmp_path_factory: pytest.TempPathFactory) -> float:
    """The central coordinator's final formation error on the same mission, in real time."""
    out = tmp_path_factory.mktemp("central")
    s = run_mission(load_mission(FLOCKING12), RunOptions(out_dir=out), KeptProgress())
    assert s.reason == "completed" and s.final_formation_error_m is not None, s.text()
    return float(s.final_formation_error_m)


def _fly(out: Path, extra: tuple[str, ...] = ()) -> tuple[float, list[dict]]:
    mission = load_mission(FLOCKING12)
    s = launch_agents(mission, LaunchOptions(out_dir=out, agent_args=extra), KeptProgress())
    rows = [json.loads((out / f"agent-{v}" / "agent.json").read_text()) for v in range(1, 13)]
    logs = "\n".join((out / f"agent-{v}" / "agent.log").read_text()[-600:] for v in range(1, 13))
    assert s.exit_code == 0 and s.final_formation_error_m is not None, s.text() + logs
    periods = mission.duration_s * mission.control_rate_hz
    for r in rows:
        assert r["reason"] == "completed" and r["lost"] == [], r
        assert r["ticks"] >= 0.95 * periods, r  # kept up with its own vehicle's telemetry
    return float(s.final_formation_error_m), rows


def test_twelve_agents_reach_the_central_runs_formation_error(tmp_path: Path, central: float) -> None:
    error, rows = _fly(tmp_path / "agents")
    assert error <= 2.0 * central, (error, central)
    assert all(r["states_dropped"] == 0 for r in rows)


def test_with_a_fifth_of_the_states_dropped_and_100_ms_late_they_still_converge(tmp_path: Path,
                                                                                  central: float) -> None:
    error, rows = _fly(tmp_path / "faults", ("--drop=0.2", "--delay-ms=100"))
    received = sum(r["states_received"] for r in rows)
    dropped = sum(r["states_dropped"] for r in rows)
    assert dropped / (received + dropped) == pytest.approx(0.2, abs=0.02)  # the faults were injected
    assert all(r["age_median_s"] >= 0.1 for r in rows)  # every state used was at least 100 ms old
    # the bound derived for these faults (agent/freshness.py) kept every neighbour: none was lost
    log = (tmp_path / "faults" / "agent-1" / "agent.log").read_text()
    assert "neighbour freshness bound 2300 ms" in log and "(stable)" in log
    # converged: two orders of magnitude below where it started (9.5 m). Not to the central run's
    # error: with every state at least 100 ms (one tick) old and a fifth of them missing, the
    # certificate's radius at the bound is 0.998 against 0.966 without delay (a slower decay)
    metrics = json.loads((tmp_path / "faults" / "metrics.json").read_text())["swarm"]["formation_error_m"]
    assert error <= 0.01 * metrics["start"], (error, metrics, central)
