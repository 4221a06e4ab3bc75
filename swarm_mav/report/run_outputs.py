"""`run`'s outputs: metrics.json and figures over the vehicles still in the formation at the end.

Velocity for the metrics is the embedded mock's true velocity when there is one (its --truth-out
file, stamped with each vehicle's time_boot_ms and mapped onto mission time with the loop's
clock origin boot0_ms), else the coordinator's own estimate (a real fleet, --connect).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.report.metrics import compute_metrics, write_metrics
from swarm_mav.scenario import Scenario
from swarm_mav.vehicle_key import describe_vehicle

__all__ = ["run_outputs", "form_edges", "true_velocity"]


def run_outputs(scenario: Scenario, result: Any, *, truth: list[Path], out_dir: str | Path | None,
                figures: bool, safety: dict[str, Any] | None = None,
                acted: list[tuple[float, np.ndarray]] | None = None) -> dict[str, Any]:
    """The metrics of a run (and, with out_dir, metrics.json and figures there), over the vehicles
    still in the formation at the end; when fewer than two are (every vehicle failed safe or
    rebooted), over all of them for the time that was flown.

    result: the control loop's `LoopResult` (t, p, v_hat, vd_hat sampled at 10 Hz; lost, ticks ...);
    truth: the mock's truth files, one per network in vehicle order (empty: a real fleet);
    safety: the safety filter's metrics; acted: (t_s, positions) where the filter changed setpoints."""
    n = scenario.dimension
    keys = list(scenario.mission.vehicles.keys)
    keep = np.array([s not in result.lost for s in keys])
    if keep.sum() < 2:
        keep[:] = True
    t = np.array(result.t)
    p = np.stack(result.p)[:, keep, :n]
    v_hat = np.stack(result.v_hat)[:, keep, :n]
    form = scenario.law.formation.select(np.flatnonzero(keep))
    ref = scenario.law.reference
    delta = np.stack([form.delta(ti) for ti in t])
    delta_dot = np.stack([form.delta_dot(ti) for ti in t])
    v_d = np.stack([ref.v_d(ti) for ti in t])
    v = None if not truth or result.boot0_ms is None else true_velocity(truth, result.boot0_ms, t)
    source = "estimate" if v is None else "mock truth"
    v = v_hat if v is None else v[:, keep, :n]
    vd_hat = None if scenario.law.full_information else np.stack(result.vd_hat)[:, keep]
    metrics = compute_metrics(t, p, v, v_hat, delta, delta_dot, v_d, vd_hat,
                              certificate_decay_rate=scenario.certificate.decay_rate,
                              extra={"velocity_source": source, "vehicles": [s for s, k in zip(keys, keep) if k],
                                     "lost_vehicles": result.lost, "late_ticks": result.late_ticks,
                                     "control_periods": result.periods, "ticks": result.ticks,
                                     "end_reason": result.reason, "tick_budget": _budget(result),
                                     **(safety or {})})
    if out_dir is None:
        return metrics
    out = Path(out_dir)
    write_metrics(out, metrics)
    if figures:
        from swarm_mav.report.figures import make_figures

        make_figures(out, t, p, v, v_hat, delta, v_d, vd_hat, edges=form_edges(scenario, keep),
                     title=scenario.mission.name, names=[describe_vehicle(s) for s, k in zip(keys, keep) if k],
                     min_separation_m=scenario.mission.safety.min_separation_m, acted=acted or [])
    return metrics


def _budget(result: Any) -> dict[str, float | int] | None:
    """The real-time loop's tick budget (report.tick_budget) for metrics.json; None in lockstep."""
    budget = getattr(result, "budget", None)
    return None if budget is None else budget.summary(late_ticks=result.late_ticks, periods=result.periods).to_dict()


def form_edges(scenario: Scenario, keep: np.ndarray) -> list[tuple[int, int]]:
    """The graph's edges among the kept vehicles, renumbered."""
    new = np.cumsum(keep) - 1
    return [(int(new[i]), int(new[j])) for i, j in scenario.graph.edges() if keep[i] and keep[j]]


def true_velocity(paths: list[Path], boot0_ms: np.ndarray, t: np.ndarray) -> np.ndarray | None:
    """(T, N, 3) true velocities at the metric times t (mission s), from the mock's truth files
    (one per network, its vehicles in mission order); None when one is absent or unreadable, or
    they hold another fleet."""
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    for path in paths:
        try:
            with np.load(path) as truth:
                parts.append((truth["time_boot_ms"], truth["velocity"]))
        except (OSError, KeyError, ValueError):
            return None
    if sum(boot.shape[1] for boot, _ in parts) != len(boot0_ms):
        return None
    out = np.empty((len(t), len(boot0_ms), 3))
    i = 0
    for boot, vel in parts:  # the files may differ in length: interpolate each on its own
        for j in range(boot.shape[1]):
            want = boot0_ms[i] + t * 1000.0
            for a in range(3):
                out[:, i, a] = np.interp(want, boot[:, j], vel[:, j, a])
            i += 1
    return out
