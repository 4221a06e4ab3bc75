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


def _flight(rec: RunRecorder, deferred: bool, rng: np.random.Generator) -> None:
    """Pumps (samples and their frames), sent setpoints, events and ticks as the formation phase
    makes them; `deferred` as `run` records it (defer(True) after control starts). Some pumps
    bring a vehicle heard for the first time, a reboot, a vehicle twice, or no samples."""
    rec.control_start(boot0_ms=np.array([900, 900]), start_ms=np.array([1000, 1000]), p0=np.zeros((2, 3)),
                      z_ref_m=np.full(2, -5.0), offsets=np.zeros((2, 3)), clock_source="test", flavours=["px4"] * 2)
    rec.defer(deferred)
    boot = {1: 1000, 2: 1000}
    for k in range(40):
        for pump in range(int(rng.integers(0, 4))):  # zero to three pumps before the tick
            sids = [s for s in (1, 2, 3) if s in boot or k >= 20]  # vehicle 3 is first heard from tick 20
            if k == 30 and pump == 0:
                boot[2] = 50  # vehicle 2 rebooted
            sids += [1] if k % 7 == 3 else []  # vehicle 1 twice in one pump
            for s in sids:
                boot.setdefault(s, 7000)
                boot[s] += int(rng.integers(0, 30))
                rec.on_frame("in", s, bytes([k, pump, s]), 0.0)
            if rng.random() < 0.8:
                rec.on_positions(_batch(sids, [boot[s] for s in sids]))
            rec.flush_raw()
        rec.on_frame("out", 1, bytes([k, 9]), 0.0)  # the tick's setpoints go out before it is recorded
        if k % 5 == 4:
            rec.event("jump", f"a jump at tick {k}", 1)
        rec.tick(type("Tick", (), {"k": k, "t_s": 0.02 * k})())  # type: ignore[arg-type]
    rec.on_frame("in", 2, b"late", 0.0)
    rec.on_positions(_batch([2], [boot[2] + 5]))
    rec.flush_raw()
    rec.defer(False)
    rec.event("phase", "ending")


def _messages(path: Any) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
                if ch.topic != "/mission"]


class _Snapshots(RunRecorder):
    """A RunRecorder that notes its clock state after every tick."""

    def tick(self, tick: Any) -> None:
        super().tick(tick)
        self.states = [*getattr(self, "states", []), (self.clock_ns, self._first_ms.tolist(),
                                                       self._joined_ns.tolist(), self._last_ms.tolist())]


def test_deferred_recording_writes_the_same_messages_in_the_same_order(monkeypatch: Any, tmp_path: Any) -> None:
    """`run` records a pump's samples and frames after the tick's setpoints are sent, most often
    all of a tick's pumps as one item (RunRecorder._record_pumps): the record must hold the same
    messages, in the same order, at the same log times as when written pump by pump at once."""
    import swarm_mav.coordinator.recording as recording
    from swarm_mav.record.writer import FlightRecorder

    monkeypatch.setattr(recording, "record_tick",
                        lambda rec, t_ns, tick, sysids: rec.event("tick", str(tick.k), t_ns=t_ns))
    monkeypatch.setattr(recording, "PUMPS_AT_ONCE", 1)  # (every tick's pumps at once when they can be)
    pumped = []
    real = RunRecorder._record_pumps
    monkeypatch.setattr(RunRecorder, "_record_pumps", lambda self, d: pumped.append(real(self, d)) or pumped[-1])
    runs, clocks = [], []
    for deferred in (False, True):
        for mode in ("thread", "process"):
            path = tmp_path / f"{deferred}_{mode}.mcap"
            with FlightRecorder(path, "version: 1\nname: clock\n", mode=mode) as rec:
                run_rec = _Snapshots(rec, [1, 2, 3])
                _flight(run_rec, deferred, np.random.default_rng(4))
            runs.append(_messages(path))
            clocks.append(run_rec.states)
    assert all(run == runs[0] for run in runs[1:]) and all(c == clocks[0] for c in clocks[1:])
    topics = [topic for topic, _, _ in runs[0]]
    assert topics.count("/mavlink/raw") > 40 and topics.count("/events") > 40
    assert True in pumped and False in pumped  # at once, and (first samples, reboots, twice) one by one
