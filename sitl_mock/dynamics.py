"""Vectorised double integrators and the setpoint-tracking loops (pure numpy: no I/O, no clocks).

Plant, per vehicle and axis (NED, metres): p̈ = a. The commanded acceleration is computed once per
step from the state at the step's start, optionally passed through a first-order lag, limited, and
zero-order held; the step is then integrated exactly:

    p(t + dt) = p + v dt + a dt² / 2,    v(t + dt) = v + a dt

Setpoint tracking, per axis, from three target arrays where NaN means "not commanded" (the
flavour modules turn type_mask / modes into these arrays):

    v_cmd = kp (p_sp − p) + v_sp          if a position target is set (v_sp taken as 0 if NaN)
          = v_sp                          if only a velocity target is set
    a_cmd = kv (v_cmd − v) + a_sp         if v_cmd is defined (a_sp is the feed-forward, 0 if NaN)
          = a_sp                          acceleration only: velocity is kept, as on PX4 / ArduCopter
          = 0                             nothing commanded (callers fill a hold target instead)

Limits: the horizontal speed command is clipped to ``max_speed_mps`` (vertical to the climb / descent
limits), the horizontal acceleration to min(``max_accel_mps2``, g·tan(``max_tilt_deg``)), the
vertical acceleration to ``max_accel_z_mps2``; the resulting speed is clipped to ``max_speed_mps``.
Vehicles marked ``grounded`` do not move; the ground (z = 0 in each vehicle's own frame, its home)
stops a descent.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["DynamicsParams", "PlantState", "track_acceleration", "step", "attitude_from_acceleration", "GRAVITY_MPS2"]

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class DynamicsParams:
    """Gains and limits of the tracking loops; all positive, in SI units."""

    kp_pos: float = 1.0  # 1/s, position loop (PX4 MPC_XY_P default 0.95)
    kv_vel: float = 4.0  # 1/s, velocity loop bandwidth
    max_speed_mps: float = 12.0  # PX4 MPC_XY_VEL_MAX 12 m/s
    max_climb_mps: float = 3.0  # PX4 MPC_Z_VEL_MAX_UP 3 m/s
    max_descent_mps: float = 1.5  # PX4 MPC_Z_VEL_MAX_DN 1.5 m/s
    max_accel_mps2: float = 5.0  # PX4 MPC_ACC_HOR_MAX 5 m/s²
    max_accel_z_mps2: float = 4.0
    max_tilt_deg: float = 45.0  # PX4 MPC_TILTMAX_AIR 45°
    accel_lag_s: float = 0.0  # first-order lag time constant of the achieved acceleration; 0 = none


@dataclass
class PlantState:
    """p, v, a : (N, 3) float64 arrays, local NED (m, m/s, m/s²); ``a`` is the last applied acceleration."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> PlantState:
        return cls(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))


def _clip_norm_xy(x: np.ndarray, limit: float) -> np.ndarray:
    norm = np.hypot(x[:, 0], x[:, 1])
    over = norm > limit
    if not np.count_nonzero(over):  # nothing to scale (a scale of exactly 1.0 would leave every value as it is)
        return x.copy()
    scale = np.where(over, limit / np.maximum(norm, 1e-12), 1.0)
    out = x.copy()
    out[:, 0] *= scale
    out[:, 1] *= scale
    return out


