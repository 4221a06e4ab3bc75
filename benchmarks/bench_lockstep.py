"""Lockstep real-time factor of the paper mission through the real `swarm-mav run --lockstep` path.

    python benchmarks/bench_lockstep.py [--mission missions/paper_flocking.yaml]
        [--repeats 1] [--profile DIR] [--skip-baselines]

What it measures (goal, issue 4: >= 20x real time for 6 vehicles, 60 s at 50 Hz):

- run_mission(mission, RunOptions(out_dir=tmp, lockstep=True, mock_args=("--prearm-s=0",))): the
  exact path of `swarm-mav run --lockstep` (embedded sitl-mock process, real UDP), once as the CLI
  does it (flight record + figures) and once with record=False, figures=False;
- real-time factor of the control phase = mission seconds (ticks / control_rate_hz) / control wall
  seconds (ticks / achieved_rate_hz), and of the whole run (incl. connect, take-off, end, outputs);
- CPU seconds of the coordinator process (time.process_time, all threads) and of its children
  (the mock, and the recorder's writer process when `run` records from one: RUSAGE_CHILDREN
  after they exit, /proc for the control phase), per control tick;
- per process over the control phase (coordinator, mock, writer child): CPU, sleeps (voluntary
  context switches: waiting for the other side) and preemptions per tick, from /proc: the lockstep
  handshake's wake-ups;
- baselines in the same run: (a) a raw-UDP lockstep ping-pong between this process and a plain
  Python child (6 datagrams each way per step, no MAVLink, no maths): the floor two Python
  processes impose; (b) the coordinator's compute alone (SampleFolder.fold + FlightCore.tick +
  setpoint encode, no sockets). Ratios are printed against both.

--against PYTHON (A/B, the figures that count on a shared machine): each configuration runs in a child
process, alternating between this tree and the interpreter PYTHON (a venv with the baseline commit
installed, not editable, e.g. `python -m venv /tmp/base && /tmp/base/bin/pip install ./<export of the
commit>`), ``--repeats`` rounds; each row gives the control phase's factor and each process's CPU per
tick with the load average, then the medians and the ratios tree / baseline.

--profile DIR writes cProfile stats of both sides (coordinator: this process; mock: through a
sitecustomize.py put on the child's PYTHONPATH, dumped at its clean SIGTERM exit) and prints the
top functions by own time and by cumulative time.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import argparse
import cProfile
import io
import pstats
import resource
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if not os.environ.get("BENCH_LOCKSTEP_INSTALLED"):  # an A/B child of another tree imports its own install
    sys.path.insert(0, str(REPO))

from swarm_mav.coordinator.loop import ControlLoop  # noqa: E402
from swarm_mav.coordinator.progress import Progress  # noqa: E402
from swarm_mav.coordinator.run import RunOptions, RunSummary, run_mission  # noqa: E402
from swarm_mav.flight import FlightCore, SampleFolder  # noqa: E402
from swarm_mav.link import SetpointBatch, codec  # noqa: E402
from swarm_mav.mission import load_mission  # noqa: E402
from swarm_mav.scenario import build_scenario  # noqa: E402

GOAL_X = 20.0

_SITECUSTOMIZE = textwrap.dedent("""
    import atexit, cProfile, os, sys
    _out = os.environ.get("BENCH_LOCKSTEP_PROFILE")
    if _out and "sitl_mock" in " ".join(sys.orig_argv):
        _prof = cProfile.Profile()
        _prof.enable()
        def _dump():
            _prof.disable()
            _prof.dump_stats(_out)
        atexit.register(_dump)
""")


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _live_children_cpu_s() -> float:
    """CPU seconds of this process's running children (the mock), from /proc."""
    total = 0.0
    for task in Path("/proc/self/task").iterdir():
        try:
            kids = (task / "children").read_text().split()
        except OSError:
            continue
        for pid in kids:
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def _process_counters() -> dict[str, tuple[float, int, int]]:
    """{role: (CPU s, voluntary, nonvoluntary context switches)} of this process's main thread and
    of its children (role "mock" for sitl_mock, "writer" for the recorder's forked child), from /proc.
    A voluntary switch is a sleep (waiting for the other side), a nonvoluntary one a preemption."""
    def read(pid: str) -> tuple[float, int, int]:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        status = Path(f"/proc/{pid}/status").read_text()
        vol = int(status.split("voluntary_ctxt_switches:")[1].split()[0])
        nonvol = int(status.split("nonvoluntary_ctxt_switches:")[1].split()[0])
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"), vol, nonvol

    out = {"coordinator": read("self")}
    for pid in Path("/proc/self/task/" + str(os.getpid()) + "/children").read_text().split():
        try:
            role = "mock" if b"sitl_mock" in Path(f"/proc/{pid}/cmdline").read_bytes() else "writer"
            out[role] = read(pid)
        except OSError:
            continue
    return out


