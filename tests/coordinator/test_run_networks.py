"""A mission on two MAVLink networks with the same sysids on both: it flies (lockstep, the built-in
mock as one process per network), records, replays bit for bit and reports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from swarm_mav.errors import MissionError
from swarm_mav.mission import load_mission

NETWORKS = [{"sysids": "1-3"}, {"sysids": [1, 2, 3]}]
KEYS = [1, 2, 3, 257, 258, 259]  # network * 256 + sysid


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "swarm_mav.cli", *args], capture_output=True, text=True,
                          timeout=300, check=False)


def test_same_sysids_on_two_networks_fly_record_replay_and_report(fly, mission_file, tmp_path: Path) -> None:
    path = mission_file("paper_formation", {"duration_s": 4.0, "vehicles.networks": NETWORKS})
    mission = load_mission(path)
    assert mission.vehicles.keys == tuple(KEYS) and mission.vehicles.sysids == (1, 2, 3, 1, 2, 3)
    summary, progress, out = fly(path, lockstep=True)
    assert summary.reason == "completed", summary.text()
    assert summary.ticks == 201 and summary.lost == []
    m = summary.metrics
    assert m["vehicles"] == KEYS and m["velocity_source"] == "mock truth"  # both mocks' truth files
    assert m["formation_error"][-1] < 0.2 * m["formation_error"][0]
    assert any("connected: 6 vehicles" in line for line in progress.lines)

    # the file names each vehicle by (network, sysid): topics and fields, sysids 1..3 on both networks
    with open(out / "run.mcap", "rb") as f:
        pairs = {(d["network"], d["sysid"]) for _, ch, msg in make_reader(f).iter_messages()
                 if ch.topic.endswith("/setpoint") and (d := json.loads(msg.data))}
        f.seek(0)
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {ch.topic for ch in summary.channels.values()}
    assert pairs == {(n, s) for n in (0, 1) for s in (1, 2, 3)}
    assert {"/vehicle/3/setpoint", "/network/1/vehicle/3/setpoint"} <= topics

    r = _cli("replay", str(out / "run.mcap"))
    assert r.returncode == 0, r.stderr
    assert "1206 setpoints: identical (bit for bit" in r.stdout  # 201 ticks x 6 vehicles

    r = _cli("report", str(out / "run.mcap"), "--out", str(tmp_path / "report"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "report" / "report.html").exists()
    report = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert report["swarm"]["formation_error_m"]["end"] == pytest.approx(m["formation_error"][-1], abs=1e-6)


def test_a_sysid_twice_within_one_network_is_refused(mission_file) -> None:
    nets = [{"sysids": [1, 2, 2]}, {"sysids": [1, 2, 3]}]
    with pytest.raises(MissionError, match=r"vehicles\.networks\[0\]\.sysids: system ids must be unique "
                                           r"within a network; duplicated: \[2\]"):
        load_mission(mission_file("paper_formation", {"vehicles.networks": nets}))
