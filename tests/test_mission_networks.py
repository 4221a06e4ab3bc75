"""vehicles.networks in the mission schema: parsing, keys, and every refusal with its field path."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from swarm_mav.errors import MissionError
from swarm_mav.mission import load_mission

PAPER = Path(__file__).resolve().parents[1] / "missions" / "paper_formation.yaml"


def _mission(tmp_path: Path, **vehicles) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    data["vehicles"].update(vehicles)
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_networks_give_sysids_and_keys(tmp_path: Path) -> None:
    m = load_mission(_mission(tmp_path, networks=[{"connection": "udpin:127.0.0.1:14550", "sysids": "7-9"},
                                                  {"sysids": ["1-2", 9]}]))
    v = m.vehicles
    assert v.sysids == (7, 8, 9, 1, 2, 9) and v.network == (0, 0, 0, 1, 1, 1)
    assert v.keys == (7, 8, 9, 256 + 1, 256 + 2, 256 + 9)
    assert v.networks[0].connection == "udpin:127.0.0.1:14550" and v.networks[1].connection is None


def test_single_network_is_unchanged(tmp_path: Path) -> None:
    v = load_mission(_mission(tmp_path, sysids=[11, 12, 13, 14, 15, 16])).vehicles
    assert v.networks == () and v.keys == v.sysids == (11, 12, 13, 14, 15, 16) and v.network == (0,) * 6


@pytest.mark.parametrize("vehicles, field, message", [
    ({"networks": [{"sysids": "1-3"}, {"sysids": "1-2"}]}, "vehicles.networks", "hold 5 vehicles, vehicles.count is 6"),
    ({"networks": [{"sysids": "1-3"}, {"sysids": "1-3"}], "sysids": [1, 2, 3, 4, 5, 6]}, "vehicles.sysids",
     "drop vehicles.sysids"),
    ({"networks": [{"sysids": "3-1"}, {"sysids": "1-3"}]}, r"vehicles.networks\[0\].sysids", "range"),
    ({"networks": [{"sysids": [1, 2, 256]}, {"sysids": "1-3"}]}, r"vehicles.networks\[0\].sysids\[2\]", "1..255"),
    ({"networks": [{"sysids": "1-3", "port": 1}, {"sysids": "1-3"}]}, r"vehicles.networks\[0\]", "unknown key 'port'"),
    ({"networks": [{"connection": 5, "sysids": "1-3"}, {"sysids": "1-3"}]}, r"vehicles.networks\[0\].connection",
     "connection string"),
    ({"networks": [{"sysids": [1]}] * 17}, "vehicles.networks", "1 to 16 networks"),
])
def test_bad_networks_name_the_field(tmp_path: Path, vehicles, field, message) -> None:
    with pytest.raises(MissionError, match=rf"{field}: .*{message}"):
        load_mission(_mission(tmp_path, **vehicles))


def test_more_than_255_vehicles_on_one_network_is_refused(tmp_path: Path) -> None:
    data = yaml.safe_load(PAPER.read_text())
    n = 300
    data["vehicles"]["count"] = n
    data["vehicles"]["initial_positions"] = [[float(i), 0.0] for i in range(n)]
    data["graph"] = {"topology": "directed-ring"}
    data["formation"] = {"type": "constant", "shape": {"kind": "line", "spacing_m": 2.0}}
    data["safety"]["geofence_radius_m"] = 1000.0  # every start inside it: only the network limit is at fault
    path = tmp_path / "big.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(MissionError, match=r"vehicles.count: 300 vehicles do not fit one MAVLink network.*"
                                           r"vehicles.networks, e.g. 2 networks"):
        load_mission(path)
    data["vehicles"]["networks"] = [{"sysids": "1-150"}, {"sysids": "1-150"}]
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert load_mission(path).vehicles.keys[-1] == 256 + 150
