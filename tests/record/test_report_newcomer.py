"""report.html and the figures as a newcomer reads them (issue 9): the verdict and the key
figures first (settling, steady error, closest approach, lost vehicles), a caption per figure, the
mode changes folded into one table; the mission's own changes found for the time axes."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from swarm_mav.mission import load_mission
from swarm_mav.record.sim import record_simulation
from swarm_mav.report.figures import CAPTIONS, schedule_events
from swarm_mav.report.flight_report import make_report
from swarm_mav.scenario import build_scenario
from swarm_mav.simulate import simulate_sampled

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def test_schedule_events_are_the_missions_own_changes() -> None:
    """paper_flocking: v_d = (0.6 - 0.1 P, 0.2 P), P = tanh(t - 10) - tanh(t - 30): it changes fastest
    at 10 s and 30 s; delta0 + delta1 tanh(0.25 t - 6) morphs fastest at 6 / 0.25 = 24 s."""
    s = build_scenario(load_mission(MISSIONS / "paper_flocking.yaml"))
    t = np.arange(0.0, 60.0 + 1e-9, 0.02)
    delta = np.stack([s.law.formation.delta(x) for x in t])
    v_d = np.stack([s.law.reference.v_d(x) for x in t])
    events = schedule_events(t, delta, v_d)
    shape = [x for x, label in events if label == "shape change"]
    vd = [x for x, label in events if label == "v_d changes"]
    assert shape == pytest.approx([24.0], abs=0.03)
    assert vd == pytest.approx([10.0, 30.0], abs=0.03)


def test_report_leads_with_the_verdict(tmp_path: Path) -> None:
    s = build_scenario(load_mission(MISSIONS / "paper_formation.yaml"))
    result = simulate_sampled(s, sample_dt=0.02)
    record_simulation(tmp_path / "run.mcap", s.mission.text, result, sysids=s.mission.vehicles.sysids)
    metrics = make_report(tmp_path / "run.mcap", tmp_path / "rep")
    page = (tmp_path / "rep" / "report.html").read_text()
    body = page[page.index("<body>"):]
    first = body.index("class='verdict'")
    assert first < body.index("<h2>Figures</h2>") < body.index("All metrics") < body.index("versions")
    key = metrics["key"]
    # independent: the closest approach of the recorded positions (vehicles 5 and 6 cross at the start)
    from scipy.spatial.distance import pdist

    closest = min(pdist(p).min() for p in result.p)
    assert key["closest_approach"]["distance_m"] == pytest.approx(closest, rel=1e-6)
    assert key["closest_approach"]["sysids"] == [5, 6]
    assert key["lost_vehicles"] == []
    head = body[:body.index("<h2>Figures</h2>")]
    for words in ("settling to 0.01 m", "formation error at the end", "steady error", "closest approach",
                  "lost vehicles", "The formation was reached"):
        assert words in head, words
    captions = re.findall(r"<figcaption>(.*?)</figcaption>", page)
    assert len(captions) == len(re.findall(r"<img ", page)) >= 4
    assert all(len(c) > 40 for c in captions)  # a sentence, not a file name
    assert set(CAPTIONS) >= {"formation_error", "trajectories", "velocity_estimate_error"}
