"""Fixtures for the coordinator tests: fly missions on the built-in mock over real UDP."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from swarm_mav.coordinator.progress import KeptProgress
from swarm_mav.coordinator.run import RunOptions, RunSummary, run_mission
from swarm_mav.mission import Mission, load_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


_Quiet = KeptProgress  # the tests read what a flight said


@pytest.fixture
def mission_file(tmp_path: Path) -> Callable[..., Path]:
    """mission_file("paper_formation", {"duration_s": 6, "vehicles.autopilot": "ardupilot"}) -> a
    copy of a shipped mission with dotted keys overridden."""

    def make(name: str, overrides: dict[str, Any] | None = None) -> Path:
        data = yaml.safe_load((MISSIONS / f"{name}.yaml").read_text())
        for dotted, value in (overrides or {}).items():
            *parents, last = dotted.split(".")
            d = data
            for k in parents:
                d = d.setdefault(k, {})
            d[last] = value
        path = tmp_path / f"{name.replace('/', '-')}-{len(list(tmp_path.glob('*.yaml')))}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return make


@pytest.fixture
def fly(tmp_path: Path) -> Callable[..., tuple[RunSummary, _Quiet, Path]]:
    """fly(mission_path, lockstep=True, mock_args=(...), ...) -> (summary, progress, out_dir)."""

    def run(path: Path | Mission, **options: Any) -> tuple[RunSummary, _Quiet, Path]:
        mission = path if isinstance(path, Mission) else load_mission(path)
        out = tmp_path / f"out-{mission.name}-{len(list(tmp_path.glob('out-*')))}"
        mock_args = ("--prearm-s=0", *options.pop("mock_args", ()))
        options.setdefault("figures", False)
        progress = _Quiet()
        summary = run_mission(mission, RunOptions(out_dir=out, mock_args=mock_args, **options), progress)
        return summary, progress, out

    return run
