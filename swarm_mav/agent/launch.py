"""`swarm-mav run MISSION --agents`: the built-in mock, a Zenoh router and one agent process per
vehicle, all on loopback, so one command shows decentralised flight working.

The mock gives each vehicle its own UDP port (PX4 style, --base-port) and each agent connects to
its own vehicle only. The router is a Zenoh session in router mode inside this process, on a free
loopback port; the agents connect to it as clients. When every agent has ended, their records
are merged into one fleet record (`swarm_mav.agent.merge`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from swarm_mav.agent.bus import open_router
from swarm_mav.coordinator.mockproc import MockProcess
from swarm_mav.coordinator.progress import Progress
from swarm_mav.coordinator.run import RunOptions, _free_udp_base, _mock_args
from swarm_mav.errors import LinkError, LinkTimeout, MissionError
from swarm_mav.mission import Mission

__all__ = ["LaunchOptions", "LaunchSummary", "agent_command", "launch_agents"]

AGENT_EXIT_S = 60.0  # after the mission's duration, how long the agents may take to land and exit


@dataclass(frozen=True)
class LaunchOptions:
    out_dir: Path
    lockstep: bool = False
    agent_args: tuple[str, ...] = ()  # extra `swarm-mav agent` arguments (fault injection, ...)
    mock_args: tuple[str, ...] = ()
    kill: tuple[tuple[int, float], ...] = ()  # (vehicle 1..N, wall seconds after formation start): SIGKILL
    router_port: int | None = None  # default: a free loopback port
    vehicle_missions: tuple[tuple[int, str], ...] = ()  # (vehicle, file): fly it with another mission file
    figures: bool = True  # the fleet report (metrics.json, figures, report.html) from the merged record


@dataclass
class LaunchSummary:
    codes: dict[int, int | None] = field(default_factory=dict)  # vehicle -> agent exit code
    out_dirs: list[Path] = field(default_factory=list)
    merged: Path | None = None
    final_formation_error_m: float | None = None
    text_lines: list[str] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        return 0 if all(c == 0 for c in self.codes.values()) else 1

    def text(self) -> str:
        return "\n".join(self.text_lines)


def agent_command(mission_path: str, vehicle: int, connect: str, zenoh: str, out: Path, *,
                  lockstep: bool, extra: Sequence[str] = ()) -> list[str]:
    cmd = [sys.executable, "-m", "swarm_mav.cli", "agent", mission_path, "--vehicle", str(vehicle),
           "--connect", connect, "--yes", "--zenoh", zenoh, "--out", str(out)]
    return cmd + (["--lockstep"] if lockstep else []) + list(extra)


def _agent_env() -> dict[str, str]:
    """One process per vehicle on one machine: no BLAS thread pools fighting over the cores
    (the agent's arrays are tiny; a pool per agent costs far more than it gives)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


def _free_tcp_port() -> int:
    from sitl_mock.ports import free_tcp_ports

    return int(free_tcp_ports(1)[0])


def launch_agents(mission: Mission, options: LaunchOptions, progress: Progress | None = None) -> LaunchSummary:
    progress = progress or Progress()
    if not mission.path:
        raise MissionError("run --agents needs the mission as a file (each agent reads it)")
    N = mission.n_vehicles
    out = Path(options.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    port = options.router_port or _free_tcp_port()
    files = dict(options.vehicle_missions)
    router = open_router(port)
    base = _free_udp_base(N)
    run_opts = RunOptions(out_dir=out, lockstep=options.lockstep, mock_args=options.mock_args)
    margs = _mock_args(mission, run_opts, None) + ["--base-port", str(base)]
    if options.lockstep:
        margs += ["--lockstep-timeout-s", "5"]  # a loaded machine must not step a vehicle unanswered
    summary = LaunchSummary()
    procs: dict[int, subprocess.Popen[bytes]] = {}
    try:
        for i in range(N):  # agents first: each binds its vehicle's port before the mock sends there
            d = out / f"agent-{i + 1}"
            d.mkdir(parents=True, exist_ok=True)
            summary.out_dirs.append(d)
            cmd = agent_command(files.get(i + 1, mission.path), i + 1, f"udpin:127.0.0.1:{base + i}",
                                f"tcp/127.0.0.1:{port}", d, lockstep=options.lockstep, extra=options.agent_args)
            with open(d / "agent.log", "wb") as log:
                procs[i + 1] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL, env=_agent_env())
        _wait_bound(procs, [base + i for i in range(N)], timeout_s=120.0 + 10.0 * N)
        with MockProcess(margs):
            progress.message(f"mock: {N} vehicles on UDP {base}..{base + N - 1}; Zenoh router on tcp/127.0.0.1:{port}")
            _supervise(procs, mission, options, progress, summary)
        _merge(out, summary, options.figures)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(30.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        router.close()
    return summary


def _supervise(procs: dict[int, subprocess.Popen[bytes]], mission: Mission, options: LaunchOptions,
               progress: Progress, summary: LaunchSummary) -> None:
    """Wait for every agent; forward Ctrl-C / SIGTERM (they hold or land); run the kill schedule."""
    stop = {"asked": False}

    def on_signal(signum: int, frame: object) -> None:
        stop["asked"] = True

    main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
    started: float | None = None
    kills = sorted(options.kill, key=lambda k: k[1])
    try:
        deadline = None
        while any(p.poll() is None for p in procs.values()):
            if stop["asked"]:
                for p in procs.values():
                    if p.poll() is None:
                        p.send_signal(signal.SIGTERM)
                stop["asked"] = False
            if started is None and kills and _formation_started(summary.out_dirs):
                started = time.monotonic()
                deadline = started + mission.duration_s * 4 + AGENT_EXIT_S
            while kills and started is not None and time.monotonic() - started >= kills[0][1]:
                v, _ = kills.pop(0)
                if procs[v].poll() is None:
                    procs[v].kill()
                    progress.message(f"killed the agent of vehicle {v} (SIGKILL)")
            if deadline is not None and time.monotonic() > deadline:
                break
            time.sleep(0.05)  # supervising processes, not synchronising data
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    for v, p in procs.items():
        summary.codes[v] = p.poll()
        summary.text_lines.append(f"agent {v}: exit {p.poll()}")


def _merge(out: Path, summary: LaunchSummary, figures: bool) -> None:
    """The fleet record and its final formation error (when every agent reached the formation)."""
    from swarm_mav.agent.merge import merge_records
    from swarm_mav.errors import RecordError

    try:
        merge_records([out], out / "run.mcap")
    except RecordError as exc:
        summary.text_lines.append(f"no fleet record: {exc}")
        return
    summary.merged = out / "run.mcap"
    summary.text_lines.append(f"fleet record: {summary.merged} (swarm-mav replay reads it)")
    if not figures:
        return
    from swarm_mav.report.flight_report import make_report

    metrics = make_report(summary.merged, out)
    sw = metrics.get("swarm")
    if sw:
        summary.final_formation_error_m = float(sw["formation_error_m"]["end"])
        summary.text_lines.append(f"final formation error {summary.final_formation_error_m:.3g} m; "
                                  f"report: {out / 'report.html'}")


def _wait_bound(procs: dict[int, subprocess.Popen[bytes]], ports: list[int], timeout_s: float = 120.0) -> None:
    """Until every agent has bound its vehicle's UDP port (seen in the kernel's socket table)."""
    want = {f"0100007F:{p:04X}" for p in ports}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            table = Path("/proc/net/udp").read_text()
        except OSError:
            return  # not Linux: the agents' heartbeat wait covers the race
        bound = {ln.split()[1] for ln in table.splitlines()[1:] if len(ln.split()) > 1}
        if want <= bound:
            return
        dead = [v for v, p in procs.items() if p.poll() is not None]
        if dead:
            raise LinkError(f"the agent of vehicle {dead[0]} exited before connecting (see its agent.log)")
        time.sleep(0.05)  # watching other processes start, not synchronising data
    raise LinkTimeout(f"the agents did not bind their vehicles' ports within {timeout_s:g} s")


def _formation_started(dirs: list[Path]) -> bool:
    """An agent's log says the formation has started."""
    for d in dirs:
        try:
            if b"formation control starts" in (d / "agent.log").read_bytes():
                return True
        except OSError:
            pass
    return False
