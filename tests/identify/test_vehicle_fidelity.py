"""Fidelity of the vehicle models against the real SITL records, and the anti-windup targets.

The records' missions are flown by the coordinator's own FlightCore on the fitted models
(`swarm_mav.identify.closed_loop`, in process) and, for the ArduCopter acceleration triangle, by
`swarm-mav run --lockstep` against the mock over MAVLink; each is measured exactly as the record
(`swarm_mav.identify.fidelity`). Tests that need ../shared/data/sitl skip with a reason without it.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from sitl_mock.vehicle_model import load_model
from swarm_mav.identify.closed_loop import fly
from swarm_mav.identify.fidelity import record_behaviour
from swarm_mav.mission import load_mission, parse_mission
from swarm_mav.scenario import build_scenario

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "sitl"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data/sitl (real SITL records) is not here")


def _record_scenario(name: str, anti_windup: str = "none"):
    """The record's own mission, flown with the record's law (no governor, no safety filter: it had
    neither)."""
    from swarm_mav.record.reader import open_record

    with open_record(DATA / f"{name}.mcap") as rec:
        doc = yaml.safe_load(rec.mission_text)
    doc.setdefault("setpoint", {})["anti_windup"] = anti_windup
    doc.setdefault("safety", {}).setdefault("filter", "off")
    doc["vehicles"].pop("connections", None)
    return build_scenario(parse_mission(doc), check=False)


def _within(sim: float, real: float, tol: float = 0.3) -> bool:
    return abs(sim - real) <= tol * abs(real)


@needs_data
def test_arducopter_velocity_triangle_error_at_5_and_10_s_within_30_percent():
    """At 10 s the record keeps a slow residual (0.017 m): after the transient the vehicles are ahead of
    their own position targets and ignore 2 cm/s setpoints for 2-3 s; the model has that position
    loop (vel_pos_p, its leash), fitted closed loop. Without it the model is at 0.002 m there."""
    rec = record_behaviour(DATA / "arducopter_triangle_velocity.mcap")
    sc = _record_scenario("arducopter_triangle_velocity")
    model = load_model("arducopter")
    assert model.vel_pos_p > 0 and model.vel_pos_leash_m > 0
    f = fly(sc, model, duration_s=12.0)
    for t in (5.0, 10.0):
        sim = float(np.interp(t, f.t, f.formation_error))
        assert _within(sim, rec.error_at(t)), (t, sim, rec.error_at(t))
    without = fly(sc, replace(model, vel_pos_p=0.0), duration_s=12.0)
    assert float(np.interp(10.0, without.t, without.formation_error)) < 0.5 * rec.error_at(10.0)


@needs_data
def test_arducopter_acceleration_triangle_overshoots_into_the_separation_hold_in_time():
    rec = record_behaviour(DATA / "arducopter_triangle_acceleration.mcap")
    assert rec.breach_s is not None
    sc = _record_scenario("arducopter_triangle_acceleration")
    f = fly(sc, load_model("arducopter"), duration_s=8.0)
    breach = f.breach_s(sc.mission.safety.min_separation_m)
    assert breach is not None and _within(breach, rec.breach_s), (breach, rec.breach_s)
    # the ideal mock, with the same law, never comes close (why the issue exists)
    ideal = fly(sc, load_model("ideal"), duration_s=8.0)
    assert ideal.breach_s(sc.mission.safety.min_separation_m) is None


@needs_data
@pytest.mark.parametrize("name", ["px4_triangle_velocity", "px4_triangle_acceleration",
                                  "px4_triangle_velocity_slow_gains"])
def test_px4_formation_error_rms_after_15_s_within_30_percent(name):
    """The wander is random: the model's expected RMS (three seeds) against the record's."""
    rec = record_behaviour(DATA / f"{name}.mcap")
    sc = _record_scenario(name)
    rms = []
    for seed in range(3):
        f = fly(sc, load_model("px4"), seed=seed)
        rms.append(float(np.sqrt(np.mean(f.formation_error[f.t >= 15.0] ** 2))))
    assert _within(float(np.mean(rms)), rec.rms_after(15.0)), (rms, rec.rms_after(15.0))


@needs_data
@pytest.mark.slow
def test_lockstep_run_on_the_mock_overshoots_like_the_record(tmp_path):
    """The same over MAVLink: swarm-mav run --lockstep against sitl-mock --vehicle-model arducopter."""
    from swarm_mav.record.reader import open_record

    with open_record(DATA / "arducopter_triangle_acceleration.mcap") as r:
        doc = yaml.safe_load(r.mission_text)
    doc["vehicles"].pop("connections", None)
    doc["vehicles"]["model"] = "arducopter"
    doc["setpoint"]["anti_windup"] = "none"
    mission = tmp_path / "triangle.yaml"
    mission.write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    subprocess.run([sys.executable, "-m", "swarm_mav.cli", "run", str(mission), "--lockstep", "--out", str(out),
                    "--no-figures"], capture_output=True, text=True, timeout=600, check=False)
    rec = record_behaviour(DATA / "arducopter_triangle_acceleration.mcap")
    run = record_behaviour(out / "run.mcap")
    assert run.breach_s is not None and _within(run.breach_s, rec.breach_s), (run.breach_s, rec.breach_s)


def test_governor_settles_the_arducopter_acceleration_triangle_within_8_s():
    sc = build_scenario(load_mission(ROOT / "missions" / "arducopter_triangle_acceleration.yaml"), check=False)
    assert sc.mission.setpoint.anti_windup == "governor" and sc.autopilot_jerk_mps3 == 5.0
    f = fly(sc, load_model("arducopter"), duration_s=12.0)
    settle = f.settling_time(0.1)
    assert settle is not None and settle <= 8.0, settle
    assert f.breach_s(sc.mission.safety.min_separation_m) is None
    without = fly(replace(sc, mission=replace(sc.mission, setpoint=replace(sc.mission.setpoint, anti_windup="none"))),
                  load_model("arducopter"), duration_s=12.0)
    assert without.breach_s(sc.mission.safety.min_separation_m) is not None


def test_governor_settles_a_28_m_shape_change_within_8_s():
    sc = build_scenario(load_mission(ROOT / "missions" / "arducopter_shape28_acceleration.yaml"), check=False)
    delta = sc.law.formation
    change = delta.delta(7.0) - delta.delta(0.0)
    jump = float(np.max(np.linalg.norm(change[:, None] - change[None], axis=2)))
    assert jump > 27.0  # the shape change is 28 m of formation error
    f = fly(sc, load_model("arducopter"), duration_s=20.0)
    settle = f.settling_time(0.1, after_s=5.0)
    assert settle is not None and settle - 5.0 <= 8.0, settle
    assert f.breach_s(sc.mission.safety.min_separation_m) is None
