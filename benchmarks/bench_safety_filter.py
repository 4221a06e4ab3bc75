"""Safety filter cost per tick at N = 100 and 1,000 in the antipodal swap, against the controller tick.

Run: python benchmarks/bench_safety_filter.py [--sizes 100,1000] [--seconds S]

N vehicles on a circle (neighbours 2.5 x min_separation_m apart) each fly to the antipodal slot:
every path crosses the centre, the densest conflict there is. The loop is the coordinator's:
Kalman + law (19) (`FlightCore.tick`, the baseline) -> the split CBF filter (`filter_fleet`, what
is measured) -> an exact double-integrator plant flying the filtered command. Both are timed on
the same ticks with time.perf_counter; the ratio filter / controller is printed with the mean,
p95 and worst filter tick, and how often the closed form, the QP (DAQP) and the brake were needed.
Goal (issue 10): <= 3 ms per tick at N = 1,000 (1,000 vehicles at 50 Hz in half a core).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm_mav.control.formation import shape_offsets
from swarm_mav.control.safety_filter import KIND_PAIR, FilterParams, filter_fleet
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
        "safety": {"geofence_radius_m": radius + 50, "max_altitude_m": 50.0, "min_separation_m": MIN_SEP_M},
    }
    return m, blend_s


def run(N: int, window: float, max_ticks: int | None = None, start: float = START) -> dict:
    """Fly the change from START to `window` of the way (the crossing is at 0.5). The loop is
    entered on the slots (spacing still 2 min_separation_m): one second of exact slot positions
    warms the Kalman filter, then the filtered commands fly the plant."""
    m, blend_s = mission(N)
    sc = build_scenario(parse_mission(m), check=False)
    core = FlightCore(sc, z_ref_m=-5.0)
    prm = FilterParams("acceleration", MIN_SEP_M, 4.0, 2.0, geofence_radius_m=m["safety"]["geofence_radius_m"],
                       max_altitude_m=50.0, max_speed_mps=5.0, dt_s=1.0 / RATE_HZ)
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
    t_ctl, t_flt, active, multi, braked, closest, pair = [], [], 0, 0, 0, np.inf, 0
    n_ticks = int((window - start) * blend_s * RATE_HZ)
    for k in range(n_ticks if max_ticks is None else min(n_ticks, max_ticks)):
        t = t_begin + k * dt
        t0 = time.perf_counter()
        cmd = core.tick(t, Samples(np.ones(N, bool), np.full(N, t), p.copy()))
        t1 = time.perf_counter()
        r = filter_fleet(p, cmd.v_hat, cmd.acceleration, prm)
        t2 = time.perf_counter()
        t_ctl.append(t1 - t0)
        t_flt.append(t2 - t1)
        active += int(r.active.sum())
        pair += int(((r.kinds & KIND_PAIR) > 0).sum())
        multi += int((r.n_active > 1).sum())
        braked += int(r.braked.sum())
        closest = min(closest, r.min_separation_m)
        core.u_applied = r.command.copy()
        p, v = p + dt * v + 0.5 * dt * dt * r.command, v + dt * r.command
    return {"ctl": np.array(t_ctl), "flt": np.array(t_flt), "active": active, "multi": multi,
            "pair": pair, "braked": braked, "closest": closest, "ticks": len(t_ctl)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000")
    ap.add_argument("--window", type=float, default=0.6,
                    help="where in the change the window closes (opens at 0.25; the crossing is at 0.5; default 0.6)")
    ap.add_argument("--max-ticks", type=int, default=None, help="cap the ticks flown per size")
    ap.add_argument("--start", type=float, default=START, help=f"where the window opens (default {START})")
    args = ap.parse_args()
    print(f"{'N':>5} {'ticks':>6} {'controller ms':>13} {'filter ms':>9} {'p95':>7} {'worst':>7} "
          f"{'filter/ctl':>10} {'active %':>8} {'pair %':>7} {'>1 row %':>8} {'brakes':>6} {'closest m':>9}")
    for N in (int(x) for x in args.sizes.split(",")):
        r = run(N, args.window, args.max_ticks, args.start)
        ctl, flt = r["ctl"] * 1e3, r["flt"] * 1e3
        vt = r["ticks"] * N
        print(f"{N:5d} {r['ticks']:6d} {ctl.mean():13.3f} {flt.mean():9.3f} {np.percentile(flt, 95):7.3f} "
              f"{flt.max():7.3f} {flt.mean() / ctl.mean():10.2f} {100 * r['active'] / vt:8.2f} "
              f"{100 * r['pair'] / vt:7.2f} {100 * r['multi'] / vt:8.2f} {r['braked']:6d} "
              f"{r['closest']:9.3f}")
    print("goal: filter <= 3 ms per tick at N = 1,000 (mean); closest must stay >= "
          f"{MIN_SEP_M} m (min_separation_m)")


if __name__ == "__main__":
    main()
