"""The run record's clock: each vehicle on its own time_boot_ms, joined to the record where first
heard, and restarted there after a reboot. A vehicle that lags the fleet (a slower network
process, a late link) keeps its own timeline instead of being pinned to the fleet's clock."""

from __future__ import annotations

from typing import Any

import numpy as np

from swarm_mav.coordinator.recording import RunRecorder
from swarm_mav.link.events import PositionBatch


class _Rows:
    """A recorder that keeps what RunRecorder gives it: (t_ns, sysid) of every telemetry row."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, int]] = []

    def telemetry_batch(self, t_ns: Any, sysids: Any, **_: Any) -> None:
        self.rows += list(zip(np.atleast_1d(t_ns).tolist(), np.atleast_1d(sysids).tolist()))


def _batch(sysid: list[int], tb: list[int]) -> PositionBatch:
    n = len(sysid)
    return PositionBatch(np.array(sysid, dtype=np.int64), np.array(tb, dtype=np.int64), np.zeros((n, 3)),
                         np.zeros(n))


def _times(rows: _Rows, sysid: int) -> list[int]:
    return [t // 1_000_000 for t, s in rows.rows if s == sysid]


def test_a_vehicle_lagging_the_fleet_by_more_than_the_reboot_jump_keeps_its_own_timeline() -> None:
    rows = _Rows()
    rec = RunRecorder(rows, [1, 257])  # type: ignore[arg-type]
    rec.on_positions(_batch([1, 257], [1000, 50_000]))  # both join at record time 0
    for k in range(1, 40):  # vehicle 1 runs at 100 ms per sample, 257 at 10 ms: it falls 3.5 s behind
        rec.on_positions(_batch([1, 257], [1000 + 10 * k, 50_000 + 100 * k]))
    lagging = _times(rows, 1)
    assert lagging == [10 * k for k in range(40)]  # its own clock, strictly increasing, never pinned
    assert _times(rows, 257)[-1] == 3900 and len(set(lagging)) == 40


def test_a_reboot_restarts_the_vehicle_at_the_record_present() -> None:
    rows = _Rows()
    rec = RunRecorder(rows, [1, 2])  # type: ignore[arg-type]
    rec.on_positions(_batch([1, 2], [60_000, 5000]))
    rec.on_positions(_batch([1, 2], [60_500, 5500]))
    rec.on_positions(_batch([1, 2], [200, 6000]))  # vehicle 1 rebooted: time_boot_ms back by 60 s
    rec.on_positions(_batch([1, 2], [300, 6100]))
    # it restarts at the record's present (500 ms, the clock before that batch), one ms after its own
    # last sample so that its times stay increasing, then goes at its own pace
    assert _times(rows, 1) == [0, 500, 501, 601]
    assert _times(rows, 2) == [0, 500, 1000, 1100]


class _Calls:
    """A recorder that keeps every call RunRecorder makes, in order, with its arguments."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str]] = []

    def __getattr__(self, name: str) -> Any:
        def call(*args: Any, **kwargs: Any) -> None:
            self.calls.append((name, repr((args, sorted(kwargs.items())))))
        return call


def _flight(rec: RunRecorder, deferred: bool) -> None:
    """Pumps (samples and their frames), sent setpoints, events and ticks as the formation phase
    makes them; `deferred` as `run` records it (defer(True) after control starts)."""
    rng = np.random.default_rng(4)
    rec.control_start(boot0_ms=np.array([900, 900]), start_ms=np.array([1000, 1000]), p0=np.zeros((2, 3)),
                      z_ref_m=np.full(2, -5.0), offsets=np.zeros((2, 3)), clock_source="test", flavours=["px4"] * 2)
    rec.defer(deferred)
    for k in range(12):
        for pump in range(int(rng.integers(0, 3))):  # zero, one or two pumps before the tick
            for s in (1, 2):
                rec.on_frame("in", s, bytes([k, pump, s]), 0.0)
            rec.on_positions(_batch([1, 2], [1000 + 20 * k + pump, 1000 + 20 * k]))
            rec.flush_raw()
        rec.on_frame("out", 1, bytes([k, 9]), 0.0)  # the tick's setpoints go out before it is recorded
        if k % 5 == 4:
            rec.event("jump", f"a jump at tick {k}", 1)
        rec.tick(type("Tick", (), {"k": k, "t_s": 0.02 * k})())  # type: ignore[arg-type]
    rec.on_frame("in", 2, b"late", 0.0)
    rec.on_positions(_batch([2], [2000]))
    rec.flush_raw()
    rec.defer(False)
    rec.event("phase", "ending")


def test_deferred_recording_hands_the_recorder_the_same_calls_in_the_same_order(monkeypatch: Any) -> None:
    """`run` records a pump's samples and frames after the tick's setpoints are sent: the record
    must hold the same items, in the same order, at the same log times as when written at once."""
    import swarm_mav.coordinator.recording as recording

    monkeypatch.setattr(recording, "record_tick", lambda rec, t_ns, tick, sysids: rec.tick_at(t_ns, tick.k))
    runs = []
    for deferred in (False, True):
        calls = _Calls()
        _flight(RunRecorder(calls, [1, 2]), deferred)  # type: ignore[arg-type]
        runs.append(calls.calls)
    assert runs[0] == runs[1]
    assert sum(name == "raw_batch" for name, _ in runs[0]) > 10 and sum(name == "tick_at" for name, _ in runs[0]) == 12