class _ControlPhaseMeter:
    """Wraps ControlLoop.run (in this benchmark only) to take CPU of both sides over the control
    phase alone, and each process's CPU and context switches (`_process_counters`)."""

    def __init__(self) -> None:
        self.coord_cpu = self.mock_cpu = 0.0
        self.per_process: dict[str, tuple[float, int, int]] = {}

    def __enter__(self) -> _ControlPhaseMeter:
        self._orig = ControlLoop.run
        meter = self

        def run(loop_self: ControlLoop):  # type: ignore[no-untyped-def]
            c0, m0, p0 = time.process_time(), _live_children_cpu_s(), _process_counters()
            try:
                return meter._orig(loop_self)
            finally:
                meter.coord_cpu = time.process_time() - c0
                meter.mock_cpu = _live_children_cpu_s() - m0
                p1 = _process_counters()
                meter.per_process = {k: tuple(b - a for a, b in zip(p0[k], p1[k]))  # type: ignore[misc]
                                     for k in p1 if k in p0}

        ControlLoop.run = run  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        ControlLoop.run = self._orig  # type: ignore[method-assign]


def fly(mission_path: Path, *, record: bool, profile: cProfile.Profile | None = None) -> dict[str, float]:
    mission = load_mission(mission_path)
    with tempfile.TemporaryDirectory() as d:
        opts = RunOptions(out_dir=Path(d), lockstep=True, mock_args=("--prearm-s=0",), record=record,
                          figures=record)
        cpu0, ch0 = time.process_time(), _children_cpu_s()
        w0 = time.perf_counter()
        with _ControlPhaseMeter() as meter:
            if profile is not None:
                profile.enable()
            s: RunSummary = run_mission(mission, opts, progress=Progress(io.StringIO()))
            if profile is not None:
                profile.disable()
        wall = time.perf_counter() - w0
        cpu, ch = time.process_time() - cpu0, _children_cpu_s() - ch0
    if s.reason != "completed":
        raise SystemExit(f"run did not complete: {s.reason} {s.fault}")
    mission_s = s.ticks / mission.control_rate_hz
    control_wall = s.ticks / s.achieved_rate_hz
    return {"ticks": s.ticks, "mission_s": mission_s, "control_wall": control_wall, "wall": wall,
            "rtf_control": mission_s / control_wall, "rtf_run": mission_s / wall,
            "coord_cpu": cpu, "mock_cpu": ch, "late": s.late_ticks,
            "ctl_coord_cpu": meter.coord_cpu, "ctl_mock_cpu": meter.mock_cpu, "per_process": meter.per_process,
            "err": s.final_formation_error_m or float("nan")}


# ------------------------------------------------------------------ baseline (a): raw UDP ping-pong

_ECHO = textwrap.dedent("""
    import socket, sys
    port, n, steps = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    gcs = ("127.0.0.1", port)
    frame = bytes(62)  # a LOCAL_POSITION_NED-sized datagram
    s.sendto(b"hello", gcs)
    for _ in range(steps):
        for _ in range(n):
            s.sendto(frame, gcs)          # this step's telemetry
        got = 0
        while got < n:                    # wait for every vehicle's setpoint
            s.recvfrom(65535)
            got += 1
""")


