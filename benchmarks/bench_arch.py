"""The restructuring (issue 8) against the commit before it, side by side in one run.

    python benchmarks/bench_arch.py [--base COMMIT] [--rounds 3] [--seconds 3]
        [--skip-tick] [--skip-lockstep]

The base commit is checked out into a temporary directory (`git worktree add --detach`), so both
trees run their own code with the same interpreter, on the same machine, interleaved A B A B ...
(load drifts; interleaving spreads it over both sides). Reported:

- tick: `bench_coordinator.py --sizes 1000` in each tree (poll -> fold -> FlightCore -> send at
  50 Hz against generated traffic; "CPU us/vt" is process CPU per vehicle-tick); the ratio
  HEAD / base per round and its median. Goal: within 5%. Then the same path without sockets or
  pacing (`--core-only`: fold, FlightCore.tick, encode; best of 3), which a loaded machine moves
  much less (the paced figure also counts how many samples a late tick finds).
- lockstep: `bench_lockstep.py --skip-baselines` in each tree (the paper mission through
  `run --lockstep`, recording on and off), the order of the trees swapped every round;
  control-phase real-time factor and CPU per tick, HEAD / base per round and the medians.
  Goal: >= 20x with recording on.

Both sides run HEAD's copy of each benchmark script (it is the instrument, not the thing measured:
a fix to the script, such as the networks a 1,000-vehicle mission now needs, applies to both). The
temporary worktree is removed at the end.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BASE = "e531454"  # main just before issue 8's first landing


def _run(tree: Path, script: str, args: list[str]) -> str:
    out = subprocess.run([sys.executable, str(tree / "benchmarks" / script), *args], cwd=tree,
                         capture_output=True, text=True, timeout=900, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{script} in {tree} failed: {out.stderr[-2000:]}")
    return out.stdout


def tick_cost(tree: Path, seconds: float) -> float:
    """CPU us per vehicle-tick at N = 1,000 (bench_coordinator's 'CPU us/vt' column)."""
    text = _run(tree, "bench_coordinator.py", ["--sizes", "1000", "--seconds", f"{seconds:g}"])
    for line in text.splitlines():
        cols = line.split()
        if cols and cols[0] == "1000":
            return float(cols[2])
    raise RuntimeError(f"no N=1000 row in:\n{text}")


def core_cost(tree: Path) -> float:
    """CPU us per vehicle-tick at N = 1,000 of the tick path without sockets or pacing
    (`bench_coordinator.py --core-only`)."""
    text = _run(tree, "bench_coordinator.py", ["--core-only", "--sizes", "1000"])
    m = re.search(r"core N=1000: ([\d.]+) us/vt", text)
    if m is None:
        raise RuntimeError(f"no core line in:\n{text}")
    return float(m.group(1))


def lockstep_factors(tree: Path) -> dict[str, tuple[float, float, float]]:
    """Per configuration of bench_lockstep.py: (control-phase real-time factor, coordinator CPU us
    per tick, its children's CPU us per tick: the mock, and the recorder's writer process if any)."""
    text = _run(tree, "bench_lockstep.py", ["--skip-baselines"])
    out: dict[str, tuple[float, float, float]] = {}
    for line in text.splitlines():
        m = re.match(r"^(.{24}) +\d+ +([\d.]+)x.* (\d+) us +(\d+) us ", line)
        if m:
            out[m.group(1).strip()] = (float(m.group(2)), float(m.group(3)), float(m.group(4)))
    if not out:
        raise RuntimeError(f"no configuration rows in:\n{text}")
    return out


def lockstep_rounds(base: Path, rounds: int) -> None:
    """bench_lockstep in both trees, the order swapped every round; per configuration the HEAD / base
    ratio of the real-time factor (higher is faster) and of the coordinator's CPU per tick."""
    ratios: dict[str, list[tuple[float, float]]] = {}
    for k in range(rounds):
        first, second = (base, REPO) if k % 2 == 0 else (REPO, base)
        got = {first: lockstep_factors(first), second: lockstep_factors(second)}
        b, h = got[base], got[REPO]
        for name, (hx, hc, hm) in h.items():
            bx, bc, bm = b.get(name, (float("nan"),) * 3)
            ratios.setdefault(name, []).append((hx / bx, hc / bc))
            print(f"lockstep round {k + 1} {name:<24} base {bx:5.1f}x (CPU/tick {bc:5.0f} us + {bm:5.0f} us children)  "
                  f"HEAD {hx:5.1f}x ({hc:5.0f} us + {hm:5.0f} us)  x HEAD/base {hx / bx:.2f}")
    for name, rs in ratios.items():
        x = statistics.median(r[0] for r in rs)
        c = statistics.median(r[1] for r in rs)
        print(f"lockstep {name:<24} median HEAD/base: real-time factor {x:.2f}, coordinator CPU per tick {c:.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=DEFAULT_BASE)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--skip-tick", action="store_true")
    ap.add_argument("--skip-lockstep", action="store_true")
    args = ap.parse_args()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                          check=True).stdout.strip()
    print(f"HEAD {head} against base {args.base}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory(prefix="swarm-mav-base-") as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(base), args.base], cwd=REPO, check=True,
                       capture_output=True)
        for script in ("bench_coordinator.py", "bench_lockstep.py"):
            shutil.copy(REPO / "benchmarks" / script, base / "benchmarks" / script)
        try:
            if not args.skip_tick:
                ratios = []
                for k in range(args.rounds):
                    b = tick_cost(base, args.seconds)
                    h = tick_cost(REPO, args.seconds)
                    ratios.append(h / b)
                    print(f"tick N=1000 round {k + 1}: base {b:.2f} us/vt, HEAD {h:.2f} us/vt, HEAD/base {h / b:.3f}")
                med = statistics.median(ratios)
                verdict = "within 5%" if med <= 1.05 else "MORE than 5% slower"
                print(f"tick N=1000: median HEAD/base {med:.3f} ({verdict})")
                core = []
                for k in range(args.rounds):
                    first, second = (base, REPO) if k % 2 == 0 else (REPO, base)
                    got = {first: core_cost(first), second: core_cost(second)}
                    core.append(got[REPO] / got[base])
                    print(f"core N=1000 round {k + 1} (no sockets, unpaced): base {got[base]:.3f} us/vt, "
                          f"HEAD {got[REPO]:.3f} us/vt, HEAD/base {core[-1]:.3f}")
                med = statistics.median(core)
                verdict = 'within 5%' if med <= 1.05 else 'MORE than 5% slower'
                print(f"core N=1000: median HEAD/base {med:.3f} ({verdict})")
            if not args.skip_lockstep:
                lockstep_rounds(base, args.rounds)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=REPO, check=False,
                           capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
