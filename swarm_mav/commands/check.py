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
    parser.add_argument("--vehicle-model", default=None, metavar="ideal|px4|arducopter|FILE",
                        help="the autopilot to certify with (default: the mission's vehicles.model, else the "
                             "packaged model of vehicles.autopilot)")
    parser.add_argument("--distributed", action="store_true",
                        help="also certify decentralised flight (one agent per vehicle) with neighbour data "
                             "--delay-ms old")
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
    """Raise GraphError / StabilityError, prefixed with the mission file, if the certificate fails;
    MissionError if a held shape has slots closer than min_separation_m or the slots leave the
    geofence (see `require_safe_shapes`)."""
    from swarm_mav.errors import GraphError, StabilityError

    try:
        scenario.certificate.raise_for_problems()
    except GraphError as exc:
        raise GraphError(f"{path}: {exc}") from None
    except StabilityError as exc:
        raise StabilityError(f"{path}: {exc}") from None
    require_safe_shapes(scenario, path)


def _vehicle(mission, i: int) -> str:
    """Vehicle i (0-based) as the mission numbers it, with its (network, sysid) name when the
    mission has several networks: "258 (net 1 sysid 8)"."""
    from swarm_mav.vehicle_key import NETWORK_STRIDE, describe_vehicle

    keys = mission.vehicles.keys
    return f"{i + 1}" if max(keys) < NETWORK_STRIDE else f"{i + 1} ({describe_vehicle(keys[i])})"


def require_safe_shapes(scenario, path: str | None) -> None:
    """Refuse (MissionError naming the vehicles, 1-based, and the time) a formation whose held
    slots are closer than safety.min_separation_m (the filter would act for ever), or whose slots
    leave the geofence or rise above max_altitude_m at any time."""
    from swarm_mav.control.transitions import fence_exit, slot_conflicts

    m = scenario.mission
    sf = m.safety
    for c in slot_conflicts(scenario.law.formation, sf.min_separation_m):
        i, j = c.pair
        when = "from the start" if c.t_s == 0 else ("in its final shape" if c.t_s == float("inf")
                                                    else f"from {c.t_s:g} s")
        raise MissionError(f"slots of vehicles {_vehicle(m, i)} and {_vehicle(m, j)} are {c.distance_m:.3g} m apart "
                           f"{when}, "
                           f"closer than safety.min_separation_m ({sf.min_separation_m:g} m)",
                           path=path, field=f"formation (shape {c.key})" if m.formation.type == "piecewise"
                           else "formation")
    p0 = scenario.p0
    if m.dimension == 2:
        import numpy as np

        p0 = np.column_stack([p0, np.full(len(p0), -m.vehicles.altitude_m)])
        f3 = _planar_in_3d(scenario.law.formation)
    else:
        f3 = scenario.law.formation
    ex = fence_exit(f3, _reference_3d(scenario), p0, m.duration_s, sf.geofence_radius_m, sf.max_altitude_m)
    if ex is not None:
        limit = (f"safety.geofence_radius_m ({sf.geofence_radius_m:g} m)" if ex.what == "geofence"
                 else f"safety.max_altitude_m ({sf.max_altitude_m:g} m)")
        raise MissionError(f"the slot of vehicle {_vehicle(m, ex.vehicle)} leaves the {ex.what} at {ex.t_s:.2f} s "
                           f"({ex.value_m:.3g} m, over {limit})", path=path, field="formation")


def main(args: argparse.Namespace) -> int:
    if args.delay_ms is not None and not args.distributed:
        raise MissionError("--delay-ms needs --distributed")
    scenario = load_scenario(args.mission, check=False)
    m = scenario.mission
    cert = scenario.certificate
    print(f"mission {m.name!r}: {m.n_vehicles} vehicles, {m.dimension}D, {m.duration_s:g} s, "
          f"graph {m.graph.topology}, observer {scenario.observer}")
    gains = scenario.disturbance_gains()
    if gains is not None:
        print(f"Kalman steady-state gain with the disturbance state at {scenario.dt_s:g} s ~ xi1 = {gains[0, 0]:.4g}, "
              f"xi2 = {gains[1, 0]:.4g}, xi3 = {gains[2, 0]:.4g} (d̂' = xi3 (p - p̂))")
    elif scenario.observer == "kalman":
        print(f"Kalman steady-state gain at {scenario.dt_s:g} s ~ Luenberger xi1 = {scenario.xi1[0]:.4g}, "
              f"xi2 = {scenario.xi2[0]:.4g}")
    for line in cert.lines():
        print("  " + line)
    if gains is not None and cert.ok:
        for line in scenario.disturbance_spectrum.lines():
            print("  " + line)
    for line in shape_change_lines(scenario):
        print(line)
    require_certified(scenario, args.mission)
    from swarm_mav.link.rates import mission_rate_warnings

    rates = mission_rate_warnings(m)
    for line in rates:
        print("  warning: " + line)
    ap, model = autopilot_check(scenario, args.mission, args.vehicle_model)
    for line in _suggestion_lines(scenario, args.settle_s, args.settle_tol_m):
        print(line)
    if args.settle_s is not None and model is not None:  # a model the user named: tune for it too
        from swarm_mav.identify.tuning import suggestion_lines

        for line in suggestion_lines(scenario, model, args.settle_s, args.settle_tol_m):
            print(line)
    if args.distributed:
        distributed_check(scenario, args.mission, 100.0 if args.delay_ms is None else args.delay_ms)
    print("ok: valid and certified stable" + (" (with warnings)" if cert.warnings or rates or ap.warnings else ""))
    return 0


