"""A run in which every vehicle leaves the formation still writes metrics over the time flown.

Before (issue 9, item 7): `ValueError: zero-size array to reduction operation maximum` in the
metrics, and no metrics.json at all.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from swarm_mav.coordinator.loop import LoopResult
from swarm_mav.coordinator.run import RunOptions, RunSummary, _outputs
from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_every_vehicle_lost_still_gives_metrics(tmp_path: Path) -> None:
    mission = load_mission(ROOT / "missions" / "paper_formation.yaml")
    scenario = build_scenario(mission)
    n = mission.n_vehicles
    t = [0.1 * k for k in range(18)]  # 1.7 s flown, then every vehicle failed safe
    p0 = np.zeros((n, 3))
    p0[:, :2] = mission.vehicles.initial_positions
    result = LoopResult("fault", fault="fewer than two vehicles left in the formation", ticks=85,
                        lost=list(mission.vehicles.sysids), t=t, p=[p0 + 0.01 * k for k in range(18)],
                        v_hat=[np.zeros((n, 3)) for _ in t], vd_hat=[np.zeros((n, 2)) for _ in t])
    summary = RunSummary(mission.name, "fault")
    summary.result = result
    _outputs(summary, scenario, RunOptions(out_dir=tmp_path, connect=True, figures=False))
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["t"][-1] == 1.7 and len(metrics["formation_error"]) == 18
    assert metrics["vehicles"] == list(mission.vehicles.sysids)
    assert metrics["lost_vehicles"] == list(mission.vehicles.sysids)
    assert metrics["formation_error"][0] > 1.0  # the paper's start is several metres off the shape
