"""Autopilot vehicle models: what a real PX4 / ArduCopter does with a setpoint (pure numpy, no I/O).

The ideal model is today's double integrator (`sitl_mock.dynamics`), untouched. A calibrated model
replaces its tracking loop by the autopilot's own, per vehicle and axis (NED, (N, 3) arrays)::

    autopilot's estimates   v_est = v + e_v,   p_est = p + e_p        (e_v, e_p: Gauss-Markov, below)
    velocity target         v_tgt = kp (p_sp - p_est) + v_sp           position target
                                  = v_sp + kv (p_ref - p_est)          velocity target, p_ref' = v_sp
                                                                       (kv = vel_pos_p; 0 on PX4;
                                                                       |p_ref - p_est| <= vel_pos_leash_m)
                                  = v_ref,  v_ref' = a_sp              acceleration only, "integrate"
    acceleration command    a_cmd = a_ff + P (v_tgt - v_est) + I ∫ (v_tgt - v_est) dt
                                  = g a_sp                             acceleration only, "direct"
    limits                  |a_cmd|_xy <= max_accel, then |a'|_xy <= max_jerk (rate limit)
    attitude / thrust path  a_del(t) = a_cmd(t - D),  a_ach' = (a_del - a_ach) / lag
    plant                   v' = a_ach - drag v + b_a,   p' = v   (b_a: a constant bias per vehicle)

The mock applies the model to the horizontal axes (what the flights identify); its vertical axis
keeps the ideal loop. The PI loop against the drag is what gives PX4's two-lag velocity step (a fast part with a time
constant of about 1 / (P + drag) and a slow tail of about (P + drag) / I). The autopilot closes its
loop on v_est, so with e_v != 0 the true vehicle drifts while the autopilot believes it holds: this
is the wander of the PX4 hover flights. The reported LOCAL_POSITION_NED is p + e_p, the truth stays p.
Telemetry latency and jitter delay LOCAL_POSITION_NED by whole physics steps of sim time (so
lockstep stays deterministic); its time_boot_ms is the measurement's.

A model is a YAML file (`load_model`): the packaged px4.yaml / arducopter.yaml (fitted by
benchmarks/calibrate_vehicle_models.py) or a user's own, same keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MODELS_DIR",
    "ModelState",
    "VehicleModel",
    "advance_errors",
    "init_errors",
    "load_model",
    "model_acceleration",
    "model_names",
    "parse_model",
]

MODELS_DIR = Path(__file__).resolve().parent / "models"


@dataclass(frozen=True)
class VehicleModel:
    """Parameters of one autopilot model; SI units. ``name == "ideal"`` means the double integrator."""

    name: str = "ideal"
    description: str = ""
    pos_p: float = 1.0  # 1/s, position loop (MPC_XY_P / PSC_POSXY_P)
    vel_p: float = 4.0  # 1/s, velocity loop proportional gain (MPC_XY_VEL_P_ACC / PSC_VELXY_P)
    vel_i: float = 0.0  # 1/s², velocity loop integral gain
    vel_pos_leash_m: float = 0.0  # with vel_pos_p: the position target stays within this of the estimate
    #                               (ArduCopter's AC_P_2D error limit); 0 = unlimited
    vel_pos_p: float = 0.0  # 1/s, velocity setpoints integrated into a position target and held with this
    #                         gain (ArduCopter GUIDED runs its position controller on them); 0 = none (PX4)
    accel_mode: str = "direct"  # acceleration-only setpoints: "direct" (PX4) or "integrate" (ArduCopter)
    accel_gain: float = 1.0  # "direct": fraction of the acceleration setpoint achieved
    drag_per_s: float = 0.0  # linear drag of the airframe, 1/s
    lag_s: float = 0.0  # first-order lag of the achieved acceleration (attitude + thrust)
    delay_s: float = 0.0  # transport delay of the achieved acceleration
    max_accel_mps2: float = 5.0  # horizontal acceleration command limit (MPC_ACC_HOR / PSC_ACCXY_MAX)
    max_jerk_mps3: float = 0.0  # horizontal jerk limit of the command; 0 = none
    vel_accel_limit_mps2: float = 0.0  # velocity setpoints: the acceleration limit of the loop
    #                                    (ArduCopter WPNAV_ACCEL); 0 = max_accel_mps2
    vel_error_std_mps: float = 0.0  # the autopilot's velocity-estimate error (horizontal, per axis)
    vel_error_tau_s: float = 3.0  # its correlation time (when wander_std_m is 0)
    wander_std_m: float = 0.0  # > 0: the drift the error causes is bounded (the EKF's GPS fusion), std
    pos_error_std_m: float = 0.0  # reported position against truth (horizontal, per axis)
    pos_error_tau_s: float = 5.0  # its correlation time (order 1) or 1 / ω (order 2)
    pos_error_order: float = 1.0  # 1: Ornstein-Uhlenbeck; 2: smooth, critically damped second order
    #                               (PX4's EKF position error: its semivariogram grows as h² at short lags)
    accel_bias_std_mps2: float = 0.0  # a constant per-vehicle bias of the achieved horizontal acceleration
    #                                   (thrust / tilt offsets); the autopilot's velocity integrator rejects it,
    #                                   acceleration setpoints carry it into the motion
    telemetry_latency_ms: float = 0.0
    telemetry_jitter_ms: float = 0.0

    @property
    def ideal(self) -> bool:
        return self.name == "ideal"

    def validate(self) -> None:
        """ValueError naming the bad key."""
        if self.accel_mode not in ("direct", "integrate"):
            raise ValueError(f"vehicle model {self.name!r}: accel_mode must be direct or integrate, "
                             f"got {self.accel_mode!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("float", float) and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"vehicle model {self.name!r}: {f.name} must be a finite number >= 0, "
                                 f"got {value!r}")
        for name in ("vel_error_tau_s", "pos_error_tau_s", "max_accel_mps2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"vehicle model {self.name!r}: {name} must be > 0")
        if self.pos_error_order not in (1.0, 2.0):
            raise ValueError(f"vehicle model {self.name!r}: pos_error_order must be 1 or 2, "
                             f"got {self.pos_error_order!r}")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def model_names() -> list[str]:
    """The packaged models: ideal plus every models/*.yaml."""
    return ["ideal"] + sorted(p.stem for p in MODELS_DIR.glob("*.yaml"))


def parse_model(data: object, where: str) -> VehicleModel:
    """A VehicleModel from a parsed YAML mapping; ValueError naming ``where`` and the bad key."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: a vehicle model must be a mapping of parameters, got {type(data).__name__}")  # noqa: TRY004 - callers catch ValueError for every bad file
    known = {f.name: f for f in fields(VehicleModel)}
    data = dict(data)
    data.pop("fit", None)  # the calibration's own report (fit errors, confidence intervals)
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown vehicle model key(s) {', '.join(unknown)}; "
                         f"known: {', '.join(sorted(known))}")
    kw: dict[str, Any] = {}
    for key, value in data.items():
        if key in ("name", "description", "accel_mode"):
            if not isinstance(value, str):
                raise ValueError(f"{where}: {key} must be a string, got {value!r}")
            kw[key] = value
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: {key} must be a number, got {value!r}")
        else:
            kw[key] = float(value)
    kw.setdefault("name", Path(where).stem)
    if kw["name"] == "ideal" and len(kw) > 1:
        kw["name"] = "ideal-custom"  # a file with parameters is never the bit-exact ideal path
    model = VehicleModel(**kw)
    model.validate()
    return model


def load_model(spec: str) -> VehicleModel:
    """``ideal``, a packaged model name (px4, arducopter) or a path to a model YAML file."""
    import yaml

    if spec == "ideal":
        return VehicleModel()
    path = MODELS_DIR / f"{spec}.yaml" if "/" not in spec and not spec.endswith((".yaml", ".yml")) else Path(spec)
    if not path.is_file():
        raise ValueError(f"vehicle model {spec!r}: not one of {', '.join(model_names())} and no such file")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"vehicle model {path}: cannot read: {exc}") from None
    model = parse_model(data, str(path))
    return model if model.name != path.stem or "/" in spec else replace(model, name=spec)


@dataclass
class ModelState:
    """Per-vehicle autopilot state, all (N, 3) but the delay line (K, N, 3) and its cursor."""

    integral: np.ndarray  # ∫ (v_tgt - v_est) dt
    v_ref: np.ndarray  # "integrate" accel mode: the velocity target the setpoints build up
    a_shaped: np.ndarray  # the limited command (jerk limiter state)
    a_ach: np.ndarray  # achieved acceleration before drag
    delay_line: np.ndarray  # past a_shaped, oldest first at the cursor
    cursor: int
    e_v: np.ndarray  # velocity-estimate error
    e_p: np.ndarray  # reported-position error
    accel_only: np.ndarray  # (N, 3) bool: last step was acceleration-only (v_ref is live)
    wander: np.ndarray  # the drift the velocity error causes (second-order model)
    p_ref: np.ndarray  # vel_pos_p: the position target the velocity setpoints build up
    vel_only: np.ndarray  # (N, 3) bool: last step was velocity without position (p_ref is live)
    e_p_rate: np.ndarray  # d/dt of e_p (pos_error_order 2)
    accel_bias: np.ndarray  # the constant acceleration bias (accel_bias_std_mps2)

    @classmethod
    def zeros(cls, n: int, model: VehicleModel, dt_s: float) -> ModelState:
        k = max(0, round(model.delay_s / dt_s))
        z = lambda: np.zeros((n, 3))
        return cls(z(), z(), z(), z(), np.zeros((k, n, 3)), 0, z(), z(), np.zeros((n, 3), dtype=bool), z(), z(),
                   np.zeros((n, 3), dtype=bool), z(), z())


def _ou_step(x: np.ndarray, std: float, tau: float, dt: float, rng: np.random.Generator) -> np.ndarray:
    """Exact Ornstein-Uhlenbeck step on the horizontal axes (z stays 0)."""
    if std <= 0:
        return x
    a = math.exp(-dt / tau)
    out = x * a
    out[:, :2] += std * math.sqrt(1.0 - a * a) * rng.standard_normal((x.shape[0], 2))
    return out


def _wander_omega(model: VehicleModel) -> float:
    return model.vel_error_std_mps / model.wander_std_m


def init_errors(ms: ModelState, model: VehicleModel, rng: np.random.Generator) -> None:
    """Draw the estimate errors from their stationary distribution (a flight starts mid-wander)."""
    n = ms.e_v.shape[0]
    ms.e_v[:, :2] = model.vel_error_std_mps * rng.standard_normal((n, 2))
    ms.e_p[:, :2] = model.pos_error_std_m * rng.standard_normal((n, 2))
    if model.pos_error_order == 2.0:
        ms.e_p_rate[:, :2] = model.pos_error_std_m / model.pos_error_tau_s * rng.standard_normal((n, 2))
    if model.accel_bias_std_mps2 > 0:
        ms.accel_bias[:, :2] = model.accel_bias_std_mps2 * rng.standard_normal((n, 2))
    if model.wander_std_m > 0:
        ms.wander[:, :2] = model.wander_std_m * rng.standard_normal((n, 2))


def _second_order_step(x: np.ndarray, x_dot: np.ndarray, std: float, omega: float, dt: float,
                       rng: np.random.Generator) -> None:
    """One step of the critically damped Gauss-Markov process x'' = -2 ω x' - ω² x + sqrt(4 ω³) σ ξ
    (stationary std σ, std of x' ω σ) on the horizontal axes, in place; returns nothing."""
    n = x.shape[0]
    noise = math.sqrt(4.0 * omega ** 3) * std * math.sqrt(dt) * rng.standard_normal((n, 2))
    x_dot[:, :2] = x_dot[:, :2] + (-2.0 * omega * x_dot[:, :2] - omega * omega * x[:, :2]) * dt + noise
    x[:, :2] += x_dot[:, :2] * dt


def advance_errors(ms: ModelState, model: VehicleModel, dt: float, rng: np.random.Generator) -> None:
    """Step the estimate errors once (call once per physics step; in place).

    Without wander_std_m, e_v is Ornstein-Uhlenbeck. With it, the drift w it causes is a critically
    damped second-order Gauss-Markov process, w'' = -2 ω w' - ω² w + sqrt(4 ω³) σ_w ξ, and
    e_v = -w', so std(e_v) = ω σ_w: the autopilot's error decorrelates in about 3 / ω while the
    vehicle's wander stays bounded, as in the PX4 hover flights (GPS pulls the EKF back). e_p is
    Ornstein-Uhlenbeck, or with pos_error_order 2 the same smooth process (ω = 1 / pos_error_tau_s)."""
    if model.wander_std_m > 0 and model.vel_error_std_mps > 0:
        wdot = -ms.e_v
        _second_order_step(ms.wander, wdot, model.wander_std_m, _wander_omega(model), dt, rng)
        ms.e_v[:, :2] = -wdot[:, :2]
    else:
        ms.e_v = _ou_step(ms.e_v, model.vel_error_std_mps, model.vel_error_tau_s, dt, rng)
    if model.pos_error_order == 2.0 and model.pos_error_std_m > 0:
        _second_order_step(ms.e_p, ms.e_p_rate, model.pos_error_std_m, 1.0 / model.pos_error_tau_s, dt, rng)
    else:
        ms.e_p = _ou_step(ms.e_p, model.pos_error_std_m, model.pos_error_tau_s, dt, rng)


def _clip_xy(x: np.ndarray, limit: float) -> np.ndarray:
    norm = np.hypot(x[:, 0], x[:, 1])
    scale = np.where(norm > limit, limit / np.maximum(norm, 1e-12), 1.0)
    out = x.copy()
    out[:, :2] *= scale[:, None]
    return out


def _nan0(x: np.ndarray) -> np.ndarray:
    return np.where(np.isnan(x), 0.0, x)


def _velocity_target(ms: ModelState, model: VehicleModel, p_est: np.ndarray, v_est: np.ndarray,
                     pos_sp: np.ndarray, vel_sp: np.ndarray, acc_sp: np.ndarray, dt: float,
                     max_speed: float, max_climb: float, max_descent: float) -> tuple[np.ndarray, np.ndarray]:
    """(v_tgt with NaN where no velocity loop runs, accel-only mask), updating v_ref in place."""
    v_tgt = np.where(np.isnan(pos_sp), vel_sp, model.pos_p * (pos_sp - p_est) + _nan0(vel_sp))
    if model.vel_pos_p > 0:
        vel_only = np.isnan(pos_sp) & ~np.isnan(vel_sp)
        ms.p_ref = np.where(vel_only & ~ms.vel_only, p_est, ms.p_ref)  # entering: from the estimate
        if model.vel_pos_leash_m > 0:  # the target is pulled back onto the leash
            ms.p_ref = np.where(vel_only, p_est + _clip_xy(ms.p_ref - p_est, model.vel_pos_leash_m), ms.p_ref)
        v_tgt = np.where(vel_only, v_tgt + model.vel_pos_p * (ms.p_ref - p_est), v_tgt)
        ms.p_ref = np.where(vel_only, ms.p_ref + _nan0(vel_sp) * dt, ms.p_ref)
        ms.vel_only = vel_only
    accel_only = np.isnan(v_tgt) & ~np.isnan(acc_sp)
    if model.accel_mode == "integrate":
        start = accel_only & ~ms.accel_only  # entering acceleration-only: start from the estimate
        ms.v_ref = np.where(start, v_est, ms.v_ref)
        ms.v_ref = np.where(accel_only, ms.v_ref + _nan0(acc_sp) * dt, ms.v_ref)
        ms.v_ref = _clip_xy(ms.v_ref, max_speed)
        v_tgt = np.where(accel_only, ms.v_ref, v_tgt)
    ms.accel_only = accel_only
    defined = ~np.isnan(v_tgt)
    vt = _clip_xy(np.where(defined, v_tgt, 0.0), max_speed)
    vt[:, 2] = np.minimum(np.maximum(vt[:, 2], -max_climb), max_descent)
    return np.where(defined, vt, np.nan), accel_only


def model_acceleration(ms: ModelState, model: VehicleModel, p: np.ndarray, v: np.ndarray,
                       pos_sp: np.ndarray, vel_sp: np.ndarray, acc_sp: np.ndarray, dt: float,
                       max_speed: float, max_climb: float, max_descent: float,
                       grounded: np.ndarray) -> np.ndarray:
    """The true acceleration (N, 3) held over the next step, from NaN-masked setpoints; updates ``ms``.

    p, v : the true state. Grounded vehicles keep a zero command path (no integrator wind-up on the
    ground)."""
    v_est = v + ms.e_v
    p_est = p + ms.e_p
    v_tgt, accel_only = _velocity_target(ms, model, p_est, v_est, pos_sp, vel_sp, acc_sp, dt,
                                         max_speed, max_climb, max_descent)
    loop = ~np.isnan(v_tgt)
    err = np.where(loop, v_tgt - v_est, 0.0)
    ms.integral = np.where(loop & ~grounded[:, None], ms.integral + err * dt, ms.integral)
    if model.vel_i > 0:  # the autopilot's own anti-windup: the integral never exceeds the limit
        lim = model.max_accel_mps2 / model.vel_i
        ms.integral = np.clip(ms.integral, -lim, lim)
    ff = _nan0(acc_sp)
    direct = accel_only if model.accel_mode == "direct" else np.zeros_like(accel_only)
    a_cmd = np.where(loop, ff + model.vel_p * err + model.vel_i * ms.integral,
                     np.where(direct, model.accel_gain * ff, 0.0))
    if model.vel_accel_limit_mps2 > 0:
        a_cmd = np.where(loop, _clip_xy(a_cmd, model.vel_accel_limit_mps2), _clip_xy(a_cmd, model.max_accel_mps2))
    else:
        a_cmd = _clip_xy(a_cmd, model.max_accel_mps2)
    a_cmd[grounded] = 0.0
    if model.max_jerk_mps3 > 0:
        step = _clip_xy(a_cmd - ms.a_shaped, model.max_jerk_mps3 * dt)
        ms.a_shaped = ms.a_shaped + step
    else:
        ms.a_shaped = a_cmd
    a_del = ms.a_shaped
    if ms.delay_line.shape[0]:
        a_del = ms.delay_line[ms.cursor].copy()
        ms.delay_line[ms.cursor] = ms.a_shaped
        ms.cursor = (ms.cursor + 1) % ms.delay_line.shape[0]
    if model.lag_s > 0:
        ms.a_ach = ms.a_ach + (1.0 - math.exp(-dt / model.lag_s)) * (a_del - ms.a_ach)
    else:
        ms.a_ach = a_del
    a = ms.a_ach - model.drag_per_s * v
    if model.accel_bias_std_mps2 > 0:
        a = a + ms.accel_bias
    a[grounded] = 0.0
    return a
