"""How `run` schedules the built-in mock's processes (coordinator/mockproc.py `apply_policy`): the
policy is set in the child before it runs, only for a real-time flight over several networks, and a
bad policy is refused before anything starts."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from sitl_mock.ports import free_udp_ports
from swarm_mav.coordinator import mockproc
from swarm_mav.coordinator.mockproc import MockProcess, policy_parts
from swarm_mav.coordinator.run import RunOptions, _mock_policy
from swarm_mav.mission import load_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the policy is set between fork and exec")


def _autogroup_nice(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/autogroup") as f:
            return int(f.read().split("nice")[1])
    except OSError:  # no autogroup in this kernel
        return None


@linux
def test_a_mock_started_with_a_policy_runs_at_it_and_one_without_at_the_defaults() -> None:
    ports = free_udp_ports(2)

    def args(k: int) -> list[str]:
        return ["--vehicles", "1", "--prearm-s", "0", "--gcs-port", str(ports[k])]
    with MockProcess(args(0), policy="batch+nice5") as mock, MockProcess(args(1)) as plain:
        assert mock.pid is not None and plain.pid is not None and mock.endpoints
        assert os.sched_getscheduler(mock.pid) == os.SCHED_BATCH
        assert os.getpriority(os.PRIO_PROCESS, mock.pid) == 5
        assert _autogroup_nice(mock.pid) in (5, None)  # its session's group too, where the kernel has them
        assert os.sched_getscheduler(plain.pid) == os.sched_getscheduler(0)
        assert os.getpriority(os.PRIO_PROCESS, plain.pid) == os.getpriority(os.PRIO_PROCESS, 0)
        assert _autogroup_nice(plain.pid) in (0, None)


@pytest.mark.parametrize("policy", ["fifo", "nice", "nice-5", "batch+idle", ""])
def test_a_bad_mock_policy_is_refused_before_the_mock_starts(policy: str) -> None:
    with pytest.raises(ValueError, match="batch or niceN"):
        policy_parts(policy)
    mock = MockProcess(["--vehicles", "1"], policy=policy or "+")
    with pytest.raises(ValueError, match="batch or niceN"):
        mock.__enter__()
    assert mock.pid is None


def test_run_sets_the_real_time_policy_only_on_a_real_time_flight_over_several_networks(monkeypatch) -> None:
    big, small = load_mission(MISSIONS / "swarm256_3d.yaml"), load_mission(MISSIONS / "paper_flocking.yaml")
    assert len(big.vehicles.networks) >= 2 and not small.vehicles.networks
    monkeypatch.setattr(mockproc, "REALTIME_POLICY", "batch")
    assert _mock_policy(big, RunOptions()) == "batch"
    assert _mock_policy(big, RunOptions(lockstep=True)) is None
    assert _mock_policy(small, RunOptions()) is None


def test_run_adds_the_real_time_mock_arguments_only_on_a_real_time_flight_over_several_networks(
        monkeypatch) -> None:
    from swarm_mav.coordinator.run import _mock_args

    big, small = load_mission(MISSIONS / "swarm256_3d.yaml"), load_mission(MISSIONS / "paper_flocking.yaml")
    assert mockproc.REALTIME_ARGS == ("--read-at-steps",)  # the shipped choice (docs/performance.md)
    assert "--read-at-steps" in _mock_args(big, RunOptions(), 14550, 0)
    assert "--read-at-steps" not in _mock_args(big, RunOptions(lockstep=True), 14550, 0)
    assert "--read-at-steps" not in _mock_args(small, RunOptions(), 14550)
    monkeypatch.setattr(mockproc, "REALTIME_ARGS", ())
    assert "--read-at-steps" not in _mock_args(big, RunOptions(), 14550, 0)
