"""What a newcomer sees from `swarm-mav run` (issue 9): progress and the summary on stdout,
warnings on stderr; the mock's expected pre-arm refusals as one line with PX4's text in full
(STATUSTEXT chunks reassembled), not one truncated line per vehicle; the separation warning of
the paper's start says when, how close, and what happens next."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml
from conftest import MISSIONS

FULL = "Arming denied: Resolve system health failures first"  # 51 characters: two chunks


def test_run_streams_and_prearm_line(tmp_path: Path) -> None:
    data = yaml.safe_load((MISSIONS / "paper_formation.yaml").read_text())
    data["duration_s"] = 2.0
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    proc = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "run", str(mission), "--lockstep",
                           "--out", str(tmp_path / "out"), "--no-figures", "--mock-arg=--prearm-s=3"],
                          capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out, err = proc.stdout, proc.stderr
    assert "completed" in out and "formation error" in out and "connected:" in out  # piped summary
    assert "completed" not in err and "formation error" not in err.replace("[separation]", "")
    prearm = [line for line in out.splitlines() if "pre-arm" in line]
    assert len(prearm) == 1, out
    assert f'"{FULL}"' in prearm[0]
    assert "Arming denied" not in err
    # the paper's start makes vehicles 5 and 6 swap sides of the hexagon (docs/theory.md §7)
    # (measured 0.12 m at 0.2 s; a safety filter that keeps them apart removes the warning)
    for line in (ln for ln in err.splitlines() if ln.startswith("[separation]")):
        assert "apart" in line and "t=" in line and "min_separation_m" in line, line
