"""The 1,000-vehicle `run` on the built-in mock: tick budget, late ticks and CPU per tick of every
process, recording on and off (and the safety filter on and off), in the same run.

Run: python benchmarks/bench_scale_run.py [--duration 15] [--lockstep] [--filter both|on|off]
     python benchmarks/bench_scale_run.py --variants "default;mock=5;mock=5,writer=2" [--repeat 2]
         [--baseline-tree DIR] [--duration 62]

Each case flies missions/swarm1000.yaml (4 networks of 250, each its own `sitl-mock --router`) cut to
--duration seconds of formation control. Printed per case: the summary's tick-budget line (median,
p99, late periods), and for the formation phase the CPU seconds per control tick of the coordinator,
the record's writer child and the four mock processes (from /proc, so the other load on the machine
does not count), with the load average. Ratios: recording on / off for the same filter setting.
Real-time figures need the cores: run it in a quiet window. --lockstep gives the work per tick
without a deadline (deterministic, one mock step per tick).

--variants: process priorities A/B, recording and the filter on, each variant in turn (--repeat
times, the order reversed every other round so that drift in the machine's load falls on both).
A variant is `default` or comma-separated ROLE=NICE (ROLE coordinator, mock or writer; NICE an
integer, negative needs the privilege; `fifo`: SCHED_FIFO 1; `batch`: SCHED_BATCH; `cpuK`: pinned
to CPU K),
applied to every thread of each process of that role as soon as it appears (polled every 0.1 s),
and `placement=pin|off`: run's own --cpu-placement (off by default; pin: coordinator/placement.py),
`record=off` (`run --no-record`: the recorder's cost, against a variant with it on),
and `writer=idle|niceN[@others]` with placement=pin: the writer's policy under pin
(placement.WRITER_POLICY, set in the run's process), and `mockpolicy=batch|niceN[+...]`: how `run`
starts its mocks (mockproc.REALTIME_POLICY, set in the run's process, applied before they run),
and `mockargs=ARG[ ARG...]`: sitl-mock arguments `run` adds then (mockproc.REALTIME_ARGS, shipped
as `--read-at-steps`; `mockargs=` with nothing: none, as before the ninth session).
--whole flies the shipped mission unchanged
(its 100 s); --busy K runs K `yes > /dev/null` processes beside every run (a loaded machine),
killed by pid after it.
`base:` before a variant runs it on --baseline-tree (a checkout of another commit, first on
PYTHONPATH) instead of this tree. Printed per run beside the CPU: the summary's burst line,
the records dropped (a priority that starves the writer is no answer), and how often the control
loop's thread (the coordinator's main thread) was preempted and how long it waited for a CPU, per
tick (/proc/PID/task/PID/status nonvoluntary_ctxt_switches and schedstat's run-queue wait).
--trace (variants): `perf record -e sched:sched_switch -a` over the formation phase, and per run who
preempted the loop's thread (a thread of the coordinator, a mock, the writer, or other: anything
outside the run) and how long it then waited to run again, per tick: other work on the machine is
then told apart from the run's own processes.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

MISSION = Path(__file__).resolve().parents[1] / "missions" / "swarm1000.yaml"
START, END = "formation control starts", "ending: every"
_TCK = os.sysconf("SC_CLK_TCK")


def _tree(pid: int) -> list[int]:
    out = [pid]
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            for c in f.read().split():
                out += _tree(int(c))
    except OSError:
        pass
    return out


def _cpu(root: int) -> dict[int, tuple[str, float]]:
    """pid -> (role, CPU seconds) for the process tree under root."""
    out = {}
    for pid in _tree(root):
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{pid}/cmdline") as f:
                cmd = f.read()
        except OSError:
            continue
        role = "mock" if "sitl_mock" in cmd else ("coordinator" if pid == root else "writer")
        out[pid] = (role, (int(fields[11]) + int(fields[12])) / _TCK)
    return out


def loop_thread_sched(pid: int) -> tuple[int, float]:
    """(involuntary context switches, seconds waited on a run queue) of the coordinator's main
    thread, the control loop's: how often and how long something else held its CPU."""
    try:
        with open(f"/proc/{pid}/task/{pid}/status") as f:
            preempted = next(int(line.split()[1]) for line in f if line.startswith("nonvoluntary_ctxt_switches"))
        with open(f"/proc/{pid}/task/{pid}/schedstat") as f:
            waited_s = int(f.read().split()[1]) / 1e9
    except (OSError, StopIteration, IndexError, ValueError):
        return 0, 0.0
    return preempted, waited_s


