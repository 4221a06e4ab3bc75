"""The control loop's tick budget: how much of each control period the tick's work used.

A real-time `run` at 50 Hz has 20 ms per tick. The loop hands `TickBudget.add` the seconds each
tick's work took (fold the samples, the flight core, send, record, the watch: everything from
the tick's wake-up but the wait for the next one). The summary reports the median and the 99th
percentile as a percentage of the period, the worst tick, and the late ticks (a tick that
started more than one period after its due time). Pure: the caller owns the clock.

Late ticks at scale come in bursts (a 1,000-vehicle mission is late while its safety filter works
hardest), so the loop also says when each late period fell (`late`, by mission time) and what CPU
each tick's thread used (`add`'s cpu_s): the summary names the seconds with late periods and the
worst of them, with the ticks' own CPU there. CPU near the period means the work does not fit;
CPU well under the wall time means the tick waited for a core (other processes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["BudgetSummary", "TickBudget", "MAX_LATE_FRACTION"]

MAX_LATE_FRACTION = 0.01  # more late ticks than this: the machine does not keep up


@dataclass(frozen=True)
class BudgetSummary:
    ticks: int
    period_s: float
    median_pct: float  # of the period
    p99_pct: float
    max_pct: float
    late_ticks: int
    periods: int = 0  # control periods of wall time (late ticks count periods, ticked or skipped)
    late_by_second: tuple[tuple[int, int], ...] = ()  # (second of mission time, late periods in it), in time order
    cpu_median_pct: float | None = None  # the ticks' own thread CPU, of the period
    worst_second_cpu_pct: float | None = None  # mean tick CPU in the worst second, of the period
    worst_second_wall_pct: float | None = None  # mean tick work (wall) in the worst second, of the period

    @property
    def late_fraction(self) -> float:
        whole = max(self.periods, self.ticks)
        return self.late_ticks / whole if whole else 0.0

    def line(self) -> str:
        """One line for the run summary."""
        if not self.ticks:
            return "tick budget: no ticks"
        warn = (f" -- more than {100 * MAX_LATE_FRACTION:g}% late: this machine does not keep up at "
                f"{1 / self.period_s:g} Hz" if self.late_fraction > MAX_LATE_FRACTION else "")
        whole = max(self.periods, self.ticks)
        return (f"tick budget ({1000 * self.period_s:g} ms period): median {self.median_pct:.1f}%, "
                f"p99 {self.p99_pct:.1f}%, max {self.max_pct:.0f}%; late {self.late_ticks} of {whole} "
                f"({100 * self.late_fraction:.2f}%){warn}")

    @property
    def worst_second(self) -> tuple[int, int] | None:
        """(second of mission time, late periods) of the second with the most late periods."""
        return max(self.late_by_second, key=lambda sc: sc[1]) if self.late_by_second else None

    def burst_line(self) -> str | None:
        """Where the late periods fell (None without any): the seconds, and the worst one."""
        worst = self.worst_second
        if worst is None:
            return None
        first, last = self.late_by_second[0][0], self.late_by_second[-1][0]
        per_s = round(1.0 / self.period_s)
        text = (f"late periods: {self.late_ticks} in {len(self.late_by_second)} second(s) of mission time, "
                f"t = {first}-{last + 1} s; the worst, t = {worst[0]}-{worst[0] + 1} s, had {worst[1]} late "
                f"(of {per_s} periods a second; more: the loop fell behind by seconds there)")
        if self.worst_second_cpu_pct is not None and self.worst_second_wall_pct is not None:
            text += (f" (its ticks' work: {self.worst_second_wall_pct:.0f}% of the period wall, "
                     f"{self.worst_second_cpu_pct:.0f}% CPU)")
        return text

    def to_dict(self) -> dict[str, Any]:
        worst = self.worst_second
        return {"ticks": self.ticks, "period_s": self.period_s, "median_pct": self.median_pct,
                "p99_pct": self.p99_pct, "max_pct": self.max_pct, "late_ticks": self.late_ticks,
                "periods": self.periods, "late_fraction": self.late_fraction, "cpu_median_pct": self.cpu_median_pct,
                "late_by_second": {str(sec): n for sec, n in self.late_by_second},
                "worst_second_s": None if worst is None else worst[0],
                "worst_second_cpu_pct": self.worst_second_cpu_pct,
                "worst_second_wall_pct": self.worst_second_wall_pct}


class TickBudget:
    """Seconds of work per tick, kept in growing arrays (no allocation per tick once warm)."""

    def __init__(self, period_s: float, capacity: int = 4096) -> None:
        if not period_s > 0:
            raise ValueError(f"the control period must be > 0 s, got {period_s}")
        self.period_s = float(period_s)
        self._used = np.zeros((3, max(1, int(capacity))))  # wall s, CPU s (NaN: not measured), mission t_s
        self._n = 0
        self._late: dict[int, int] = {}  # second of mission time -> late periods

    def add(self, used_s: float, cpu_s: float | None = None, t_s: float | None = None) -> None:
        """One tick's work: wall seconds, and optionally its thread's CPU seconds and mission time."""
        if self._n == self._used.shape[1]:
            self._used = np.concatenate([self._used, np.zeros_like(self._used)], axis=1)
        self._used[:, self._n] = (used_s, np.nan if cpu_s is None else cpu_s, np.nan if t_s is None else t_s)
        self._n += 1

    def late(self, t_s: float, periods: int = 1) -> None:
        """`periods` late periods at mission time t_s (the last tick's)."""
        sec = int(np.floor(max(t_s, 0.0)))
        self._late[sec] = self._late.get(sec, 0) + int(periods)

    @property
    def used_s(self) -> np.ndarray:
        return self._used[0, :self._n]

    def _worst_second(self, sec: int) -> tuple[float | None, float | None]:
        """Mean wall and CPU (% of the period) of the ticks in second `sec` of mission time."""
        wall, cpu, t = self._used[:, :self._n]
        here = (t >= sec) & (t < sec + 1)
        if not here.any():
            return None, None
        c = cpu[here]
        cpu_pct = None if np.isnan(c).any() else float(100.0 * c.mean() / self.period_s)
        return float(100.0 * wall[here].mean() / self.period_s), cpu_pct

    def summary(self, late_ticks: int = 0, periods: int = 0) -> BudgetSummary:
        """late_ticks, periods: counted by the loop (a period whose tick started more than one period
        late or never ran; the control periods of wall time)."""
        if self._n == 0:
            return BudgetSummary(0, self.period_s, 0.0, 0.0, 0.0, late_ticks, periods)
        pct = 100.0 * self.used_s / self.period_s
        cpu = self._used[1, :self._n]
        by_second = tuple(sorted(self._late.items()))
        wall_w = cpu_w = None
        if by_second:
            wall_w, cpu_w = self._worst_second(max(by_second, key=lambda sc: sc[1])[0])
        cpu_median = None if np.isnan(cpu).any() else float(100.0 * np.median(cpu) / self.period_s)
        return BudgetSummary(self._n, self.period_s, float(np.median(pct)), float(np.percentile(pct, 99)),
                             float(pct.max()), late_ticks, periods, late_by_second=by_second,
                             cpu_median_pct=cpu_median, worst_second_cpu_pct=cpu_w, worst_second_wall_pct=wall_w)
