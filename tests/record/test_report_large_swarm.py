"""Reports at N = 1,000 stay readable and prompt: the hull diameter and k-d tree closest pair
against brute force, the per-vehicle error, and a 300-vehicle, two-network report end to end
(bands, a final scatter, the worst vehicles named "net 1 sysid ...")."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.distance import pdist, squareform

from swarm_mav.report.swarm_figures import closest_pairs, point_set_diameter, vehicle_errors, worst_vehicles

PAPER = Path(__file__).resolve().parents[2] / "missions" / "paper_formation.yaml"


@pytest.mark.parametrize("n, dim", [(5, 2), (64, 3), (65, 2), (800, 2), (800, 3)])
def test_hull_diameter_is_the_largest_pairwise_distance(n: int, dim: int) -> None:
    rng = np.random.default_rng(n + dim)
    for x in (rng.normal(size=(n, dim)), rng.uniform(-1, 1, size=(n, dim)) ** 3):
        assert point_set_diameter(x) == pdist(x).max()


def test_hull_diameter_of_flat_sets_and_missing_vehicles() -> None:
    rng = np.random.default_rng(0)
    line = np.outer(rng.normal(size=300), [1.0, 2.0, -0.5]) + [4.0, 0.0, 1.0]  # rank 1 in 3D
    assert point_set_diameter(line) == pytest.approx(pdist(line).max(), rel=1e-12)
    plane = np.column_stack([rng.normal(size=(300, 2)), np.full(300, -10.0)])  # a 2D fleet at one altitude
    assert point_set_diameter(plane) == pytest.approx(pdist(plane).max(), rel=1e-12)
    same = np.ones((100, 2))
    assert point_set_diameter(same) == 0.0
    holes = rng.normal(size=(200, 2))
    holes[[3, 50]] = np.nan  # vehicles not heard yet
    assert point_set_diameter(holes) == pdist(holes[np.isfinite(holes).all(axis=1)]).max()


def test_closest_pairs_match_brute_force() -> None:
    rng = np.random.default_rng(1)
    for n in (3, 40, 500):
        p = rng.uniform(0, 100, size=(4, n, 2))
        p[1, 0] = np.nan
        dist, pair = closest_pairs(p)
        for k in range(4):
            ok = np.flatnonzero(np.isfinite(p[k]).all(axis=1))
            d = squareform(pdist(p[k, ok]))
            np.fill_diagonal(d, np.inf)
            i, j = np.unravel_index(int(np.argmin(d)), d.shape)
            assert dist[k] == pytest.approx(d[i, j], rel=1e-12)
            assert sorted(pair[k].tolist()) == sorted([int(ok[i]), int(ok[j])])
    assert closest_pairs(np.full((2, 1, 2), 1.0))[0].tolist() == [np.inf, np.inf]


def test_vehicle_errors_and_the_worst_vehicles() -> None:
    rng = np.random.default_rng(2)
    delta = rng.normal(size=(50, 2))
    p = delta + [3.0, -1.0]  # the formation held, translated: no vehicle is off
    assert np.allclose(vehicle_errors(p, delta), 0.0)
    p[[7, 30]] += [[2.0, 0.0], [0.0, -5.0]]
    names = [f"v{i}" for i in range(50)]
    worst = worst_vehicles(p, delta, names, k=2)
    assert [w[0] for w in worst] == ["v30", "v7"]
    assert worst[0][1] > worst[1][1] > vehicle_errors(p, delta)[0]


def _two_network_mission(tmp_path: Path, n: int = 300) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    cols = 20
    data["name"] = "grid300"
    data["duration_s"] = 4.0
    data["vehicles"]["count"] = n
    data["vehicles"]["initial_positions"] = [[3.0 * (i % cols) + round(0.3 * float(np.sin(i)), 3), 3.0 * (i // cols)]
                                             for i in range(n)]
    data["vehicles"]["networks"] = [{"sysids": "1-150"}, {"sysids": "1-150"}]
    data["graph"] = {"topology": "circulant", "offsets": [1, 17]}
    data["formation"] = {"type": "constant", "shape": {"kind": "grid", "spacing_m": 3.0, "columns": cols}}
    data["safety"]["geofence_radius_m"] = 1000.0
    path = tmp_path / "grid300.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_a_300_vehicle_two_network_report_names_the_worst_vehicles(tmp_path: Path) -> None:
    mission = _two_network_mission(tmp_path)
    sim = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "simulate", str(mission), "--out",
                          str(tmp_path / "sim")], capture_output=True, text=True, timeout=600, check=False)
    assert sim.returncode == 0, sim.stderr
    rep = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "report", str(tmp_path / "sim" / "run.mcap"),
                          "--out", str(tmp_path / "rep")], capture_output=True, text=True, timeout=600, check=False)
    assert rep.returncode == 0, rep.stderr
    metrics = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    key = metrics["key"]
    worst = key["worst_vehicles"]
    assert len(worst) == 5 and all(w["vehicle"].startswith(("sysid ", "net 1 sysid ")) for w in worst)
    dists = [w["distance_from_formation_m"] for w in worst]
    assert dists == sorted(dists, reverse=True) and dists[0] > 0
    assert metrics["swarm"]["vehicles"] == 300  # sysid 1 on both networks: two vehicles
    html = (tmp_path / "rep" / "report.html").read_text()
    assert "furthest from the formation at the end" in html and worst[0]["vehicle"] in html
    assert all(v.startswith(("sysid ", "net 1 sysid ")) for v in key["closest_approach"]["vehicles"])
    for fig in ("trajectories", "formation_error", "estimated_velocities"):
        assert (tmp_path / "rep" / f"{fig}.png").stat().st_size > 10_000