_SWITCH = re.compile(r"\s(\d+\.\d+):.*prev_pid=(\d+) prev_prio=\S+ prev_state=(\S+) ==> .*next_pid=(\d+)")


class SwitchTrace:
    """`perf record -e sched:sched_switch -a` between start() and stop(): who preempted the control
    loop's thread and how long it then waited to run again, by role (needs perf and tracepoints)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(["perf", "record", "-q", "-e", "sched:sched_switch", "-a", "-o", str(self.path)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            self.proc.wait(30)

    def preemptions(self, loop_tid: int, roles: dict[int, str]) -> dict[str, list[float]]:
        """role -> [preemptions of loop_tid by a task of that role, seconds it then waited]."""
        out = subprocess.run(["perf", "script", "-i", str(self.path), "-F", "time,trace"], capture_output=True,
                             text=True, check=False).stdout
        got: dict[str, list[float]] = {}
        since: tuple[float, str] | None = None
        for line in out.splitlines():
            m = _SWITCH.search(" " + line)
            if m is None:
                continue
            t, prev, state, nxt = float(m[1]), int(m[2]), m[3], int(m[4])
            if prev == loop_tid and state.startswith("R"):  # switched out while runnable: preempted
                since = (t, roles.get(nxt, "other"))
                got.setdefault(since[1], [0, 0.0])[0] += 1
            elif nxt == loop_tid and since is not None:
                got[since[1]][1] += t - since[0]
                since = None
        self.path.unlink(missing_ok=True)
        return got


def _roles(root: int) -> dict[int, str]:
    """thread id -> role for every thread of the run's process tree."""
    roles = {}
    for pid, (role, _) in _cpu(root).items():
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            tids = [pid]
        roles.update(dict.fromkeys(tids, role))
    return roles


def mission_copy(tmp: Path, duration_s: float, safety_filter: str) -> Path:
    text = MISSION.read_text()
    text = re.sub(r"^duration_s: .*$", f"duration_s: {duration_s:g}", text, flags=re.M)
    text = text.replace("end_action: hold}", f"end_action: hold, filter: {safety_filter}}}")
    path = tmp / f"swarm1000_{safety_filter}.yaml"
    path.write_text(text)
    return path


def _apply(pid: int, nice: str) -> None:
    """Set one process's priority on all of its threads."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return
    for tid in tids:
        try:
            if nice == "fifo":
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(1))
            elif nice == "batch":  # no wake-up preemption: it waits for the running task's slice
                os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
            elif nice.startswith("cpu"):
                os.sched_setaffinity(tid, {int(nice[3:])})
            else:  # (back to the normal policy first: a child of a SCHED_FIFO process inherits it)
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                os.setpriority(os.PRIO_PROCESS, tid, int(nice))
        except OSError as exc:
            print(f"    (could not set {nice} on {tid}: {exc})")


def _renicer(root: int, nice: dict[str, str], stop: threading.Event) -> None:
    """Give each process of the run its role's priority as soon as it appears."""
    done: set[int] = set()
    while not stop.is_set():
        for pid, (role, _) in _cpu(root).items():
            if pid not in done and role in nice:
                _apply(pid, nice[role])
                done.add(pid)
        stop.wait(0.1)


