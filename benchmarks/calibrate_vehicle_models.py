"""Fit the packaged vehicle models (sitl_mock/models/px4.yaml, arducopter.yaml) from real SITL flights.

    python benchmarks/calibrate_vehicle_models.py [DATA_DIR] [--write]

DATA_DIR (default ../shared/data/sitl) holds:
- px4_sih_identification/flightN_{vstep,accel,hover}.csv: PX4 SIH single-vehicle flights with
  ground truth. The velocity loop is fitted to the autopilot's own velocity estimate (the loop PX4
  closes), the acceleration path to the true acceleration, and the estimate errors are measured
  as truth minus estimate in the hover flights (std and 1/e correlation time).
- arducopter_triangle_{velocity,acceleration}.mcap: swarm-mav records; the ArduCopter paths are
  fitted from their setpoints and position telemetry by `swarm_mav.identify` (the same code as
  `swarm-mav identify`), with ArduCopter's default jerk limit PSC_JERK_XY = 5 m/s³.

Prints every fitted parameter with its 95 % interval and the fit errors; with --write it rewrites
the model files (their `fit:` section records the errors).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import least_squares

from sitl_mock.vehicle_model import (
    MODELS_DIR,
    ModelState,
    VehicleModel,
    model_acceleration,
)
from swarm_mav.identify.response import fit_response
from swarm_mav.identify.tracks import tracks_from_record

DT = 0.02
PX4_BASE = VehicleModel(name="px4", description="PX4 v1.18 SIH quad (sihsim_quadx), stock parameters",
                        pos_p=0.95, max_accel_mps2=3.0, max_jerk_mps3=8.0, accel_mode="direct")
AC_BASE = VehicleModel(name="arducopter", description="ArduCopter 4.7 SITL quad +, stock copter.parm",
                       pos_p=1.0, max_accel_mps2=5.0, max_jerk_mps3=5.0, accel_mode="direct")


def _csv(path: Path) -> dict[str, np.ndarray]:
    d = np.genfromtxt(path, delimiter=",", names=True)
    return {k: d[k] for k in d.dtype.names}


def _grid(t: np.ndarray, cols: list[np.ndarray], hold: bool) -> tuple[np.ndarray, np.ndarray]:
    tg = np.arange(0.0, t[-1] - t[0], DT)
    tt = t - t[0]
    if hold:
        idx = np.clip(np.searchsorted(tt, tg, side="right") - 1, 0, len(tt) - 1)
        return tg, np.column_stack([c[idx] for c in cols])
    return tg, np.column_stack([np.interp(tg, tt, c) for c in cols])


def simulate_velocity(model: VehicleModel, vel_sp: np.ndarray, acc_sp: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """True velocity (T, M, 3) of M vehicles from rest-state v0 (M, 3) under (T, M, 3) setpoints."""
    m = v0.shape[0]
    ms = ModelState.zeros(m, model, DT)
    v = v0.copy()
    p = np.zeros_like(v)
    nan = np.full((m, 3), np.nan)
    out = np.empty(vel_sp.shape)
    ground = np.zeros(m, dtype=bool)
    for j in range(vel_sp.shape[0]):
        out[j] = v
        a = model_acceleration(ms, model, p, v, nan, vel_sp[j], acc_sp[j], DT, 12.0, 3.0, 1.5, ground)
        p, v = p + v * DT, v + a * DT
    return out


def _fit_grid(residual, x0, bounds, delays):
    best = None
    for d in delays:
        sol = least_squares(lambda x, d=d: residual(x, d), x0, bounds=bounds, x_scale="jac", max_nfev=80)
        if best is None or sol.cost < best[0].cost:
            best = (sol, d)
    sol, d = best
    s2 = float(sol.fun @ sol.fun) / max(1, sol.fun.size - len(x0))
    ci = 1.96 * np.sqrt(np.clip(np.diag(np.linalg.pinv(sol.jac.T @ sol.jac)) * s2, 0, None))
    return sol, d, ci


def px4_velocity(data: Path) -> tuple[VehicleModel, dict]:
    runs = []
    for f in sorted((data / "px4_sih_identification").glob("flight*_vstep.csv")):
        d = _csv(f)
        _, sp = _grid(d["t_boot"], [d["sent_vx"], d["sent_vy"]], hold=True)
        _, est = _grid(d["t_boot"], [d["vx"], d["vy"]], hold=False)
        runs.append((sp, est))
    T = min(len(r[0]) for r in runs)
    sp = np.stack([np.column_stack([r[0][:T], np.zeros(T)]) for r in runs], axis=1)
    est = np.stack([r[1][:T] for r in runs], axis=1)
    acc = np.full_like(sp, np.nan)
    names = ("vel_p", "vel_i", "drag_per_s", "lag_s")

    def residual(x, d):
        m = replace(PX4_BASE, delay_s=d, **dict(zip(names, map(float, x))))
        v0 = np.column_stack([est[0], np.zeros(len(runs))])
        return (simulate_velocity(m, sp, acc, v0)[:, :, :2] - est).ravel()

    sol, d, ci = _fit_grid(residual, [1.8, 0.4, 1.0, 0.13], ([0.2, 0, 0, 0.01], [10, 5, 5, 1]),
                           np.arange(0.0, 0.3, 0.04))
    model = replace(PX4_BASE, delay_s=float(d), **dict(zip(names, map(float, sol.x))))
    rms = float(np.sqrt(np.mean(sol.fun ** 2)))
    steps = step_response_check(model, sp, est)
    return model, {"velocity_rms_mps": rms, **{f"{n}_ci95": float(c) for n, c in zip(names, ci)}, **steps}


def step_response_check(model: VehicleModel, sp: np.ndarray, est: np.ndarray) -> dict:
    """Normalised 1 m/s north steps: measured mean vs the model at 0.29 / 0.64 / 1 / 2 / 6 s."""
    k0 = round(1.0 / DT)  # the steps start at ~1 s in both flights
    h = np.array([0.3, 0.64, 1.0, 2.0, 6.0])
    meas = np.mean(est[k0 + (h / DT).astype(int), :, 0], axis=1)
    step = np.zeros((int(8 / DT), 1, 3))
    step[:, 0, 0] = 1.0
    sim = simulate_velocity(model, step, np.full_like(step, np.nan), np.zeros((1, 3)))[(h / DT).astype(int), 0, 0]
    return {"step_times_s": h.tolist(), "step_measured": np.round(meas, 3).tolist(),
            "step_model": np.round(sim, 3).tolist(), "step_max_abs_error": float(np.max(np.abs(sim - meas)))}


def px4_accel(data: Path, base: VehicleModel) -> tuple[VehicleModel, dict]:
    runs = []
    for f in sorted((data / "px4_sih_identification").glob("flight*_accel.csv")):
        d = _csv(f)
        _, sp = _grid(d["t_boot"], [d["sent_ax"]], hold=True)
        _, tv = _grid(d["t_boot"], [d["truth_vx"]], hold=False)
        runs.append((sp[:, 0], tv[:, 0]))
    T = min(len(r[0]) for r in runs)
    acc = np.zeros((T, len(runs), 3))
    acc[:, :, 0] = np.stack([r[0][:T] for r in runs], axis=1)
    tv = np.stack([r[1][:T] for r in runs], axis=1)
    vel = np.full_like(acc, np.nan)
    names = ("accel_gain", "drag_per_s", "lag_s")

    def residual(x, d):
        m = replace(base, delay_s=d, **dict(zip(names, map(float, x))))
        v0 = np.zeros((len(runs), 3))
        v0[:, 0] = tv[0]
        return simulate_velocity(m, vel, acc, v0)[:, :, 0].ravel() - tv.ravel()

    sol, d, ci = _fit_grid(residual, [0.93, 0.84, 0.13], ([0.2, 0, 0.01], [2, 5, 1]), np.arange(0.0, 0.3, 0.02))
    # the acceleration path's drag is the airframe's; the velocity fit's "drag" is the closed loop's
    fitted = dict(zip(names, map(float, sol.x)))
    model = replace(base, accel_gain=fitted["accel_gain"])
    info = {"accel_velocity_rms_mps": float(np.sqrt(np.mean(sol.fun ** 2))), "accel_delay_s": float(d),
            "accel_lag_s": fitted["lag_s"], "accel_drag_per_s": fitted["drag_per_s"],
            **{f"accel_{n}_ci95": float(c) for n, c in zip(names, ci)}}
    return model, info


def _corr_time(x: np.ndarray, dt: float) -> float:
    x = x - x.mean()
    ac = np.correlate(x, x, "full")[len(x) - 1:]
    ac /= ac[0]
    below = np.nonzero(ac < math.exp(-1))[0]
    return float(below[0] * dt) if below.size else float(len(x) * dt)


SEMIVARIOGRAM_LAGS_S = np.geomspace(0.1, 10.0, 15)


def semivariogram(series: list[np.ndarray], lags_s: np.ndarray, dt: float) -> np.ndarray:
    """Pooled semivariogram 0.5 E[(x(t + h) - x(t))²] of the series at the lags (s)."""
    out = []
    for h in lags_s:
        j = max(1, round(h / dt))
        inc = np.concatenate([x[j:] - x[:-j] for x in series])
        out.append(0.5 * float(np.mean(inc * inc)))
    return np.array(out)


def fit_error_shape(series: list[np.ndarray], dt: float) -> dict:
    """The reported-position error's process: Ornstein-Uhlenbeck, semivariogram s²(1 - e^{-h/τ}),
    against the smooth critically damped second order, s²(1 - (1 + h/τ) e^{-h/τ}); each τ fitted to
    the pooled semivariogram (log scale, lags 0.1-10 s), the better one kept. Returns the fit."""
    from scipy.optimize import minimize_scalar

    var = float(np.mean(np.concatenate(series) ** 2))
    target = np.log(semivariogram(series, SEMIVARIOGRAM_LAGS_S, dt))
    h = SEMIVARIOGRAM_LAGS_S
    shapes = {1: lambda tau: 1.0 - np.exp(-h / tau), 2: lambda tau: 1.0 - (1.0 + h / tau) * np.exp(-h / tau)}
    fits = {}
    for order, shape in shapes.items():
        def cost(log_tau: float, shape=shape) -> float:
            return float(np.sqrt(np.mean((np.log(var * shape(math.exp(log_tau))) - target) ** 2)))
        r = minimize_scalar(cost, bounds=(math.log(0.05), math.log(100.0)), method="bounded")
        fits[order] = (math.exp(r.x), float(r.fun))
    order = min(fits, key=lambda o: fits[o][1])
    return {"order": order, "tau_s": fits[order][0], "ou_tau_s": fits[1][0], "ou_log_rms": fits[1][1],
            "second_order_tau_s": fits[2][0], "second_order_log_rms": fits[2][1]}


def px4_errors(data: Path, base: VehicleModel) -> tuple[VehicleModel, dict]:
    ev, ep, tp = [], [], []
    for f in sorted((data / "px4_sih_identification").glob("flight*_hover.csv")):
        d = _csv(f)
        _, g = _grid(d["t_boot"], [d["truth_vx"] - d["vx"], d["truth_vy"] - d["vy"],
                                    d["truth_x"] - d["x"], d["truth_y"] - d["y"]], hold=False)
        g = g[int(2 / DT):]  # the first samples precede the truth stream
        g = g - g.mean(axis=0)
        ev += [g[:, 0], g[:, 1]]
        ep += [g[:, 2], g[:, 3]]
    for f in sorted((data / "px4_sih_identification").glob("flight*_hover.csv")):
        d = _csv(f)
        if d["t_boot"][-1] - d["t_boot"][0] > 200:  # the long hover: the wander's plateau
            tp += [d["truth_x"] - d["truth_x"].mean(), d["truth_y"] - d["truth_y"].mean()]
    std_w = float(np.sqrt(np.mean(np.concatenate(tp) ** 2))) if tp else 0.0
    std_v = float(np.sqrt(np.mean(np.concatenate(ev) ** 2)))
    std_p = float(np.sqrt(np.mean(np.concatenate(ep) ** 2)))
    tau_v = float(np.median([_corr_time(x, DT) for x in ev]))
    shape = fit_error_shape(ep, DT)
    print("px4 reported-position error, semivariogram fit (log RMS): Ornstein-Uhlenbeck "
          f"{shape['ou_log_rms']:.3f} (tau {shape['ou_tau_s']:.2f} s), "
          f"second order {shape['second_order_log_rms']:.3f} "
          f"(1/omega {shape['second_order_tau_s']:.2f} s): order {shape['order']}")
    model = replace(base, vel_error_std_mps=std_v, vel_error_tau_s=tau_v, wander_std_m=std_w, pos_error_std_m=std_p,
                    pos_error_tau_s=shape["tau_s"], pos_error_order=float(shape["order"]), telemetry_latency_ms=3.0,
                    telemetry_jitter_ms=5.0)
    return model, {"hover_wander_std_m": std_w, "hover_vel_error_std_mps": std_v, "hover_vel_error_tau_s": tau_v,
                   "hover_pos_error_std_m": std_p,
                   "hover_pos_error_corr_s": float(np.median([_corr_time(x, DT) for x in ep])),
                   **{f"hover_pos_error_{k}": v for k, v in shape.items()}}


def _record_mission(path: Path):
    """The scenario of a record's own mission (its law, no governor or safety filter: it had neither)."""
    from swarm_mav.mission import parse_mission
    from swarm_mav.record.reader import open_record
    from swarm_mav.scenario import build_scenario

    with open_record(path) as r:
        doc = yaml.safe_load(r.mission_text)
    doc.setdefault("setpoint", {})["anti_windup"] = "none"
    doc.setdefault("safety", {}).setdefault("filter", "off")
    doc["vehicles"].pop("connections", None)
    return build_scenario(parse_mission(doc), check=False)


