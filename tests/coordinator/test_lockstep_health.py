"""Lockstep link health: only the time spent waiting for telemetry counts towards "no telemetry for
link_timeout_s", so a loop held up elsewhere (a busy recorder) is no lost link, while a fleet that
falls silent is still lost."""

from __future__ import annotations

import time

import pytest

from swarm_mav.coordinator.recording import RunRecorder

STALL_S = 1.6  # longer than the missions' link_timeout_s (1 s)


def test_a_loop_held_up_after_the_send_is_not_a_lost_link(fly, mission_file, monkeypatch: pytest.MonkeyPatch) -> None:
    """One tick's recording blocks for 1.6 s (a writer that cannot keep up): before, the wall-clock
    check saw 1.6 s without telemetry and lost every vehicle ("fewer than two vehicles left")."""
    tick = RunRecorder.tick
    stalled: list[int] = []

    def busy_writer(self: RunRecorder, t) -> None:  # type: ignore[no-untyped-def]
        tick(self, t)
        if t.k == 40 and not stalled:
            stalled.append(t.k)
            time.sleep(STALL_S)  # the stall under test, not a wait for anything

    monkeypatch.setattr(RunRecorder, "tick", busy_writer)
    path = mission_file("paper_formation", {"duration_s": 2.0})
    summary, progress, _ = fly(path, lockstep=True)
    assert stalled == [40]
    assert summary.reason == "completed", summary.text() + "\n" + "\n".join(progress.lines)
    assert summary.lost == []
    assert summary.ticks > 90  # 2 s at 50 Hz (the mock steps on its own while the loop is held up)


def test_a_silent_fleet_is_still_lost_in_lockstep(fly, mission_file) -> None:
    """Every vehicle stops sending mid-mission: no telemetry clock is left, so the lockstep waits
    are what count, and the fleet is lost (the run holds with a fault naming the loss)."""
    path = mission_file("paper_formation", {"duration_s": 10.0})
    # sim time since boot: PX4 take-off ends near 9 s, so this is about 5 s into the mission
    kills = tuple(f"--kill={i}@14" for i in range(1, 7))
    summary, progress, _ = fly(path, lockstep=True, record=False, mock_args=kills)
    assert summary.reason == "fault", summary.text()
    assert "fewer than two vehicles left" in (summary.fault or "")
    assert sorted(summary.lost) == [1, 2, 3, 4, 5, 6]
    assert any("lost: no telemetry for more than" in line for line in progress.lines), progress.lines
