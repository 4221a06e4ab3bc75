"""RateWatch: the early warning of a real-time loop that cannot keep the autopilot's rate (issue 9, item 7)."""

from __future__ import annotations

from swarm_mav.coordinator.ratewatch import RateWatch


def _fly(watch: RateWatch, wall_hz: float, clock: float, seconds: float) -> list[tuple[float, str]]:
    """Ticks at wall_hz, the vehicles' clock running `clock` x wall time; (vehicle time, warning)."""
    out = []
    for k in range(int(seconds * wall_hz)):
        wall = k / wall_hz
        line = watch.tick(wall * clock, wall, k)
        if line:
            out.append((wall * clock, line))
    return out


def test_the_issue_case_is_said_within_the_first_vehicle_seconds() -> None:
    # paper_flocking --speedup 10 on a loaded machine: 24 Hz of the 500 Hz needed, PX4 vehicles
    said = _fly(RateWatch(period_s=0.02, timeout_s=0.5), wall_hz=24, clock=10.0, seconds=3)
    assert len(said) == 1
    t, line = said[0]
    assert t <= 1.5  # before the 1.7 s at which the mock's vehicles failed safe
    assert "achieved 24 Hz of the 500 Hz" in line and "0.417 s" in line
    assert "setpoint timeout" in line and "--lockstep" in line and "--speedup" in line


def test_a_loop_that_keeps_up_says_nothing() -> None:
    assert _fly(RateWatch(period_s=0.02, timeout_s=0.5), wall_hz=50, clock=1.0, seconds=5) == []
    assert _fly(RateWatch(period_s=0.02, timeout_s=0.5), wall_hz=480, clock=10.0, seconds=2) == []


def test_slow_but_within_the_timeout_is_one_milder_warning() -> None:
    said = _fly(RateWatch(period_s=0.02, timeout_s=3.0), wall_hz=15, clock=1.0, seconds=6)
    assert len(said) == 1
    assert "not the certified 0.02 s" in said[0][1] and "setpoint timeout" not in said[0][1]


def test_ticks_at_the_telemetry_rate_name_the_telemetry_not_the_loop() -> None:
    # control 50 Hz, telemetry 20 Hz: the loop keeps up, but it can tick only on a new sample
    said = _fly(RateWatch(period_s=0.02, timeout_s=0.5, telemetry_hz=20.0), wall_hz=20, clock=1.0, seconds=3)
    assert len(said) == 1
    line = said[0][1]
    assert "link.telemetry_rate_hz 20" in line and "every 0.05 s" in line and "--lockstep" not in line
    # the same ticks without a mission telemetry rate below the control rate: the loop is the cause
    said = _fly(RateWatch(period_s=0.02, timeout_s=0.5, telemetry_hz=50.0), wall_hz=20, clock=1.0, seconds=3)
    assert len(said) == 1 and "--lockstep" in said[0][1]


def test_speedup_warning_against_each_autopilots_timeout() -> None:
    from swarm_mav.coordinator.ratewatch import speedup_warning

    # the loop at 50 Hz of wall time, the station's stream at 20 Hz: K x 0.05 s of vehicle time
    assert speedup_warning(4, 50.0, "px4", 0.05) is None  # 0.2 s, under half of PX4's 0.5 s
    mild = speedup_warning(5, 50.0, "px4", 0.05)
    assert mild is not None and "close to it" in mild and "--speedup 4 or less" in mild
    hard = speedup_warning(10, 50.0, "px4", 0.05)
    assert hard is not None and "will refuse offboard control or fail safe" in hard
    assert speedup_warning(20, 50.0, "ardupilot", 0.05) is None  # 1 s, under half of GUID_TIMEOUT's 3 s
    assert speedup_warning(40, 50.0, "ardupilot", 0.05) is not None