def px4_accel_bias_closed_loop(data: Path, model: VehicleModel, seeds: tuple[int, ...] = (0, 1, 2)
                               ) -> tuple[VehicleModel, dict]:
    """The constant acceleration bias per vehicle (accel_bias_std_mps2), closed loop: in acceleration
    mode nothing in PX4 or the law integrates it away, so the record's steady formation error (RMS
    after 15 s, smooth: a bias, not noise) measures it. The std on a grid, flown on the model with
    the record's mission (`swarm_mav.identify.closed_loop`, mean of three seeds), interpolated to
    the record's RMS; the fit error is the relative RMS error at the chosen value."""
    from swarm_mav.identify.closed_loop import fly
    from swarm_mav.identify.fidelity import record_behaviour

    path = data / "px4_triangle_acceleration.mcap"
    target = record_behaviour(path).rms_after(15.0)
    sc = _record_mission(path)

    def rms(std: float) -> float:
        out = []
        for seed in seeds:
            f = fly(sc, replace(model, accel_bias_std_mps2=std), seed=seed)
            out.append(float(np.sqrt(np.mean(f.formation_error[f.t >= 15.0] ** 2))))
        return float(np.mean(out))

    grid = np.array([0.0, 0.1, 0.2])
    sims = np.array([rms(float(x)) for x in grid])
    best = float(np.interp(target, sims, grid))  # the RMS grows monotonically with the bias
    got = rms(best)
    print(f"px4 acceleration bias (closed loop): grid {dict(zip(grid.tolist(), np.round(sims, 3).tolist()))}, "
          f"record RMS {target:.3f} m -> std {best:.3f} m/s², model RMS {got:.3f} m ({100 * (got / target - 1):+.0f}%)")
    return replace(model, accel_bias_std_mps2=best), {"accel_bias_record_rms_m": target, "accel_bias_model_rms_m": got,
                                                      "accel_bias_rms_rel_error": got / target - 1.0}


