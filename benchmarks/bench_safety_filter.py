"""Safety filter cost per tick at N = 100 and 1,000 in the antipodal swap, against the controller tick.

Run: python benchmarks/bench_safety_filter.py [--sizes 100,1000] [--seconds S]

N vehicles on a circle (neighbours 2.5 x min_separation_m apart) each fly to the antipodal slot:
every path crosses the centre, the densest conflict there is. The loop is the coordinator's:
Kalman + law (19) (`FlightCore.tick` with the filter off: the baseline) -> the filter stage as the
tick runs it (`filter_step`: the right-hand and deadlock rules around the split CBF filter; what is
measured) -> an exact double-integrator plant flying the filtered command. On the same ticks and
inputs the stage is run a second time (--second): by default searching its neighbours from scratch
every tick (the k-d tree, no neighbour list kept between ticks: `cbf_pair_list`), or with the closed
forms for two and three binding rows off (solver: every such QP to DAQP, one at a time), so
"speed-up" is a ratio in one run, of CPU times. Printed: mean, p95 and worst stage tick (wall), its
mean CPU time, the ratio stage / controller, how many vehicles the filter held, how many QPs went
to DAQP per tick, brakes, the closest pair, and the load average beside them.
Goal (issue 10): <= 3 ms per tick at N = 1,000 (1,000 vehicles at 50 Hz in half a core).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import swarm_mav.control.cbf_solve as cbf_solve
import swarm_mav.control.filter_stage as filter_stage
from swarm_mav.control.filter_stage import FilterState, filter_step
from swarm_mav.control.formation import shape_offsets
from swarm_mav.control.safety_filter import KIND_PAIR, FilterParams
from swarm_mav.flight import FlightCore, Samples
from swarm_mav.mission import parse_mission
from swarm_mav.scenario import build_scenario

MIN_SEP_M = 1.0
RATE_HZ = 50.0
START = 0.25  # the window opens a quarter into the change: the ring's spacing is then 2.0 m, closing


def mission(N: int) -> tuple[dict, float]:
    """The swap as a mission: hold the ring, then blend every slot to its antipode (explicit
    offsets, the user's order: no re-assignment), slow enough that no slot outruns 4 m/s."""
    radius = 2.5 * MIN_SEP_M * N / (2 * np.pi)
    ring = shape_offsets("polygon", N, 2, radius_m=radius)
    blend_s = 1.875 * 2 * radius / 4.0  # the quintic blend's peak rate is 1.875 / blend_s
    m = {
        "version": 1, "name": f"antipodal{N}", "duration_s": 2 * blend_s, "dimension": 2,
        "vehicles": {"count": N, "initial_positions": ring.tolist()},
        "graph": {"topology": "circulant", "offsets": [1, 2, 5]},
        "formation": {"type": "piecewise", "blend_s": blend_s, "shapes": [
            {"at_s": 0.0, "offsets": ring.tolist()}, {"at_s": blend_s, "offsets": (-ring).tolist()}]},
        "controller": {"k": 1.0, "gamma": 2.0, "c": 1.0},
        "observer": {"type": "kalman"},
        "setpoint": {"mode": "acceleration", "max_accel_mps2": 4.0, "max_speed_mps": 5.0},
        "safety": {"geofence_radius_m": radius + 50, "max_altitude_m": 50.0, "min_separation_m": MIN_SEP_M,
                   "filter": "off"},  # the baseline is the controller alone; the filter is timed apart
    }
    if N > 250:  # one MAVLink network holds 255 system ids
        m["vehicles"]["networks"] = [{"connection": f"udpin:127.0.0.1:{14550 + 10 * k}", "sysids": f"1-{n}"}
                                     for k, n in enumerate(np.diff(np.r_[0:N:250, N]))]
    return m, blend_s


class QPCount:
    """Counts the vehicle QPs handed to the solver (wraps cbf_solve.solve_qps)."""

    def __init__(self) -> None:
        self.n = 0
        self._solve = cbf_solve.solve_qps

    def __call__(self, problems: list, params: FilterParams) -> list:
        self.n += len(problems)
        return self._solve(problems, params)


def _scratch(state: FilterState, *args: object) -> tuple:
    """filter_step searching its neighbours from scratch (no neighbour list kept)."""
    kept = filter_stage.kept_pairs
    filter_stage.kept_pairs = lambda *a: None  # type: ignore[assignment]
    try:
        return filter_step(state, *args)  # type: ignore[arg-type]
    finally:
        filter_stage.kept_pairs = kept


def run(N: int, window: float, max_ticks: int | None = None, start: float = START, split: str = "half",
        second: str = "scratch") -> dict:
    """Fly the change from START to `window` of the way (the crossing is at 0.5). The loop is
    entered on the slots (spacing still 2 min_separation_m): one second of exact slot positions
    warms the Kalman filter, then the filtered commands fly the plant."""
    m, blend_s = mission(N)
    sc = build_scenario(parse_mission(m), check=False)
    core = FlightCore(sc, z_ref_m=-5.0)
    prm = FilterParams("acceleration", MIN_SEP_M, 4.0, 2.0, geofence_radius_m=m["safety"]["geofence_radius_m"],
                       max_altitude_m=50.0, dt_s=1.0 / RATE_HZ, split=split)
    ref = dataclasses.replace(prm, closed_form=False) if second == "solver" else prm
    step_ref = filter_step if second == "solver" else _scratch
    dt = 1.0 / RATE_HZ
    t_begin = blend_s * (1.0 + start)
    law = sc.law
    centre = sc.p0.mean(axis=0)
    for k in range(int(RATE_HZ), 0, -1):  # warm-up on the slots
        t = t_begin - k * dt
        p_slot = np.column_stack([centre + law.formation.delta(t), np.full(N, -5.0)])
        core.tick(t, Samples(np.ones(N, bool), np.full(N, t), p_slot))
    p = np.column_stack([centre + law.formation.delta(t_begin), np.full(N, -5.0)])
    v = np.column_stack([law.formation.delta_dot(t_begin), np.zeros(N)])
    st, st_ref = FilterState.start(N), FilterState.start(N)
    out: dict = {"ctl": [], "flt": [], "cpu": [], "ref": [], "ref_cpu": [], "active": 0, "pair": 0, "braked": 0,
                 "closest": np.inf,
                 "qp": 0, "qp_ref": 0}
    count = QPCount()
    cbf_solve.solve_qps = count
    n_ticks = int((window - start) * blend_s * RATE_HZ)
    try:
        for k in range(n_ticks if max_ticks is None else min(n_ticks, max_ticks)):
            t = t_begin + k * dt
            t0 = time.perf_counter()
            cmd = core.tick(t, Samples(np.ones(N, bool), np.full(N, t), p.copy()))
            t1 = time.perf_counter()
            n0 = count.n
            c1 = time.process_time()
            r, st = filter_step(st, t, p, cmd.v_hat, cmd.acceleration, prm)
            t2 = time.perf_counter()
            out["cpu"].append(time.process_time() - c1)
            n1 = count.n
            c2 = time.process_time()
            _, st_ref = step_ref(st_ref, t, p, cmd.v_hat, cmd.acceleration, ref)
            out["ref_cpu"].append(time.process_time() - c2)
            t3 = time.perf_counter()
            out["qp"] += n1 - n0
            out["qp_ref"] += count.n - n1
            out["ctl"].append(t1 - t0)
            out["flt"].append(t2 - t1)
            out["ref"].append(t3 - t2)
            out["active"] += int(r.active.sum())
            out["pair"] += int(((r.kinds & KIND_PAIR) > 0).sum())
            out["braked"] += int(r.braked.sum())
            out["closest"] = min(out["closest"], r.min_separation_m)
            core.u_applied = r.command.copy()
            p, v = p + dt * v + 0.5 * dt * dt * r.command, v + dt * r.command
    finally:
        cbf_solve.solve_qps = count._solve
    out["ticks"] = len(out["ctl"])
    return {key: np.array(val) if isinstance(val, list) else val for key, val in out.items()}


WINDOWS = {100: (0.25, 0.6, None), 1000: (0.30, 0.6, 1500)}  # N: (start, window, max ticks)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000")
    ap.add_argument("--window", type=float, default=None,
                    help="where in the change the window closes (the crossing is at 0.5; default 0.6)")
    ap.add_argument("--max-ticks", type=int, default=None, help="cap the ticks flown per size (1,000: 1500)")
    ap.add_argument("--start", type=float, default=None, help=f"where the window opens (default {START}; 1,000: 0.30)")
    ap.add_argument("--split", choices=("half", "nominal"), default="half",
                    help="how pairs share their constraint (default half: acceleration mode's default, split: auto)")
    ap.add_argument("--second", choices=("scratch", "solver"), default="scratch",
                    help="the stage's second run: neighbours from scratch every tick (default), or no closed forms")
    args = ap.parse_args()
    print(f"{'N':>5} {'ticks':>6} {'ctl ms':>7} {'stage ms':>8} {'median':>7} {'p95':>7} {'worst':>7} {'cpu ms':>6} "
          f"{'cpu p95':>7} {'stage/ctl':>9} {args.second + ' cpu ms':>14} {'speed-up':>8} {'held %':>6} "
          f"{'QPs/tick':>8} "
          f"{'(2nd)':>8} {'brakes':>6} {'closest m':>9} {'load':>5}")
    for N in (int(x) for x in args.sizes.split(",")):
        start, window, cap = WINDOWS.get(N, (START, 0.6, None))
        r = run(N, args.window or window, args.max_ticks or cap, args.start or start, args.split, args.second)
        ctl, flt, cpu, ref = r["ctl"] * 1e3, r["flt"] * 1e3, r["cpu"] * 1e3, r["ref_cpu"] * 1e3
        n = r["ticks"]
        print(f"{N:5d} {n:6d} {ctl.mean():7.3f} {flt.mean():8.3f} {np.median(flt):7.3f} {np.percentile(flt, 95):7.3f} "
              f"{flt.max():7.3f} {cpu.mean():6.3f} {np.percentile(cpu, 95):7.3f} "
              f"{flt.mean() / ctl.mean():9.2f} {ref.mean():14.3f} {ref.mean() / cpu.mean():8.2f} "
              f"{100 * r['pair'] / (n * N):6.2f} {r['qp'] / n:8.2f} {r['qp_ref'] / n:8.2f} {r['braked']:6d} "
              f"{r['closest']:9.3f} {os.getloadavg()[0]:5.2f}")
    print("stage: filter_step as the tick runs it (wall; cpu ms: its process CPU time, less sensitive to the"
          " machine's load); second: the same stage from scratch (no neighbour list kept) or without closed forms,"
          f" its CPU time; goal: stage <= 3 ms per tick at N = 1,000 (mean); closest must stay >= {MIN_SEP_M} m")


if __name__ == "__main__":
    main()
