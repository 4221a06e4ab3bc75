"""`swarm-mav check MISSION`: validate a mission and print its stability certificate.

Exit status 0 when the mission is valid, its graph meets the proposition's connectivity
requirement and the closed loop is Hurwitz; 1 (one clear error line) otherwise. A predicted
settling time longer than the mission is a warning, not a failure.
"""

from __future__ import annotations

import argparse

from swarm_mav.errors import MissionError

__all__ = ["add_arguments", "load_scenario", "main", "require_certified"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission YAML file")
    parser.add_argument("--settle-s", type=float, default=None, metavar="S",
                        help="suggest a graph and gains predicted to settle within S seconds (by "
                             "default a suggestion appears when settling exceeds the mission)")
    parser.add_argument("--settle-tol-m", type=float, default=0.01, metavar="M",
                        help="formation error tolerance of --settle-s (default 0.01 m)")
    parser.add_argument("--distributed", action="store_true",
                        help="also certify decentralised flight (one agent per vehicle) with neighbour data --delay-ms old")
    parser.add_argument("--delay-ms", type=float, default=None, metavar="D",
                        help="with --distributed: the age of neighbour data to certify (default: 100 ms)")


def load_scenario(path: str, *, check: bool):
    """Load a mission and build its scenario; every failure is a SwarmMavError naming the file."""
    from swarm_mav.errors import SwarmMavError
    from swarm_mav.mission import load_mission
    from swarm_mav.scenario import build_scenario

    mission = load_mission(path)
    try:
        scenario = build_scenario(mission, check=False)
    except SwarmMavError as exc:
        raise type(exc)(f"{path}: {exc}") from None
    except (ValueError, ArithmeticError) as exc:  # a core precondition the schema did not catch
        raise MissionError(str(exc), path=path) from None
    if check:
        require_certified(scenario, path)
    return scenario


def require_certified(scenario, path: str) -> None:
    """Raise GraphError / StabilityError, prefixed with the mission file, if the certificate fails."""
    from swarm_mav.errors import GraphError, StabilityError

    try:
        scenario.certificate.raise_for_problems()
    except GraphError as exc:
        raise GraphError(f"{path}: {exc}") from None
    except StabilityError as exc:
        raise StabilityError(f"{path}: {exc}") from None


def main(args: argparse.Namespace) -> int:
    if args.delay_ms is not None and not args.distributed:
        raise MissionError("--delay-ms needs --distributed")
    scenario = load_scenario(args.mission, check=False)
    m = scenario.mission
    cert = scenario.certificate
    print(f"mission {m.name!r}: {m.n_vehicles} vehicles, {m.dimension}D, {m.duration_s:g} s, "
          f"graph {m.graph.topology}, observer {scenario.observer}")
    if scenario.observer == "kalman":
        print(f"Kalman steady-state gain at {scenario.dt_s:g} s ~ Luenberger xi1 = {scenario.xi1[0]:.4g}, "
              f"xi2 = {scenario.xi2[0]:.4g}")
    for line in cert.lines():
        print("  " + line)
    require_certified(scenario, args.mission)
    rates = _rate_warnings(m)
    for line in rates:
        print("  warning: " + line)
    for line in _suggestion_lines(scenario, args.settle_s, args.settle_tol_m):
        print(line)
    if args.distributed:
        distributed_check(scenario, args.mission, 100.0 if args.delay_ms is None else args.delay_ms)
    print("ok: valid and certified stable" + (" (with warnings)" if cert.warnings or rates else ""))
    return 0


def _rate_warnings(m) -> list[str]:
    from swarm_mav.link.rates import rate_warnings

    return rate_warnings(m.n_vehicles, control_rate_hz=m.control_rate_hz, telemetry_rate_hz=m.link.telemetry_rate_hz,
                         baud=m.link.baud, bandwidth_bytes_s=m.link.bandwidth_bytes_s)


def _suggestion_lines(scenario, settle_s: float | None, tol_m: float) -> list[str]:
    """A graph and gains meeting settle_s (or the mission duration, when settling exceeds it)."""
    import numpy as np

    from swarm_mav.control.suggest import Gains, suggest

    if settle_s is not None and not (settle_s > 0 and np.isfinite(settle_s)):
        raise MissionError(f"--settle-s must be a positive number of seconds, got {settle_s}")
    if not tol_m > 0:
        raise MissionError(f"--settle-tol-m must be > 0, got {tol_m}")
    cert = scenario.certificate
    predicted = cert.settling_time_s.get(f"{tol_m:g}")
    if predicted is None and cert.initial_error_m is not None and cert.hurwitz:
        predicted = float(np.log(max(cert.initial_error_m, tol_m) / tol_m) / -cert.decay_rate)
    target = settle_s if settle_s is not None else scenario.duration_s
    if predicted is not None and predicted <= target:
        return [f"settling to {tol_m:g} m predicted in {predicted:.2f} s, within {target:g} s"]
    law = scenario.law
    luenberger = scenario.observer == "luenberger"
    gains = Gains(float(law.k.min()), float(law.gamma.min()), float(law.c), law.mu,
                  float(scenario.xi1.min()) if luenberger else None,
                  float(scenario.xi2.min()) if luenberger else None)
    g1, g2 = scenario.discrete_observer_gains()
    kalman = (float(g1[0]), float(g2[0])) if scenario.observer == "kalman" and g1 is not None else None
    s = suggest(law.graph, gains, initial_error_m=scenario.initial_formation_error_m, settle_s=target,
                dt=scenario.dt_s, tolerance_m=tol_m, pins=law.pins, observer=scenario.observer,
                kalman_gains=kalman, max_speed_mps=scenario.mission.setpoint.max_speed_mps)
    return s.lines()


def distributed_check(scenario, path: str, delay_ms: float) -> None:
    """Print the delayed-data certificate; StabilityError (naming the file) when it fails."""
    from swarm_mav.control.delay import delay_certificate
    from swarm_mav.errors import StabilityError

    g1, g2 = scenario.discrete_observer_gains()
    try:
        dc = delay_certificate(scenario.law, scenario.dt_s, g1, g2, delay_ms)
    except ValueError as exc:
        raise MissionError(f"--delay-ms: {exc}", path=path) from None
    print("  distributed: " + dc.line())
    if not dc.stable:
        raise StabilityError(f"{path}: decentralised flight is unstable with neighbour data {delay_ms:g} ms old "
                             f"(spectral radius {dc.spectral_radius:.4f} >= 1): lower c or k, or the delay")