def arducopter(data: Path) -> tuple[VehicleModel, dict]:
    tv, _ = tracks_from_record(data / "arducopter_triangle_velocity.mcap")
    delays = tuple(np.arange(0.0, 0.25, 0.04))
    fv = fit_response(list(tv.values()), AC_BASE, "velocity", window_s=3.0, stride_s=1.5, delays_s=delays)
    ta, _ = tracks_from_record(data / "arducopter_triangle_acceleration.mcap")
    fa = fit_response(list(ta.values()), fv.model, "direct", window_s=2.0, stride_s=0.25, delays_s=delays)
    # one attitude path: keep the velocity fit's lag and delay; the acceleration path adds its gain.
    # A parameter whose 95 % interval includes zero is not identified: it is set to zero.
    ident = {n: (v if ci < v else 0.0) for n, v, ci in zip(fv.names, fv.values, fv.ci95)}
    # the window residual is mostly model mismatch (the record's steady formation error is 5 mm, no
    # visible wander): keep a small bounded wander of that size rather than the residual's drift
    model = replace(fv.model, **ident, accel_mode="direct", accel_gain=fa.model.accel_gain,
                    vel_error_std_mps=0.002, wander_std_m=0.0025, pos_error_std_m=fv.position_noise_m,
                    telemetry_latency_ms=0.0, telemetry_jitter_ms=0.0)
    model, closed = arducopter_closed_loop(data, model)
    info = {**closed, "velocity_position_rms_m": fv.rms_m, "accel_position_rms_m": fa.rms_m,
            **{f"{n}_ci95": c for n, c in zip(fv.names, fv.ci95)},
            **{f"accel_{n}": v for n, v in zip(fa.names, fa.values)},
            **{f"accel_{n}_ci95": c for n, c in zip(fa.names, fa.ci95)}}
    print("\n".join(fv.lines() + fa.lines()))
    return model, info


