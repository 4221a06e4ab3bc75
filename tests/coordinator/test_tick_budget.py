"""The tick budget of the run summary: percentages of the control period, growth past its first
capacity, late ticks and the warning above 1 %."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_mav.report.tick_budget import TickBudget


def test_budget_is_a_percentage_of_the_period() -> None:
    b = TickBudget(0.02, capacity=8)  # grows past 8
    for _k in range(199):
        b.add(0.005)
    b.add(0.040, late=True)  # one tick took two periods
    s = b.summary()
    assert s.ticks == 200 and b.used_s.size == 200
    assert s.median_pct == pytest.approx(25.0) and s.max_pct == pytest.approx(200.0)
    assert s.p99_pct == pytest.approx(np.percentile(np.r_[np.full(199, 25.0), 200.0], 99))
    assert s.late_ticks == 1 and s.late_fraction == 0.005
    line = s.line()
    assert "median 25.0%" in line and "late ticks 1 of 200 (0.50%)" in line and "does not keep up" not in line


def test_more_than_one_percent_late_is_said() -> None:
    b = TickBudget(0.02)
    for k in range(100):
        b.add(0.019, late=k < 2)
    assert "more than 1% late: this machine does not keep up at 50 Hz" in b.summary().line()
    assert TickBudget(0.02).summary().line() == "tick budget: no ticks"
    with pytest.raises(ValueError, match="period must be > 0"):
        TickBudget(0.0)
