"""What `run` writes into run.mcap, on the record's telemetry clock.

The record's log time is the fleet's telemetry clock: nanoseconds of vehicle time_boot_ms since
each vehicle's first sample (the fleet's furthest-ahead vehicle), so frames, events and ticks
all sit on one timeline that comes from the vehicles, never from the wall clock. Mission time 0
(formation control starts) is an event on that timeline ("control_start").

Raw frames are tapped one by one inside `poll` and written as one batch per pump, because a
queue item per frame would cost more than the frame's decode.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from swarm_mav.coordinator.loop import TickRecord
from swarm_mav.flight import REBOOT_JUMP_MS
from swarm_mav.link.events import PositionBatch
from swarm_mav.record.safety_events import ASSIGNMENT_EVENT, SAFETY_EVENT, assignment_event_text, safety_event_text
from swarm_mav.record.writer import FlightRecorder
from swarm_mav.record.writer import SetpointBatch as RecordedSetpoints
from swarm_mav.vehicle_key import KEY_SPACE

__all__ = ["CONTROL_START_EVENT", "RunRecorder"]

CONTROL_START_EVENT = "control_start"


class RunRecorder:
    def __init__(self, recorder: FlightRecorder, sysids: list[int]) -> None:
        self.rec = recorder
        self.sysids = np.array(sysids, dtype=np.int64)
        self._first_ms = np.full(KEY_SPACE, -1, dtype=np.int64)  # by vehicle key: its first sample's time_boot_ms
        self._joined_ns = np.zeros(KEY_SPACE, dtype=np.int64)  # by vehicle key: the record clock at that sample
        self.clock_ns = 0
        self.control_start_ns: int | None = None
        self._raw: dict[str, tuple[list[int], list[bytes]]] = {"in": ([], []), "out": ([], [])}
        self.next_tick = 0
        self.frame: Any | None = None  # MissionFrame, once every vehicle's origin is known

    # ------------------------------------------------------------------ taps (hot)

    def on_frame(self, direction: str, sysid: int, data: bytes, t_s: float) -> None:
        sysids, frames = self._raw[direction]
        sysids.append(sysid)
        frames.append(data)

    def on_positions(self, batch: PositionBatch) -> None:
        """Advance the clock from the samples and record them in arrival order (tick = the next
        control tick, or -1 before control starts)."""
        sid = batch.sysid
        unseen = self._first_ms[sid] < 0
        if unseen.any():  # each vehicle's first sample, in arrival order, starts its clock...
            new, at = np.unique(sid[unseen], return_index=True)
            self._first_ms[new] = batch.time_boot_ms[unseen][at]
            # ...at the record's present: a vehicle heard later (another network's process, a
            # vehicle booted later) joins the timeline where it is, not at its start
            self._joined_ns[new] = self.clock_ns
        first = self._first_ms[sid]
        # each sample at its own time on the record clock (after a reboot: no earlier than the clock)
        t_ns = (batch.time_boot_ms - first) * 1_000_000 + self._joined_ns[sid]
        t_ns = np.where(t_ns < self.clock_ns - REBOOT_JUMP_MS * 1_000_000, self.clock_ns, t_ns)
        self.clock_ns = max(self.clock_ns, int(t_ns.max()))
        mission = (np.full_like(batch.xyz, np.nan) if self.frame is None
                   else self.frame.to_mission(batch.sysid, batch.xyz))
        self.rec.telemetry_batch(t_ns, batch.sysid, time_boot_ms=batch.time_boot_ms,
                                 position_vehicle=batch.xyz, position_mission=mission,
                                 receive_ns=(batch.t_recv_s * 1e9).astype(np.int64),
                                 tick=self.next_tick if self.control_start_ns is not None else -1)

    def flush_raw(self) -> None:
        for direction, (sysids, frames) in self._raw.items():
            if frames:
                self.rec.raw_batch(direction, self.clock_ns, sysids, frames)
                self._raw[direction] = ([], [])

    # ------------------------------------------------------------------ events and ticks

    def event(self, kind: str, text: str, sysid: int | None = None) -> None:
        self.rec.event(kind, text, sysid=sysid, t_ns=self.clock_ns)

    def control_start(self, *, boot0_ms: np.ndarray, start_ms: np.ndarray, p0: np.ndarray,
                      z_ref_m: np.ndarray, offsets: np.ndarray, clock_source: str,
                      flavours: list[str]) -> None:
        """Everything replay needs to rebuild the core: each vehicle's clock origin, its starting
        sample, the altitude it holds and its frame offset."""
        self.control_start_ns = self.clock_ns
        self.event(CONTROL_START_EVENT, json.dumps({
            "sysids": self.sysids.tolist(), "boot0_ms": np.asarray(boot0_ms).tolist(),
            "start_ms": np.asarray(start_ms).tolist(), "clock_source": clock_source, "flavours": flavours,
            "p0": np.asarray(p0).tolist(), "z_ref_m": np.asarray(z_ref_m).tolist(),
            "offsets": np.asarray(offsets).tolist(), "t_ns": self.clock_ns}))

    def assignment(self, assignment: np.ndarray | None) -> None:
        """The formation's slot assignment (Scenario.assignment), once, at control start."""
        text = assignment_event_text(assignment, self.sysids)
        if text is not None:
            self.event(ASSIGNMENT_EVENT, text)

    def tick(self, tr: TickRecord) -> None:
        cmd, sp = tr.command, tr.setpoints
        t_ns = (self.control_start_ns or 0) + int(round(tr.t_s * 1e9))
        recorded = None if sp is None else RecordedSetpoints(
            sp.time_boot_ms, sp.type_mask, sp.coordinate_frame, sp.position, sp.velocity,
            sp.acceleration, sp.yaw, sp.yaw_rate)
        active = cmd.active
        self.rec.tick(t_ns, tr.k, self.sysids[active], p_hat=cmd.p_hat[active], v_hat=cmd.v_hat[active],
                      phi=cmd.phi[active], theta=cmd.theta[active], theta_dot=cmd.theta_dot[active],
                      u=cmd.u[active], vd_hat=cmd.vd_hat[active], setpoint=recorded,
                      position=tr.samples.p[active], t_s=tr.t_s)
        safety = safety_event_text(tr.k, tr.t_s, self.sysids, cmd.safety)
        if safety is not None:
            self.rec.event(SAFETY_EVENT, safety, t_ns=t_ns)
        self.next_tick = tr.k + 1
