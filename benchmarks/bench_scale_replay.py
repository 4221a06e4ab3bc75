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
from bench_record import time_replay  # the replay timing both benchmarks share

from swarm_mav.mission import parse_mission
from swarm_mav.record.sim import SampledRecorder
from swarm_mav.record.writer import FlightRecorder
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
        r = time_replay(path, scen, Path(d) / "replay.mcap")
        size_mb = path.stat().st_size / 1e6
    total = r.load_s + r.check_s + r.write_s
    print(f"record: {size_mb:.1f} MB, {r.messages:,} MCAP messages, {r.rows:,} rows; "
          f"simulate + record {t_sim:.1f} s")
    print("| read msg/s (baseline) | load rows/s | check rows/s | write rows/s | replay rows/s | replay s "
          "| × real time | verdict |")
    print("|---:|---:|---:|---:|---:|---:|---:|---|")
    print(f"| {r.messages / r.read_s:,.0f} | {r.rows / r.load_s:,.0f} | {r.rows / r.check_s:,.0f} | "
          f"{r.rows / r.write_s:,.0f} | {r.rows / total:,.0f} | {total:.1f} | {a.duration / total:.2f} | "
          f"{'identical' if r.identical else 'MISMATCH'} |")
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0 if r.identical else 1


if __name__ == "__main__":
    sys.exit(main())
