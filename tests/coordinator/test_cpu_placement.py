"""CPU placement of a real-time run on the built-in mock (coordinator/placement.py): the control
loop's thread on a CPU of its own, the other processes on the rest, the writer on every CPU at
SCHED_IDLE, the caller's CPUs given back;
and when `run` does it (the built-in mock: lockstep on one network by default, --cpu-placement pin in
real time over several networks)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

from swarm_mav.coordinator.placement import Placement, split_cpus
from swarm_mav.coordinator.progress import KeptProgress
from swarm_mav.coordinator.run import RunOptions, _placement
from swarm_mav.errors import PreflightError
from swarm_mav.mission import load_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
SCHED_IDLE = getattr(os, "SCHED_IDLE", -1)
two_cpus = pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                              reason="needs sched_setaffinity and at least two CPUs")


def _sleeper() -> Iterator[int]:
    """A process to place (it sleeps until killed)."""
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        yield child.pid
    finally:
        child.kill()
        child.wait()


other_pid = pytest.fixture(_sleeper, name="other_pid")
idle_pid = pytest.fixture(_sleeper, name="idle_pid")


def test_the_loop_gets_the_highest_cpu_and_the_rest_go_to_the_others() -> None:
    assert split_cpus([0, 1]) == ({1}, {0})
    assert split_cpus({3, 0, 2, 1}) == ({3}, {0, 1, 2})
    assert split_cpus([5]) is None and split_cpus([]) is None


@two_cpus
def test_placement_pins_the_loop_and_the_other_processes_and_gives_the_cpus_back(other_pid: int,
                                                                                 idle_pid: int) -> None:
    before = os.sched_getaffinity(0)
    assert os.sched_getscheduler(idle_pid) != os.SCHED_IDLE
    placed = Placement([other_pid], [idle_pid])
    try:
        assert placed.active and placed.idle
        assert os.sched_getaffinity(0) == placed.loop_cpus and len(placed.loop_cpus) == 1
        assert os.sched_getaffinity(other_pid) == placed.other_cpus == before - placed.loop_cpus
        assert os.sched_getscheduler(other_pid) != os.SCHED_IDLE
        # the writer: every CPU (the loop's idle time too), at idle priority
        assert os.sched_getaffinity(idle_pid) == before and os.sched_getscheduler(idle_pid) == os.SCHED_IDLE
        assert "control loop on CPU" in placed.describe() and "writer on any CPU at idle priority" in placed.describe()
    finally:
        placed.restore()
    assert os.sched_getaffinity(0) == before


@two_cpus
@pytest.mark.parametrize("policy,nice,beside", [("nice10", 10, False), ("nice19@others", 19, True),
                                                ("idle@others", None, True)])
def test_the_writer_policy_sets_its_nice_value_and_cpus(idle_pid: int, policy: str, nice: int | None,
                                                        beside: bool) -> None:
    before = os.sched_getaffinity(0)
    placed = Placement([], [idle_pid], writer_policy=policy)
    try:
        assert placed.active and placed.idle
        want = SCHED_IDLE if nice is None else os.SCHED_OTHER
        assert os.sched_getscheduler(idle_pid) == want
        if nice is not None:
            assert os.getpriority(os.PRIO_PROCESS, idle_pid) == nice
        assert os.sched_getaffinity(idle_pid) == (placed.other_cpus if beside else before)
        where = "beside the mocks" if beside else "on any CPU"
        assert f"writer {where} at {'idle priority' if nice is None else f'nice {nice}'}" in placed.describe()
    finally:
        placed.restore()


@two_cpus
def test_a_writer_far_behind_runs_at_normal_priority_until_it_has_caught_up(idle_pid: int) -> None:
    placed = Placement([], [idle_pid])
    try:
        assert os.sched_getscheduler(idle_pid) == SCHED_IDLE
        placed.raise_writer(True)
        assert os.sched_getscheduler(idle_pid) == os.SCHED_OTHER and os.getpriority(os.PRIO_PROCESS, idle_pid) == 0
        placed.raise_writer(False)
        assert os.sched_getscheduler(idle_pid) == SCHED_IDLE and placed.raised == 1
    finally:
        placed.restore()
    # after the flight the writer catches up at normal priority
    assert os.sched_getscheduler(idle_pid) == os.SCHED_OTHER


@pytest.mark.parametrize("policy", ["nice", "low", "nice10@loop", "idle@"])
def test_a_bad_writer_policy_is_refused_clearly(policy: str) -> None:
    with pytest.raises(PreflightError, match="writer's CPU policy must be idle or niceN"):
        Placement([], [], writer_policy=policy)


@two_cpus
def test_run_places_only_a_real_time_multi_network_flight_on_the_built_in_mock(other_pid: int,
                                                                             idle_pid: int) -> None:
    before = os.sched_getaffinity(0)
    big, small = load_mission(MISSIONS / "swarm256_3d.yaml"), load_mission(MISSIONS / "paper_flocking.yaml")
    assert len(big.vehicles.networks) >= 2
    mocks = [SimpleNamespace(pid=other_pid)]
    progress = KeptProgress()
    pin = "pin"
    for mission, options in ((big, RunOptions(lockstep=True)), (big, RunOptions()),
                             (big, RunOptions(connect=True, cpu_placement=pin)),
                             (small, RunOptions(cpu_placement=pin)),
                             (small, RunOptions(lockstep=True, cpu_placement="off"))):
        assert _placement(mission, options, mocks, None, progress) is None  # type: ignore[arg-type]
    assert os.sched_getaffinity(other_pid) == before
    hooks: list[object] = []
    recorder = SimpleNamespace(child_pid=idle_pid, on_backlog=hooks.append)
    placed = _placement(big, RunOptions(cpu_placement=pin), mocks, recorder, progress)  # type: ignore[arg-type]
    assert placed is not None and placed.active
    assert hooks == [placed.raise_writer]  # the record tells placement when its writer falls far behind
    assert progress.lines[-1].startswith("CPU placement: the control loop on CPU")
    try:
        assert os.sched_getaffinity(other_pid) == placed.other_cpus
        assert os.sched_getaffinity(idle_pid) == before and os.sched_getscheduler(idle_pid) == os.SCHED_IDLE
    finally:
        placed.restore()
    assert os.sched_getaffinity(0) == before


@two_cpus
@pytest.mark.parametrize("mission_name, placement", [("paper_flocking.yaml", "auto"), ("swarm256_3d.yaml", "pin")])
def test_a_lockstep_run_puts_the_loop_alone_and_the_writer_beside_the_mock(other_pid: int, idle_pid: int,
                                                                           mission_name: str, placement: str) -> None:
    """Lockstep (by default on one network, with pin on several): the loop on a CPU of its own, the
    mock and the writer on the others, the writer at nice 10 (the mock preempts it between its steps)."""
    before = os.sched_getaffinity(0)
    recorder = SimpleNamespace(child_pid=idle_pid, on_backlog=lambda hook: None)
    progress = KeptProgress()
    placed = _placement(load_mission(MISSIONS / mission_name), RunOptions(lockstep=True, cpu_placement=placement),
                        [SimpleNamespace(pid=other_pid)], recorder, progress)  # type: ignore[list-item]
    assert placed is not None and placed.active and placed.idle
    try:
        assert os.sched_getaffinity(0) == placed.loop_cpus and len(placed.loop_cpus) == 1
        assert os.sched_getaffinity(other_pid) == os.sched_getaffinity(idle_pid) == placed.other_cpus
        assert placed.loop_cpus.isdisjoint(placed.other_cpus)
        assert os.sched_getscheduler(idle_pid) == os.SCHED_OTHER and os.getpriority(os.PRIO_PROCESS, idle_pid) == 10
        assert "the record's writer beside the mocks at nice 10" in progress.lines[-1]
    finally:
        placed.restore()
    assert os.sched_getaffinity(0) == before
