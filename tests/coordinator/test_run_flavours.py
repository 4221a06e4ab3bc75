"""Both autopilot flavours, both setpoint modes, and both link backends, end to end on the mock."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_mav.record.reader import open_record


def _converged(summary, tol_m: float, after_s: float) -> float:
    m = summary.metrics
    t, err = np.array(m["t"]), np.array(m["formation_error"])
    worst = float(err[t >= after_s].max())
    assert worst < tol_m, f"formation error {worst:.3g} m after {after_s} s"
    return worst


@pytest.mark.parametrize(("autopilot", "mode"), [("px4", "velocity"), ("ardupilot", "acceleration"),
                                                 ("ardupilot", "velocity")])
def test_flavour_and_mode(fly, mission_file, autopilot: str, mode: str) -> None:
    path = mission_file("paper_formation", {"duration_s": 12.0, "vehicles.autopilot": autopilot,
                                            "setpoint.mode": mode})
    summary, progress, out = fly(path, lockstep=True)
    assert summary.reason == "completed", summary.text() + "\n" + "\n".join(progress.lines)
    _converged(summary, 0.01, 10.0)
    # the type_mask on the wire is the flavour's own for the mode (docs/autopilots.md)
    expected = {("px4", "velocity"): 0x0C07, ("ardupilot", "acceleration"): 0x0C3F,
                ("ardupilot", "velocity"): 0x0807}[(autopilot, mode)]
    with open_record(out / "run.mcap") as rec:
        masks = {row["type_mask"] for row in rec.rows("setpoint")}
        modes = [e["text"] for e in rec.topic("/events") if e.get("kind") == "mode"]
    assert masks == {expected}
    hold = "AUTO_LOITER" if autopilot == "px4" else "BRAKE"
    assert sum(text.endswith(f"-> {hold}") for text in modes) >= 6, modes  # every vehicle held at the end


def test_3d_ardupilot_velocity_mission(fly) -> None:
    """The shipped 3D mission: z is a formation axis; ArduPilot flavour, velocity setpoints."""
    from conftest import MISSIONS

    summary, progress, _ = fly(MISSIONS / "sphere8_3d.yaml", lockstep=True)
    assert summary.reason == "completed", summary.text() + "\n" + "\n".join(progress.lines)
    _converged(summary, 0.05, 35.0)
    final = np.array(summary.metrics["final_positions"])
    assert final.shape == (8, 3)
    assert np.ptp(final[:, 2]) > 1.0  # the staggered octagon really uses the third axis


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_mavsdk_backend_flies_px4_mock(fly, mission_file, mode: str) -> None:
    """--link mavsdk: MAVSDK 4.x, one connection per vehicle port, real time, both setpoint modes.
    Velocity with acceleration feed-forward (0x0C07) has no Offboard-plugin call, so it flies the
    raw path through MavlinkDirect from the first hold on (before: refused at the first tick)."""
    # The paper's points pass 0.1 m apart in the first second (the mission flies the law alone,
    # filter off, min_separation_m 0.2). In real time the crossing varies with MAVSDK's threads, and
    # once held the fleet (sysids 2 and 3 at 0.19 m for 0.5 s, on CI). The test is about the link:
    # its watch holds only under 5 cm (the filter, which would keep 0.2 m, slows velocity mode's
    # convergence past these 8 s).
    path = mission_file("paper_formation", {"duration_s": 8.0, "setpoint.mode": mode,
                                            "safety.min_separation_m": 0.05})
    summary, progress, out = fly(path, link="mavsdk")
    assert summary.reason == "completed", summary.text() + "\n" + "\n".join(progress.lines)
    assert summary.ticks > 0.8 * 8 * 50  # real time at 50 Hz, a few ticks may come late
    m = summary.metrics
    t, err = np.array(m["t"]), np.array(m["formation_error"])
    # real time under MAVSDK's own threads: the decay rate varies with load, so the test asks for
    # convergence (still shrinking through the last seconds, under 2 cm at the end), not a rate
    assert err[-1] < 0.2 * err[0] and err[-1] < 0.02, err[t >= 6]
    assert err[t >= 7].max() < err[(t >= 5) & (t < 6)].max(), err[t >= 5]
    with open_record(out / "run.mcap") as rec:
        masks = {row["type_mask"] for row in rec.rows("setpoint")}
    assert masks == {0x0C3F if mode == "acceleration" else 0x0C07}