def arducopter_closed_loop(data: Path, model: VehicleModel) -> tuple[VehicleModel, dict]:
    """The velocity path's loop gains from the whole flight. ArduCopter GUIDED integrates velocity
    setpoints into a position target that its position controller holds (gain vel_pos_p, the target
    kept within vel_pos_leash_m of the vehicle), and limits the loop's acceleration (WPNAV_ACCEL =
    2.5 m/s²): the 3 s windows see that only in part, and the record shows it plainly after the
    transient, where the vehicles ignore 2 cm/s setpoints for 2-3 s (they are ahead of their own
    position targets) before they follow. vel_p, vel_pos_p and the leash are chosen on a grid so that
    the mission, flown by the controller on the model (`swarm_mav.identify.closed_loop`), matches the
    record's formation error from 1 s to 12 s (log scale); the fit error is that log RMS."""
    import itertools

    from swarm_mav.identify.closed_loop import fly
    from swarm_mav.identify.fidelity import record_behaviour

    path = data / "arducopter_triangle_velocity.mcap"
    rec = record_behaviour(path)
    sc = _record_mission(path)
    ts = np.arange(1.0, 12.01, 0.25)
    target = np.log(np.array([rec.error_at(x) for x in ts]))
    base = replace(model, vel_accel_limit_mps2=2.5)
    costs = {}
    for vp, kv, leash in itertools.product((1.4, 1.6, 1.8, 2.0), (0.0, 0.3, 0.4, 0.5), (0.1, 0.15, 0.2)):
        if kv == 0.0 and leash != 0.1:
            continue  # without the position loop the leash does nothing
        f = fly(sc, replace(base, vel_p=vp, vel_pos_p=kv, vel_pos_leash_m=leash if kv else 0.0), duration_s=12.5)
        sim = np.log(np.maximum(np.interp(ts, f.t, f.formation_error), 1e-4))
        costs[(vp, kv, leash if kv else 0.0)] = float(np.sqrt(np.mean((sim - target) ** 2)))
    best = min(costs, key=costs.get)  # type: ignore[arg-type]
    print("arducopter closed-loop (vel_p, vel_pos_p, leash) grid, log RMS of the formation error 1-12 s:")
    for key in sorted(costs, key=costs.get)[:5]:  # type: ignore[arg-type]
        print(f"  {key}: {costs[key]:.3f}")
    vp, kv, leash = best
    return replace(base, vel_p=vp, vel_pos_p=kv, vel_pos_leash_m=leash), {
        "closed_loop_vel_p": vp, "closed_loop_vel_pos_p": kv, "closed_loop_leash_m": leash,
        "closed_loop_log_rms": costs[best], "closed_loop_log_rms_without_position_loop":
        min(v for k, v in costs.items() if k[1] == 0.0)}


