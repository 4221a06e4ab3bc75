"""`swarm-mav report RUN.mcap --out DIR`: figures, metrics.json and one self-contained report.html.

Works on records from simulate, run, replay and import. On an imported flight it runs swarm-mav's
position-only Kalman observer over the recorded positions and compares it with the autopilot's
own velocity estimate (RMSE per axis). See swarm_mav.report.flight_report.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from swarm_mav.report.import_defaults import DEFAULT_ACCEL_NOISE_STD_MPS2, DEFAULT_POSITION_NOISE_STD_M

    parser.add_argument("record", metavar="RUN.mcap", nargs="+",
                        help="flight record; or agents' records / folders of them (swarm-mav agent, run --agents), "
                             "merged into one fleet record OUT/run.mcap first")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--accel-noise", type=float, default=DEFAULT_ACCEL_NOISE_STD_MPS2, metavar="MPS2",
                        help="imported flights: Kalman acceleration-noise std "
                             f"(default {DEFAULT_ACCEL_NOISE_STD_MPS2})")
    parser.add_argument("--position-noise", type=float, default=DEFAULT_POSITION_NOISE_STD_M, metavar="M",
                        help=f"imported flights: Kalman position-noise std (default {DEFAULT_POSITION_NOISE_STD_M})")


def main(args: argparse.Namespace) -> int:
    from swarm_mav.errors import RecordError
    from swarm_mav.report.flight_report import make_report

    if not (args.accel_noise > 0 and args.position_noise > 0):
        raise RecordError("--accel-noise and --position-noise must be > 0")
    args.record = _fleet_record(args.record, args.out)
    metrics = make_report(args.record, args.out, accel_noise_std_mps2=args.accel_noise,
                          position_noise_std_m=args.position_noise)
    for w in metrics["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    from swarm_mav.vehicle_key import summarize_vehicles

    print(f"{args.record}: {metrics['source'] or 'unknown'} record, vehicles {summarize_vehicles(metrics['vehicles'])}")
    sw = metrics.get("swarm")
    if sw:
        fe = sw["formation_error_m"]
        print(f"  {sw['ticks']} ticks over {sw['duration_s']:.1f} s; formation error {fe['start']:.3g} m at start, "
              f"{fe['end']:.3g} m at end")
        ve = sw.get("velocity_estimate_error_vs_autopilot_mps")
        if ve:
            print(f"  observer velocity error against the autopilot's EKF velocity: RMSE {ve['rmse']:.3f}, "
                  f"median {ve['median']:.3f}, 95th percentile {ve['p95']:.3f}, max {ve['max']:.3f} m/s "
                  f"over {ve['samples']} vehicle-ticks")
        elif sw.get("velocity_reference_absent"):
            print(f"  no autopilot velocity to measure the observer against: {sw['velocity_reference_absent']}")
    for c in metrics.get("kalman_vs_autopilot", []):
        r = c["rmse_mps"]
        print(f"  vehicle {c['sysid']}: Kalman vs autopilot ({c['autopilot_source']}) velocity RMSE "
              f"north {r['north']:.3f}, east {r['east']:.3f}, down {r['down']:.3f} m/s "
              f"over {c['samples_in_rmse']} samples")
        h = c["horizontal_error_mps"]
        restarts = len(c["observer_restarts_s"])
        print(f"    horizontal error: RMSE {h['rmse']:.3f}, median {h['median']:.3f}, 95th percentile "
              f"{h['p95']:.3f} m/s; the observer restarted {restarts} times (gaps, position jumps, time steps back)")
    print(f"  wrote {args.out}/report.html, metrics.json and figures")
    return 0


def _fleet_record(records: list[str], out: str) -> str:
    """One record as given; several, or a folder of agents' records, merged into OUT/run.mcap."""
    from pathlib import Path

    from swarm_mav.errors import RecordError

    if len(records) == 1 and Path(records[0]).is_file():
        from swarm_mav.record.reader import open_record

        with open_record(records[0]) as rec:
            if rec.source != "agent":
                return records[0]
    from swarm_mav.agent.merge import merge_records

    target = Path(out) / "run.mcap"
    if any(Path(r).resolve() == target.resolve() for r in records):
        raise RecordError(f"{target} is an input: give another --out for the merged fleet record")
    Path(out).mkdir(parents=True, exist_ok=True)
    merged = merge_records(list(records), target)
    print(f"merged {len(merged['records'])} agent records into {target}")
    return str(target)
