"""`simulate` honours the mission's vehicles.model: its sampled loop flies the model through the same
plant as `swarm_mav.identify.closed_loop.fly` (no copy), so the two agree bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from sitl_mock.vehicle_model import load_model
from swarm_mav.errors import MissionError
from swarm_mav.identify.closed_loop import fly
from swarm_mav.mission import parse_mission
from swarm_mav.scenario import build_scenario
from swarm_mav.simulate import simulate, simulate_sampled

ROOT = Path(__file__).resolve().parents[2]


def _scenario(model: str | None, duration_s: float = 8.0):
    doc = yaml.safe_load((ROOT / "missions" / "arducopter_triangle_acceleration.yaml").read_text())
    doc["vehicles"].pop("connections", None)
    doc["duration_s"] = duration_s
    if model is None:
        doc["vehicles"].pop("model", None)
    else:
        doc["vehicles"]["model"] = model
    return build_scenario(parse_mission(doc), check=False)


@pytest.mark.parametrize("model", ["arducopter", "px4"])
def test_simulate_flies_the_missions_vehicle_model_like_closed_loop_fly(model):
    sc = _scenario(model)
    res = simulate_sampled(sc, sample_dt=1.0 / sc.mission.control_rate_hz)
    f = fly(sc, load_model(model), seed=0)
    np.testing.assert_array_equal(res.p, f.p[:, :, :2])
    assert res.info["plant"].startswith(f"the {model} vehicle model")


def test_the_model_changes_the_flight_and_ideal_keeps_the_exact_plant():
    modelled = simulate_sampled(_scenario("arducopter"), sample_dt=0.04)
    ideal = simulate_sampled(_scenario(None), sample_dt=0.04)
    explicit_ideal = simulate_sampled(_scenario("ideal"), sample_dt=0.04)
    np.testing.assert_array_equal(ideal.p, explicit_ideal.p)  # the exact ZOH double integrator, bit for bit
    assert "double integrator" in ideal.info["plant"]
    assert np.max(np.abs(modelled.p - ideal.p)) > 0.5  # jerk limit and lag: a different flight


def test_continuous_loop_refuses_a_vehicle_model():
    with pytest.raises(MissionError, match="vehicles.model"):
        simulate(_scenario("arducopter"), loop="continuous")
