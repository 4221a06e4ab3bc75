"""Start the built-in mock autopilot as its own process, the way a real SITL is started.

The coordinator never imports sitl_mock's internals: it launches `python -m sitl_mock` and reads
the connection strings that the mock prints, so it flies the mock exactly as it flies a real
SITL or hardware.
"""

from __future__ import annotations

import functools
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from swarm_mav.errors import LinkError, LinkTimeout

__all__ = ["REALTIME_ARGS", "REALTIME_POLICY", "MockProcess", "MockEndpoint", "apply_policy", "policy_parts"]

# How `run` starts the built-in mock's processes for a real-time flight over several networks (None:
# as a user would, the scheduler's defaults), see `apply_policy`; bench_scale_run.py A/Bs the values.
REALTIME_POLICY: str | None = None
# ... and the sitl-mock arguments it adds for such a flight. --read-at-steps: each mock wakes once a
# step, on its own timer, not also when the coordinator's setpoints arrive (then four mocks woke at
# once and preempted the control loop: 1.4-2.3 times a tick against 0.3-0.6, docs/performance.md).
REALTIME_ARGS: tuple[str, ...] = ("--read-at-steps",)


def apply_policy(pid: int, policy: str) -> bool:
    """Process `pid` (0: this one) at `policy`: "+"-joined parts, each "batch" (SCHED_BATCH: a woken
    mock does not preempt the running control loop, it waits for its slice to end) or "niceN" (nice
    N, and, when the kernel groups each session for the scheduler (autogroup; a mock has a session
    of its own), that group's nice too: else nice ranks it only within its own group). False if
    the system refused a part (the rest is still applied)."""
    ok = True
    for part in policy_parts(policy):
        try:
            if part == "batch":
                os.sched_setscheduler(pid, os.SCHED_BATCH, os.sched_param(0))
                continue
            os.setpriority(os.PRIO_PROCESS, pid, int(part[4:]))
            autogroup = f"/proc/{pid or 'self'}/autogroup"
            if os.path.exists(autogroup):
                with open(autogroup, "w") as f:
                    f.write(part[4:])
        except OSError:
            ok = False
    return ok


def policy_parts(policy: str) -> list[str]:
    """The parts of an `apply_policy` policy; ValueError for anything else."""
    parts = policy.split("+")
    if not all(p == "batch" or (p.startswith("nice") and p[4:].isdigit()) for p in parts):
        raise ValueError(f"a mock's CPU policy is batch or niceN, '+'-joined, got {policy!r}")
    return parts


def _in_child(policy: str | None) -> None:  # pragma: no cover - runs in the child between fork and exec
    _die_with_parent()
    if policy:
        apply_policy(0, policy)


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the mock gets SIGTERM when the coordinator dies, even by SIGKILL, so no simulated
    fleet is ever left running without its ground station."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


_VEHICLE_LINE = re.compile(r"^vehicle\s+(\d+)\s+sysid\s+(\d+)\s+connect\s+(\S+)")


@dataclass(frozen=True)
class MockEndpoint:
    index: int  # 1-based vehicle number
    sysid: int
    connection: str  # what a ground station should connect with


@dataclass
class MockProcess:
    """`with MockProcess(args) as mock:` starts `sitl-mock ARGS`, waits for READY, stops it on exit.
    `policy` (`apply_policy`): the mock's scheduling, set in the child before it runs Python."""

    args: Sequence[str]
    policy: str | None = None
    ready_timeout_s: float = 30.0
    endpoints: list[MockEndpoint] = field(default_factory=list)
    output: list[str] = field(default_factory=list)
    _proc: subprocess.Popen[str] | None = None
    _reader: threading.Thread | None = None

    def __enter__(self) -> MockProcess:
        if self.policy:
            policy_parts(self.policy)  # (a bad one fails here, not in the child)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-m", "sitl_mock", *self.args]
        self._proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            text=True, env=env, cwd=Path.cwd(), start_new_session=True,
            preexec_fn=functools.partial(_in_child, self.policy) if sys.platform.startswith("linux") else None,
        )
        ready = threading.Event()
        self._reader = threading.Thread(target=self._read, args=(ready,), daemon=True)
        self._reader.start()
        deadline = time.monotonic() + self.ready_timeout_s
        while not ready.wait(0.05):
            if self._proc.poll() is not None or time.monotonic() > deadline:
                tail = "\n".join(self.output[-10:])
                self.stop()
                if time.monotonic() > deadline:
                    raise LinkTimeout(f"the mock autopilot did not report READY within "
                                      f"{self.ready_timeout_s:.0f} s:\n{tail}")
                raise LinkError(f"the mock autopilot exited with code {self._proc.returncode}:\n{tail}")
        return self

    def _read(self, ready: threading.Event) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            line = line.rstrip("\n")
            self.output.append(line)
            if len(self.output) > 2000:
                del self.output[:1000]
            m = _VEHICLE_LINE.match(line)
            if m and not ready.is_set():
                self.endpoints.append(MockEndpoint(int(m[1]), int(m[2]), m[3]))
            elif line.strip() == "READY":
                ready.set()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM (the mock exits cleanly on it), then SIGKILL if it lingers."""
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._reader is not None:
            self._reader.join(1.0)
        if proc.stdout is not None and not (self._reader is not None and self._reader.is_alive()):
            proc.stdout.close()
        return proc.returncode

    def __exit__(self, *exc: object) -> None:
        self.stop()
