"""Replay speed of a 1,000-vehicle record (missions/swarm1000.yaml, four networks), against a plain
read of the same file in the same run.

    python benchmarks/bench_scale_replay.py [--duration 5] [--mission missions/swarm1000.yaml]

The record is a sampled `simulate` of the mission's first --duration seconds (the recorder lays it
out as `run` does: column form /swarm/<kind> above 64 vehicles, control_start, setpoints), so it
replays bit for bit. Measured: records per second (telemetry + setpoint + estimate + controller
rows) for load (read + decode + group), check (a fresh FlightCore, compared bit for bit) and the
replay's own record; baseline: one pass over every MCAP message of the file (decode included);
realtime_x: flight seconds replayed per wall second (> 1: faster than real time).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import yaml

from swarm_mav.mission import parse_mission
from swarm_mav.record.reader import open_record
from swarm_mav.record.sim import SampledRecorder
from swarm_mav.record.writer import FlightRecorder
from swarm_mav.replay import check_record, load_replay, write_replay_record
from swarm_mav.scenario import build_scenario
from swarm_mav.simulate import simulate_sampled

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, metavar="S", help="flight seconds recorded and replayed")
    ap.add_argument("--mission", default=str(ROOT / "missions" / "swarm1000.yaml"))
    ap.add_argument("--filter-off", action="store_true",
                    help="safety.filter: off (the filter's cost apart from the record and replay machinery)")
    a = ap.parse_args()
    data = yaml.safe_load(Path(a.mission).read_text())
    data["duration_s"] = a.duration
    if a.filter_off:
        data["safety"]["filter"] = "off"
    text = yaml.safe_dump(data, sort_keys=False)
    mission = parse_mission(data, text=text)
    scen = build_scenario(mission)
    print(f"load average {os.getloadavg()[0]:.2f} (nproc {os.cpu_count()}); {mission.name}: "
          f"{scen.n_vehicles} vehicles, {a.duration:g} s at {mission.control_rate_hz:g} Hz, safety filter "
          f"{mission.safety.filter.type}")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "run.mcap"
        t0 = time.perf_counter()
        with FlightRecorder(path, text, source="simulate", drop_when_full=False, extra={"loop": "sampled"}) as rec:
            simulate_sampled(scen, on_tick=SampledRecorder(rec, mission, scen.assignment))
        t_sim = time.perf_counter() - t0
        with open_record(path) as r:
            r0 = time.perf_counter()
            n_msg = sum(1 for _ in r.messages())
            read_s = time.perf_counter() - r0
        t0 = time.perf_counter()
        inp = load_replay(path)
        t1 = time.perf_counter()
        chk = check_record(inp, scen)
        t2 = time.perf_counter()
        write_replay_record(Path(d) / "replay.mcap", inp, chk.replayed)
        t3 = time.perf_counter()
        size_mb = path.stat().st_size / 1e6
    n = len(inp.telemetry) + 3 * inp.n_setpoints  # telemetry, setpoint, estimate, controller rows
    total = t3 - t0
    print(f"record: {size_mb:.1f} MB, {n_msg:,} MCAP messages, {n:,} rows; simulate + record {t_sim:.1f} s")
    print("| read msg/s (baseline) | load rows/s | check rows/s | write rows/s | replay rows/s | replay s "
          "| × real time | verdict |")
    print("|---:|---:|---:|---:|---:|---:|---:|---|")
    print(f"| {n_msg / read_s:,.0f} | {n / (t1 - t0):,.0f} | {n / (t2 - t1):,.0f} | {n / (t3 - t2):,.0f} | "
          f"{n / total:,.0f} | {total:.1f} | {a.duration / total:.2f} | "
          f"{'identical' if chk.identical else 'MISMATCH'} |")
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0 if chk.identical else 1


if __name__ == "__main__":
    sys.exit(main())
