"""Mission loading: the shipped missions parse, and bad input names the file and field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm_mav.errors import MissionError
from swarm_mav.mission import load_mission, parse_mission

MISSIONS = sorted((Path(__file__).parent.parent / "missions").glob("*.yaml"))
PAPER = Path(__file__).parent.parent / "missions" / "paper_flocking.yaml"


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.name)
def test_shipped_missions_load(path: Path) -> None:
    m = load_mission(path)
    assert m.vehicles.initial_positions.shape == (m.vehicles.count, m.dimension)
    assert len(m.vehicles.sysids) == m.vehicles.count
    assert m.text == path.read_text()


def test_paper_flocking_values_are_spec_section_7() -> None:
    m = load_mission(PAPER)
    assert m.vehicles.count == 6 and m.dimension == 2
    np.testing.assert_array_equal(m.controller.k, 5.0)
    np.testing.assert_array_equal(m.controller.gamma, 5.0)
    assert (m.controller.c, m.controller.mu) == (2.0, 10.0)
    np.testing.assert_array_equal(m.observer.xi1, 6.0)
    np.testing.assert_array_equal(m.observer.xi2, 5.0)
    np.testing.assert_array_equal(np.flatnonzero(m.reference.pins), [0, 4])  # d_1 = d_5 = 1
    # delta0 - delta1 is the regular hexagon of circumradius 3.2 (docs/theory.md §7)
    hexagon = m.formation.delta0 - m.formation.delta1
    np.testing.assert_allclose(np.linalg.norm(hexagon, axis=1), 3.2, atol=0.03)  # (1.6, 2.8) is 3.22 from the centre


def _paper_dict() -> dict:
    return yaml.safe_load(PAPER.read_text())


def _set(top: dict, dotted: str, value: object) -> dict:
    *parents, last = dotted.split(".")
    d = top
    for k in parents:
        d = d[k]
    d[last] = value
    return top


@pytest.mark.parametrize(
    ("dotted", "value", "field", "message"),
    [
        ("version", 2, "version", "unsupported version 2"),
        ("duration_s", "long", "duration_s", "expected a number, got string 'long'"),
        ("duration_s", -1, "duration_s", "must be > 0"),
        ("vehicles.count", 2.5, "vehicles.count", "expected a whole number"),
        ("vehicles.initial_positions", [[0, 0]] * 5, "vehicles.initial_positions", "expected 6 rows"),
        ("vehicles.sysids", [1, 2, 3, 4, 5, 5], "vehicles.sysids", r"duplicated: \[5\]"),
        ("vehicles.autopilot", "inav", "vehicles.autopilot", "allowed: px4, ardupilot"),
        ("graph.topology", "star", "graph.topology", "allowed: directed-ring"),
        ("formation.delta0", [[0, 0, 0]] * 6, r"formation.delta0\[0\]", "expected 2 numbers"),
        ("controller.k", 0, "controller.k", "must be > 0"),
        ("controller.gamma", [5, 5], "controller.gamma", "list of 6"),
        ("reference.pins", [7], r"reference.pins\[0\]", "must be <= 6"),
        ("controller.colour", "red", "controller.colour", "unknown key 'colour'"),
        ("extra", 1, "extra", "unknown key 'extra'"),
    ],
)
def test_bad_fields_are_named(dotted: str, value: object, field: str, message: str) -> None:
    d = _set(_paper_dict(), dotted, value)
    with pytest.raises(MissionError, match=rf"^m\.yaml: {field}: .*{message}"):
        parse_mission(d, path="m.yaml")


def test_partial_information_needs_mu() -> None:
    d = _paper_dict()
    del d["controller"]["mu"]
    with pytest.raises(MissionError, match=r"controller\.mu: is required when reference\.pins"):
        parse_mission(d, path="m.yaml")


def test_malformed_yaml_names_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nname: [unclosed\n")
    with pytest.raises(MissionError, match=r"bad\.yaml: malformed YAML: line \d+"):
        load_mission(bad)


def test_missing_file() -> None:
    with pytest.raises(MissionError, match="no such file"):
        load_mission("/nonexistent/mission.yaml")


def test_not_a_mapping(tmp_path: Path) -> None:
    bad = tmp_path / "list.yaml"
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(MissionError, match="expected a mapping"):
        load_mission(bad)
