"""The flight phases before and after formation control, per autopilot flavour.

Sequences (docs/autopilots.md §3-§4, measured on PX4 1.18 SIH and ArduCopter SITL):
- PX4: stream setpoints, switch to OFFBOARD while still disarmed to prove the vehicle accepts it
  (so a refusal arms nothing), back to AUTO_LOITER, arm, NAV_TAKEOFF, wait for the altitude
  (about 7 s to 2 m on SIH), stream a zero-velocity hold, OFFBOARD again.
- ArduPilot: GUIDED (confirmed from the heartbeat: it ACKs during boot and then reverts), arm
  (retried while it reports PreArm failures), NAV_TAKEOFF, wait for the altitude.
Every command is re-sent until the heartbeat (or the altitude) confirms it, up to a timeout.
"""

from __future__ import annotations

import time
from collections.abc import Iterable

import numpy as np

from swarm_mav.coordinator.station import Station
from swarm_mav.errors import LinkTimeout, SwarmMavError
from swarm_mav.link.events import SetpointBatch
from swarm_mav.link.masks import MAV_CMD, role_mode, type_mask_for

CLASH_LISTEN_SAMPLES = 30  # positions per vehicle before the duplicate-sysid check (0.6 s at 50 Hz)
CLASH_LISTEN_S = 3.0

__all__ = ["identify", "listen_for_clashes", "take_off", "enter_offboard", "end_flight", "hold_batch", "MSG_ID"]

# MAVLink message ids (common.xml)
MSG_ID = {"LOCAL_POSITION_NED": 32, "GLOBAL_POSITION_INT": 33, "HOME_POSITION": 242,
          "GPS_GLOBAL_ORIGIN": 49, "EXTENDED_SYS_STATE": 245, "AUTOPILOT_VERSION": 148,
          "ATTITUDE": 30, "SYS_STATUS": 1}
UNREAD_STREAMS = ("ATTITUDE", "SYS_STATUS")  # streamed by default, read by no part of the station

ARRIVED_FRACTION = 0.9  # take-off is done at 90% of the target altitude
DISARM_REFUSED_S = 3.0  # a vehicle still armed this long after a disarm on the ground is landed instead
MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS = 0, 5
LANDED_IN_AIR, LANDED_TAKEOFF = 2, 3  # MAV_LANDED_STATE


def hold_batch(station: Station, sysids: list[int]) -> SetpointBatch:
    """Zero velocity for every vehicle: what PX4 needs streamed before OFFBOARD, and a safe hold.

    In acceleration-only offboard a vehicle keeps whatever velocity it has, so the first thing a
    vehicle sees in offboard is a velocity target of zero (docs/autopilots.md §3, PX4 SIH)."""
    flavours = [station.fleet.get(s).autopilot for s in sysids]
    masks = [type_mask_for(f, "velocity_only") for f in flavours]
    return SetpointBatch.make(sysids, masks, velocity=np.zeros((len(sysids), 3)))


def identify(station: Station, *, telemetry_rate_hz: float, timeout_s: float, few_streams: bool = False) -> None:
    """Ask for the streams and for each vehicle's origin, and wait until every origin is known.

    few_streams (a swarm of several networks): also stop the streams the station never reads and
    slow GLOBAL_POSITION_INT to 1 Hz. At 1,000 vehicles PX4's default ATTITUDE and SYS_STATUS alone
    are 11,000 frames a second that every vehicle encodes and the station checks and drops."""
    for s in station.sysids:
        station.link.set_message_interval(s, MSG_ID["LOCAL_POSITION_NED"], telemetry_rate_hz)
        station.link.set_message_interval(s, MSG_ID["GLOBAL_POSITION_INT"], 1.0 if few_streams else 5.0)
        station.link.set_message_interval(s, MSG_ID["EXTENDED_SYS_STATE"], 2.0)
        if few_streams:
            for name in UNREAD_STREAMS:
                station.link.set_message_interval(s, MSG_ID[name], 0.0)  # 0: off (interval -1)
        station.link.request_message(s, MSG_ID["HOME_POSITION"])
        station.link.request_message(s, MSG_ID["GPS_GLOBAL_ORIGIN"])

    def ready(s: int) -> bool:
        return station.fleet.get(s).local_origin is not None and s in station.latest

    def ask(s: int) -> None:
        station.link.request_message(s, MSG_ID["HOME_POSITION"])
        station.link.request_message(s, MSG_ID["GPS_GLOBAL_ORIGIN"])
        station.link.set_message_interval(s, MSG_ID["LOCAL_POSITION_NED"], telemetry_rate_hz)

    station.wait_for(ready, station.sysids, timeout_s=timeout_s, resend=ask, patient=True,
                     what="waiting for HOME_POSITION / GPS_GLOBAL_ORIGIN and LOCAL_POSITION_NED")


def listen_for_clashes(station: Station, *, samples: int = CLASH_LISTEN_SAMPLES, max_s: float = CLASH_LISTEN_S) -> None:
    """Listen until every vehicle has sent `samples` positions (or max_s of wall time), so that two
    vehicles behind one system id have shown their two boot clocks and addresses before arming."""
    deadline = time.monotonic() + max_s
    while time.monotonic() < deadline:
        if all(station.clocks.arrivals.get(s, 0) >= samples for s in station.sysids):
            return
        station.pump(0.02)


def _set_mode(station: Station, sysids: Iterable[int], role: str, timeout_s: float, patient: bool = False) -> None:
    sysids = list(sysids)
    want = {s: role_mode(station.fleet.get(s).autopilot, role) for s in sysids}
    for s in sysids:
        station.link.set_mode(s, want[s])
    station.wait_for(lambda s: station.fleet.get(s).mode == want[s], sysids, timeout_s=timeout_s,
                     resend=lambda s: station.link.set_mode(s, want[s]), command=MAV_CMD["DO_SET_MODE"],
                     patient=patient, what=f"switching to {role} ({', '.join(sorted(set(want.values())))})")


