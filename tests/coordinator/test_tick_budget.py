"""The tick budget of the run summary: percentages of the control period, growth past its first
capacity, late ticks and the warning above 1 %."""

from __future__ import annotations

import json

import numpy as np
import pytest

from swarm_mav.report.tick_budget import TickBudget


def test_budget_is_a_percentage_of_the_period() -> None:
    b = TickBudget(0.02, capacity=8)  # grows past 8
    for _k in range(199):
        b.add(0.005)
    b.add(0.040)  # one tick took two periods, and the next started late
    s = b.summary(late_ticks=1)
    assert s.ticks == 200 and b.used_s.size == 200
    assert s.median_pct == pytest.approx(25.0) and s.max_pct == pytest.approx(200.0)
    assert s.p99_pct == pytest.approx(np.percentile(np.r_[np.full(199, 25.0), 200.0], 99))
    assert s.late_ticks == 1 and s.late_fraction == 0.005
    line = s.line()
    assert "median 25.0%" in line and "late 1 of 200 (0.50%)" in line and "does not keep up" not in line
    assert "late 1 of 400 (0.25%)" in b.summary(late_ticks=1, periods=400).line()  # periods without a tick count


def test_more_than_one_percent_late_is_said() -> None:
    b = TickBudget(0.02)
    for _k in range(100):
        b.add(0.019)
    assert "more than 1% late: this machine does not keep up at 50 Hz" in b.summary(late_ticks=2).line()
    assert "does not keep up" not in b.summary(late_ticks=1).line()
    assert TickBudget(0.02).summary().line() == "tick budget: no ticks"
    with pytest.raises(ValueError, match="period must be > 0"):
        TickBudget(0.0)


def _spy_on_the_loop_pumps(monkeypatch) -> tuple[list[float], list[int]]:
    """(the timeout of every Station.pump during formation control, [passes of the control loop])."""
    from swarm_mav.coordinator import loop as loop_mod
    from swarm_mav.coordinator.station import Station

    in_loop, timeouts, passes = [False], [], [0]
    pump, run_loop, stop = Station.pump, loop_mod.ControlLoop._run, Station.stop

    def spy_pump(self, timeout_s: float = 0.0):
        if in_loop[0]:
            timeouts.append(timeout_s)
        return pump(self, timeout_s)

    def spy_stop(self) -> bool:  # asked once at the top of every pass of the loop
        passes[0] += in_loop[0]
        return stop(self)

    def spy_run(self, res, breach_since):
        in_loop[0] = True
        try:
            return run_loop(self, res, breach_since)
        finally:
            in_loop[0] = False

    monkeypatch.setattr(Station, "pump", spy_pump)
    monkeypatch.setattr(Station, "stop", spy_stop)
    monkeypatch.setattr(loop_mod.ControlLoop, "_run", spy_run)
    return timeouts, passes


def test_a_real_time_run_reports_its_tick_budget_and_lockstep_does_not(fly, mission_file, monkeypatch) -> None:
    """The run summary and metrics.json carry the budget of every tick the core ran (values depend
    on the machine: only their consistency is checked). Between ticks the real-time loop sleeps and
    then drains the link once, instead of waking for each datagram (at 1,000 vehicles the four
    mocks' bursts woke it ~5 times a period): every pump of formation control is a drain (no
    timeout), at most one a pass of the loop."""
    path = mission_file("paper_formation", {"duration_s": 2.0})
    timeouts, passes = _spy_on_the_loop_pumps(monkeypatch)
    summary, _, out = fly(path, lockstep=False)
    assert summary.reason == "completed", summary.text()
    assert len(timeouts) >= summary.ticks and set(timeouts) == {0.0}  # never a wait on the link
    assert len(timeouts) <= passes[0]
    b = summary.tick_budget
    assert b is not None and b.ticks == summary.ticks > 50 and b.late_ticks == summary.late_ticks
    assert 0.0 < b.median_pct <= b.p99_pct <= b.max_pct
    assert b.cpu_median_pct is not None and b.cpu_median_pct > 0.0  # the loop thread's own CPU per tick
    assert "tick budget (20 ms period): median" in summary.text()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["tick_budget"]["ticks"] == b.ticks and metrics["tick_budget"]["p99_pct"] == b.p99_pct
    lock, _, out = fly(path, lockstep=True)
    assert lock.tick_budget is None and "tick budget" not in lock.text()
    assert json.loads((out / "metrics.json").read_text())["tick_budget"] is None


def test_run_without_a_record_writes_metrics_only(mission_file, tmp_path) -> None:
    """`run --no-record` (the recording on / off comparison): no run.mcap, the rest as usual; with
    --live it is refused, the live view serves the record."""
    import subprocess
    import sys

    path = mission_file("paper_formation", {"duration_s": 1.0})
    out = tmp_path / "o"
    r = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "run", str(path), "--lockstep", "--no-record",
                        "--no-figures", "--out", str(out), "--mock-arg=--prearm-s=0"],
                       capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (out / "metrics.json").exists() and not (out / "run.mcap").exists()
    r = subprocess.run([sys.executable, "-m", "swarm_mav.cli", "run", str(path), "--no-record", "--live", "127.0.0.1:0",
                        "--out", str(tmp_path / "p")], capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode != 0 and "needs the record" in r.stderr


def test_late_periods_are_placed_in_mission_time_and_the_worst_second_named() -> None:
    """A burst of late periods: the summary names the seconds they fell in, the worst one, and the
    ticks' own CPU there against their wall time (here half: the ticks waited for a core)."""
    b = TickBudget(0.02)
    for k in range(500):  # 10 s at 50 Hz
        t_s = 0.02 * k
        slow = 6.0 <= t_s < 7.0
        b.add(0.030 if slow else 0.005, 0.015 if slow else 0.005, t_s)
        if 6.0 <= t_s < 7.0 and k % 2 == 0:
            b.late(t_s)
    b.late(8.5, 3)  # three periods jumped over at once
    s = b.summary(late_ticks=28, periods=500)
    assert s.late_by_second == ((6, 25), (8, 3)) and s.worst_second == (6, 25)
    assert s.worst_second_wall_pct == pytest.approx(150.0) and s.worst_second_cpu_pct == pytest.approx(75.0)
    assert s.cpu_median_pct == pytest.approx(25.0)
    line = s.burst_line()
    assert line is not None and "28 in 2 second(s) of mission time, t = 6-9 s" in line
    assert "the worst, t = 6-7 s, had 25 late (of 50 periods a second" in line
    assert "150% of the period wall, 75% CPU" in line
    d = s.to_dict()
    assert d["late_by_second"] == {"6": 25, "8": 3} and d["worst_second_s"] == 6
    json.dumps(d)  # metrics.json takes it as it is
    quiet = TickBudget(0.02)
    quiet.add(0.005)
    assert quiet.summary().burst_line() is None and quiet.summary().cpu_median_pct is None

