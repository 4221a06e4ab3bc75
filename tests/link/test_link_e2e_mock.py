"""Both backends end to end against sitl_mock over real UDP: discover, arm (confirmed from the
heartbeat), take off, offboard, setpoints move the vehicle, hold."""

import os

os.environ.setdefault("MAVLINK20", "1")

import time

import numpy as np
import pytest

sitl_mock = pytest.importorskip("sitl_mock", reason="sitl_mock is not available")
from sitl_mock import MockConfig, MockFleet, free_udp_ports  # noqa: E402
from swarm_mav.link import (  # noqa: E402
    CommandAck,
    Geodetic,
    MissionFrame,
    Origin,
    SetpointBatch,
    open_link,
    role_mode,
    type_mask_for,
    wait_heartbeats,
)


def run_until(link, cond, timeout_s, what, each=None):
    """Poll the link until cond(state) is true; each() runs every round (e.g. streaming setpoints)."""
    deadline = time.monotonic() + timeout_s
    state = {"events": [], "positions": {}}
    while True:
        r = link.poll(0.02)
        state["events"].extend(r.events)
        last = r.positions.latest()
        for s, t, p in zip(last.sysid.tolist(), last.time_boot_ms.tolist(), last.xyz):
            state["positions"][s] = (t, p.copy())
        if each is not None:
            each()
        if cond(state):
            return state
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out: {what}")


def until_mode(link, sids, mode, timeout_s, each=None):
    """Ask for a mode and re-ask every 0.5 s until every heartbeat shows it (never trust an ack)."""
    asked = [0.0]

    def step():
        if each is not None:
            each()
        if time.monotonic() - asked[0] > 0.5:
            asked[0] = time.monotonic()
            for s in sids:
                if link.vehicles()[s].mode != mode:
                    link.set_mode(s, mode)
    try:
        return run_until(link, lambda st: all(link.vehicles()[s].mode == mode for s in sids), timeout_s, mode, step)
    except AssertionError:
        texts = [e.text for e in link.poll(0.1).events if hasattr(e, "text")]
        modes = [v.mode for v in link.vehicles().values()]
        raise AssertionError(f"{mode} never confirmed; modes {modes}, {texts}") from None


def fly(backend, autopilot, mode, n=2, speedup=4.0):
    cfg = MockConfig(vehicles=n, autopilot=autopilot, base_port=free_udp_ports(1)[0], prearm_s=0,
                     speedup=speedup)
    with MockFleet(cfg) as fleet:
        conns = fleet.endpoints if autopilot == "px4" or backend == "mavsdk" else fleet.endpoints
        with open_link(backend, conns) as link:
            sids = list(range(1, n + 1))
            wait_heartbeats(link, sids, 10.0)
            flavour = link.vehicles()[1].autopilot
            assert flavour == autopilot
            # one common frame from each vehicle's GPS_GLOBAL_ORIGIN / HOME_POSITION
            mf = MissionFrame(Geodetic(*cfg.home), earth="sphere", radius_m=6378137.0)
            for s in sids:
                link.request_message(s, 242)  # HOME_POSITION
            st = run_until(link, lambda st: all(mf.has_origin(sids)) or any(
                [mf.set_vehicle_origin(e.sysid, Geodetic(e.lat_deg, e.lon_deg, e.alt_m))
                 for e in st["events"] if isinstance(e, Origin)]) and all(mf.has_origin(sids)), 10.0, "origins")
            if autopilot == "ardupilot":
                until_mode(link, sids, "GUIDED", 10)
            for s in sids:
                link.arm(s)
            run_until(link, lambda st: all(v.armed for v in link.vehicles().values()), 10, "armed (heartbeat)")
            for s in sids:
                link.takeoff(s, 2.0)
            run_until(link, lambda st: len(st["positions"]) == n
                      and all(p[2] < -1.7 for _, p in st["positions"].values()), 40, "takeoff altitude")
            mask = type_mask_for(flavour, mode)
            acc = np.array([[0.6, 0.0, 0.0], [0.0, -0.6, 0.0], [0.4, 0.4, 0.0]])[:n]
            vel = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.7, 0.7, 0.0]])[:n]

            def stream():
                if mode == "acceleration":
                    b = SetpointBatch.make(sids, mask, acceleration=acc)
                else:
                    b = SetpointBatch.make(sids, mask, velocity=vel, acceleration=np.zeros((n, 3)))
                link.send_setpoints(b)

            t_pre = time.monotonic()  # PX4 needs setpoints streaming before OFFBOARD
            run_until(link, lambda st: time.monotonic() - t_pre > 0.3, 5, "pre-stream", each=stream)
            until_mode(link, sids, role_mode(flavour, "offboard"), 10, each=stream)
            v0 = fleet.true_velocities().copy()
            run_until(link, lambda st: fleet.sim_time_s() > 0, 0.1, "tick", each=stream)
            t_start = fleet.sim_time_s()
            run_until(link, lambda st: fleet.sim_time_s() - t_start > 2.0, 30, "2 s of control", each=stream)
            v1 = fleet.true_velocities()
            if mode == "acceleration":  # velocity grew along the commanded acceleration
                dv = (v1 - v0)[:, :2]
                for i in range(n):
                    assert np.dot(dv[i], acc[i, :2]) > 0.5 * np.dot(acc[i, :2], acc[i, :2])
            else:  # velocity tracks the setpoint
                np.testing.assert_allclose(v1[:, :2], vel[:, :2], atol=0.25)
            # the link's positions, mapped to the mission frame, agree with the mock's truth
            st = run_until(link, lambda st: len(st["positions"]) == n, 5, "positions", each=stream)
            local = np.array([st["positions"][s][1] for s in sids])
            truth = fleet.true_positions("mission")
            np.testing.assert_allclose(mf.to_mission(sids, local)[:, :2], truth[:, :2], atol=0.5)
            until_mode(link, sids, role_mode(flavour, "hold"), 10)
            assert link.counters.frames_in > 0 and link.counters.frames_out > 0


@pytest.mark.parametrize("autopilot,mode", [("px4", "acceleration"), ("px4", "velocity"),
                                            ("ardupilot", "acceleration"), ("ardupilot", "velocity")])
def test_pymavlink_backend_flies_the_mock(autopilot, mode):
    fly("pymavlink", autopilot, mode)


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_mavsdk_backend_flies_a_px4_mock(mode):
    fly("mavsdk", "px4", mode)


def test_signed_link_against_a_signing_mock():
    import hashlib

    key = hashlib.sha256(b"e2e signing").digest()
    cfg = MockConfig(vehicles=1, base_port=free_udp_ports(1)[0], prearm_s=0, signing_key=key)
    with MockFleet(cfg) as fleet:
        with open_link("pymavlink", fleet.endpoints, signing_key=key) as link:
            wait_heartbeats(link, [1], 10.0)
            link.arm(1)
            st = run_until(link, lambda st: link.vehicles()[1].armed, 10, "armed with signed command")
            assert any(isinstance(e, CommandAck) and e.command == 400 and e.result == 0 for e in st["events"])
            assert fleet.rejected_frames() == (0, 0)
        with open_link("pymavlink", fleet.endpoints) as unsigned:
            wait_heartbeats(unsigned, [1], 10.0)
            unsigned.disarm(1)
            run_until(unsigned, lambda st: fleet.rejected_frames()[0] > 0, 5, "the mock rejects unsigned")
            assert fleet.armed()[0]
