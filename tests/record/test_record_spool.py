"""The producer's spool (record/child.py): a real-time recorder whose writer process falls behind
keeps the unsent batches in memory and sends them as the socket drains, never blocking the caller;
close() sends the rest, so a writer stopped on purpose (SIGSTOP ... SIGCONT) loses nothing and the
record of a real-time run replays bit for bit. Past the spool's cap batches are dropped, counted
and reported."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from swarm_mav.coordinator.progress import KeptProgress
from swarm_mav.coordinator.run import RunOptions, run_mission
from swarm_mav.mission import load_mission
from swarm_mav.record import schema as S
from swarm_mav.record.reader import open_record
from swarm_mav.record.writer import FlightRecorder
from swarm_mav.replay import check_record, load_replay

MISSION = "version: 1\nname: spool\nduration_s: 1.0\n"
MISSIONS = Path(__file__).resolve().parents[2] / "missions"
SMALL_SOCKET = 150_000  # bytes of socket buffer: a few hundred small ticks fill it


@contextmanager
def _stopped(pid: int) -> Iterator[None]:
    """The writer process stopped (SIGSTOP, and waited for: it is our child) until the block ends."""
    os.kill(pid, signal.SIGSTOP)
    _, status = os.waitpid(pid, os.WUNTRACED)
    assert os.WIFSTOPPED(status)
    try:
        yield
    finally:
        os.kill(pid, signal.SIGCONT)


def _produce(rec: FlightRecorder, ticks: int, n: int) -> None:
    """`ticks` ticks of n vehicles from another thread; fails if a call blocks (the writer is stopped)."""
    done = threading.Event()

    def produce() -> None:
        for k in range(ticks):
            rec.tick(k * 1_000_000, k, np.arange(1, n + 1), p_hat=np.full((n, 2), float(k)),
                     v_hat=np.full((n, 2), -float(k)))
        rec.flush()
        done.set()

    threading.Thread(target=produce, daemon=True).start()
    assert done.wait(timeout=30), "tick() blocked while the writer process was stopped"


def test_a_stopped_writer_loses_nothing_the_spool_holds_it_and_close_sends_it(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = FlightRecorder(path, MISSION, mode="process", buffer_bytes=SMALL_SOCKET)
    n, ticks = 20, 3000  # ~2 MB of pickled ticks: many times the socket's buffer
    assert rec.child_pid is not None
    with _stopped(rec.child_pid):
        _produce(rec, ticks, n)
        spool = rec._child.spool_stats
        assert rec.dropped == 0 and spool.spooled > 0 and spool.peak_bytes > SMALL_SOCKET
        assert rec._child.spool, "nothing waited: the socket never filled"
    stats = rec.close()
    assert stats.dropped == 0 and stats.spooled_batches == spool.spooled and stats.spool_peak_bytes == spool.peak_bytes
    assert stats.close_s > 0.0
    with open_record(path) as r:
        rows = list(r.rows("estimate"))
        last = r.topic(S.EVENTS_TOPIC)[-1]
    # every tick, in order, each row exactly what was sent
    assert [row["tick"] for row in rows] == [k for k in range(ticks) for _ in range(n)]
    assert [row["sysid"] for row in rows[:n]] == list(range(1, n + 1))
    assert all(row["p_hat"] == [float(row["tick"])] * 2 and row["v_hat"] == [-float(row["tick"])] * 2 for row in rows)
    assert stats.by_kind["estimate"] == ticks * n
    assert last["kind"] == "recorder" and "dropped 0 records" in last["text"]


def test_past_the_spool_cap_batches_are_dropped_counted_and_reported(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    cap = 100_000
    rec = FlightRecorder(path, MISSION, mode="process", buffer_bytes=SMALL_SOCKET, spool_bytes=cap)
    n, ticks = 20, 3000
    assert rec.child_pid is not None
    with _stopped(rec.child_pid):
        _produce(rec, ticks, n)
        spool = rec._child.spool_stats
        dropped = rec.dropped
        assert spool.dropped_batches > 0 and 0 < dropped < ticks * n and dropped % n == 0
        assert 0 < spool.peak_bytes <= cap
    stats = rec.close()
    assert stats.dropped == dropped and stats.dropped_by_kind == {"tick": dropped}
    with open_record(path) as r:
        kept = sorted({row["tick"] for row in r.rows("estimate")})
        last = r.topic(S.EVENTS_TOPIC)[-1]
    # kept: what the socket and the spool took before the cap, then nothing until close's last batch
    assert kept[0] == 0 and np.count_nonzero(np.diff(kept) > 1) <= 1
    assert len(kept) * n + dropped == ticks * n
    assert last["kind"] == "recorder" and f"dropped {dropped} records" in last["text"]


def test_the_backlog_hook_says_when_the_writer_falls_far_behind_and_when_it_caught_up(tmp_path: Path,
                                                                                     monkeypatch) -> None:
    import select

    import swarm_mav.record.child as child

    monkeypatch.setattr(child, "BEHIND_BYTES", 400_000)
    monkeypatch.setattr(child, "CAUGHT_UP_BYTES", 100_000)
    rec = FlightRecorder(tmp_path / "run.mcap", MISSION, mode="process", buffer_bytes=SMALL_SOCKET)
    calls: list[bool] = []
    rec.on_backlog(calls.append)
    assert rec.child_pid is not None
    with _stopped(rec.child_pid):
        _produce(rec, 3000, 20)
        assert calls == [True] and rec.backlog_bytes > 400_000
    for _ in range(10_000):  # the writer runs again: each time the socket has room, send what waits
        if calls[-1] is False:
            break
        assert select.select([], [rec._child.sock], [], 10)[1], "the writer took nothing for 10 s"
        rec.flush()
    assert calls == [True, False] and rec.backlog_bytes <= 100_000
    stats = rec.close()
    assert stats.writer_behind == 1 and stats.dropped == 0 and stats.by_kind["estimate"] == 3000 * 20


def test_bad_spool_cap_is_a_record_error(tmp_path: Path) -> None:
    from swarm_mav.errors import RecordError

    with pytest.raises(RecordError, match="spool_bytes must be >= 0, got -1"):
        FlightRecorder(tmp_path / "run.mcap", MISSION, mode="process", spool_bytes=-1)


def test_a_real_time_run_whose_writer_is_stopped_all_flight_replays_bit_for_bit(tmp_path: Path, monkeypatch) -> None:
    """The writer process is stopped from the moment the run opens its record until the run closes
    it (a starved writer, at its worst): the run never waits for it, says how far it fell behind,
    drops nothing, and the record replays bit for bit."""
    import swarm_mav.live.session as session

    opened, closed = session.open_record_with_view, session.close_record_with_view
    held: dict[str, Any] = {}

    def open_and_stop(*a: Any, **k: Any) -> tuple[Any, Any]:
        recorder, live = opened(*a, buffer_bytes=SMALL_SOCKET, **k)
        held["stop"] = _stopped(recorder.child_pid)
        held["stop"].__enter__()
        return recorder, live

    def cont_and_close(recorder: Any, live: Any) -> Any:
        held["spooled"] = recorder._child.spool_stats.spooled  # counted while the writer was stopped
        assert recorder.backlog_bytes > 0
        held["stop"].__exit__(None, None, None)
        held["stats"] = closed(recorder, live)
        return held["stats"]

    monkeypatch.setattr(session, "open_record_with_view", open_and_stop)
    monkeypatch.setattr(session, "close_record_with_view", cont_and_close)
    data = yaml.safe_load((MISSIONS / "paper_formation.yaml").read_text())
    data["duration_s"], data["vehicles"]["altitude_m"] = 4.0, 1.0  # at --speedup 4: ~50 ticks, a short climb
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    progress = KeptProgress()
    summary = run_mission(load_mission(path), RunOptions(out_dir=tmp_path / "out", mock_args=("--prearm-s=0",),
                                                         figures=False, speedup=4.0), progress)
    assert summary.reason == "completed", summary.text()
    stats = held["stats"]
    assert held["spooled"] > 0 and stats.spooled_batches >= held["spooled"] and stats.dropped == 0
    assert any(line.startswith("finishing the record: its writer has") for line in progress.lines)
    assert any("the record's writer fell behind" in line for line in progress.lines)
    inp = load_replay(tmp_path / "out" / "run.mcap")
    assert inp.dropped == 0 and len(inp.ticks) == summary.ticks > 10  # (~50; a busy machine skips some)
    from swarm_mav.mission import parse_mission
    from swarm_mav.scenario import build_scenario

    scenario = build_scenario(parse_mission(yaml.safe_load(inp.mission_text), text=inp.mission_text), check=False)
    check = check_record(inp, scenario, keep=False)
    assert check.identical, check.verdict()
