"""Gains for a mission on a vehicle model: what `identify --settle-s` and `check --settle-s` suggest.

The search is `swarm_mav.control.autopilot_certificate.suggest_with_autopilot`: a grid of uniform
gains whose loop with the autopilot decays fast enough for the settling time (margin 1.25 on the
rate), without a warning of the certificate. Where the model has disturbances (PX4's EKF drift,
its reported-position error) the formation error never settles below their effect, so the
settling target is `WANDER_TOL_M` (or the tolerance asked, if larger), the grid also tries the
Kalman bank's disturbance state at a few strengths, and the choice is the smallest predicted
steady formation error (the loop's stationary covariance, `wander_rms`).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

from swarm_mav.control.autopilot_certificate import GainSuggestion, LoopModel, Wander, suggest_with_autopilot
from swarm_mav.control.disturbance import disturbance_steady_state, equivalent_gains
from swarm_mav.control.observers import equivalent_xi, kalman_steady_state
from swarm_mav.errors import MissionError
from swarm_mav.scenario import Scenario

__all__ = ["WALKS", "WANDER_TOL_M", "suggest_for_model", "suggestion_lines"]

WANDER_TOL_M = 0.1  # with disturbances: "settled" is within this of the formation
WALKS: tuple[float | None, ...] = (None, 0.1, 0.3, 1.0)  # disturbance-state strengths tried (None: off)


def _has_disturbances(model: Any) -> bool:  # a sitl_mock VehicleModel
    return (model.vel_error_std_mps > 0 and model.wander_std_m > 0) or model.pos_error_std_m > 0


def required_rate(scenario: Scenario, model: Any, settle_s: float, tol_m: float) -> float:
    if not (settle_s > 0 and math.isfinite(settle_s)):
        raise MissionError(f"--settle-s must be a positive number of seconds, got {settle_s}")
    tol = max(tol_m, WANDER_TOL_M) if _has_disturbances(model) else tol_m
    e0 = max(scenario.initial_formation_error_m, 2.0 * tol)
    return 1.25 * math.log(e0 / tol) / settle_s


def suggest_for_model(scenario: Scenario, model: Any, settle_s: float, tol_m: float = 0.01
                      ) -> tuple[GainSuggestion | None, float]:
    """(the suggestion or None, the decay rate it needed)."""
    m = scenario.mission
    o = m.observer
    dt = scenario.dt_s
    rate = required_rate(scenario, model, settle_s, tol_m)
    kalman = scenario.observer == "kalman"
    wander = Wander.from_vehicle_model(model) if _has_disturbances(model) else None

    @cache
    def observer_gains(gamma: float, walk: float | None) -> tuple[float, float, float | None]:
        if walk is None:
            if not kalman:
                return float(scenario.xi1[0]), float(scenario.xi2[0]), None
            x1, x2 = equivalent_xi(kalman_steady_state(dt, o.accel_noise_std_mps2, o.position_noise_std_m)[0], dt)
            return x1, x2, None
        b = gamma if m.setpoint.mode == "velocity" else 1.0
        K, _ = disturbance_steady_state(dt, b, o.accel_noise_std_mps2, o.position_noise_std_m, walk)
        return equivalent_gains(K, dt, b)

    s = suggest_with_autopilot(scenario.graph, scenario.xi1, scenario.xi2, LoopModel.from_vehicle_model(model),
                               m.setpoint.mode, dt, rate, m.setpoint.max_accel_mps2, wander=wander,
                               observer_gains=observer_gains,
                               walks=WALKS if (wander is not None and kalman) else (None,))
    return s, rate


def suggestion_lines(scenario: Scenario, model: Any, settle_s: float, tol_m: float = 0.01) -> list[str]:
    s, rate = suggest_for_model(scenario, model, settle_s, tol_m)
    if s is None:
        return [f"no gains on the grid settle within {settle_s:g} s (decay rate {rate:.3g} 1/s) with the "
                f"{model.name} autopilot without oscillating: allow more time, or fly velocity setpoints"]
    c = s.certificate
    margin = f"{c.delay_margin_s:.3f} s" if c.delay_margin_s is not None else "> 3 s"
    observer = "" if s.walk_std is None else \
        f", observer: {{disturbance: true, disturbance_walk_std: {s.walk_std:g}}}"
    line = (f"suggested for the {model.name} autopilot: controller: {{k: {s.k:g}, gamma: {s.gamma:g}, c: {s.c:g}}}"
            f"{observer} (decay rate {c.decay_rate:.3g} 1/s, needed {rate:.3g}; damping {c.damping:.2f}; "
            f"delay margin {margin})")
    out = [line]
    if s.wander_rms_m is not None:
        out.append(f"  predicted steady formation error under the {model.name} model's disturbances (RMS, worst "
                   f"pair, reported positions): {s.wander_rms_m:.3f} m")
    return out
