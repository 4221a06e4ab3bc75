"""`check` on hostile missions: warnings for rates nothing can take; limits; finite values (issue 9)."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm_mav.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
FORMATION = (ROOT / "missions" / "paper_formation.yaml").read_text()


def _mission(tmp_path: Path, old: str, new: str, name: str = "m.yaml") -> Path:
    assert old in FORMATION, old
    path = tmp_path / name
    path.write_text(FORMATION.replace(old, new, 1))
    return path


def _check(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = cli_main(["check", str(path)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_check_warns_of_rates_the_autopilot_cannot_take(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _mission(tmp_path, "control_rate_hz: 50.0", "control_rate_hz: 1000.0")
    code, out, err = _check(path, capsys)
    assert code == 0, err
    assert "beyond what an autopilot takes" in out and "(with warnings)" in out


def test_rate_warnings_below_offboard_minimum_and_above_telemetry() -> None:
    from swarm_mav.link.rates import rate_warnings

    slow = rate_warnings(6, control_rate_hz=1.0, telemetry_rate_hz=50.0)
    assert len(slow) == 1 and "below the 2 Hz that PX4 needs" in slow[0]
    stale = rate_warnings(6, control_rate_hz=50.0, telemetry_rate_hz=10.0)
    assert len(stale) == 1 and "stale positions" in stale[0]
    assert rate_warnings(6, control_rate_hz=50.0, telemetry_rate_hz=50.0) == []


def test_check_warns_of_a_link_too_slow(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _mission(tmp_path, "control_rate_hz: 50.0", "control_rate_hz: 50.0\nlink: {baud: 57600}")
    code, out, err = _check(path, capsys)
    assert code == 0, err
    assert "warning: link load" in out and "control rate must be <=" in out


def test_shipped_paper_mission_has_no_rate_warning(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _check(ROOT / "missions" / "paper_formation.yaml", capsys)
    assert code == 0 and "control_rate_hz" not in out and "link load" not in out
