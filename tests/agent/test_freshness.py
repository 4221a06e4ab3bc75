"""The neighbour freshness bound: derived from the rate, the delay and the drop rate, and certified."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarm_mav.agent.freshness import consecutive_drops, freshness_bound
from swarm_mav.agent.pilot import check_delay
from swarm_mav.coordinator.progress import KeptProgress
from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def _p_run(q: float, m: int, k: int) -> float:
    """Exact probability of at least one run of k consecutive drops among m independent states,
    each dropped with probability q (a Markov chain on the current run length)."""
    state = np.zeros(k + 1)  # run length 0..k-1, and k = absorbed (a run happened)
    state[0] = 1.0
    for _ in range(m):
        nxt = np.zeros(k + 1)
        nxt[0] = (1 - q) * state[:k].sum()
        nxt[1:k] = q * state[: k - 1]
        nxt[k] = state[k] + q * state[k - 1]
        state = nxt
    return float(state[k])


@pytest.mark.parametrize(("q", "m"), [(0.2, 36_000), (0.2, 5_000), (0.05, 72_000), (0.5, 1_000)])
def test_the_drop_run_covered_is_the_shortest_with_a_false_loss_under_one_in_a_thousand(q: float, m: int) -> None:
    k = consecutive_drops(q, m, 1e-3)
    assert _p_run(q, m, k) <= 1e-3  # the exact chance of k drops in a row somewhere: below the target
    assert m * q ** (k - 1) > 1e-3  # and one drop fewer would not be guaranteed by the union bound
    assert _p_run(q, m, k - 1) > 1e-4  # nor is it far off in fact (the union bound is nearly tight here)


def test_no_drops_cover_no_run_and_the_bound_adds_up() -> None:
    assert consecutive_drops(0.0, 10**6) == 0
    f = freshness_bound(rate_hz=25.0, delay_s=0.0, drop=0.0, edges=36, duration_s=40.0, link_timeout_s=1.0)
    assert f.drops == 0 and f.max_age_s == pytest.approx(0.04 + 1.0)
    f = freshness_bound(rate_hz=25.0, delay_s=0.1, drop=0.2, edges=36, duration_s=40.0, link_timeout_s=1.0)
    assert f.messages == 36_000 and f.drops == 11
    assert f.max_age_s == pytest.approx(0.1 + 12 * 0.04 + 1.0)
    assert "1580 ms" in f.line() and "11 consecutive drops" in f.line()
    with pytest.raises(ValueError, match="drop"):
        consecutive_drops(1.0, 100)
    with pytest.raises(ValueError, match="rate_hz"):
        freshness_bound(rate_hz=0.0, delay_s=0.0, drop=0.0, edges=1, duration_s=1.0, link_timeout_s=1.0)


def test_the_bound_for_20_percent_drops_and_100_ms_is_certified_for_flocking12() -> None:
    sc = build_scenario(load_mission(MISSIONS / "flocking12.yaml"))
    edges = sum(len(sc.graph.neighbours(i)) for i in range(sc.n_vehicles))
    f = freshness_bound(rate_hz=1 / sc.dt_s, delay_s=0.1, drop=0.2, edges=edges, duration_s=sc.mission.duration_s,
                        link_timeout_s=sc.mission.safety.link_timeout_s)
    progress = KeptProgress()
    check_delay(sc, 1000 * f.max_age_s, progress)  # raises PreflightError when the gains do not hold
    assert any("(stable)" in line and "23 ticks" in line for line in progress.lines), progress.lines
