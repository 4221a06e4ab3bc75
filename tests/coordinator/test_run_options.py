"""run's options: dry run, signing, the link budget, pre-flight refusals."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.errors import PreflightError
from swarm_mav.mission import load_mission
from swarm_mav.record.reader import open_record

COMMAND_LONG, SET_POSITION_TARGET_LOCAL_NED, SET_MODE = 76, 84, 11
MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_TAKEOFF = 400, 176, 22


def _outgoing(record: Path) -> list:
    mav = mavlink2.MAVLink(None)
    with open_record(record) as rec:
        return [mav.decode(bytearray(data)) for direction, _, _, data in rec.raw_frames() if direction == "out"]


def test_dry_run_computes_but_never_commands(fly, mission_file) -> None:
    path = mission_file("paper_formation", {"duration_s": 3.0})
    summary, progress, out = fly(path, lockstep=True, dry_run=True)
    assert summary.reason == "completed", summary.text()
    assert summary.ticks == 151  # 3 s at 50 Hz: the setpoints were computed...
    sent = _outgoing(out / "run.mcap")
    kinds = {m.get_msgId() for m in sent}
    assert SET_POSITION_TARGET_LOCAL_NED not in kinds and SET_MODE not in kinds  # ...and never sent
    commands = {m.command for m in sent if m.get_msgId() == COMMAND_LONG}
    assert not commands & {MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_TAKEOFF}
    with open_record(out / "run.mcap") as rec:
        recorded = list(rec.rows("setpoint"))
    assert len(recorded) == 151 * 6  # what it would have sent is in the record
    assert any("none sent" in line for line in progress.lines)


def test_signed_run_against_a_signing_mock(fly, mission_file, tmp_path: Path) -> None:
    key = tmp_path / "swarm.key"
    key.write_text("correct horse battery staple\n")  # a passphrase, hashed with SHA-256 as MAVProxy does
    path = mission_file("paper_formation", {"duration_s": 3.0})
    summary, _, out = fly(path, lockstep=True, signing_key_file=key)
    assert summary.reason == "completed", summary.text()
    with open_record(out / "run.mcap") as rec:
        frames = [data for direction, _, _, data in rec.raw_frames() if direction == "out"]
    # MAVLink 2 frames with the "signed" incompat flag and the 13-byte signature block
    assert frames and all(f[0] == 0xFD and f[2] & 0x01 and len(f) == 12 + f[1] + 13 for f in frames)
    assert summary.metrics["formation_error"][-1] < summary.metrics["formation_error"][0]


def test_link_budget_refuses_an_overloaded_radio(mission_file, fly) -> None:
    from swarm_mav.coordinator.run import RunOptions, run_mission

    # six vehicles at 50 Hz of setpoints and telemetry cannot share one 57,600-baud radio
    mission = load_mission(mission_file("paper_formation", {"link.baud": 57600}))
    with pytest.raises(PreflightError, match=r"(?i)57600|5760 B/s|capacity") as err:
        run_mission(mission, RunOptions(connect=True, yes=True, record=False))
    assert "Hz" in str(err.value)  # it suggests a rate that fits


def test_duplicate_sysids_in_the_mission_are_refused(mission_file) -> None:
    from swarm_mav.errors import MissionError

    with pytest.raises(MissionError, match=r"vehicles\.sysids: system ids must be unique"):
        load_mission(mission_file("paper_formation", {"vehicles.sysids": [1, 2, 3, 4, 5, 1]}))


def test_metrics_use_the_mocks_true_velocity(fly, mission_file) -> None:
    summary, _, out = fly(mission_file("paper_formation", {"duration_s": 4.0}), lockstep=True)
    m = summary.metrics
    assert m["velocity_source"] == "mock truth"
    # the Luenberger estimate starts at v_hat = 0 against a true velocity that grows at up to 66 m/s^2
    err = np.array(m["velocity_estimate_error"])
    assert err.max() > 1.0 and err[-1] < 0.1 * err.max()  # observer pole at -1: e^-4 of the peak


def test_report_of_a_run_uses_mission_time(fly, mission_file, tmp_path: Path) -> None:
    """A run's record also holds the take-off; the report's formation error starts at control
    start (docs/theory.md §7: 6.895 m) on the mission's own axes, not at boot."""
    import json

    from swarm_mav.report.flight_report import make_report

    summary, _, out = fly(mission_file("paper_formation", {"duration_s": 10.0}), lockstep=True)
    make_report(out / "run.mcap", tmp_path / "report")
    fe = json.loads((tmp_path / "report" / "metrics.json").read_text())["swarm"]["formation_error_m"]
    assert fe["start"] == pytest.approx(6.895, abs=0.02)
    assert fe["end"] == pytest.approx(summary.metrics["formation_error"][-1], abs=1e-6)


def test_prearm_refusals_are_shown_and_retried(fly, mission_file) -> None:
    """The mock refuses arming for 4 s with PX4's own STATUSTEXT; the coordinator shows it and
    retries until the vehicles arm."""
    summary, progress, _ = fly(mission_file("paper_formation", {"duration_s": 2.0}), lockstep=True,
                               mock_args=("--prearm-s=4",))
    assert summary.reason == "completed", summary.text()
    assert any("Arming denied" in line for line in progress.lines), progress.lines
