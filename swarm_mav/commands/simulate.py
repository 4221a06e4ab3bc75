"""`swarm-mav simulate MISSION --out DIR [--dt S]`: the closed loop without MAVLink.

Writes DIR/metrics.json, PNG figures and the flight record DIR/run.mcap. ``--dt`` is the
sampling interval of the outputs (default 0.1 s); the integrator's own step is adaptive (see
swarm_mav.simulate). The sampled loop's record has every tick and replays bit for bit
(`swarm-mav replay`); the continuous loop's has the output samples and is reportable only.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from swarm_mav.errors import MissionError

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission YAML file")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--dt", type=float, default=0.1, metavar="S",
                        help="sampling interval of metrics and figures in seconds (default 0.1)")
    parser.add_argument("--loop", choices=("auto", "continuous", "sampled"), default="auto",
                        help="continuous: solve_ivp on the continuous loop; sampled: the discrete "
                             "tick at control_rate_hz; auto (default): continuous unless the observer is kalman")
    parser.add_argument("--noise-seed", type=int, default=None, metavar="N",
                        help="add position noise (observer.position_noise_std_m) with this seed (sampled loop)")
    parser.add_argument("--no-figures", action="store_true", help="no PNG figures")
    parser.add_argument("--no-record", action="store_true", help="do not write DIR/run.mcap")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def _progress(quiet: bool):
    if quiet or not sys.stderr.isatty():
        state = {"last": -1}

        def report(frac: float) -> None:  # a few plain lines when not on a terminal
            step = int(frac * 4)
            if not quiet and step != state["last"]:
                state["last"] = step
                print(f"simulating: {int(frac * 100):3d}%", file=sys.stderr)
        return report

    def bar(frac: float) -> None:
        print(f"\rsimulating: {int(frac * 100):3d}%", end="" if frac < 1 else "\n", file=sys.stderr, flush=True)
    return bar


MAX_RESULT_BYTES = 2e9  # the arrays simulate holds (and writes) must fit a laptop's memory
ARRAYS_PER_SAMPLE = 8  # p, v, v_hat, delta, delta_dot, vd_hat, u and slack, each (N, n) per sample


def _check_result_size(scenario: object, dt: float, path: str) -> None:
    """Refuse, before computing anything, a simulation whose results would not fit in memory."""
    n_vehicles, dim = scenario.n_vehicles, scenario.dimension  # type: ignore[attr-defined]
    duration = scenario.duration_s  # type: ignore[attr-defined]
    samples = duration / dt + 1
    size = samples * n_vehicles * dim * 8 * ARRAYS_PER_SAMPLE
    if size > MAX_RESULT_BYTES:
        raise MissionError(f"{duration:g} s sampled every {dt:g} s for {n_vehicles} vehicles would hold about "
                           f"{size / 1e9:.3g} GB of results (limit {MAX_RESULT_BYTES / 1e9:g} GB): raise --dt "
                           f"to at least {dt * size / MAX_RESULT_BYTES:.3g} s, or shorten "
                           f"duration_s", path=path)


def main(args: argparse.Namespace) -> int:
    import numpy as np

    from swarm_mav.commands.check import load_scenario, require_certified
    from swarm_mav.simulate import resolve_loop, simulate

    if not (args.dt > 0 and math.isfinite(args.dt)):
        raise MissionError(f"--dt must be a number of seconds > 0, got {args.dt}")
    scenario = load_scenario(args.mission, check=False)
    _check_result_size(scenario, args.dt, args.mission)  # (the check's fence sampling grows with duration_s)
    require_certified(scenario, args.mission)
    if scenario.observer == "kalman" and args.loop == "continuous":
        raise MissionError("the Kalman observer is a discrete filter: use --loop sampled (or auto)",
                           path=args.mission, field="observer.type")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MissionError(f"cannot create output directory: {exc}", path=str(out)) from None
    cert = scenario.certificate
    for w in cert.warnings:
        print(f"warning: {w}", file=sys.stderr)
    loop = resolve_loop(args.loop, scenario, args.noise_seed)
    recorder = on_tick = None
    if not args.no_record and loop == "sampled":
        from swarm_mav.record.sim import SampledRecorder
        from swarm_mav.record.writer import FlightRecorder

        recorder = FlightRecorder(out / "run.mcap", scenario.mission.text, source="simulate", drop_when_full=False,
                                  extra={"loop": "sampled", "noise_seed": args.noise_seed,
                                         "plant": "exact zero-order-hold double integrator"})
        on_tick = SampledRecorder(recorder, scenario.mission, scenario.assignment)
    try:
        result = simulate(scenario, sample_dt=args.dt, loop=loop, progress=_progress(args.quiet),
                          noise_seed=args.noise_seed, on_tick=on_tick)
    finally:
        if recorder is not None:
            recorder.close()
    metrics = result.metrics(cert.decay_rate)
    from swarm_mav.report.metrics import write_metrics

    write_metrics(out, metrics)
    written = ["metrics.json"]
    if not args.no_record:
        if recorder is None:
            from swarm_mav.record.sim import record_simulation

            record_simulation(out / "run.mcap", scenario.mission.text, result,
                              sysids=scenario.mission.vehicles.keys)
        written.append("run.mcap")
    if not args.no_figures:
        from swarm_mav.report.figures import make_figures

        paths = make_figures(out, result.t, result.p, result.v, result.v_hat, result.delta, result.v_d,
                             None if result.full_information else result.vd_hat,
                             edges=scenario.graph.edges(), title=scenario.mission.name,
                             min_separation_m=scenario.mission.safety.min_separation_m, acted=result.acted)
        written += [p.name for p in paths]

    fe = np.asarray(metrics["formation_error"])
    st = metrics["settling_time_s"]
    fmt = lambda x: "never" if x is None else f"{x:.2f} s"
    print(f"{scenario.mission.name}: {scenario.n_vehicles} vehicles, {scenario.duration_s:g} s, "
          f"{result.loop} loop ({metrics.get('integrator', f'{1 / scenario.dt_s:g} Hz tick')})")
    print(f"  formation error: {fe[0]:.3g} m at start, {fe[-1]:.3g} m at end; "
          f"settled below 0.01 m from {fmt(st['0.01'])}, below 0.001 m from {fmt(st['0.001'])}")
    dr = metrics["decay_rate"]
    print(f"  decay rate: fitted {dr:.3f} 1/s, certified {-cert.decay_rate:.3f} 1/s" if dr is not None
          else f"  decay rate: certified {-cert.decay_rate:.3f} 1/s")
    if metrics["reference_estimate_error"] is not None:
        print(f"  reference estimate error at end: {metrics['reference_estimate_error'][-1]:.3g} m/s")
    c = metrics["final_centroid"]
    print("  final centroid: (" + ", ".join(f"{x:.2f}" for x in c) + ")")
    peak = metrics["peak_acceleration_mps2"]
    limit = scenario.mission.setpoint.max_accel_mps2
    if peak > limit:
        print(f"warning: peak commanded acceleration {peak:.1f} m/s^2 exceeds setpoint.max_accel_mps2 "
              f"({limit:g}); a real flight would saturate", file=sys.stderr)
    print(f"  wrote {', '.join(written)} to {out}")
    return 0
