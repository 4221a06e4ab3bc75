"""A vehicle's estimated position jumps in flight (sitl-mock --jump: an EKF origin reset; the vehicle
does not move). The flight's observer takes the new position and keeps its velocity instead of
seeing the step as a velocity for several ticks, says so, and replay reproduces it bit for bit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from swarm_mav.cli import main as cli_main
from swarm_mav.record.reader import open_record

JUMP_AT_S, JUMP_M = 3.0, 8.0
TAKEOFF_S = 11.0  # sim time at which formation control starts in a --lockstep run of paper_formation


def test_an_estimator_reset_in_flight_resets_the_observer(mission_file, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = mission_file("paper_formation", {"duration_s": 6.0})
    out = tmp_path / "o"
    # --jump takes the mock's sim time; mission time starts after the take-off, at 11.06 s in lockstep
    code = cli_main(["run", str(path), "--lockstep", "--out", str(out), "--no-figures",
                     "--mock-arg=--prearm-s=0", f"--mock-arg=--jump=2@{TAKEOFF_S + JUMP_AT_S}:{JUMP_M},0"])
    text = capsys.readouterr()
    assert code == 0, text.out + text.err
    said = [line for line in text.err.splitlines() if line.startswith("[jump]")]
    assert len(said) == 1 and "vehicle sysid 2's position jumped" in said[0], text.err
    t_said = float(said[0].split("t=")[1].split(" s")[0])
    assert JUMP_AT_S - 0.3 < t_said < JUMP_AT_S + 0.1  # take-off ends near 11 s of sim time, not exactly
    step = float(said[0].split("jumped ")[1].split(" m")[0])
    assert step == pytest.approx(JUMP_M, abs=0.5)  # the 8 m step, less the prediction's small error
    with open_record(out / "run.mcap") as r:
        events = [e for e in r.topic("/events") if e.get("kind") == "jump"]
    assert len(events) == 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["velocity_source"] == "mock truth"
    t, err = np.array(metrics["t"]), np.array(metrics["velocity_estimate_error"])  # |v_hat - v_true|, max over vehicles
    before = err[(t > JUMP_AT_S - 0.5) & (t < JUMP_AT_S - 0.1)]
    through = err[(t >= JUMP_AT_S - 0.1) & (t <= JUMP_AT_S + 1.0)]
    # the observer's velocity error goes on decaying through the jump; without the reset the Kalman gain
    # turns the 8 m step into a velocity error that rises to 5.3 m/s over 0.3 s (measured, reset disabled)
    assert through.max() <= before.max() and through.max() < 0.5
    assert metrics["formation_error"][-1] < 1.0  # the formation goes on around the shifted estimate
    assert cli_main(["replay", str(out / "run.mcap"), "--out", str(tmp_path / "rp"), "--no-figures"]) == 0
    assert "bit for bit" in capsys.readouterr().out