def fly(mission: Path, out: Path, record: bool, lockstep: bool, nice: dict[str, str] | None = None,
        tree: Path | None = None, trace: SwitchTrace | None = None) -> dict:
    nice = dict(nice or {})
    policy = nice.pop("writer_policy", None)
    mock_policy = nice.pop("mock_policy", None)
    mock_args = nice.pop("mock_args", None)
    entry = ["-m", "swarm_mav.cli"] if policy is None and mock_policy is mock_args is None else [  # in the run
        "-c", "import sys, swarm_mav.coordinator.placement as p, swarm_mav.coordinator.mockproc as mp; "
              + (f"p.WRITER_POLICY = {policy!r}; " if policy is not None else "")
              + (f"mp.REALTIME_POLICY = {mock_policy!r}; " if mock_policy is not None else "")
              + (f"mp.REALTIME_ARGS = {tuple(mock_args.split())!r}; " if mock_args is not None else "")
              + "from swarm_mav.cli import main; sys.exit(main(sys.argv[1:]))"]
    cmd = [sys.executable, *entry, "run", str(mission), "--out", str(out), "--no-figures"]
    cmd += ([] if record else ["--no-record"]) + (["--lockstep"] if lockstep else [])
    if "placement" in nice:
        cmd += ["--cpu-placement", nice.pop("placement")]
    env = dict(os.environ)
    if tree is not None:  # (and run there: `python -m` puts the working directory first on sys.path)
        env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1, env=env,
                         cwd=tree if tree is not None else MISSION.parents[1])
    stop = threading.Event()
    if nice:
        threading.Thread(target=_renicer, args=(p.pid, nice, stop), daemon=True).start()
    marks: dict[str, tuple[float, dict]] = {}
    sched: dict[str, tuple[int, float]] = {}
    roles: dict[int, str] = {}
    t_start = time.monotonic()
    lines: list[str] = []

    def read() -> None:
        assert p.stdout is not None
        for line in p.stdout:
            lines.append(line.rstrip())
            for key, pattern in (("start", START), ("end", END)):
                if pattern in line and key not in marks:
                    marks[key] = (time.monotonic(), _cpu(p.pid))
                    sched[key] = loop_thread_sched(p.pid)
                    if trace is not None and key == "start":
                        trace.start()
                    elif trace is not None:
                        trace.stop()
                        roles.update(_roles(p.pid))
    t = threading.Thread(target=read)
    t.start()
    p.wait()
    stop.set()
    t.join()
    ticks = next((int(m.group(1)) for line in lines if (m := re.match(r"\s+ticks (\d+)", line))), 0)
    budget = next((line.strip() for line in lines if "tick budget" in line), "no tick budget line")
    bursts = next((line.strip() for line in lines if line.strip().startswith("late periods:")), "")
    dropped = next((line.strip() for line in lines if "the flight record dropped" in line), "dropped 0 records")
    spool = next((line.strip() for line in lines if "the record's writer fell behind" in line), "no spool")
    result = next((line for line in lines if line.startswith("mission ")),
                  next((line for line in reversed(lines) if "error" in line), "no summary"))
    cpu: dict[str, float] = {}
    if "start" in marks and "end" in marks and ticks:
        (_, a), (_, b) = marks["start"], marks["end"]
        for pid, (role, c1) in b.items():
            cpu[role] = cpu.get(role, 0.0) + (c1 - a.get(pid, (role, 0.0))[1])
        cpu = {k: 1000.0 * v / ticks for k, v in cpu.items()}  # ms of CPU per control tick
    if trace is not None:
        trace.stop()
    by = trace.preemptions(p.pid, roles) if trace is not None and roles and ticks else {}
    preempt_by = {role: (n / ticks, 1000.0 * w / ticks) for role, (n, w) in by.items()}
    preempt = (float("nan"), float("nan"))
    if "start" in sched and "end" in sched and ticks:
        (n0, w0), (n1, w1) = sched["start"], sched["end"]
        preempt = ((n1 - n0) / ticks, 1000.0 * (w1 - w0) / ticks)
    return {"ticks": ticks, "preempt": preempt, "preempt_by": preempt_by, "budget": budget, "result": result[:120],
            "cpu_ms": cpu, "load": os.getloadavg()[0],
            "bursts": bursts, "dropped": dropped, "spool": spool, "wall_s": time.monotonic() - t_start,
            "after_s": time.monotonic() - marks["end"][0] if "end" in marks else float("nan")}


@contextmanager
def busy(k: int) -> Iterator[None]:
    """k busy processes (`yes > /dev/null`) for the block's length, killed by pid after it."""
    procs = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(k)]
    try:
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def _variant(text: str) -> tuple[bool, dict[str, str]]:
    """'base:mock=5,writer=2' -> (on the baseline tree, {'mock': '5', 'writer': '2'})."""
    base = text.startswith("base:")
    body = text[5:] if base else text
    nice: dict[str, str] = {}
    for part in filter(None, body.split(",")):
        if part == "default":
            continue
        role, _, value = part.partition("=")
        if role == "record" and value in ("on", "off"):  # record=off: `run --no-record`, the recorder's cost
            nice[role] = value
            continue
        if role == "placement" and value in ("pin", "off"):  # run's own --cpu-placement
            nice[role] = value
            continue
        if role == "writer" and (value.startswith("idle") or value.startswith("nice")):  # the policy under pin
            nice["writer_policy"] = value
            continue
        if role in ("mockpolicy", "mockargs"):  # run's own: mockproc.REALTIME_POLICY / REALTIME_ARGS
            nice["mock_policy" if role == "mockpolicy" else "mock_args"] = value
            continue
        ok = (value in ("fifo", "batch") or value.lstrip("-").isdigit()
              or (value.startswith("cpu") and value[3:].isdigit()))
        if role not in ("coordinator", "mock", "writer") or not ok:
            raise SystemExit(f"bad variant part {part!r}: ROLE=NICE with ROLE coordinator, mock or writer")
        nice[role] = value
    return base, nice


