"""Where a run's processes sit on the CPUs: the control loop on a CPU of its own.

Lockstep (`run --cpu-placement auto`, the default, on one network; `pin` on several): the loop and
the mock take turns, and the record's writer, left to the scheduler, is woken on the loop's CPU
and preempts it (0.72 times a tick). The loop's thread gets a CPU of its own, and the mock and
the writer share the others, the writer at nice 10 so that the mock, woken by the setpoints,
preempts it: the writer fills the mock's CPU between steps.

Real time over several networks (`pin` only): a 1,000-vehicle run on the built-in mock is six
busy processes on what may be a two-core machine: the coordinator, four mock networks and the
record's writer. Left to the scheduler, the mocks (woken by every step's timer and every setpoint
datagram) and the writer keep landing on the control loop's core and preempting its tick. `pin`
pins the control loop's thread to one CPU and the mocks to the others (Linux sched_setaffinity).
The record's writer keeps every CPU but runs at SCHED_IDLE: it takes what the loop and the mocks
leave idle, the loop's CPU included, and never preempts them. On a machine busy with other work
it may then starve: what it cannot take waits in the producer's spool (record/child.py), and once
that passes 128 MB the writer runs at normal priority until it has caught up (`raise_writer`),
and again after the flight. It is not the default in real time: it has not been shown to win.
Elsewhere nothing happens. Measured in docs/performance.md (the seventh and eighth sessions).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable

from swarm_mav.errors import PreflightError

__all__ = ["WRITER_POLICY", "Placement", "idle_process", "nice_process", "pin_process", "split_cpus"]

# How `pin` runs the record's writer: "idle" (SCHED_IDLE) or "niceN" (SCHED_OTHER at nice N), on
# every CPU, or with "@others" on the mocks' CPUs only (benchmarks/bench_scale_run.py A/Bs them).
WRITER_POLICY = "idle"


def split_cpus(cpus: Iterable[int]) -> tuple[set[int], set[int]] | None:
    """(the control loop's CPU, the CPUs of everything else) out of the CPUs this process may use
    (the highest one for the loop); None with fewer than two (nothing to split)."""
    ordered = sorted(set(cpus))
    if len(ordered) < 2:
        return None
    return {ordered[-1]}, set(ordered[:-1])


def _threads(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return [pid]


def pin_process(pid: int, cpus: set[int]) -> bool:
    """Every thread of process `pid` onto `cpus`. False if the system refused any (gone, not allowed)."""
    ok = True
    for tid in _threads(pid):
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:
            ok = False
    return ok


def idle_process(pid: int) -> bool:
    """Every thread of process `pid` to SCHED_IDLE: it runs only on a CPU nothing else wants. False
    if the system refused any, or has no SCHED_IDLE."""
    policy = getattr(os, "SCHED_IDLE", None)
    if policy is None:
        return False
    ok = True
    for tid in _threads(pid):
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(0))
        except OSError:
            ok = False
    return ok


def nice_process(pid: int, nice: int) -> bool:
    """Every thread of process `pid` to SCHED_OTHER at `nice`. False if the system refused any."""
    ok = True
    for tid in _threads(pid):
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            os.setpriority(os.PRIO_PROCESS, tid, nice)  # a thread id: Linux sets that thread's nice
        except OSError:
            ok = False
    return ok


def _writer_policy(policy: str) -> tuple[int | None, bool]:
    """"idle" | "niceN", optionally "@others" -> (nice or None for SCHED_IDLE, on the mocks' CPUs)."""
    prio, at, where = policy.partition("@")
    nice_ok = prio.startswith("nice") and prio[4:].lstrip("-").isdigit()
    if (prio != "idle" and not nice_ok) or (at and where != "others"):
        raise PreflightError(f"the writer's CPU policy must be idle or niceN, optionally @others, got {policy!r}")
    return (None if prio == "idle" else int(prio[4:])), where == "others"


class Placement:
    """The control loop's thread (the caller's) on a CPU of its own, the `others` processes on the
    other CPUs, the `idle` ones (the record's writer) as `writer_policy` says (WRITER_POLICY by
    default: every CPU at SCHED_IDLE); `restore()` gives the caller's thread back the CPUs it had.
    `active` is False (and nothing was changed) where affinity cannot be set or there are fewer
    than two CPUs; `idle` says whether every `idle` process took its policy."""

    def __init__(self, others: Iterable[int], idle: Iterable[int] = (), writer_policy: str | None = None) -> None:
        self.writer_nice, self.writer_beside_mocks = _writer_policy(writer_policy or WRITER_POLICY)
        self.active = False
        self.idle = False
        self.loop_cpus: set[int] = set()
        self.other_cpus: set[int] = set()
        getaffinity = getattr(os, "sched_getaffinity", None)
        self._before: set[int] | None = set(getaffinity(0)) if getaffinity is not None else None
        split = split_cpus(self._before) if self._before is not None else None
        if split is None:
            return
        self.loop_cpus, self.other_cpus = split
        try:
            os.sched_setaffinity(0, self.loop_cpus)  # 0: the calling thread
        except OSError:
            return
        self.active = True
        for pid in others:
            pin_process(pid, self.other_cpus)
        self._idle_pids = list(idle)
        self.idle = bool(self._idle_pids) and all([self._place_writer(pid) for pid in self._idle_pids])
        self.raised = 0  # times raise_writer(True) gave the writer a normal priority

    def raise_writer(self, behind: bool) -> None:
        """The record's writer fell far behind (True: its spool is large, record/child.py): normal
        priority (SCHED_OTHER, nice 0) until it has caught up (False: back to its policy). An
        idle-priority writer on a machine busy with other work would otherwise starve all flight."""
        if not self.active:
            return
        self.raised += behind
        for pid in self._idle_pids:
            if behind:
                nice_process(pid, 0)
            else:
                self._place_writer(pid)

    def _place_writer(self, pid: int) -> bool:
        pinned = pin_process(pid, self.other_cpus) if self.writer_beside_mocks else True
        return (idle_process(pid) if self.writer_nice is None else nice_process(pid, self.writer_nice)) and pinned

    def describe(self) -> str:
        if not self.active:
            return "CPU placement: left to the scheduler"
        where = "beside the mocks" if self.writer_beside_mocks else "on any CPU"
        prio = "idle priority" if self.writer_nice is None else f"nice {self.writer_nice}"
        writer = f"; the record's writer {where} at {prio}" if self.idle else ""
        return (f"CPU placement: the control loop on CPU {min(self.loop_cpus)}, the mocks on CPU "
                f"{', '.join(map(str, sorted(self.other_cpus)))}{writer}")

    def restore(self) -> None:
        """The caller's CPUs back; the writer at normal priority (the flight is over: let it catch up)."""
        if self.active:
            for pid in self._idle_pids:
                nice_process(pid, 0)
        if self.active and self._before is not None:
            # the CPUs this thread had a moment ago: a refusal now (a cgroup shrunk meanwhile) leaves
            # it on the loop's CPU, which is still a CPU it may use
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._before)
            self.active = False
