"""`swarm-mav check` and the bad-mission corpus, run as real subprocesses."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BAD = sorted((ROOT / "tests" / "data" / "bad_missions").glob("*.yaml"))


def cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "swarm_mav.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def _expectation(path: Path) -> str:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect: "), path
    return first[len("# expect: "):]


def test_corpus_is_there():
    assert len(BAD) >= 12


def test_check_paper_formation():
    mission = ROOT / "missions" / "paper_formation.yaml"
    if not mission.exists():
        pytest.skip("missions/paper_formation.yaml absent")
    r = cli("check", str(mission))
    assert r.returncode == 0, r.stderr
    assert "Hurwitz: yes" in r.stdout
    assert re.search(r"decay rate \(largest real part\): -1 1/s", r.stdout)
    assert "-1 ± 1.732i" in r.stdout
    assert "predicted settling" in r.stdout and "sampled loop at 50 Hz" in r.stdout
    assert r.stderr == ""


def test_check_warns_when_settling_exceeds_duration(tmp_path):
    n = 40
    pos = ", ".join(f"[{i}.0, 0.0]" for i in range(n))
    (tmp_path / "slow.yaml").write_text(f"""version: 1
name: slow_ring
duration_s: 20.0
vehicles: {{count: {n}, initial_positions: [{pos}]}}
graph: {{topology: directed-ring}}
formation: {{type: constant, shape: {{kind: polygon, radius_m: 10.0}}}}
controller: {{k: 2.0, gamma: 3.0, c: 1.0}}
observer: {{type: luenberger}}
""")
    r = cli("check", str(tmp_path / "slow.yaml"))
    assert r.returncode == 0, r.stderr
    assert "warning: predicted settling to 0.01 m" in r.stdout and "exceeds the mission duration" in r.stdout


@pytest.mark.parametrize("command", ["check", "simulate"])
@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_missions_give_one_clean_line(path, command, tmp_path):
    args = [command, str(path.relative_to(ROOT))] + (["--out", str(tmp_path / "out")] if command == "simulate" else [])
    r = cli(*args)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"swarm-mav {command}: error: ")
    assert re.search(_expectation(path), lines[0]), lines[0]
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_missing_file():
    r = cli("check", "no/such/mission.yaml")
    assert r.returncode == 1 and "no such file" in r.stderr and "Traceback" not in r.stderr


def _ring100_mission(graph: str, controller: str) -> str:
    import numpy as np

    n, radius = 100, 40.0
    th = 2 * np.pi * np.arange(n) / n
    pos = np.stack([radius * np.cos(th), radius * np.sin(th)], 1)
    pos += np.random.default_rng(1).uniform(-2.0, 2.0, size=pos.shape)
    return f"""version: 1
name: ring100
duration_s: 30.0
vehicles: {{count: {n}, initial_positions: {np.round(pos, 3).tolist()}}}
graph: {graph}
formation: {{type: constant, shape: {{kind: polygon, radius_m: {radius}}}}}
controller: {controller}
observer: {{type: luenberger, xi1: 6.0, xi2: 5.0}}
"""


def test_suggested_graph_for_the_papers_ring_of_100_settles_in_simulate(tmp_path):
    """The paper's directed ring and gains at N = 100 (slowest mode -0.0039 1/s): `check --settle-s 20`
    suggests a graph and gains; their prediction is within 20 s and `simulate` confirms it."""
    import json

    import yaml

    slow = tmp_path / "ring100.yaml"
    slow.write_text(_ring100_mission("{topology: directed-ring}", "{k: 5.0, gamma: 5.0, c: 2.0}"))
    r = cli("check", str(slow), "--settle-s", "20")
    assert r.returncode == 0, r.stderr
    assert "suggestion for settling to 0.01 m within 20 s" in r.stdout
    lines = {ln.strip().split(":", 1)[0]: ln.strip().split(":", 1)[1] for ln in r.stdout.splitlines()
             if ln.startswith("  ") and ln.strip().startswith(("graph:", "controller:", "predicted:"))}
    graph = yaml.safe_load(lines["graph"].split("#")[0])
    controller = yaml.safe_load(lines["controller"])
    assert graph["topology"] == "circulant" and len(graph["offsets"]) == 2  # the ring's 1 neighbour + 1
    predicted = float(re.search(r"settling to 0.01 m in ([\d.]+) s", lines["predicted"]).group(1))
    assert predicted <= 20.0
    fast = tmp_path / "suggested.yaml"
    fast.write_text(_ring100_mission(json.dumps(graph), json.dumps(controller)))
    r = cli("simulate", str(fast), "--out", str(tmp_path / "out"), "--no-figures", "--no-record", "--quiet")
    assert r.returncode == 0, r.stderr
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    settled = metrics["settling_time_s"]["0.01"]
    assert settled is not None and settled <= 20.0
    assert metrics["formation_error"][0] > 1.0  # it had somewhere to go
