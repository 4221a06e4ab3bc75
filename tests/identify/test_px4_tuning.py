"""Issue 11's PX4 goal: a mission tuned by the suggestion (`identify --settle-s` / `check --settle-s`
with the px4 model: gains and the Kalman bank's disturbance state) keeps the steady formation error
below 0.15 m on the px4 model, where the shared PX4 records' gains give 0.3-0.4 m on the same model.

Flown in process (`swarm_mav.identify.closed_loop.fly`) with the record's own mission; the error is
the records' measure: RMS after 15 s of the largest pairwise formation error of the reported positions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from sitl_mock.vehicle_model import load_model
from swarm_mav.identify.closed_loop import fly
from swarm_mav.identify.tuning import suggest_for_model
from swarm_mav.mission import parse_mission
from swarm_mav.scenario import build_scenario

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "sitl"
RECORD = DATA / "px4_triangle_velocity.mcap"
pytestmark = pytest.mark.skipif(not RECORD.is_file(), reason="../shared/data/sitl (real SITL records) is not here")


def _record_doc() -> dict:
    from swarm_mav.record.reader import open_record

    with open_record(RECORD) as rec:
        doc = yaml.safe_load(rec.mission_text)
    doc["vehicles"].pop("connections", None)
    doc.setdefault("setpoint", {})["anti_windup"] = "none"  # the record had neither
    doc.setdefault("safety", {}).setdefault("filter", "off")
    return doc


@pytest.fixture(scope="module")
def tuned():
    doc = _record_doc()
    sc = build_scenario(parse_mission(doc), check=False)
    s, _ = suggest_for_model(sc, load_model("px4"), settle_s=30.0)
    assert s is not None
    doc["controller"].update(k=s.k, gamma=s.gamma, c=s.c)
    if s.walk_std is not None:
        doc["observer"].update(disturbance=True, disturbance_walk_std=s.walk_std)
    return s, doc


def _rms(doc: dict, seeds) -> list[float]:
    sc = build_scenario(parse_mission(doc), check=False)
    out = []
    for seed in seeds:
        f = fly(sc, load_model("px4"), seed=seed)
        out.append(float(np.sqrt(np.mean(f.formation_error[f.t >= 15.0] ** 2))))
    return out


def test_the_suggestion_uses_the_disturbance_state_and_predicts_the_gain(tuned):
    s, doc = tuned
    assert s.walk_std is not None  # the wander is a disturbance to reject, not noise to average
    assert not s.certificate.warnings and s.certificate.stable
    assert s.wander_rms_m is not None and s.wander_rms_m < 0.12
    # the same prediction for the records' own gains (no disturbance state) is about three times larger
    from swarm_mav.control.autopilot_certificate import LoopModel, Wander, wander_rms
    from swarm_mav.control.observers import equivalent_xi, kalman_steady_state

    rec = build_scenario(parse_mission(_record_doc()), check=False)
    px4 = load_model("px4")
    x1, x2 = equivalent_xi(kalman_steady_state(rec.dt_s, 1.0, 0.05)[0], rec.dt_s)
    before = wander_rms(rec.graph, 2.0, 3.0, 1.0, x1, x2, LoopModel.from_vehicle_model(px4), "velocity",
                        px4.delay_s + 0.5 * rec.dt_s, Wander.from_vehicle_model(px4))
    assert before is not None and before > 2.5 * s.wander_rms_m


def test_tuned_mission_keeps_the_px4_formation_error_below_15_cm(tuned):
    _, doc = tuned
    tuned_rms = _rms(doc, seeds=(0,))
    record_rms = _rms(_record_doc(), seeds=(0,))
    assert tuned_rms[0] < 0.15, tuned_rms
    assert 0.3 <= record_rms[0] <= 0.45, record_rms  # the records' gains on the same model


@pytest.mark.slow
def test_tuned_mission_below_15_cm_over_seeds(tuned):
    _, doc = tuned
    tuned_rms = _rms(doc, seeds=(0, 1, 2))
    record_rms = _rms(_record_doc(), seeds=(0, 1, 2))
    assert max(tuned_rms) < 0.15, tuned_rms
    assert 0.3 <= float(np.mean(record_rms)) <= 0.45, record_rms


def test_the_disturbance_state_is_what_does_it(tuned):
    """The suggested gains without the disturbance state stay well above the goal."""
    _, doc = tuned
    doc = {**doc, "observer": {**doc["observer"], "disturbance": False}}
    assert _rms(doc, seeds=(0,))[0] > 0.2
