"""Rates a link and an autopilot can take: the warnings `check` prints before anything flies.

- Setpoint rate. PX4 leaves OFFBOARD when setpoints arrive slower than 2 Hz; its multicopter
  position controller, and ArduCopter's GUIDED mode, use a new setpoint at most once per control
  cycle (a few hundred Hz), so a faster stream only costs link and CPU. A ground station must also
  keep the rate up: a loop that falls short of it flies a different sampled system than the one
  the certificate checked.
- Telemetry rate. A control rate above the telemetry rate ticks between position samples, on
  stale positions.
- Link capacity. With ``link.baud`` or ``link.bandwidth_bytes_s`` the budget of
  `swarm_mav.link.budget` applies (an error for real vehicles, at `run --connect`).
"""

from __future__ import annotations

from typing import Any

__all__ = ["rate_warnings", "mission_rate_warnings", "PX4_OFFBOARD_MIN_HZ", "AUTOPILOT_MAX_SETPOINT_HZ"]

PX4_OFFBOARD_MIN_HZ = 2.0
AUTOPILOT_MAX_SETPOINT_HZ = 400.0  # ArduCopter's main loop; PX4's position control runs no faster


def rate_warnings(n_vehicles: int, *, control_rate_hz: float, telemetry_rate_hz: float,
                  baud: int | None = None, bandwidth_bytes_s: float | None = None) -> list[str]:
    """One line per rate that the autopilots or the link will not take as the mission asks."""
    out: list[str] = []
    if control_rate_hz > AUTOPILOT_MAX_SETPOINT_HZ:
        out.append(f"control_rate_hz {control_rate_hz:g} is beyond what an autopilot takes: PX4's position "
                   f"control and ArduCopter's GUIDED mode use at most one setpoint per control cycle "
                   f"(<= {AUTOPILOT_MAX_SETPOINT_HZ:g} Hz), and a ground station must keep the whole rate up for "
                   f"{n_vehicles} vehicles; 20-100 Hz is usual")
    if control_rate_hz < PX4_OFFBOARD_MIN_HZ:
        out.append(f"control_rate_hz {control_rate_hz:g} is below the {PX4_OFFBOARD_MIN_HZ:g} Hz that PX4 needs "
                   f"to stay in OFFBOARD (it fails safe after COM_OF_LOSS_T); ArduPilot's GUID_TIMEOUT "
                   f"(3 s by default) stops the vehicle too")
    if telemetry_rate_hz < control_rate_hz:
        out.append(f"link.telemetry_rate_hz {telemetry_rate_hz:g} is below control_rate_hz {control_rate_hz:g}: "
                   f"ticks between two position samples act on stale positions")
    if baud or bandwidth_bytes_s:
        from swarm_mav.link.budget import link_budget

        budget = link_budget(n_vehicles, control_rate_hz=control_rate_hz, telemetry_rate_hz=telemetry_rate_hz,
                             baud=baud, bandwidth_bytes_s=bandwidth_bytes_s)
        if budget.warning:
            out.append(budget.message())
    return out


def mission_rate_warnings(mission: Any) -> list[str]:
    """`rate_warnings` for a parsed Mission: what `check` prints and `run` says before it connects."""
    return rate_warnings(mission.n_vehicles, control_rate_hz=mission.control_rate_hz,
                         telemetry_rate_hz=mission.link.telemetry_rate_hz, baud=mission.link.baud,
                         bandwidth_bytes_s=mission.link.bandwidth_bytes_s)