def pingpong(n: int, steps: int) -> float:
    """Wall seconds per lockstep step of a bare Python UDP ping-pong with a child process."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    proc = subprocess.Popen([sys.executable, "-c", _ECHO, str(rx.getsockname()[1]), str(n), str(steps)])
    try:
        _, peer = rx.recvfrom(65535)
        sp = bytes(65)  # a SET_POSITION_TARGET_LOCAL_NED-sized datagram
        t0 = time.perf_counter()
        for _ in range(steps):
            got = 0
            while got < n:
                rx.recvfrom(65535)
                got += 1
            for _ in range(n):
                rx.sendto(sp, peer)
        wall = time.perf_counter() - t0
        proc.wait(10)
        return wall / steps
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        rx.close()


# ------------------------------------------------------------------ baseline (b): compute only

def compute_only(mission_path: Path, ticks: int) -> float:
    """Seconds per tick of fold + FlightCore.tick + setpoint encode for the mission, no sockets."""
    mission = load_mission(mission_path)
    sc = build_scenario(mission)
    N, n = sc.n_vehicles, sc.dimension
    p = np.zeros((N, 3))
    p[:, :n] = sc.p0
    p[:, 2] = -mission.vehicles.altitude_m
    folder = SampleFolder(np.zeros(N, np.int64), np.zeros(N, np.int64), p)
    core = FlightCore(sc, z_ref_m=-mission.vehicles.altitude_m)
    sysid = np.arange(1, N + 1)
    idx = np.arange(N)
    t0 = time.perf_counter()
    for k in range(1, ticks + 1):
        folder.fold(idx, np.full(N, 20 * k), p)
        cmd = core.tick(k / mission.control_rate_hz, folder.take())
        sp = SetpointBatch.make(sysid, 0x0C3F, acceleration=cmd.acceleration, velocity=cmd.velocity,
                                time_boot_ms=20 * k)
        codec.encode_setpoints(sp, seq0=k & 0xFF, src_system=255, src_component=190)
    return (time.perf_counter() - t0) / ticks


# ------------------------------------------------------------------ profiling

def _print_stats(title: str, path: Path, top: int) -> None:
    print(f"\n--- {title}: top {top} by own time (tottime) ---")
    buf = io.StringIO()
    st = pstats.Stats(str(path), stream=buf)
    st.strip_dirs().sort_stats("tottime").print_stats(top)
    print("\n".join(buf.getvalue().splitlines()[5:]))
    print(f"--- {title}: top {top} by cumulative time ---")
    buf = io.StringIO()
    st = pstats.Stats(str(path), stream=buf)
    st.strip_dirs().sort_stats("cumulative").print_stats(top)
    print("\n".join(buf.getvalue().splitlines()[5:]))


class _ThreadProfiles:
    """cProfile every thread started while active (the recorder's writer thread, the mock's
    output reader): sys.setprofile is per thread, so each one enables its own profiler."""

    def __init__(self) -> None:
        self.profiles: list[cProfile.Profile] = []

    def __enter__(self) -> _ThreadProfiles:
        def start(*_: object) -> None:
            sys.setprofile(None)
            prof = cProfile.Profile()
            self.profiles.append(prof)
            prof.enable()

        threading.setprofile(start)
        return self

    def __exit__(self, *exc: object) -> None:
        threading.setprofile(None)  # type: ignore[arg-type]

    def dump(self, path: Path) -> bool:
        stats = None
        for prof in self.profiles:
            prof.snapshot_stats()
            if not prof.stats:
                continue
            if stats is None:
                stats = pstats.Stats(prof)
            else:
                stats.add(prof)
        if stats is None:
            return False
        stats.dump_stats(str(path))
        return True


def profiled(mission_path: Path, out: Path, top: int, record: bool) -> None:
    label = "record" if record else "bare"
    out.mkdir(parents=True, exist_ok=True)
    site = out / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(_SITECUSTOMIZE)
    mock_stats = out / f"mock_{label}.prof"
    old = {k: os.environ.get(k) for k in ("PYTHONPATH", "BENCH_LOCKSTEP_PROFILE")}
    os.environ["PYTHONPATH"] = os.pathsep.join(x for x in (str(site), old["PYTHONPATH"]) if x)
    os.environ["BENCH_LOCKSTEP_PROFILE"] = str(mock_stats)
    prof = cProfile.Profile()
    try:
        with _ThreadProfiles() as threads:
            r = fly(mission_path, record=record, profile=prof)
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    prof.dump_stats(str(out / f"coordinator_{label}.prof"))
    has_threads = threads.dump(out / f"threads_{label}.prof")
    print(f"\n===== profiled run, {'as CLI (record+figures)' if record else 'record off, no figures'} "
          f"(cProfile on both sides inflates times): control {r['rtf_control']:.1f}x, run {r['rtf_run']:.1f}x; "
          f"stats in {out}/*_{label}.prof")
    _print_stats("coordinator main thread", out / f"coordinator_{label}.prof", top)
    if has_threads and record:
        _print_stats("coordinator other threads (recorder writer, mock output reader)",
                     out / f"threads_{label}.prof", top)
    if mock_stats.exists():
        _print_stats("mock (sitl-mock process)", mock_stats, top)
    else:
        print("mock profile missing (the mock did not exit through its SIGTERM handler)")


@contextmanager
def _what_if(name: str) -> Iterator[None]:
    """Proposed changes tried from the outside (this benchmark only; nothing in the package is
    edited): each is undone on exit."""
    import swarm_mav.record.writer as writer

    if name == "switchinterval":  # GIL hand-over after 0.5 ms instead of 5 ms
        old = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)
        try:
            yield
        finally:
            sys.setswitchinterval(old)
    elif name == "swarm_layout":  # the recorder's one-message-per-tick layout at N = 6 too
        orig = writer.FlightRecorder

        class Swarm(orig):  # type: ignore[misc,valid-type]
            def __init__(self, *a: Any, **k: Any) -> None:
                k.setdefault("per_vehicle_max", 0)
                super().__init__(*a, **k)

        writer.FlightRecorder = Swarm  # type: ignore[misc]
        try:
            yield
        finally:
            writer.FlightRecorder = orig  # type: ignore[misc]
    elif name == "lazy_progress":  # formation error only when the progress line is drawn
        orig_p = ControlLoop._progress
        ControlLoop._progress = lambda self, t_s, res: None  # type: ignore[assignment]
        try:
            yield
        finally:
            ControlLoop._progress = orig_p  # type: ignore[method-assign]
    else:
        raise ValueError(name)


WHAT_IFS = {
    "switchinterval": "record on + sys.setswitchinterval(0.5 ms)",
    "swarm_layout": "record on + swarm layout (per_vehicle_max=0)",
    "lazy_progress": "record off + no per-tick formation_error",
}


def _child(mission: Path, record: bool) -> None:
    """One run, as one JSON line (an A/B child)."""
    import json

    r = fly(mission, record=record)
    t = r["ticks"]
    cpu = {role: c / t * 1e6 for role, (c, _, _) in r["per_process"].items()}
    print(json.dumps({"x": r["rtf_control"], "hz": t / r["control_wall"], "cpu_us": cpu}))


def ab(mission: Path, against: str, repeats: int) -> None:
    """Alternate child runs of this tree and of `against` (record on, then off), print rows and medians."""
    import json
    import statistics

    sides = {"tree": (sys.executable, {}, str(REPO)),
             "base": (against, {"BENCH_LOCKSTEP_INSTALLED": "1"}, tempfile.gettempdir())}
    got: dict[tuple[str, str], list[dict[str, Any]]] = {}
    print(f"A/B: tree {REPO} ({sys.executable}) against {against}; {repeats} rounds, alternating")
    print(f"{'round':>5} {'side':<5} {'config':<7} {'x real time':>11} {'loop Hz':>8}  CPU us/tick per process   load")
    for k in range(repeats):
        for config in ("record", "bare"):
            for side in (("tree", "base") if k % 2 == 0 else ("base", "tree")):
                exe, env, cwd = sides[side]
                out = subprocess.run([exe, str(Path(__file__).resolve()), "--mission", str(mission.resolve()),
                                      "--child", config], capture_output=True, text=True, cwd=cwd,
                                     env={**os.environ, **env}, timeout=600, check=True).stdout
                r = json.loads(out.strip().splitlines()[-1])
                got.setdefault((side, config), []).append(r)
                cpu = ", ".join(f"{role} {v:.0f}" for role, v in sorted(r["cpu_us"].items()))
                print(f"{k:>5} {side:<5} {config:<7} {r['x']:>10.1f}x {r['hz']:>8.0f}  {cpu:<40} "
                      f"{os.getloadavg()[0]:.2f}", flush=True)
    for config in ("record", "bare"):
        med = {side: {"x": statistics.median(r["x"] for r in got[side, config]),
                      **{role: statistics.median(r["cpu_us"].get(role, 0.0) for r in got[side, config])
                         for role in got[side, config][0]["cpu_us"]}} for side in ("tree", "base")}
        parts = [f"{key} {med['tree'][key]:.1f} vs {med['base'][key]:.1f} ({med['tree'][key] / med['base'][key]:.2f})"
                 for key in med["tree"] if med["base"].get(key)]
        print(f"median {config}: tree vs base (ratio): " + "; ".join(parts))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", type=Path, default=REPO / "missions" / "paper_flocking.yaml")
    ap.add_argument("--repeats", type=int, default=1, help="runs per configuration (the best is shown)")
    ap.add_argument("--profile", type=Path, default=None, help="also run once under cProfile, stats into DIR")
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument("--skip-baselines", action="store_true")
    ap.add_argument("--what-if", action="store_true",
                    help="also try proposed changes from the outside (switch interval, recorder layout, progress)")
    ap.add_argument("--against", metavar="PYTHON", help="A/B: alternate with this interpreter's installed tree")
    ap.add_argument("--child", choices=("record", "bare"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.mission, args.child == "record")
        return 0
    if args.against:
        print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
        ab(args.mission, args.against, max(1, args.repeats))
        return 0
    mission = load_mission(args.mission)
    N = mission.n_vehicles
    print(f"mission {mission.name}: {N} vehicles, {mission.duration_s:g} s at {mission.control_rate_hz:g} Hz; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    base_pp = base_cpu = None
    if not args.skip_baselines:
        steps = int(mission.duration_s * mission.control_rate_hz)
        base_pp = pingpong(N, steps)
        base_cpu = compute_only(args.mission, steps)
        print(f"baseline (a) raw-UDP lockstep ping-pong, {N} datagrams each way: {base_pp * 1e6:.0f} us/step "
              f"= {1 / (base_pp * mission.control_rate_hz):.0f}x real time")
        print(f"baseline (b) compute only (fold + FlightCore.tick + encode): {base_cpu * 1e6:.0f} us/tick "
              f"= {1 / (base_cpu * mission.control_rate_hz):.0f}x real time")
    print(f"{'configuration':<24} {'ticks':>5} {'control x':>9} {'run x':>6} {'ctl wall s':>10} {'run wall s':>10} "
          f"{'us/tick':>7} {'vs UDP':>6} {'vs compute':>10} {'coord CPU/tick':>14} {'child CPU/tick':>13} "
          f"{'run CPU s c/m':>13} "
          f"{'goal':>6}")
    configs: list[tuple[str, bool, str | None]] = [("as CLI (record+figures)", True, None),
                                                   ("record off, no figures", False, None)]
    if args.what_if:
        configs += [(f"what-if: {w}", w != "lazy_progress", w) for w in WHAT_IFS]
    for label, record, what in configs:
        with _what_if(what) if what else nullcontext():
            rs = [fly(args.mission, record=record) for _ in range(max(1, args.repeats))]
        r = max(rs, key=lambda x: x["rtf_control"])
        per_tick = r["control_wall"] / r["ticks"]
        vs_pp = f"{per_tick / base_pp:6.1f}" if base_pp else "     -"
        vs_cpu = f"{per_tick / base_cpu:10.1f}" if base_cpu else "         -"
        print(f"{label:<24} {r['ticks']:>5} {r['rtf_control']:>8.1f}x {r['rtf_run']:>5.1f}x {r['control_wall']:>10.2f} "
              f"{r['wall']:>10.2f} {per_tick * 1e6:>7.0f} {vs_pp} {vs_cpu} "
              f"{r['ctl_coord_cpu'] / r['ticks'] * 1e6:>11.0f} us {r['ctl_mock_cpu'] / r['ticks'] * 1e6:>10.0f} us "
              f"{r['coord_cpu']:>6.1f}/{r['mock_cpu']:<6.1f} "
              f"{'met' if r['rtf_control'] >= GOAL_X else 'NOT met':>6}")
        print("  per tick, control phase: " + "; ".join(
            f"{role} CPU {cpu / r['ticks'] * 1e6:.0f} us, sleeps {vol / r['ticks']:.2f}, "
            f"preempted {nonvol / r['ticks']:.2f}"
            for role, (cpu, vol, nonvol) in r["per_process"].items()))
    print(f"goal: control phase >= {GOAL_X:g}x real time. CPU per tick: control phase only; "
          "run CPU s: whole run, coordinator / mock")
    if args.what_if:
        for w, text in WHAT_IFS.items():
            print(f"  what-if {w}: {text}")
    if args.profile is not None:
        for record in (False, True):
            profiled(args.mission, args.profile, args.top, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
