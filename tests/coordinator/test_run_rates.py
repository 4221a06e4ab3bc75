"""The rate warnings end to end: what `check` warns of (link/rates.py) is said again by `run` before it
connects, and then seen in the flight: with telemetry at 20 Hz and control at 50 Hz, the loop can
tick only on a new position sample, so 3 control periods in 5 pass without a tick. Before, the
summary said "late 0" and did not count those periods."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm_mav.cli import main as cli_main

CONTROL_HZ, TELEMETRY_HZ = 50.0, 20.0


def test_telemetry_below_the_control_rate_is_warned_and_counted(mission_file, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    path = mission_file("paper_formation", {"duration_s": 6.0, "control_rate_hz": CONTROL_HZ,
                                            "link.telemetry_rate_hz": TELEMETRY_HZ})
    assert cli_main(["check", str(path)]) == 0
    said = "link.telemetry_rate_hz 20 is below control_rate_hz 50"
    assert said in capsys.readouterr().out
    code = cli_main(["run", str(path), "--out", str(tmp_path / "o"), "--no-figures",
                     "--mock-arg=--prearm-s=0"])
    out, err = capsys.readouterr()
    assert code == 0, out + err
    assert said in err.splitlines()[0]  # the first thing run says, before it connects
    line = next(x for x in out.splitlines() if x.strip().startswith("ticks "))
    # "ticks T of P control periods (S without a tick), late L, loop R Hz"
    ticks = int(line.split()[1])
    periods = int(line.split(" of ")[1].split()[0])
    skipped = int(line.split("(")[1].split()[0])
    assert skipped == periods - ticks
    # independently of the machine's speed: one tick per 50 ms sample, one period per 20 ms
    assert skipped / periods == pytest.approx(1 - TELEMETRY_HZ / CONTROL_HZ, abs=0.15)
    assert "[rate]" in err and "telemetry" in err.split("[rate]")[1].splitlines()[0]


def test_a_speedup_beyond_the_setpoint_timeout_is_said_first(mission_file, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's case: paper_formation --speedup 10. The loop is paced at 50 Hz of wall time, so PX4
    gets a setpoint every 0.5 s of its own time: its offboard timeout. Before, the run failed safe with
    no word about the rate (the loop's own watch needs a second of vehicle time, and the vehicles were
    gone first)."""
    path = mission_file("paper_formation", {"duration_s": 4.0})
    cli_main(["run", str(path), "--speedup", "10", "--out", str(tmp_path / "o"), "--no-figures",
              "--mock-arg=--prearm-s=0"])
    err = capsys.readouterr().err.splitlines()
    rate = [k for k, line in enumerate(err) if line.startswith("[rate] --speedup 10")]
    assert rate, "\n".join(err)
    line = err[rate[0]]
    assert "every 0.5 s of their time" in line and "px4 setpoint timeout of 0.5 s" in line and "--lockstep" in line
    trouble = [k for k, x in enumerate(err) if "Offboard" in x or x.startswith("[mode]") or "Failsafe" in x]
    assert not trouble or rate[0] < trouble[0]  # said first, before the vehicles refuse or fail safe
