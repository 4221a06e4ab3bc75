"""The conflict corpus (missions/conflicts/) flown by `run --lockstep` on the built-in mock over real
UDP: separation from the mock's true positions (--truth-out) on every step, setpoints within the
limits (decoded from run.mcap), and convergence to the formation."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import MISSIONS

from swarm_mav.mission import load_mission
from swarm_mav.record.reader import open_record
from swarm_mav.safety import min_separation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "live"))  # the Foxglove schema helpers
from fox_schemas import decode_protobuf, to_dict  # noqa: E402

from swarm_mav.record import schema as S  # noqa: E402

CONFLICTS = MISSIONS / "conflicts"


def _drawn_pairs(record: Path) -> list[float]:
    """The live view's safety/active lines in run.mcap: the length of every segment drawn."""
    lengths = []
    with open_record(record) as rec:
        for msg in rec.messages([S.SCENE_TOPIC]):
            scene = to_dict(decode_protobuf("foxglove.SceneUpdate", msg.data))
            for e in scene["entities"]:
                for line in e.get("lines", []) if e["id"] == "safety/active" else []:
                    pts = np.array([[q.get("x", 0.0), q.get("y", 0.0), q.get("z", 0.0)] for q in line["points"]])
                    lengths += list(np.linalg.norm(pts[0::2] - pts[1::2], axis=1))
    return lengths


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


# The runs end a few seconds after the formation error settles under 1e-2 in `simulate` (the
# conflicts are all over by then; measured 17 December), not at the missions' 40 s: CI's time.
# The grid swap in velocity mode needs longer than the mission's 80 s (simulate: 0.038 m at 80 s,
# 1.3e-4 m at 100 s).
DURATION = {(name, mode): {"duration_s": s} for name, mode, s in [
    ("headon2", "acceleration", 28.0), ("headon2", "velocity", 30.0), ("v_to_line5", "acceleration", 28.0),
    ("v_to_line5", "velocity", 36.0), ("line_triangle3", "acceleration", 18.0), ("line_triangle3", "velocity", 18.0),
    ("fence_flock6", "acceleration", 22.0), ("fence_flock6", "velocity", 26.0),
    ("grid_swap100", "velocity", 100.0)]}  # the single-integrator barrier passes the grids slowly: 0.04 m at 80 s


@pytest.mark.parametrize("name, mode", [("headon2", "acceleration"), ("headon2", "velocity"),
                                        ("v_to_line5", "acceleration"), ("v_to_line5", "velocity"),
                                        ("line_triangle3", "acceleration"), ("line_triangle3", "velocity"),
                                        ("fence_flock6", "acceleration"), ("fence_flock6", "velocity"),
                                        ("antipodal24", "acceleration"), ("antipodal24", "velocity"),
                                        pytest.param("grid_swap100", "acceleration", marks=pytest.mark.slow),
                                        pytest.param("grid_swap100", "velocity",  # 100 s of flight: minutes under load
                                                     marks=[pytest.mark.slow, pytest.mark.timeout(900)])])
def test_conflict_mission_lockstep_is_safe(fly, mission_file, tmp_path, name, mode) -> None:
    path = mission_file(f"conflicts/{name}", {"setpoint.mode": mode, **DURATION.get((name, mode), {})})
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
    if name != "fence_flock6":  # the live view (recorded) drew the pairs the filter held apart
        drawn = _drawn_pairs(out / "run.mcap")  # two distinct vehicles each, and a close encounter among them
        assert drawn and min(drawn) > 0.5 * sep and min(drawn) < 3.0 * sep
    with np.load(truth) as z:
        r = np.hypot(z["position_mission"][..., 0], z["position_mission"][..., 1]).max()
    assert r <= m.safety.geofence_radius_m