def _arm(station: Station, sysids: list[int], timeout_s: float) -> None:
    for s in sysids:
        station.link.arm(s)
    # Retried every second while the vehicle reports PreArm failures (its EKF settling).
    station.wait_for(lambda s: station.fleet.get(s).armed, sysids, timeout_s=timeout_s,
                     resend=station.link.arm, command=MAV_CMD["COMPONENT_ARM_DISARM"], what="arming", patient=True)


def take_off(station: Station, altitude_m: float, *, arm_timeout_s: float, climb_timeout_s: float,
             mode_timeout_s: float) -> None:
    """Arm and climb every vehicle to `altitude_m` above its home, the right way per flavour."""
    px4 = [s for s in station.sysids if station.fleet.get(s).autopilot == "px4"]
    apm = [s for s in station.sysids if station.fleet.get(s).autopilot != "px4"]
    if apm:
        # GUIDED before arming (ArduCopter). During boot it is ACKed and reverted until the EKF
        # settles (20-45 s on real SITL), so this waits as long as arming may.
        _set_mode(station, apm, "offboard", max(mode_timeout_s, arm_timeout_s), patient=True)
    if px4:
        # Prove OFFBOARD is accepted while nothing is armed: a refusal here leaves all on the ground.
        # (PX4 vehicles only: a GUIDED ArduCopter would take the zero velocity over its take-off)
        station.start_stream(hold_batch(station, px4))
        _set_mode(station, px4, "offboard", mode_timeout_s)
        _set_mode(station, px4, "hold", mode_timeout_s)
    _arm(station, station.sysids, arm_timeout_s)
    for s in station.sysids:
        station.link.takeoff(s, altitude_m)

    def climbed(s: int) -> bool:
        return station.altitude_m(s) >= ARRIVED_FRACTION * altitude_m

    def resend(s: int) -> None:
        # Only a take-off that shows no sign of having started is sent again (its ACK may simply
        # have been lost): a second NAV_TAKEOFF during the climb can restart or stop it.
        if not _take_off_started(station, s):
            station.link.takeoff(s, altitude_m)

    station.wait_for(climbed, station.sysids, timeout_s=climb_timeout_s, what=f"climbing to {altitude_m:g} m",
                resend=resend, retry_s=2.0, command=MAV_CMD["NAV_TAKEOFF"])


def enter_offboard(station: Station, *, mode_timeout_s: float) -> None:
    """Start the zero-velocity hold stream, then OFFBOARD (PX4) / confirm GUIDED (ArduPilot)."""
    station.start_stream(hold_batch(station, station.sysids))
    _set_mode(station, station.sysids, "offboard", mode_timeout_s)


def end_flight(station: Station, sysids: list[int], action: str, *, timeout_s: float) -> list[str]:
    """Hold or land every listed vehicle and stop streaming. Returns problems (never raises):
    this runs on the way out, after Ctrl-C or a fault, and must try every vehicle."""
    station.stop_stream()
    problems: list[str] = []
    role = "land" if action == "land" else "hold"
    try:
        _set_mode(station, sysids, role, timeout_s)
    except SwarmMavError as exc:
        problems.append(str(exc))
        if role == "hold":  # a vehicle that will not hold is landed instead
            try:
                fleet = station.fleet
                stubborn = [s for s in sysids if fleet.get(s).mode != role_mode(fleet.get(s).autopilot, "hold")]
                _set_mode(station, stubborn, "land", timeout_s)
            except SwarmMavError as exc2:
                problems.append(str(exc2))
    return problems


def _take_off_started(station: Station, s: int) -> bool:
    """Has vehicle s begun its take-off (accepted, in AUTO_TAKEOFF, in the air or off the ground)?"""
    v = station.fleet.get(s)
    return (v.acks.get(MAV_CMD["NAV_TAKEOFF"]) in (MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS)
            or v.mode == "AUTO_TAKEOFF" or v.landed_state in (LANDED_IN_AIR, LANDED_TAKEOFF)
            or station.altitude_m(s) > 0.2)


def disarm_on_ground(station: Station, sysids: list[int], *, timeout_s: float) -> list[str]:
    """After a refusal before or during take-off: land what flies, disarm what is armed.

    A vehicle whose take-off may have begun is refused a disarm while it is still on the ground
    (spooling up, below 0.3 m: "not landed"), and left alone it would finish the take-off and
    loiter, armed. So what refuses the disarm for DISARM_REFUSED_S lands too, and disarms after."""
    station.stop_stream()
    problems: list[str] = []
    armed = [s for s in sysids if station.fleet.get(s).armed]
    flying = [s for s in armed if station.altitude_m(s) > 0.3 or _take_off_started(station, s)]
    try:
        if flying:
            _set_mode(station, flying, "land", timeout_s)
        for s in armed:
            station.link.disarm(s)
        ground = [s for s in armed if s not in flying]
        try:
            _disarmed(station, ground, min(timeout_s, DISARM_REFUSED_S))
        except LinkTimeout:
            _set_mode(station, [s for s in ground if station.fleet.get(s).armed], "land", timeout_s)
        _disarmed(station, armed, timeout_s)
    except (LinkTimeout, SwarmMavError) as exc:
        problems.append(str(exc))
    return problems


def _disarmed(station: Station, sysids: list[int], timeout_s: float) -> None:
    station.wait_for(lambda s: not station.fleet.get(s).armed, sysids, timeout_s=timeout_s,
                     resend=station.link.disarm, what="disarming after the refusal")
