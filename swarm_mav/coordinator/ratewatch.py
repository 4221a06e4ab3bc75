"""Is the real-time loop keeping up? Said early, with the achieved rate and what to do.

The vehicles' clock, not the wall clock, is what matters: a tick every 1 / control_rate_hz of
vehicle time is what the certificate checked, and the autopilot drops out of offboard control when
setpoints stop for longer than its timeout (PX4 needs them above 2 Hz and fails safe after
COM_OF_LOSS_T; ArduCopter's GUIDED stops after GUID_TIMEOUT, 3 s). `RateWatch` looks at how much
vehicle time passes per tick over a window of vehicle time, and gives one warning line when a tick
takes longer than SLOW_FACTOR periods, and one (worse) when it comes close to the setpoint timeout.
A loop ticks only on a new position sample: where the ticks come at the mission's telemetry rate,
below its control rate, the warning names link.telemetry_rate_hz rather than the loop's speed.
Pure: the caller passes the times in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["RateWatch", "speedup_warning", "SETPOINT_TIMEOUT_S", "SLOW_FACTOR", "WINDOW_S"]

SETPOINT_TIMEOUT_S = {"px4": 0.5, "ardupilot": 3.0}  # longest setpoint interval an autopilot accepts
SLOW_FACTOR = 2.0  # a tick per more than 2 control periods of vehicle time: the loop falls behind
WINDOW_S = 1.0  # vehicle time over which the tick interval is averaged
TIMEOUT_FRACTION = 0.5  # warn once the interval reaches half the autopilot's timeout


def speedup_warning(speedup: float, control_rate_hz: float, autopilot: str, stream_period_s: float) -> str | None:
    """Said before anything flies: the loop and the station's setpoint stream are paced in wall time,
    so with the built-in mock at --speedup K a setpoint goes out every K / control_rate_hz of vehicle
    time (and every K x stream_period_s while the phases wait). Near the autopilot's setpoint timeout
    the vehicles will refuse offboard control or fail safe: say so with the numbers and what to do."""
    timeout = SETPOINT_TIMEOUT_S.get(autopilot, 0.5)
    base = max(1.0 / control_rate_hz, stream_period_s)
    every = speedup * base
    if every < TIMEOUT_FRACTION * timeout:
        return None
    fate = ("they will refuse offboard control or fail safe" if every >= timeout else
            "close to it: on a loaded machine they will fail safe")
    safe = max(1, math.ceil(TIMEOUT_FRACTION * timeout / base) - 1)
    return (f"--speedup {speedup:g}: the loop is paced in wall time, so the vehicles get a setpoint only every "
            f"{every:.2g} s of their time, against the {autopilot} setpoint timeout of {timeout:g} s; {fate}; "
            f"use --lockstep (as fast as the machine allows, and deterministic) or --speedup {safe} or less")


@dataclass
class RateWatch:
    period_s: float  # 1 / control_rate_hz
    timeout_s: float  # the tightest setpoint timeout among the fleet's autopilots
    hint: str = "a lower --speedup, or --lockstep"
    telemetry_hz: float | None = None  # the mission's link.telemetry_rate_hz
    _t0: float | None = None  # vehicle time at the window start
    _wall0: float = 0.0
    _ticks0: int = 0
    warned_slow: bool = False
    warned_timeout: bool = False

    def tick(self, t_s: float, wall_s: float, ticks: int) -> str | None:
        """Call after each tick with the vehicle (mission) time, the wall time and the tick count;
        returns a warning line at most twice per flight, else None."""
        if self._t0 is None:
            self._t0, self._wall0, self._ticks0 = t_s, wall_s, ticks
            return None
        span = t_s - self._t0
        n = ticks - self._ticks0
        if span < WINDOW_S or n <= 0:
            return None
        interval = span / n
        wall_rate = n / (wall_s - self._wall0) if wall_s > self._wall0 else float("inf")
        clock = span / (wall_s - self._wall0) if wall_s > self._wall0 else float("inf")
        self._t0, self._wall0, self._ticks0 = t_s, wall_s, ticks
        needed = clock / self.period_s  # wall-time tick rate this vehicle clock needs
        said = (f"the control loop achieved {wall_rate:.0f} Hz of the {needed:.0f} Hz it needs "
                f"({1 / self.period_s:g} Hz of vehicle time, whose clock runs {clock:.2g}x wall time): "
                f"a setpoint every {interval:.3g} s of vehicle time")
        if interval >= TIMEOUT_FRACTION * self.timeout_s and not self.warned_timeout:
            self.warned_timeout = self.warned_slow = True
            return (f"{said}, near the autopilot's {self.timeout_s:g} s setpoint timeout: vehicles will fail "
                    f"safe out of the formation; use {self.hint}")
        sample_s = 1.0 / self.telemetry_hz if self.telemetry_hz else 0.0
        if sample_s > self.period_s and 0.8 * sample_s <= interval <= 1.25 * sample_s and not self.warned_slow:
            self.warned_slow = True
            return (f"the control loop ticks on each new position sample, and they come every {interval:.3g} s "
                    f"of vehicle time (link.telemetry_rate_hz {self.telemetry_hz:g}), not every {self.period_s:g} s "
                    f"(control_rate_hz {1 / self.period_s:g}): raise link.telemetry_rate_hz to the control rate, "
                    f"or lower control_rate_hz")
        if interval >= SLOW_FACTOR * self.period_s and not self.warned_slow:
            self.warned_slow = True
            return f"{said}, not the certified {self.period_s:g} s; use {self.hint}"
        return None
