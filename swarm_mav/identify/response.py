"""Fit an autopilot's setpoint response from setpoints and position telemetry (pure numpy / scipy).

Method (multiple shooting): the flight is cut into windows of ``window_s`` seconds. Each window
starts from the position, velocity and acceleration of a local quadratic fit to the telemetry,
and the vehicle model (`sitl_mock.vehicle_model`) is driven by the recorded setpoints, zero-order
held. All windows of all vehicles run as one vectorised simulation. The parameters minimise the
position prediction error (scipy ``least_squares``), the integer delay is found on a grid, and
the confidence intervals come from the Jacobian at the optimum (95 %, ``1.96 sqrt(diag((J'J)^-1) s²)``).

What is left over is split by horizon h: the residual's mean square is fitted by
``a + b h²``. ``sqrt(a)`` is the position noise (white, per axis) and ``sqrt(b)`` a velocity error
that holds over the window: the autopilot's own velocity-estimate error, the random walk that
makes a vehicle drift while the autopilot believes it holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from sitl_mock.vehicle_model import ModelState, VehicleModel, model_acceleration

__all__ = ["FIT_PARAMS", "Fit", "Track", "fit_response", "simulate_windows", "window_starts"]

DT_S = 0.02  # simulation step (the mock's physics rate)

# parameters fitted per setpoint path, with bounds
FIT_PARAMS: dict[str, tuple[tuple[str, float, float, float], ...]] = {
    "velocity": (("vel_p", 1.5, 0.2, 10.0), ("vel_i", 0.3, 0.0, 5.0), ("drag_per_s", 0.3, 0.0, 5.0),
                 ("lag_s", 0.15, 0.01, 1.5), ("vel_pos_p", 0.5, 0.0, 5.0)),
    "direct": (("accel_gain", 0.9, 0.2, 2.0), ("drag_per_s", 0.3, 0.0, 5.0), ("lag_s", 0.15, 0.01, 1.5)),
    "integrate": (("vel_p", 1.5, 0.2, 10.0), ("drag_per_s", 0.3, 0.0, 5.0), ("lag_s", 0.15, 0.01, 1.5)),
}


@dataclass(frozen=True, eq=False)
class Track:
    """One vehicle on the uniform grid t = t0 + k DT_S. vel_sp, acc_sp : (T, 3) NaN where not
    commanded; p : (T, 3) measured position (vehicle frame), NaN where none."""

    t: np.ndarray
    vel_sp: np.ndarray
    acc_sp: np.ndarray
    p: np.ndarray

    @property
    def path(self) -> str:
        """'velocity' if a velocity target was sent, else 'acceleration'."""
        return "velocity" if np.isfinite(self.vel_sp[:, 0]).any() else "acceleration"


@dataclass(frozen=True)
class Fit:
    model: VehicleModel
    path: str  # velocity | direct | integrate
    names: tuple[str, ...]
    values: tuple[float, ...]
    ci95: tuple[float, ...]  # half-widths
    delay_s: float
    rms_m: float  # position prediction error over the windows
    position_noise_m: float
    drift_mps: float
    windows: int

    def lines(self) -> list[str]:
        out = [f"setpoint path: {self.path}; {self.windows} windows; position prediction RMS {self.rms_m:.3f} m"]
        for name, value, ci in zip(self.names, self.values, self.ci95):
            out.append(f"  {name:<14} {value:8.4f}  ± {ci:.4f} (95%)")
        out.append(f"  {'delay_s':<14} {self.delay_s:8.4f}  (grid of {DT_S:g} s)")
        out.append(f"  position noise {self.position_noise_m:.4f} m, velocity drift {self.drift_mps:.4f} m/s "
                   f"(random-walk strength over the window)")
        return out


def _local_fit(track: Track, k: int, half: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """p, v, a at grid index k from a quadratic fit to the finite samples within ± half steps."""
    lo, hi = max(0, k - half), min(len(track.t), k + half + 1)
    tt = track.t[lo:hi] - track.t[k]
    pp = track.p[lo:hi]
    ok = np.isfinite(pp).all(axis=1)
    if ok.sum() < 5:
        return None
    X = np.column_stack([np.ones(ok.sum()), tt[ok], 0.5 * tt[ok] ** 2])
    coef, *_ = np.linalg.lstsq(X, pp[ok], rcond=None)
    return coef[0], coef[1], coef[2]


def window_starts(track: Track, window_s: float, stride_s: float) -> list[int]:
    w, s = round(window_s / DT_S), max(1, round(stride_s / DT_S))
    return [k for k in range(8, len(track.t) - w - 8, s) if np.isfinite(track.p[k:k + w]).any()]


def simulate_windows(model: VehicleModel, tracks: list[Track], starts: list[list[int]],
                     window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(predicted, measured) positions, each (W, M, 3) for M windows of W steps: all windows run as
    one vectorised fleet of the model."""
    w = round(window_s / DT_S)
    p0, v0, a0, vel, acc, meas = [], [], [], [], [], []
    for tr, ks in zip(tracks, starts):
        for k in ks:
            init = _local_fit(tr, k)
            if init is None:
                continue
            p0.append(init[0])
            v0.append(init[1])
            a0.append(init[2])
            vel.append(tr.vel_sp[k:k + w])
            acc.append(tr.acc_sp[k:k + w])
            meas.append(tr.p[k:k + w])
    m = len(p0)
    if m == 0:
        return np.zeros((w, 0, 3)), np.zeros((w, 0, 3))
    p, v = np.array(p0), np.array(v0)
    vel_a, acc_a = np.stack(vel, axis=1), np.stack(acc, axis=1)
    ms = ModelState.zeros(m, model, DT_S)
    a_init = np.array(a0) + model.drag_per_s * v  # the achieved acceleration before drag
    ms.a_ach[:] = a_init
    ms.a_shaped[:] = a_init
    ms.delay_line[:] = a_init
    ms.v_ref[:] = v
    ms.p_ref[:] = p
    ms.vel_only[:] = ~np.isnan(vel_a[0])
    ms.accel_only[:] = np.isnan(vel_a[0]) & ~np.isnan(acc_a[0])
    nan_pos = np.full((m, 3), np.nan)
    grounded = np.zeros(m, dtype=bool)
    out = np.empty((w, m, 3))
    for j in range(w):
        out[j] = p
        a = model_acceleration(ms, model, p, v, nan_pos, vel_a[j], acc_a[j], DT_S, 12.0, 3.0, 1.5, grounded)
        p = p + v * DT_S + 0.5 * DT_S * DT_S * a
        v = v + a * DT_S
    return out, np.stack(meas, axis=1)


