"""`swarm-mav identify RUN.mcap [-o MODEL.yaml] [--settle-s S]`: fit the vehicles' autopilot response.

From the setpoints and position telemetry of any swarm-mav record it estimates, per vehicle and
for the fleet, the response of the setpoint path the flight used (velocity loop gain, integral,
drag, lag, delay; or the acceleration path's gain, drag, lag, delay) with 95 % intervals, and the
position noise and velocity drift that remain (`swarm_mav.identify.response`). It then flies the
record's own mission on the fitted model (`swarm_mav.identify.closed_loop`) and prints what the
record did beside what the model does, writes the model file (-o) for `sitl-mock --vehicle-model`
and `check --vehicle-model`, and suggests gains predicted to settle within --settle-s, certified
with the fitted autopilot.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

__all__ = ["add_arguments", "main"]

BASE_MODEL = {"px4": "px4", "ardupilot": "arducopter"}  # limits and jerk of the stock autopilot


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("record", metavar="RUN.mcap", help="flight record with setpoints and telemetry")
    parser.add_argument("-o", "--out", metavar="MODEL.yaml", default=None, help="write the fitted model file")
    parser.add_argument("--settle-s", type=float, default=None, metavar="S",
                        help="suggest gains predicted to settle within S seconds, with the fitted autopilot")
    parser.add_argument("--per-vehicle", action="store_true", help="also fit each vehicle on its own")
    parser.add_argument("--window-s", type=float, default=3.0, metavar="W", help="fit window (default 3 s)")


def main(args: argparse.Namespace) -> int:
    import yaml

    from sitl_mock.vehicle_model import load_model
    from swarm_mav.errors import MissionError, RecordError
    from swarm_mav.identify.response import fit_response
    from swarm_mav.identify.tracks import tracks_from_record
    from swarm_mav.mission import parse_mission
    from swarm_mav.scenario import build_scenario

    if not args.window_s > 0.5:
        raise MissionError(f"--window-s must be > 0.5 s, got {args.window_s}")
    tracks, text = tracks_from_record(args.record)
    mission = parse_mission(yaml.safe_load(text), text=text)
    base = replace(load_model(BASE_MODEL[mission.vehicles.autopilot]), name=Path(args.record).stem)
    paths = ["velocity"] if any(t.path == "velocity" for t in tracks.values()) else ["direct", "integrate"]
    stock = BASE_MODEL[mission.vehicles.autopilot]
    print(f"record {args.record}: {len(tracks)} vehicles, {mission.setpoint.mode} setpoints, "
          f"autopilot {mission.vehicles.autopilot} (limits and jerk from the stock {stock} model)")
    span = max(float(t.t[-1] - t.t[0]) for t in tracks.values())
    stride = min(args.window_s / 2, max(0.25, span / 24))  # short records: overlapping windows
    fits = [fit_response(list(tracks.values()), base, p, window_s=args.window_s, stride_s=stride) for p in paths]
    fit = min(fits, key=lambda f: f.rms_m)
    if not fit.windows:
        raise RecordError(f"{args.record}: no {args.window_s:g} s window with both setpoints and telemetry")
    print("fleet:")
    for line in fit.lines():
        print("  " + line)
    if args.per_vehicle:
        for sysid, tr in tracks.items():
            one = fit_response([tr], base, fit.path, window_s=args.window_s, stride_s=stride)
            print(f"vehicle sysid {sysid}:")
            for line in one.lines():
                print("  " + line)
    # parameters whose interval includes zero are not identified by this flight: zero
    ident = {n: (v if ci < v else 0.0) for n, v, ci in zip(fit.names, fit.values, fit.ci95)}
    model = replace(fit.model, **ident, vel_error_std_mps=fit.drift_mps, wander_std_m=0.0,  # type: ignore[arg-type]
                    pos_error_std_m=fit.position_noise_m)
    if "anti_windup" not in text:  # a record from before the governor flew the paper's law
        mission = replace(mission, setpoint=replace(mission.setpoint, anti_windup="none"))
    if "filter" not in text:  # nor did it have the safety filter
        mission = replace(mission, safety=replace(mission.safety, filter=replace(mission.safety.filter, type="off")))
    scenario = build_scenario(mission, check=False)
    _compare(args.record, scenario, model)
    if args.out:
        _write(model, fit, args.out)
        print(f"wrote {args.out}")
    if args.settle_s is not None:
        _suggest(scenario, model, args.settle_s)
    return 0


def _compare(record: str, scenario, model) -> None:  # noqa: ANN001 - Scenario, VehicleModel
    """The record's behaviour beside the fitted model's, flying the record's mission."""
    from swarm_mav.identify.closed_loop import fly
    from swarm_mav.identify.fidelity import record_behaviour

    rec = record_behaviour(record)
    duration = float(min(rec.t[-1], scenario.duration_s))
    f = fly(scenario, model, duration_s=duration)
    import numpy as np

    def at(t_s: float, t: np.ndarray, e: np.ndarray) -> str:
        return f"{float(np.interp(t_s, t, e)):.3f}" if t_s <= t[-1] else "-"

    print("the record's mission on the fitted model (formation error of the reported positions, m):")
    print(f"  {'':10} {'5 s':>7} {'10 s':>7} {'RMS>15 s':>9} {'breach':>8}")
    for name, t, e, breach in (("record", rec.t, rec.formation_error, rec.breach_s),
                               ("model", f.t, f.formation_error, f.breach_s(rec.separation_limit_m))):
        sel = t >= 15.0
        rms = f"{float(np.sqrt(np.mean(e[sel] ** 2))):.3f}" if sel.any() else "-"
        b = f"{breach:.2f} s" if breach is not None else "none"
        print(f"  {name:10} {at(5.0, t, e):>7} {at(10.0, t, e):>7} {rms:>9} {b:>8}")


def _write(model, fit, path: str) -> None:  # noqa: ANN001
    import yaml

    doc = {k: (float(f"{v:.4g}") if isinstance(v, float) else v) for k, v in model.to_dict().items()}
    doc["fit"] = {"path": fit.path, "windows": fit.windows, "position_rms_m": float(f"{fit.rms_m:.4g}"),
                  **{f"{n}_ci95": float(f"{c:.4g}") for n, c in zip(fit.names, fit.ci95)}}
    Path(path).write_text("# fitted by swarm-mav identify\n" + yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def _suggest(scenario, model, settle_s: float) -> None:  # noqa: ANN001
    """Gains predicted to settle within settle_s with the fitted autopilot (swarm_mav.identify.tuning)."""
    from swarm_mav.identify.tuning import suggestion_lines

    for line in suggestion_lines(scenario, model, settle_s):
        print(line)