def _planar_in_3d(formation):
    """A planar formation seen in 3D (z offset 0), for the ceiling test at the flight altitude."""
    import numpy as np

    class Planar:
        def delta(self, t: float) -> np.ndarray:
            d = formation.delta(t)
            return np.column_stack([d, np.zeros(len(d))])

    return Planar()


def _reference_3d(scenario):
    import numpy as np

    ref = scenario.law.reference

    class Ref3:
        def displacement(self, t: float) -> np.ndarray:
            d = ref.displacement(t)
            return d if len(d) == 3 else np.append(d, 0.0)

    return Ref3()


def _assignment_lines(scenario) -> list[str]:
    from swarm_mav.control.assignment import describe_assignment

    return ["  " + ln for ln in describe_assignment(scenario.assignment, scenario.mission.formation.assign or "auto")]


def shape_change_lines(scenario) -> list[str]:
    """Each shape change with its closest approach (1-based vehicles), and a warning where it is
    under safety.min_separation_m (the safety filter will act there)."""
    from swarm_mav.control.transitions import shape_changes

    m = scenario.mission
    sep = m.safety.min_separation_m
    out = _assignment_lines(scenario)
    for c in shape_changes(scenario.law.formation, scenario.p0, m.duration_s):
        i, j = c.approach.pair
        if c.approach.distance_m == float("inf"):
            continue
        if c.index == 0:
            line = (f"  start -> first shape, on straight lines (a prediction: the controller's transient "
                    f"is not straight): closest approach {c.approach.distance_m:.3g} m, vehicles {_vehicle(m, i)} "
                    f"and {_vehicle(m, j)}")
        else:
            line = (f"  change {c.index} ({c.t_start_s:g}-{c.t_end_s:.3g} s): closest approach "
                    f"{c.approach.distance_m:.3g} m, vehicles {_vehicle(m, i)} and {_vehicle(m, j)} at "
                    f"{c.t_closest_s:.3g} s")
        if c.approach.distance_m < sep:
            line += f" -- under min_separation_m {sep:g} m: the safety filter " + (
                "may act" if c.index == 0 else "will act")
        out.append(line)
    return out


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


AUTOPILOT_MODELS = {"px4": "px4", "ardupilot": "arducopter"}  # vehicles.autopilot -> packaged model


def autopilot_check(scenario, path: str, spec: str | None):
    """Print the certificate with the autopilot in the loop (swarm_mav.control.autopilot_certificate).

    The model is --vehicle-model, else the mission's vehicles.model, else the packaged model of its
    autopilot. An unstable loop fails (StabilityError) only with a model the user chose; with the
    default model it is a warning. Returns the certificate and the model the user chose (None: the
    default, or the ideal model)."""
    from sitl_mock.vehicle_model import load_model
    from swarm_mav.control.autopilot_certificate import (
        LoopModel,
        certify_with_autopilot,
    )
    from swarm_mav.errors import StabilityError

    m = scenario.mission
    chosen = spec or getattr(m.vehicles, "model", None)
    try:
        model = load_model(chosen or AUTOPILOT_MODELS.get(m.vehicles.autopilot, "px4"))
    except ValueError as exc:
        raise MissionError(str(exc), path=path) from None
    loop = LoopModel.ideal() if model.ideal else LoopModel.from_vehicle_model(model)
    law = scenario.law
    gains = scenario.disturbance_gains()  # with the disturbance state: its filter's three gains
    xi1, xi2, xi3 = (scenario.xi1, scenario.xi2, None) if gains is None else gains
    ap = certify_with_autopilot(law.graph, law.k, law.gamma, law.c, xi1, xi2, loop,
                                m.setpoint.mode, scenario.dt_s, scenario.certificate.decay_rate,
                                m.setpoint.max_accel_mps2, xi3=xi3)
    for line in ap.lines():
        print("  " + line)
    if chosen and not ap.stable:
        raise StabilityError(f"{path}: unstable with the {model.name} autopilot in {m.setpoint.mode} mode "
                             f"(decay rate {ap.decay_rate:+.3g} 1/s)")
    return ap, (model if chosen and not model.ideal else None)
