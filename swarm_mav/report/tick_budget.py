"""The control loop's tick budget: how much of each control period the tick's work used.

A real-time `run` at 50 Hz has 20 ms per tick. The loop hands `TickBudget.add` the seconds each
tick's work took (fold the samples, the flight core, send, record, the watch: everything from
the tick's wake-up but the wait for the next one). The summary reports the median and the 99th
percentile as a percentage of the period, the worst tick, and the late ticks (a tick that
started more than one period after its due time). Pure: the caller owns the clock.
"""

from __future__ import annotations

from dataclasses import dataclass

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

    def to_dict(self) -> dict[str, float | int]:
        return {"ticks": self.ticks, "period_s": self.period_s, "median_pct": self.median_pct,
                "p99_pct": self.p99_pct, "max_pct": self.max_pct, "late_ticks": self.late_ticks,
                "periods": self.periods, "late_fraction": self.late_fraction}


class TickBudget:
    """Seconds of work per tick, kept in a growing array (no allocation per tick once warm)."""

    def __init__(self, period_s: float, capacity: int = 4096) -> None:
        if not period_s > 0:
            raise ValueError(f"the control period must be > 0 s, got {period_s}")
        self.period_s = float(period_s)
        self._used = np.zeros(max(1, int(capacity)))
        self._n = 0

    def add(self, used_s: float) -> None:
        if self._n == self._used.size:
            self._used = np.concatenate([self._used, np.zeros(self._used.size)])
        self._used[self._n] = used_s
        self._n += 1

    @property
    def used_s(self) -> np.ndarray:
        return self._used[:self._n]

    def summary(self, late_ticks: int = 0, periods: int = 0) -> BudgetSummary:
        """late_ticks, periods: counted by the loop (a period whose tick started more than one period
        late or never ran; the control periods of wall time)."""
        if self._n == 0:
            return BudgetSummary(0, self.period_s, 0.0, 0.0, 0.0, late_ticks, periods)
        pct = 100.0 * self.used_s / self.period_s
        return BudgetSummary(self._n, self.period_s, float(np.median(pct)), float(np.percentile(pct, 99)),
                             float(pct.max()), late_ticks, periods)
