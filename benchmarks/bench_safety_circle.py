"""The safety filter in swarm1000's closing circle: this tree against another commit, tick by tick.

Run: python benchmarks/bench_safety_circle.py [--base dfc9c0c] [--until 70] [--antipodal]

The base commit's swarm_mav is exported (`git archive`) into a temporary directory as the package
`swarm_mav_base` (its imports renamed), so that both filters run in one process on the same inputs:
missions/swarm1000.yaml flown through `simulate` (velocity setpoints, the nominal split) to --until
seconds, and at every tick both filter stages (`filter_step`), in alternating order, each timed in
CPU time (time.process_time; the load average is printed beside). The flight goes on with this
tree's answer. Printed per phase (0-25 s, 25-50 s, the closing circle 50-65 s, after it): mean,
p95 and worst ms for both, the ratio of the means, and how many ticks' outputs differ at all
(commands, kinds, braked, pairs, closest, and the next FilterState's deadlock clocks, cuts and
deviation guesses: 0 for a change that keeps every bit; any other count exits 1). --antipodal: also
the antipodal swap at N = 1,000 (acceleration mode, the half split, the kept pair list:
`bench_safety_filter.run`'s 1,500 ticks), both filters on every tick the same way.
Goal (issue 13, the filter's share): the closing circle <= 4 ms mean, p95 <= 8 ms, worst <= 12 ms.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from swarm_mav.control import filter_stage  # noqa: E402
from swarm_mav.mission import load_mission  # noqa: E402
from swarm_mav.scenario import build_scenario  # noqa: E402
from swarm_mav.simulate import simulate_sampled  # noqa: E402

PHASES = ((0, 25), (25, 50), (50, 65), (65, 1e9))


def export_base(commit: str, into: Path) -> None:
    """The commit's swarm_mav as the package swarm_mav_base under `into`."""
    tar = subprocess.run(["git", "archive", commit, "swarm_mav"], cwd=REPO, capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as archive:
        archive.extractall(into, filter="data")
    (into / "swarm_mav").rename(into / "swarm_mav_base")
    for path in (into / "swarm_mav_base").rglob("*.py"):
        path.write_text(re.sub(r"\bswarm_mav\b", "swarm_mav_base", path.read_text()))


def same(a: Any, b: Any, next_a: Any = None, next_b: Any = None) -> bool:
    """Two FilterResults (of either tree) alike in every bit, and their next FilterStates' clocks, cuts and
    deviation guesses where given."""
    alike = (np.array_equal(a.command, b.command) and np.array_equal(a.kinds, b.kinds)
             and np.array_equal(a.braked, b.braked) and np.array_equal(a.pairs, b.pairs)
             and a.min_separation_m == b.min_separation_m)
    if next_a is None or next_b is None:
        return alike
    return alike and all(np.array_equal(u, w) if u is not None and w is not None else u is w
                         for u, w in ((next_a.stuck_s, next_b.stuck_s), (next_a.cut, next_b.cut),
                                      (next_a.deviation, next_b.deviation)))


def interleaved(ours: Any, rows: list[tuple[float, float, float]], differ: list[int]) -> Any:
    """A filter_step that runs the base tree's beside ours on the same inputs (its own state chain), the
    order alternating tick by tick, each timed in CPU time; rows gets (t, base ms, ours ms), differ[0] the
    ticks whose outputs differ. The flight goes on with ours."""
    from swarm_mav_base.control import filter_stage as base_stage
    from swarm_mav_base.control.safety_filter import FilterParams as BaseParams

    held: list[Any] = [None]

    def both(state: Any, t_s: float, p: np.ndarray, v: np.ndarray, x: np.ndarray, params: Any,
             mask: np.ndarray | None = None) -> tuple[Any, Any]:
        if held[0] is None:
            held[0] = base_stage.FilterState.start(len(p))
        base_params = BaseParams(**{f.name: getattr(params, f.name) for f in dataclasses.fields(params)})
        first_ours = len(rows) % 2 == 1
        c0 = time.process_time()
        if first_ours:
            r, nxt = ours(state, t_s, p, v, x, params, mask)
        else:
            rb, held[0] = base_stage.filter_step(held[0], t_s, p, v, x, base_params, mask)
        c1 = time.process_time()
        if first_ours:
            rb, held[0] = base_stage.filter_step(held[0], t_s, p, v, x, base_params, mask)
        else:
            r, nxt = ours(state, t_s, p, v, x, params, mask)
        c2 = time.process_time()
        mine, theirs = (c1 - c0, c2 - c1) if first_ours else (c2 - c1, c1 - c0)
        differ[0] += not same(r, rb, nxt, held[0])
        rows.append((t_s, theirs * 1e3, mine * 1e3))
        return r, nxt

    return both


def fly(until_s: float) -> tuple[np.ndarray, int]:
    """(ticks (T, 3): t, base ms, this tree's ms; ticks whose outputs differ)."""
    mission = load_mission(REPO / "missions" / "swarm1000.yaml")
    scenario = build_scenario(dataclasses.replace(mission, duration_s=until_s), check=False)
    ours, differ = filter_stage.filter_step, [0]
    rows: list[tuple[float, float, float]] = []
    filter_stage.filter_step = interleaved(ours, rows, differ)  # type: ignore[assignment]  # (looked up each tick)
    try:
        simulate_sampled(scenario, sample_dt=1.0)
    finally:
        filter_stage.filter_step = ours
    return np.array(rows), differ[0]


def fly_antipodal() -> tuple[np.ndarray, int]:
    """`fly` for bench_safety_filter's antipodal swap at N = 1,000 (its second stage left out)."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    import bench_safety_filter as swap

    ours, differ = swap.filter_step, [0]
    rows: list[tuple[float, float, float]] = []
    swap.filter_step = interleaved(ours, rows, differ)
    scratch = swap._scratch
    swap._scratch = lambda state, *args: (None, state)  # type: ignore[assignment]  # (no second stage)
    try:
        start, window, ticks = swap.WINDOWS[1000]
        swap.run(1000, window, ticks, start=start)
    finally:
        swap.filter_step, swap._scratch = ours, scratch
    return np.array(rows), differ[0]


def report(name: str, ticks: np.ndarray, differ: int, phases: tuple[tuple[float, float], ...]) -> None:
    print(f"{name}: ticks {len(ticks)}, outputs differing {differ}")
    print(f"{'phase s':>10} {'ticks':>6} {'base mean':>9} {'p95':>6} {'worst':>6} {'now mean':>9} {'p95':>6} "
          f"{'worst':>6} {'ratio':>6}")
    for lo, hi in phases:
        sel = (ticks[:, 0] >= lo) & (ticks[:, 0] < hi)
        if not sel.any():
            continue
        b, n = ticks[sel, 1], ticks[sel, 2]
        label = f"{lo}-{hi:.0f}" if hi < 1e9 else f"{lo}-"
        print(f"{label:>10} {sel.sum():>6} {b.mean():>9.2f} {np.percentile(b, 95):>6.2f} {b.max():>6.1f} "
              f"{n.mean():>9.2f} {np.percentile(n, 95):>6.2f} {n.max():>6.1f} {b.mean() / n.mean():>6.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="dfc9c0c", help="the commit to compare against (default: main before session 7)")
    ap.add_argument("--until", type=float, default=70.0, help="seconds of the mission to fly (the circle closes by 65)")
    ap.add_argument("--antipodal", action="store_true", help="also the antipodal swap at N = 1,000 (acceleration mode)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="swarm-mav-base-") as tmp:
        export_base(args.base, Path(tmp))
        sys.path.insert(0, tmp)
        load0 = os.getloadavg()[0]
        ticks, differ = fly(args.until)
        swap = fly_antipodal() if args.antipodal else None
    print(f"filter stage CPU per tick, base {args.base} against this tree, interleaved; load {load0:.2f} -> "
          f"{os.getloadavg()[0]:.2f}")
    report(f"swarm1000 via simulate to {args.until:.0f} s", ticks, differ, PHASES)
    print("goal (closing circle 50-65 s): mean <= 4 ms, p95 <= 8 ms, worst <= 12 ms")
    if swap is not None:
        report("antipodal swap N = 1,000, acceleration", swap[0], swap[1], ((0.0, 1e9),))
    return 0 if differ == 0 and (swap is None or swap[1] == 0) else 1


if __name__ == "__main__":
    raise SystemExit(main())