def track_acceleration(state: PlantState, pos_sp: np.ndarray, vel_sp: np.ndarray, acc_sp: np.ndarray,
                       params: DynamicsParams) -> np.ndarray:
    """The commanded acceleration (N, 3) from NaN-masked targets (see module docstring)."""
    # targets are NaN or finite (Inf setpoints are refused), so "NaN -> 0" is all nan_to_num would do;
    # a NaN position target gives a NaN candidate below, which the np.where discards
    # (the shortcuts take the same values as the general np.where: no position target anywhere, the
    # usual velocity or acceleration stream; no velocity either, acceleration alone)
    p, v = state.p, state.v
    no_pos = np.isnan(pos_sp)
    if np.count_nonzero(no_pos) == no_pos.size:
        v_cmd = vel_sp
    else:
        v_cmd = np.where(no_pos, vel_sp, params.kp_pos * (pos_sp - p) + _nan_to_zero(vel_sp))
    defined = ~np.isnan(v_cmd)
    n_defined = np.count_nonzero(defined)
    acc_ff = _nan_to_zero(acc_sp)
    if not n_defined:
        return acc_ff
    vc = _clip_norm_xy(v_cmd if n_defined == defined.size else np.where(defined, v_cmd, 0.0), params.max_speed_mps)
    vc[:, 2] = np.minimum(np.maximum(vc[:, 2], -params.max_climb_mps), params.max_descent_mps)  # np.clip
    if n_defined == defined.size:
        return params.kv_vel * (vc - v) + acc_ff
    return np.where(defined, params.kv_vel * (vc - v) + acc_ff, acc_ff)


@lru_cache(maxsize=16)
def _tilt_accel_limit(max_tilt_deg: float) -> float:
    return float(GRAVITY_MPS2 * np.tan(np.radians(max_tilt_deg)))  # numpy's tan: math.tan differs in the last bit


def _nan_to_zero(x: np.ndarray) -> np.ndarray:
    return np.where(np.isnan(x), 0.0, x)


def step(state: PlantState, a_cmd: np.ndarray, grounded: np.ndarray, dt_s: float, params: DynamicsParams,
         free_fall: np.ndarray | None = None) -> PlantState:
    """Advance all vehicles by ``dt_s`` with the zero-order-held, limited ``a_cmd`` (N, 3).

    grounded : (N,) bool, vehicles that sit on the ground (motors off or idle): they do not move.
    free_fall : (N,) bool or None, vehicles disarmed in the air: a = (0, 0, g), limits not applied.
    """
    a = np.asarray(a_cmd, dtype=float)
    if params.accel_lag_s > 0.0:
        alpha = 1.0 - np.exp(-dt_s / params.accel_lag_s)
        a = state.a + alpha * (a - state.a)
    tilt_limit = _tilt_accel_limit(params.max_tilt_deg)
    a = _clip_norm_xy(a, min(params.max_accel_mps2, tilt_limit))
    a[:, 2] = np.minimum(np.maximum(a[:, 2], -params.max_accel_z_mps2), params.max_accel_z_mps2)  # np.clip
    if free_fall is not None and np.count_nonzero(free_fall):
        a[free_fall] = (0.0, 0.0, GRAVITY_MPS2)
    on_ground = np.count_nonzero(grounded)  # (a count costs a fraction of .any() at small N)
    if on_ground:
        a[grounded] = 0.0
    p = state.p + state.v * dt_s + 0.5 * a * dt_s * dt_s
    v = state.v + a * dt_s
    v = _clip_norm_xy(v, params.max_speed_mps)
    if on_ground:
        v[grounded] = 0.0
    # the ground: z = 0 is each vehicle's home altitude (NED, down positive)
    below = p[:, 2] > 0.0
    if np.count_nonzero(below):
        p[below, 2] = 0.0
        v[below] = 0.0
    return PlantState(p, v, a)


def attitude_from_acceleration(a: np.ndarray, yaw_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(roll, pitch) in rad of a multicopter producing acceleration ``a`` (N, 3) NED at heading yaw.

    The thrust vector is a − g (NED, g = (0, 0, g)); rotated into the heading frame, a forward
    acceleration needs the nose down (negative pitch), a rightward one a positive roll.
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    fwd = c * a[:, 0] + s * a[:, 1]
    right = -s * a[:, 0] + c * a[:, 1]
    up = GRAVITY_MPS2 - a[:, 2]
    pitch = -np.arctan2(fwd, up)
    roll = np.arctan2(right * np.cos(pitch), up)
    return roll, pitch