def _write(model: VehicleModel, info: dict, path: Path) -> None:
    def clean(x):
        if isinstance(x, float):
            return float(f"{x:.4g}")
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    doc = {k: clean(v) for k, v in model.to_dict().items()}
    doc["fit"] = {k: clean(v) for k, v in info.items()}
    path.write_text("# fitted by benchmarks/calibrate_vehicle_models.py; see docs/theory.md\n"
                    + yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="?", default=str(Path(__file__).resolve().parents[1].parent / "shared/data/sitl"))
    ap.add_argument("--write", action="store_true", help="rewrite sitl_mock/models/*.yaml")
    ap.add_argument("--only", choices=("px4", "arducopter"), default=None)
    args = ap.parse_args(argv)
    data = Path(args.data)
    if not data.is_dir():
        print(f"no data directory {data}", file=sys.stderr)
        return 2
    if args.only in (None, "px4"):
        m, info = px4_velocity(data)
        m, info_a = px4_accel(data, m)
        m, info_e = px4_errors(data, m)
        m, info_b = px4_accel_bias_closed_loop(data, m)
        info.update(info_a, **info_e, **info_b)
        print("px4:", {k: v for k, v in m.to_dict().items() if k != "description"})
        print("px4 fit:", info)
        if args.write:
            _write(m, info, MODELS_DIR / "px4.yaml")
    if args.only in (None, "arducopter"):
        m, info = arducopter(data)
        print("arducopter:", {k: v for k, v in m.to_dict().items() if k != "description"})
        print("arducopter fit:", info)
        if args.write:
            _write(m, info, MODELS_DIR / "arducopter.yaml")
    return 0


if __name__ == "__main__":
    sys.exit(main())