def run_variants(args: argparse.Namespace, tmp: Path) -> None:
    variants = [v.strip() for v in args.variants.split(";") if v.strip()]
    parsed = [_variant(v) for v in variants]
    if any(base for base, _ in parsed) and args.baseline_tree is None:
        raise SystemExit("a base: variant needs --baseline-tree")
    mission = MISSION if args.whole else mission_copy(tmp, args.duration, "cbf")
    for r in range(args.repeat):
        order = list(range(len(variants)))[::(-1 if r % 2 else 1)]
        for i in order:
            base, nice = parsed[i]
            with busy(args.busy):
                nice = dict(nice)
                record = nice.pop("record", "on") == "on"
                res = fly(mission, tmp / f"out_{r}_{i}", record, args.lockstep, nice,
                          args.baseline_tree if base else None,
                          SwitchTrace(tmp / f"switch_{r}_{i}.data") if args.trace else None)
            cpu = ", ".join(f"{k} {v:.1f}" for k, v in sorted(res["cpu_ms"].items()))
            print(f"[{variants[i]}] round {r + 1}: {res['result']}  (load {res['load']:.2f})")
            print(f"    {res['ticks']} ticks; {res['budget']}")
            if res["bursts"]:
                print(f"    {res['bursts']}")
            print(f"    CPU ms per tick: {cpu}; {res['dropped']}")
            print(f"    the loop's thread: preempted {res['preempt'][0]:.3f} times a tick, "
                  f"{res['preempt'][1]:.3f} ms a tick waiting for a CPU")
            if res["preempt_by"]:
                print("    preempted by (a tick: times, ms until it ran again): " + ", ".join(
                    f"{role} {n:.3f}, {w:.2f} ms" for role, (n, w) in sorted(res["preempt_by"].items())))
            print(f"    {res['spool']}; exit {res['after_s']:.1f} s after the flight's end, "
                  f"{res['wall_s']:.0f} s in all (busy {args.busy})", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--lockstep", action="store_true")
    ap.add_argument("--filter", choices=("both", "on", "off"), default="both")
    ap.add_argument("--variants", help="priority variants, ';'-separated (see the module's doc)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--baseline-tree", type=Path, help="a checkout run by the base: variants")
    ap.add_argument("--whole", action="store_true", help="variants: the shipped mission, unchanged (100 s)")
    ap.add_argument("--busy", type=int, default=0, help="variants: K `yes > /dev/null` processes beside each run")
    ap.add_argument("--trace", action="store_true", help="variants: perf sched_switch over the formation phase: "
                    "who preempted the loop's thread (coordinator, mock, writer or other), how long it waited")
    args = ap.parse_args()
    if args.variants:
        with tempfile.TemporaryDirectory() as tmp_s:
            run_variants(args, Path(tmp_s))
        return 0
    filters = ["cbf", "off"] if args.filter == "both" else (["cbf"] if args.filter == "on" else ["off"])
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        for flt in filters:
            mission = mission_copy(tmp, args.duration, flt)
            res = {rec: fly(mission, tmp / f"out_{flt}_{rec}", rec, args.lockstep) for rec in (True, False)}
            for rec, r in res.items():
                cpu = ", ".join(f"{k} {v:.1f}" for k, v in sorted(r["cpu_ms"].items()))
                print(f"filter {flt:3s} record {'on ' if rec else 'off'}: {r['result']}")
                print(f"    {r['ticks']} ticks; {r['budget']}")
                print(f"    CPU ms per tick: {cpu}  (load {r['load']:.2f})")
            on, off = res[True]["cpu_ms"], res[False]["cpu_ms"]
            if on.get("coordinator") and off.get("coordinator"):
                total_on = sum(on.values())
                total_off = sum(off.values())
                print(f"  recording on / off: coordinator x{on['coordinator'] / off['coordinator']:.2f}, "
                      f"all processes x{total_on / total_off:.2f} ({total_on:.1f} / {total_off:.1f} ms per tick, "
                      f"the 50 Hz period is 20 ms per core)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
