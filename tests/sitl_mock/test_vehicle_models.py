"""Vehicle models of the mock: loading, the PX4 / ArduCopter behaviours they must reproduce, and
the ideal model staying the exact double integrator."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from sitl_mock.config import MockConfig
from sitl_mock.fleet import Behaviour, FleetCore
from sitl_mock.px4 import PX4
from sitl_mock.vehicle_model import MODELS_DIR, VehicleModel, load_model, model_names

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "sitl"
IDENT = DATA / "px4_sih_identification"


def _tracking_core(model: VehicleModel, n: int, seed: int = 0) -> FleetCore:
    core = FleetCore(MockConfig(vehicles=n, vehicle_model=model, lockstep=True, seed=seed), PX4(prearm_s=0))
    for i in range(n):
        core.armed[i] = True
        core.set_behaviour(i, Behaviour.TRACK)
    core.plant.p[:, 2] = -10.0
    return core


def test_packaged_models_load_and_ideal_is_the_default():
    assert {"ideal", "px4", "arducopter"} <= set(model_names())
    assert MockConfig().vehicle_model.ideal
    for name in ("px4", "arducopter"):
        m = load_model(name)
        assert m.name == name and not m.ideal
        assert m.delay_s > 0 and m.vel_p > 0
    assert (MODELS_DIR / "px4.yaml").is_file()


@pytest.mark.parametrize("text, words", [
    ("vel_p: -1\n", "vel_p must be a finite number >= 0"),
    ("vel_pp: 1\n", "unknown vehicle model key(s) vel_pp"),
    ("accel_mode: sideways\n", "accel_mode must be direct or integrate"),
    ("- 1\n- 2\n", "must be a mapping"),
    ("lag_s: fast\n", "lag_s must be a number"),
])
def test_bad_model_files_name_the_problem(tmp_path, text, words):
    f = tmp_path / "mine.yaml"
    f.write_text(text)
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        load_model(str(f))


def test_unknown_model_name_is_a_clear_cli_error():
    proc = subprocess.run([sys.executable, "-m", "sitl_mock", "--vehicle-model", "hovercraft"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert "vehicle model 'hovercraft'" in proc.stderr and "px4" in proc.stderr


def test_a_user_model_file_round_trips(tmp_path):
    m = load_model("px4")
    f = tmp_path / "myquad.yaml"
    f.write_text(yaml.safe_dump({**m.to_dict(), "name": "myquad", "vel_p": 2.0}))
    mine = load_model(str(f))
    assert mine.name == "myquad" and mine.vel_p == 2.0 and mine.delay_s == m.delay_s


def test_px4_hover_wanders_like_the_identification_flights_while_the_estimate_holds():
    """PX4 holds its *estimated* velocity at zero; the truth wanders 0.5-0.7 m std over 60 s in the
    real flights (we accept 0.35-1.0 m over six vehicles), with a peak-to-peak of 2-2.6 m."""
    core = _tracking_core(load_model("px4"), 6)
    core.setpoint[:, 3:6] = 0.0
    truth, v_est, reported = [], [], []
    for _ in range(50 * 60):
        core.advance()
        truth.append(core.plant.p.copy())
        v_est.append(core.plant.v + core.model_state.e_v)
        reported.append(core.plant.p + core.noise)
    truth_a, v_est_a, rep = np.array(truth), np.array(v_est), np.array(reported)
    std = truth_a[:, :, :2].std(axis=0).mean()
    assert 0.35 < std < 1.0
    assert np.abs(v_est_a[-500:, :, :2]).mean() < 0.1  # the autopilot believes it holds
    err = (rep - truth_a)[:, :, :2]
    assert 0.07 < err.std() < 0.25  # the reported position's own error, 0.1-0.18 m in the flights
    c = np.corrcoef(err[:, :, 0].T)
    pairs = c[np.triu_indices(6, 1)]
    assert abs(pairs.mean()) < 0.2  # independent per vehicle (a common error would give ~1)


def test_ideal_model_file_with_parameters_is_not_the_exact_path(tmp_path):
    f = tmp_path / "ideal.yaml"
    f.write_text("name: ideal\nvel_p: 3\n")
    assert not load_model(str(f)).ideal


@pytest.mark.skipif(not IDENT.is_dir(), reason="../shared/data/sitl/px4_sih_identification is not here")
def test_px4_velocity_step_matches_the_identification_flights_within_the_reported_fit_error():
    fit = yaml.safe_load((MODELS_DIR / "px4.yaml").read_text())["fit"]
    m = load_model("px4")
    meas = []
    for f in sorted(IDENT.glob("flight*_vstep.csv")):
        d = np.genfromtxt(f, delimiter=",", names=True)
        t = d["t_boot"] - d["t_boot"][0]
        t_step = t[np.argmax(d["sent_vx"] > 0.5)]
        meas.append([np.interp(t_step + h, t, d["vx"]) for h in (0.3, 0.64, 1.0, 2.0, 6.0)])
    measured = np.mean(meas, axis=0)
    core = _tracking_core(m, 1)
    core.plant.v[:] = 0.0
    core.setpoint[:, 3:6] = (1.0, 0.0, 0.0)
    v_est = []
    for _ in range(int(6.02 / 0.02)):
        core.advance()
        v_est.append(core.plant.v[0, 0] + core.model_state.e_v[0, 0])
    # the steps start from the sent ramp's midpoint; the model from its first step
    model = np.array([np.interp(h, np.arange(1, len(v_est) + 1) * 0.02, v_est) for h in (0.3, 0.64, 1.0, 2.0, 6.0)])
    # e_v is part of the autopilot's estimate the model simulates; the reported fit error bounds both
    assert np.max(np.abs(model - measured)) < fit["velocity_rms_mps"] + 2 * m.vel_error_std_mps
    # and the deterministic response alone (no estimate error) is within the fit error
    det = load_model("px4").__class__(**{**m.to_dict(), "vel_error_std_mps": 0.0, "pos_error_std_m": 0.0,
                                         "wander_std_m": 0.0, "accel_bias_std_mps2": 0.0})
    core = _tracking_core(det, 1)
    core.setpoint[:, 3:6] = (1.0, 0.0, 0.0)
    v = []
    for _ in range(int(6.02 / 0.02)):
        core.advance()
        v.append(core.plant.v[0, 0])
    model = np.array([np.interp(h, np.arange(1, len(v) + 1) * 0.02, v) for h in (0.3, 0.64, 1.0, 2.0, 6.0)])
    assert np.max(np.abs(model - measured)) < fit["velocity_rms_mps"]


def test_arducopter_acceleration_path_is_jerk_limited_and_lags():
    """ArduCopter follows an acceleration step at its jerk limit (PSC_JERK_XY 5 m/s³): 3 m/s² takes
    0.6 s, as the recorded triangle shows; the ideal model applies it at once."""
    for name, t_reach in (("arducopter", 0.6), ("ideal", 0.02)):
        core = _tracking_core(load_model(name), 1)
        core.setpoint[:, 6:9] = (0.0, 3.0, 0.0)
        a = []
        for _ in range(60):
            v0 = core.plant.v[0, 1]
            core.advance()
            a.append((core.plant.v[0, 1] - v0) / 0.02)
        k = int(np.argmax(np.array(a) > 2.9))
        assert abs((k + 1) * 0.02 - t_reach) <= 0.12, (name, k)


def _semivariogram(series: list[np.ndarray], lags: tuple[int, ...]) -> np.ndarray:
    return np.array([0.5 * np.mean(np.concatenate([(x[j:] - x[:-j]) ** 2 for x in series])) for j in lags])


@pytest.mark.skipif(not IDENT.is_dir(), reason="../shared/data/sitl/px4_sih_identification is not here")
def test_px4_reported_position_error_is_smooth_like_the_hover_flights():
    """The EKF's reported-position error (reported minus truth) grows as h² at short lags in the hover
    flights: a smooth process. The model's (second order) matches its semivariogram within a factor
    of 2 from 0.24 s to 6 s (1.5 at most today); an Ornstein-Uhlenbeck error of the same std and correlation time has
    10-40 times too much short-lag motion, which a loop cannot follow."""
    from sitl_mock.vehicle_model import ModelState, advance_errors, init_errors

    dt = 0.024  # LOCAL_POSITION_NED's mean interval in those flights
    lags = (10, 25, 50, 100, 250)
    data = []
    for f in sorted(IDENT.glob("flight*_hover.csv")):
        d = np.genfromtxt(f, delimiter=",", names=True)
        data += [d[a] - d[f"truth_{a}"] for a in ("x", "y")]
    measured = _semivariogram(data, lags)
    m = load_model("px4")
    assert m.pos_error_order == 2.0
    ms = ModelState.zeros(200, m, dt)
    rng = np.random.default_rng(5)
    init_errors(ms, m, rng)
    trace = []
    for _ in range(int(60.0 / dt)):
        advance_errors(ms, m, dt, rng)
        trace.append(ms.e_p[:, :2].copy())
    ep = np.array(trace)  # (T, 200, 2)
    model = _semivariogram([ep[:, i, a] for i in range(200) for a in range(2)], lags)
    ratio = model / measured
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    ou = replace(m, pos_error_order=1.0, pos_error_tau_s=3.87)
    ms = ModelState.zeros(200, ou, dt)
    init_errors(ms, ou, rng)
    trace = []
    for _ in range(int(60.0 / dt)):
        advance_errors(ms, ou, dt, rng)
        trace.append(ms.e_p[:, :2].copy())
    ep = np.array(trace)
    assert _semivariogram([ep[:, i, a] for i in range(200) for a in range(2)], lags)[0] > 8 * measured[0]
