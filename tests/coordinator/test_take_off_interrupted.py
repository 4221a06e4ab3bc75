"""Ctrl-C after the take-off was accepted but before the vehicles left the ground (PX4 spools up
for 2.5 s): the vehicles must land and disarm, not finish the take-off and loiter armed.

The stop request is raised by the station's own stop predicate at the moment the first NAV_TAKEOFF
is acknowledged and every vehicle is still below 0.3 m (the window the bug lived in), so the
test is deterministic; everything else is the real run against the mock over UDP."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.coordinator import run as run_module
from swarm_mav.coordinator.station import Station
from swarm_mav.link.masks import MAV_CMD
from swarm_mav.record.reader import open_record

HEARTBEAT = 0


def test_ctrl_c_while_spooling_up_lands_and_disarms(fly, mission_file, monkeypatch) -> None:
    real_take_off = run_module.take_off
    seen: dict[str, bool] = {}

    def take_off(station: Station, *args: Any, **kw: Any) -> None:
        def stop() -> bool:
            accepted = any(station.fleet.get(s).acks.get(MAV_CMD["NAV_TAKEOFF"]) is not None for s in station.sysids)
            low = all(not station.altitude_m(s) > 0.3 for s in station.sysids)
            if accepted and low:
                seen["stopped_low"] = True
            return accepted

        station._stop_requested = stop  # the operator's Ctrl-C, at the moment of the window
        real_take_off(station, *args, **kw)

    monkeypatch.setattr(run_module, "take_off", take_off)
    summary, progress, out = fly(mission_file("paper_formation", {"duration_s": 4.0}), lockstep=True)
    assert seen.get("stopped_low"), "the stop did not come before lift-off: the test missed its window"
    assert summary.reason == "interrupted", summary.text()
    assert summary.end_problems == [], summary.end_problems  # before: "Disarming denied: not landed"
    mav = mavlink2.MAVLink(None)
    last: dict[int, Any] = {}
    with open_record(out / "run.mcap") as rec:
        for direction, _sysid, _t_ns, data in rec.raw_frames():
            if direction != "in":
                continue
            m = mav.decode(bytearray(data))
            if m.get_msgId() == HEARTBEAT and m.get_srcComponent() == 1:
                last[m.get_srcSystem()] = m
    assert sorted(last) == [1, 2, 3, 4, 5, 6]
    assert all(not m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED for m in last.values())  # all disarmed
