"""What `run` writes into run.mcap, on the record's telemetry clock.

The record's log time is the fleet's telemetry clock: nanoseconds of vehicle time_boot_ms since
each vehicle's first sample (the fleet's furthest-ahead vehicle), so frames, events and ticks
all sit on one timeline that comes from the vehicles, never from the wall clock. Mission time 0
(formation control starts) is an event on that timeline ("control_start").

Raw frames are tapped one by one inside `poll` and written as one batch per pump, because a
queue item per frame would cost more than the frame's decode.

During the formation phase (`defer(True)`) a pump's samples and frames are only noted, and handed
to the recorder at the next event or tick, which the loop records after it has sent the tick's
setpoints: the same items in the same order with the same times, but off the path from a sample
to its setpoint (in lockstep, that work then overlaps the mock's step).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from swarm_mav.errors import LinkError
from swarm_mav.flight import Tick, is_reboot
from swarm_mav.link.events import PositionBatch
from swarm_mav.record.control_start import CONTROL_START_EVENT, ControlStart
from swarm_mav.record.safety_events import ASSIGNMENT_EVENT, assignment_event_text
from swarm_mav.record.ticks import record_tick
from swarm_mav.record.writer import FlightRecorder
from swarm_mav.vehicle_key import KEY_SPACE

__all__ = ["CONTROL_START_EVENT", "RunRecorder"]

# noted pumps with samples from which `_record_pumps` records them as one item: below it, pump by
# pump is as cheap (N = 1,000, 2 pumps a tick: 0.84 ms either way) or cheaper (N = 8, 1 pump a
# tick: 0.45 against 0.57 ms of the producer's CPU a tick); 12 pumps a tick (real time) is the case
PUMPS_AT_ONCE = 3


class RunRecorder:
    def __init__(self, recorder: FlightRecorder, sysids: list[int]) -> None:
        self.rec = recorder
        self.sysids = np.array(sysids, dtype=np.int64)
        self._first_ms = np.full(KEY_SPACE, -1, dtype=np.int64)  # by vehicle key: its first sample's time_boot_ms
        self._joined_ns = np.zeros(KEY_SPACE, dtype=np.int64)  # by vehicle key: the record clock at that sample
        self._last_ms = np.full(KEY_SPACE, np.iinfo(np.int64).min // 2, dtype=np.int64)  # its newest time_boot_ms
        self.clock_ns = 0
        self.control_start_ns: int | None = None
        self._raw: dict[str, tuple[list[int], list[bytes]]] = {"in": ([], []), "out": ([], [])}
        self.next_tick = 0
        self.frame: Any | None = None  # MissionFrame, once every vehicle's origin is known
        self._deferred: list[tuple[Any, ...]] | None = None  # ("positions", batch) / ("raw", frames by direction)

    # ------------------------------------------------------------------ taps (hot)

    def on_frame(self, direction: str, sysid: int, data: bytes, t_s: float) -> None:
        sysids, frames = self._raw[direction]
        sysids.append(sysid)
        frames.append(data)

    def defer(self, on: bool) -> None:
        """Start noting pumps for later (the formation phase), or record what is noted and stop."""
        if not on:
            self._record_deferred()
        self._deferred = [] if on else None

    def _record_deferred(self) -> None:
        deferred = self._deferred
        if not deferred:
            return
        self._deferred = None  # record them now, in order, as the pumps would have
        tapped_since = self._raw  # frames tapped after the last pump (a tick's setpoints): the next pump's
        try:
            if self._record_pumps(deferred):
                return
            for item in deferred:
                if item[0] == "positions":
                    self.on_positions(item[1])
                else:
                    self._raw = item[1]
                    self.flush_raw()
        finally:
            self._raw = tapped_since
            self._deferred = []

    def _record_pumps(self, deferred: list[tuple[Any, ...]]) -> bool:
        """Record the noted pumps as one item (FlightRecorder.pumps), in one pass over all their
        samples: the same records as `on_positions` and `flush_raw` pump by pump, whose clock
        arithmetic it is when no sample starts a vehicle's clock (a first sample, a reboot) and no
        vehicle is twice in one pump. False (nothing recorded): not so, record them one by one."""
        batches = [item[1] for item in deferred if item[0] == "positions"]
        sizes = [len(b) for b in batches]
        if not batches or len(batches) < PUMPS_AT_ONCE or not all(sizes):
            return False
        sid = np.concatenate([b.sysid for b in batches])
        tb = np.concatenate([b.time_boot_ms for b in batches])
        first = self._first_ms[sid]
        order = np.argsort(sid, kind="stable")  # each vehicle's samples in arrival order
        s_o, tb_o = sid[order], tb[order]
        again = s_o[1:] == s_o[:-1]  # a vehicle's later sample: its previous one is the one before
        pump = np.repeat(np.arange(len(sizes)), sizes)[order]
        prev = self._last_ms[s_o]
        prev[1:][again] = tb_o[:-1][again]
        if (np.count_nonzero(first < 0) or np.count_nonzero(again & (pump[1:] == pump[:-1]))
                or np.count_nonzero(is_reboot(tb_o, prev))):
            return False
        xyz = np.concatenate([b.xyz for b in batches])
        try:
            mission = np.full_like(xyz, np.nan) if self.frame is None else self.frame.to_mission(sid, xyz)
        except LinkError:  # (a vehicle without an origin: raised where the pump-by-pump path raises it)
            return False
        t_ns = np.maximum((tb - first) * 1_000_000, 0) + self._joined_ns[sid]
        last = np.ones(len(s_o), dtype=bool)
        last[:-1] = ~again
        self._last_ms[s_o[last]] = tb_o[last]
        ends = np.cumsum(sizes).tolist()
        tops = np.maximum.reduceat(t_ns, [0, *ends[:-1]]).tolist()
        kinds, raw, clock, tops_it = [], [], self.clock_ns, iter(tops)
        for item in deferred:  # the clock as each pump left it, for the frames tapped in it
            if item[0] == "positions":
                clock = max(clock, int(next(tops_it)))
                kinds.append("t")
                continue
            for direction, (sysids, frames) in item[1].items():
                if frames:
                    raw.append((direction, clock, sysids, frames))
                    kinds.append("r")
        self.clock_ns = clock
        telemetry = {
            "t_ns": t_ns, "sysids": sid, "time_boot_ms": tb, "position_vehicle": xyz, "position_mission": mission,
            "receive_ns": (np.concatenate([b.t_recv_s for b in batches]) * 1e9).astype(np.int64),
            "tick": self.next_tick if self.control_start_ns is not None else -1}
        self.rec.pumps("".join(kinds), telemetry, ends, raw)
        return True

    def on_positions(self, batch: PositionBatch) -> None:
        """Advance the clock from the samples and record them in arrival order (tick = the next
        control tick, or -1 before control starts)."""
        if self._deferred is not None:
            self._deferred.append(("positions", batch))
            return
        sid, tb = batch.sysid, batch.time_boot_ms
        # each vehicle's first sample, in arrival order, starts its clock at the record's present (a
        # vehicle heard later -- another network's process, a later boot -- joins the timeline where
        # it is, not at its start); so does its first sample after a reboot (its own clock went back)
        restart = (self._first_ms[sid] < 0) | is_reboot(tb, self._last_ms[sid])
        if np.count_nonzero(restart):
            new, at = np.unique(sid[restart], return_index=True)
            seen = self._first_ms[new] >= 0  # restarted after a reboot: after its own last sample
            own = np.maximum((self._last_ms[new] - self._first_ms[new]) * 1_000_000, 0) + self._joined_ns[new]
            last_ns = np.where(seen, own, -1_000_000)
            self._joined_ns[new] = np.maximum(self.clock_ns, last_ns + 1_000_000)
            self._first_ms[new] = tb[restart][at]
        self._last_ms[sid] = tb
        # each sample at its own time on the record clock; a sample older than its vehicle's first
        # (out of order across a reboot) no earlier than the vehicle joined
        t_ns = np.maximum((tb - self._first_ms[sid]) * 1_000_000, 0) + self._joined_ns[sid]
        self.clock_ns = max(self.clock_ns, int(t_ns.max()))
        mission = (np.full_like(batch.xyz, np.nan) if self.frame is None
                   else self.frame.to_mission(batch.sysid, batch.xyz))
        self.rec.telemetry_batch(t_ns, batch.sysid, time_boot_ms=batch.time_boot_ms,
                                 position_vehicle=batch.xyz, position_mission=mission,
                                 receive_ns=(batch.t_recv_s * 1e9).astype(np.int64),
                                 tick=self.next_tick if self.control_start_ns is not None else -1)

    def flush_raw(self) -> None:
        if self._deferred is not None:
            if any(frames for _, frames in self._raw.values()):
                self._deferred.append(("raw", self._raw))
                self._raw = {"in": ([], []), "out": ([], [])}
            return
        for direction, (sysids, frames) in self._raw.items():
            if frames:
                self.rec.raw_batch(direction, self.clock_ns, sysids, frames)
                self._raw[direction] = ([], [])

    # ------------------------------------------------------------------ events and ticks

    def event(self, kind: str, text: str, sysid: int | None = None) -> None:
        self._record_deferred()
        self.rec.event(kind, text, sysid=sysid, t_ns=self.clock_ns)

    def control_start(self, *, boot0_ms: np.ndarray, start_ms: np.ndarray, p0: np.ndarray,
                      z_ref_m: np.ndarray, offsets: np.ndarray, clock_source: str,
                      flavours: list[str]) -> None:
        """Everything replay needs to rebuild the core: each vehicle's clock origin, its starting
        sample, the altitude it holds and its frame offset."""
        self._record_deferred()
        self.control_start_ns = self.clock_ns
        start = ControlStart(self.sysids, np.asarray(boot0_ms), np.asarray(start_ms), np.asarray(p0),
                             np.asarray(z_ref_m), np.asarray(offsets), clock_source, self.clock_ns, tuple(flavours))
        self.event(CONTROL_START_EVENT, start.to_json())

    def assignment(self, assignment: np.ndarray | None) -> None:
        """The formation's slot assignment (Scenario.assignment), once, at control start."""
        text = assignment_event_text(assignment, self.sysids)
        if text is not None:
            self.event(ASSIGNMENT_EVENT, text)

    def tick(self, tick: Tick) -> None:
        self._record_deferred()
        record_tick(self.rec, (self.control_start_ns or 0) + int(round(tick.t_s * 1e9)), tick, self.sysids)
        self.next_tick = tick.k + 1
