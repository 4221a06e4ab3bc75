"""`swarm-mav check MISSION --vehicle-model px4 --settle-s S` tunes for the model's wander: it suggests
gains and the Kalman bank's disturbance state, with the steady error it predicts (swarm_mav.identify.tuning)."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

from swarm_mav.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_check_suggests_the_disturbance_state_for_the_px4_wander():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["check", str(ROOT / "missions" / "arducopter_triangle_velocity.yaml"), "--vehicle-model", "px4",
                     "--settle-s", "30"]) == 0
    text = out.getvalue()
    line = next(x for x in text.splitlines() if x.startswith("suggested for the px4 autopilot"))
    assert "observer: {disturbance: true, disturbance_walk_std:" in line
    predicted = float(re.search(r"reported positions\): ([0-9.]+) m", text).group(1))
    assert 0.05 < predicted < 0.12


def test_check_without_a_named_model_prints_no_autopilot_tuning():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["check", str(ROOT / "missions" / "paper_formation.yaml"), "--settle-s", "30"]) == 0
    assert "suggested for the" not in out.getvalue()
