"""docs/foxglove-layout.json: opens on the 3D scene, the formation-error plot, the vehicles table
and the event log, and every path it draws is one the live view writes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from swarm_mav.live.painter import LOG_TOPIC
from swarm_mav.live.scene import SCENE_TOPIC
from swarm_mav.live.status import (
    STATUS_TOPIC,
    VEHICLES_TOPIC,
    swarm_status,
    vehicles_table,
)
from swarm_mav.record.schema import POSES_TOPIC

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"


def _leaves(node: object) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict) and {"first", "second", "direction"} <= set(node)
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_panels() -> None:
    layout = json.loads(LAYOUT.read_text())
    panels = _leaves(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    kinds = [p.split("!")[0] for p in panels]
    assert kinds[0] == "3D" and {"Plot", "Table", "RosOut"} <= set(kinds)
    cfg = layout["configById"]
    assert cfg["3D!swarm"]["topics"][SCENE_TOPIC]["visible"] is True
    assert cfg["3D!swarm"]["followTf"] == "mission_enu"
    assert cfg["RosOut!events"]["topicToRender"] == LOG_TOPIC


def test_every_drawn_path_exists_in_the_messages() -> None:
    layout = json.loads(LAYOUT.read_text())
    status = swarm_status(0, 0, np.array([1, 2]), np.zeros((2, 3)), np.zeros((2, 2)), np.ones(2, bool),
                          np.zeros(2), np.ones(2, bool), np.zeros((2, 2)), np.zeros(2))
    table = vehicles_table(0, np.array([1, 2]), {}, np.zeros((2, 3)), np.zeros((2, 3)), np.ones(2, bool), np.zeros(2))
    messages = {STATUS_TOPIC: status, VEHICLES_TOPIC: table}
    paths = [s["value"] for c in layout["configById"].values() for s in c.get("paths", [])]
    paths += [c["topicPath"] for c in layout["configById"].values() if "topicPath" in c]
    assert paths
    for path in paths:
        topic, _, fields = path.partition(".")
        assert topic in messages, path
        value: object = messages[topic]
        for part in fields.split("."):
            name = re.sub(r"\[.*\]$", "", part)
            value = value[0][name] if isinstance(value, list) else value[name]  # type: ignore[index]
    topics = {t for c in layout["configById"].values() for t in c.get("topics", {})}
    assert topics <= {SCENE_TOPIC, POSES_TOPIC}