def _residual(model: VehicleModel, tracks: list[Track], starts: list[list[int]], window_s: float) -> np.ndarray:
    pred, meas = simulate_windows(model, tracks, starts, window_s)
    r = (pred - meas)[:, :, :2]
    return np.where(np.isfinite(r), r, 0.0).ravel()


def _noise_split(model: VehicleModel, tracks: list[Track], starts: list[list[int]],
                 window_s: float) -> tuple[float, float]:
    pred, meas = simulate_windows(model, tracks, starts, window_s)
    r = (pred - meas)[:, :, :2]
    h = np.arange(r.shape[0]) * DT_S
    ms = np.array([np.nanmean(r[j] ** 2) if np.isfinite(r[j]).any() else np.nan for j in range(len(h))])
    ok = np.isfinite(ms)
    X = np.column_stack([np.ones(ok.sum()), h[ok] ** 2])
    (a, b), *_ = np.linalg.lstsq(X, ms[ok], rcond=None)
    return math.sqrt(max(a, 0.0)), math.sqrt(max(b, 0.0))


def fit_response(tracks: list[Track], base: VehicleModel, path: str, *, window_s: float = 3.0,
                 stride_s: float = 1.0, delays_s: tuple[float, ...] | None = None) -> Fit:
    """Fit the parameters of one setpoint path ('velocity', 'direct' or 'integrate') over every track."""
    spec = FIT_PARAMS[path]
    names = tuple(s[0] for s in spec)
    x0 = np.array([getattr(base, n) if getattr(base, n) > 0 else s[1] for n, s in zip(names, spec)])
    x0 = np.clip(x0, [s[2] for s in spec], [s[3] for s in spec])
    bounds = ([s[2] for s in spec], [s[3] for s in spec])
    starts = [window_starts(tr, window_s, stride_s) for tr in tracks]
    accel_mode = "direct" if path == "direct" else ("integrate" if path == "integrate" else base.accel_mode)
    delays = delays_s if delays_s is not None else tuple(np.arange(0, 0.42, 0.04))
    best = None
    for d in delays:
        def make(x: np.ndarray, d: float = d) -> VehicleModel:
            return replace(base, accel_mode=accel_mode, delay_s=float(d), **dict(zip(names, map(float, x))))  # type: ignore[arg-type]

        sol = least_squares(lambda x: _residual(make(x), tracks, starts, window_s), x0, bounds=bounds,
                            x_scale="jac", max_nfev=60)
        cost = float(np.mean(sol.fun ** 2))
        if best is None or cost < best[0]:
            best = (cost, sol, make(sol.x), d)
    assert best is not None
    cost, sol, model, d = best
    dof = max(1, sol.fun.size - len(names))
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
        ci = tuple(float(1.96 * math.sqrt(max(c, 0.0))) for c in np.diag(cov))
    except np.linalg.LinAlgError:
        ci = tuple(float("nan") for _ in names)
    noise, drift = _noise_split(model, tracks, starts, window_s)
    return Fit(model, path, names, tuple(float(x) for x in sol.x), ci, float(d), math.sqrt(cost),
               noise, drift, sum(len(s) for s in starts))
