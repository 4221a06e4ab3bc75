"""Per-vehicle link health, judged on telemetry time so that lockstep runs stay deterministic.

A vehicle is lost when the fleet's telemetry clock has moved on by more than the timeout since
that vehicle's newest sample. A wall-clock check on top catches the case where every vehicle
(or the link itself) goes silent, when there is no telemetry clock left to read.

The wall clock is the caller's: in real time the monotonic clock; in lockstep only the time the
loop spent waiting for telemetry (`ControlLoop`), so a loop held up elsewhere (a busy recorder, a
starved core) is not taken for a silent link, while a link that stays silent still is: every
lockstep wait for a step that does not come counts in full.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["LinkHealth"]


@dataclass
class LinkHealth:
    n_vehicles: int
    timeout_s: float
    last_sample_t_s: np.ndarray = field(init=False)  # (N,) mission time of each newest sample
    last_wall_s: float = field(init=False, default=-np.inf)
    lost: np.ndarray = field(init=False)  # (N,) bool, sticky: a lost vehicle stays out of the formation

    def __post_init__(self) -> None:
        self.last_sample_t_s = np.full(self.n_vehicles, np.nan)
        self.lost = np.zeros(self.n_vehicles, dtype=bool)

    def saw(self, mask: np.ndarray, t_s: np.ndarray, wall_s: float) -> None:
        """Vehicles in `mask` delivered samples stamped `t_s` (mission time, per vehicle), at `wall_s`
        on the caller's wall clock (see the module docstring)."""
        sampled = np.count_nonzero(mask)
        if sampled == len(mask):  # every vehicle (the usual lockstep tick): the same values, without gathers
            np.fmax(self.last_sample_t_s, t_s, out=self.last_sample_t_s)
        elif sampled:
            self.last_sample_t_s[mask] = np.fmax(self.last_sample_t_s[mask], t_s[mask])
        if sampled:
            self.last_wall_s = wall_s

    def silent(self) -> np.ndarray:
        """(N,) bool: vehicles whose newest sample is older than the timeout on the fleet's clock."""
        # fmax skips NaN (never heard): nanmax's value, without its Python-level dispatch
        t = self.last_sample_t_s
        fleet_t = np.fmax.reduce(t) if np.count_nonzero(np.isfinite(t)) else np.nan
        stale = (fleet_t - self.last_sample_t_s) > self.timeout_s
        return stale | (np.isnan(self.last_sample_t_s) & np.isfinite(fleet_t) & (fleet_t > self.timeout_s))

    def _none_silent(self) -> bool:
        """True when `silent()` is certainly all False, in two reductions (the usual tick): the oldest
        newest sample is within the timeout of the fleet's clock (x - a <= x - b for a >= b in floating
        point, so the oldest is the only one to test). A vehicle never heard (NaN) or a non-finite
        time makes the difference NaN or Inf, so False: `silent()` decides."""
        t = self.last_sample_t_s
        return not len(t) or bool(np.maximum.reduce(t) - np.minimum.reduce(t) <= self.timeout_s)

    def check(self, wall_s: float) -> np.ndarray:
        """Update and return the vehicles newly lost (N,) bool; `wall_s` on the clock `saw` got."""
        if wall_s - self.last_wall_s > self.timeout_s and np.isfinite(self.last_wall_s):
            stale = np.ones(self.n_vehicles, dtype=bool)  # nothing from anyone: the link is down
        elif self._none_silent():
            return np.zeros(self.n_vehicles, dtype=bool)
        else:
            stale = self.silent()
        newly = stale & ~self.lost
        self.lost |= stale
        return newly

    @property
    def active(self) -> np.ndarray:
        return ~self.lost
