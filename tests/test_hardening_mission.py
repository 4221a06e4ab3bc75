"""Mission schema hardening (issue 9): practical limits, finite values, safe names, strict YAML.

Each case was accepted before (or crashed later in check / simulate / run).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm_mav.errors import MissionError
from swarm_mav.mission import load_mission, parse_mission_text

ROOT = Path(__file__).resolve().parents[1]
FORMATION = (ROOT / "missions" / "paper_formation.yaml").read_text()


def _edit(old: str, new: str) -> str:
    assert old in FORMATION, old
    return FORMATION.replace(old, new, 1)


def _error(text: str) -> str:
    with pytest.raises(MissionError) as exc_info:
        parse_mission_text(text, path="m.yaml")
    msg = str(exc_info.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize("old, new, field", [
    ("controller: {k: 5.0", "controller: {k: 1.0e+308", "controller.k"),
    ("gamma: 5.0", "gamma: 1e308", "controller.gamma"),
    ("c: 2.0}", "c: 1e308}", "controller.c"),
    ("xi1: 6.0", "xi1: 1e308", "observer.xi1"),
    ("control_rate_hz: 50.0", "control_rate_hz: 1e-9", "control_rate_hz"),
    ("control_rate_hz: 50.0", "control_rate_hz: 1e6", "control_rate_hz"),
    ("duration_s: 20.0", "duration_s: 1e300", "duration_s"),
    ("count: 6", "count: 100000", "vehicles.count"),
    ("- [0.36, 0.9]", "- [1e300, 0.9]", "vehicles.initial_positions[0][0]"),
    ("max_accel_mps2: 100.0", "max_accel_mps2: 1e9", "setpoint.max_accel_mps2"),
    ("geofence_radius_m: 30.0", "geofence_radius_m: 1e12", "safety.geofence_radius_m"),
    ("a: 0.25", "a: 1e200", "formation.a"),
])
def test_practical_upper_limits_name_the_field(old: str, new: str, field: str) -> None:
    msg = _error(_edit(old, new))
    assert f"m.yaml: {field}: " in msg and ("must be <=" in msg or "must be >=" in msg), msg


def test_exponent_without_a_dot_is_a_number() -> None:
    # YAML 1.1 reads 1e308 as a string; a user means the number (and must hear that it is too large)
    msg = _error(_edit("controller: {k: 5.0", "controller: {k: 1e308"))
    assert "expected a number" not in msg and "must be <=" in msg


def _large_mission(n: int) -> str:
    side = int(np.ceil(np.sqrt(n)))
    data = yaml.safe_load(FORMATION)
    data["name"] = f"grid{n}"
    data["vehicles"] = {"count": n, "autopilot": "px4", "altitude_m": 5.0,
                        "initial_positions": [[3.0 * (i % side), 3.0 * (i // side)] for i in range(n)],
                        "networks": [{"sysids": f"1-{min(250, n - 250 * j)}"} for j in range(-(-n // 250))]}
    data["graph"] = {"topology": "circulant", "offsets": [1, 2]}
    data["formation"] = {"type": "constant", "shape": {"kind": "grid", "spacing_m": 3.0}}
    data["safety"].update(geofence_radius_m=1000.0, min_separation_m=0.5)
    return yaml.safe_dump(data)


def test_a_thousand_vehicles_are_within_the_limits() -> None:
    """The vehicle limit is a few thousand, not 255 (several networks carry more than 255 sysids)."""
    assert parse_mission_text(_large_mission(1000)).n_vehicles == 1000
    msg = _error(_large_mission(6000))
    assert "vehicles.count: must be <= 5000" in msg


@pytest.mark.parametrize("name", ["../../escaped_name", "a/b", "..", ".hidden", "a\\b", "", "x" * 200,
                                  "with space"])
def test_mission_name_must_be_safe_as_a_folder_name(name: str) -> None:
    msg = _error(_edit("name: paper_formation", f"name: {name!r}"))
    assert "name" in msg


def test_duplicate_keys_are_errors_with_both_lines() -> None:
    msg = _error(FORMATION + "duration_s: 5.0\n")
    assert "duplicate key 'duration_s'" in msg and "first given on line" in msg


def test_empty_and_non_mapping_files_say_what_they_are(tmp_path: Path) -> None:
    (tmp_path / "empty.yaml").write_text("")
    with pytest.raises(MissionError, match="is empty"):
        load_mission(tmp_path / "empty.yaml")
    (tmp_path / "comments.yaml").write_text("# nothing but a comment\n")
    with pytest.raises(MissionError, match="is empty"):
        load_mission(tmp_path / "comments.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(MissionError, match="expected a mapping of mission fields"):
        load_mission(tmp_path / "list.yaml")
    with pytest.raises(MissionError, match="is a directory"):
        load_mission(tmp_path)


def test_geofence_with_vehicles_outside_it_is_an_error() -> None:
    msg = _error(_edit("geofence_radius_m: 30.0", "geofence_radius_m: 0.5"))
    assert "safety.geofence_radius_m" in msg and "outside" in msg


def test_one_connection_string_for_six_vehicles_is_an_error() -> None:
    msg = _error(_edit("  altitude_m: 5.0", "  altitude_m: 5.0\n  connections: ['udpin:127.0.0.1:14540']"))
    assert "vehicles.connections" in msg and "6" in msg and "connection:" in msg


def test_one_shared_connection_is_said_explicitly() -> None:
    mission = parse_mission_text(_edit("  altitude_m: 5.0", "  altitude_m: 5.0\n  connection: 'udpin:127.0.0.1:14550'"))
    assert mission.vehicles.connections == ("udpin:127.0.0.1:14550",)
