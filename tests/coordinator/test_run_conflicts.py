"""The conflict corpus (missions/conflicts/) flown by `run --lockstep` on the built-in mock over real
UDP: separation from the mock's true positions (--truth-out) on every step, setpoints within the
limits (decoded from run.mcap), and convergence to the formation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import MISSIONS

from swarm_mav.mission import load_mission
from swarm_mav.record.reader import open_record
from swarm_mav.safety import min_separation

CONFLICTS = MISSIONS / "conflicts"


def _closest_true(truth: Path) -> float:
    with np.load(truth) as z:
        p = z["position_mission"]
    return min(min_separation(pk) for pk in p)


def _max_setpoints(record: Path) -> tuple[float, float]:
    acc, vel = 0.0, 0.0
    with open_record(record) as rec:
        for row in rec.rows("setpoint"):
            a, v = row.get("acceleration"), row.get("velocity")
            if a is not None:
                acc = max(acc, float(np.linalg.norm(np.asarray(a, dtype=float))))
            if v is not None:
                vel = max(vel, float(np.linalg.norm(np.asarray(v, dtype=float))))
    return acc, vel


@pytest.mark.parametrize("name, mode", [("headon2", "acceleration"), ("headon2", "velocity"),
                                        ("v_to_line5", "acceleration"), ("line_triangle3", "acceleration"),
                                        ("fence_flock6", "acceleration")])
def test_conflict_mission_lockstep_is_safe(fly, mission_file, tmp_path, name, mode) -> None:
    path = mission_file(f"conflicts/{name}", {"setpoint.mode": mode})
    m = load_mission(path)
    truth = tmp_path / f"truth-{name}-{mode}.npz"
    summary, _, out = fly(path, lockstep=True, mock_args=("--truth-out", str(truth)))
    assert summary.reason == "completed", summary.text()
    sep = m.safety.min_separation_m
    assert _closest_true(truth) >= sep  # every step of the mock, not only telemetry
    assert summary.metrics["min_separation_m"] >= sep
    assert summary.metrics["safety_filter_active_fraction"] > 0  # it was a conflict
    acc, vel = _max_setpoints(out / "run.mcap")
    assert acc <= m.setpoint.max_accel_mps2 * (1 + 1e-6) and vel <= m.setpoint.max_speed_mps * (1 + 1e-6)
    assert summary.metrics["formation_error"][-1] < 1e-2
    with np.load(truth) as z:
        r = np.hypot(z["position_mission"][..., 0], z["position_mission"][..., 1]).max()
    assert r <= m.safety.geofence_radius_m
