"""One agent's formation phase: its vehicle's telemetry drives the ticks, Zenoh brings the
neighbours' state, and the central core's row i makes the setpoints.

Per tick (own sample k, mission time t_k from the vehicle's own clock)::

    advance phi_i, vd_hat_i to t_k  ->  publish (p_i, phi_i, vd_hat_i, t_k, seq)
    lockstep: wait for every in-neighbour's tick-k state | real time: take what has arrived
    lost set (tokens gone, silent neighbours, what others report) -> the certificate rule
    row i of the law -> SET_POSITION_TARGET_LOCAL_NED to its own autopilot -> record

The watch is the central one's, per vehicle: own link silent, geofence, separation from the
neighbours it hears, the operator's hold / land, and isolation (no operator and no other agent
heard for the link timeout) all end the formation; the caller then holds or lands.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarm_mav.agent.bus import Bus, BusEvent
from swarm_mav.agent.message import (
    FLAG_AIRBORNE,
    FLAG_FORMATION,
    FLAG_READY,
    StateMessage,
)
from swarm_mav.agent.neighbours import NeighbourBuffer
from swarm_mav.agent.roster import Roster
from swarm_mav.agent.row import NeighbourState, RowCore
from swarm_mav.coordinator.loop import SEPARATION_HOLD_S
from swarm_mav.coordinator.station import Station
from swarm_mav.errors import SwarmMavError
from swarm_mav.flight import Command, SampleFolder, Tick, setpoint_batch
from swarm_mav.link.events import PositionBatch, SetpointBatch
from swarm_mav.link.frames import MissionFrame
from swarm_mav.safety import geofence

__all__ = ["LOCKSTEP_NEIGHBOUR_WAIT_S", "AgentLoop", "AgentResult"]

LOCKSTEP_NEIGHBOUR_WAIT_S = 60.0  # wall seconds a lockstep tick waits for a live neighbour (a dead one: its token goes)
LOCKSTEP_WALL_TIMEOUT_S = 10.0  # lockstep: wall seconds without own telemetry before the link counts as lost
NEIGHBOUR_WAIT = 0.3  # real time: fraction of a control period a tick waits for its in-neighbours' same-tick state
RESEND_S = 0.25  # no new own sample for this long: re-send the last setpoint (PX4 wants > 2 Hz; more
# often only adds datagrams to a vehicle that is already late)


class _Fault(Exception):
    pass


@dataclass
class AgentResult:
    reason: str = "completed"  # completed | interrupted | fault | operator
    fault: str | None = None
    operator: str | None = None  # 'hold' | 'land' when the operator ended the formation
    ticks: int = 0
    lost: list[int] = field(default_factory=list)
    lost_at_s: dict[int, float] = field(default_factory=dict)  # sysid -> mission time found lost
    cpu_s: float = 0.0  # process CPU of the ticks (pumping, Zenoh, law, recording)
    ages_s: list[float] = field(default_factory=list)  # age of the neighbour data used, per tick (max)
    t_s: float = 0.0


@dataclass
class AgentLoop:
    station: Station
    bus: Bus
    roster: Roster
    row: RowCore
    frame: MissionFrame
    folder: SampleFolder  # this vehicle only
    sysids: np.ndarray  # the whole fleet's, in mission order
    type_mask: int
    mission_hash: bytes
    duration_s: float
    link_timeout_s: float
    fence: tuple[float, float]
    min_separation_m: float
    lockstep: bool
    stop: Callable[[], bool]
    buffer: NeighbourBuffer
    on_tick: Callable[[Tick], None] | None = None
    on_event: Callable[[str, str, int | None], None] | None = None
    publish_status: Callable[[str, list[int]], None] | None = None  # (phase, lost sysids)
    on_operator: Callable[[str, str], None] | None = None  # (command, id) heard from the operator
    status_period_s: float = 0.5
    period_s: float = 0.02  # the control period (real time: how long a tick may wait for its neighbours)

    def __post_init__(self) -> None:
        self.me = int(self.sysids[self.row.index])
        self.index_of = {int(s): i for i, s in enumerate(self.sysids)}
        self._pending: list[PositionBatch] = []
        self._seq = 0
        self._heard_wall = time.monotonic()  # last wall time anything came from another agent / operator
        self._own_wall = time.monotonic()
        self._status_wall = -np.inf
        self._last_sp: SetpointBatch | None = None
        self._lost: set[int] = set()
        self._breach_since: float | None = None

    # ------------------------------------------------------------------ inputs

    def _collect(self, batch: PositionBatch) -> None:
        if (batch.sysid == self.me).any():
            self._pending.append(batch)
            self._own_wall = time.monotonic()

    def _fold(self) -> None:
        if not self._pending:
            return
        b = PositionBatch.concat(self._pending)
        self._pending = []
        mine = b.sysid == self.me
        p = self.frame.to_mission(b.sysid[mine], b.xyz[mine])
        if self.folder.fold(np.zeros(int(mine.sum()), dtype=np.int64), b.time_boot_ms[mine], p).any():
            raise _Fault(f"vehicle sysid {self.me} rebooted (time_boot_ms went back)")

    def _handle(self, events: list[BusEvent], res: AgentResult) -> None:
        for ev in events:
            if ev.kind in ("state", "status", "operator"):
                self._heard_wall = time.monotonic()
            if ev.kind == "state":
                self.buffer.put(ev.payload)
            elif ev.kind == "status":
                self.roster.saw_status(ev.payload)
            elif ev.kind == "alive":
                self.roster.saw_liveliness(ev.sysid, bool(ev.payload))
            elif ev.kind == "operator":
                if ev.payload["command"] in ("hold", "land"):
                    res.operator = ev.payload["command"]
                if self.on_operator is not None:
                    self.on_operator(ev.payload["command"], ev.payload["id"])
            elif ev.kind == "bad" and self.on_event is not None:
                self.on_event("warning", str(ev.payload), ev.sysid if ev.sysid > 0 else None)

    def _wait_own_sample(self, t_prev: float, res: AgentResult) -> bool:
        """Pump until this vehicle has a sample newer than t_prev; False when told to stop."""
        while True:
            if self.stop():
                res.reason = "interrupted"
                return False
            self._handle(self.bus.events(0.0), res)
            if res.operator:
                return False
            if self._pending:
                self._fold()
                if self.folder.t_s[0] > t_prev:
                    return True
            now = time.monotonic()
            # lockstep: the mock waits for the slowest agent, so wall time says little; real time: the watch's timeout
            limit = LOCKSTEP_WALL_TIMEOUT_S if self.lockstep else self.link_timeout_s
            if now - self._own_wall > limit:
                raise _Fault(f"vehicle sysid {self.me} lost: no telemetry for more than {limit:g} s")
            if now - self._heard_wall > limit:
                raise _Fault(f"no operator and no other agent heard for {limit:g} s: isolated")
            if not self.lockstep and self._last_sp is not None and now - self._own_wall > RESEND_S:
                self.station.link.send_setpoints(self._last_sp)
                self._own_wall = now  # one re-send per RESEND_S while the telemetry is late
            self.station.pump(0.05)  # returns on the next datagram: the own telemetry paces the agent

    def _wait_neighbours_briefly(self, t_s: float, res: AgentResult) -> None:
        """Real time: the agents tick together (their vehicles' telemetry comes on one grid), so
        the in-neighbours' states for this tick are milliseconds away; waiting a fraction of the
        period for them spares a whole period of neighbour delay. Late or lost ones are not waited
        for past that: the newest usable state is extrapolated instead."""
        deadline = time.monotonic() + NEIGHBOUR_WAIT * self.period_s
        lost = self.roster.lost()
        while True:
            newest = self.buffer.newest
            if res.operator or all(s in lost or (s in newest and newest[s].t_s >= t_s - 1e-9)
                                   for s in self.buffer.sysids):
                return
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self._handle(self.bus.events(left), res)  # returns at the first arrival

    def _wait_neighbours(self, t_s: float, res: AgentResult) -> None:
        """Lockstep: every live in-neighbour's state for this tick (they publish before they wait)."""
        deadline = time.monotonic() + LOCKSTEP_NEIGHBOUR_WAIT_S
        while not self.stop():
            pending = [s for s in self.buffer.waiting_for(t_s) if s not in self.roster.lost()]
            if not pending or time.monotonic() > deadline or res.operator:
                return
            self._handle(self.bus.events(0.05), res)

    # ------------------------------------------------------------------ the lost-vehicle rule

    def _apply_lost(self, t_s: float, res: AgentResult) -> None:
        silent = self.buffer.silent(t_s)
        # an agent one tick ahead that has finished the mission is leaving, not lost
        mine = (set(silent) | self.roster.lost()) - self.roster.finished()
        new = sorted(mine - self._lost)
        if not new:
            return
        self._lost |= set(new)
        for s in new:
            res.lost_at_s[s] = t_s
            why = "its liveliness token went" if s in self.roster.token_gone else (
                f"no state for more than {self.buffer.max_age_s * 1000:g} ms" if s in silent
                else "reported by the fleet")
            if self.on_event is not None:
                self.on_event("link", f"vehicle sysid {s} lost: {why}", s)
        if self.publish_status is not None:
            self.publish_status("formation", sorted(self._lost))
        if self.me in self._lost:
            raise _Fault(f"the fleet counts this vehicle (sysid {self.me}) as lost")
        lost = np.isin(self.sysids, sorted(self._lost))
        try:
            self.row.drop(lost)
        except SwarmMavError as exc:
            raise _Fault(f"without vehicle(s) {sorted(self._lost)} the formation fails its certificate: "
                         f"{exc}") from None
        if self.row.core.keep.size < 2:
            raise _Fault("fewer than two vehicles left in the formation")
        self.buffer.forget(new)

    # ------------------------------------------------------------------ one tick

    def _neighbour_states(self, t_s: float, res: AgentResult) -> dict[int, NeighbourState]:
        out: dict[int, NeighbourState] = {}
        age = 0.0
        for j in self.row.in_neighbours().tolist():
            sid = int(self.sysids[j])
            m = self.buffer.at(sid, t_s) if self.lockstep else None  # lockstep: exactly this tick's
            m = m or self.buffer.newest.get(sid)
            # older than the bound: not usable, unless the neighbour has finished the mission
            if m is not None and t_s - m.t_s > self.buffer.max_age_s and sid not in self.roster.finished():
                m = None
            if m is None:
                raise _Fault(f"no usable state from in-neighbour sysid {int(self.sysids[j])}")
            out[int(j)] = NeighbourState(m.t_s, m.p, m.phi, m.vd_hat)
            age = max(age, t_s - m.t_s)
        res.ages_s.append(age)
        return out

    def _publish(self, t_s: float, p: np.ndarray) -> None:
        phi, vd_hat = self.row.advance_to(t_s)
        self.bus.publish_state(StateMessage(self.me, self._seq, t_s, p, phi, vd_hat,
                                            FLAG_AIRBORNE | FLAG_READY | FLAG_FORMATION, self.mission_hash))
        self._seq += 1

    def _watch(self, t_s: float, nbrs: dict[int, NeighbourState]) -> None:
        """Geofence (own position) and separation from the neighbours heard, as the central watch."""
        p = self.folder.p[0]
        fence = geofence(p[None], *self.fence)
        if fence.any:
            raise _Fault(f"geofence breached by vehicle sysid {self.me} (radius {self.fence[0]:g} m, "
                         f"ceiling {self.fence[1]:g} m)")
        # this vehicle against the neighbours it hears (a handful: direct distances, no k-d tree)
        others = np.array([nb.p for nb in nbrs.values()]).reshape(-1, 3)
        close = bool((np.linalg.norm(others - p, axis=1) < self.min_separation_m).any())
        if not close:
            self._breach_since = None
            return
        if self._breach_since is None:
            self._breach_since = t_s
            if self.on_event is not None:
                self.on_event("separation", f"vehicle sysid {self.me} is closer than {self.min_separation_m:g} m "
                              "to a neighbour", self.me)
        elif t_s - self._breach_since >= SEPARATION_HOLD_S:
            raise _Fault(f"minimum separation {self.min_separation_m:g} m violated for {SEPARATION_HOLD_S:g} s")

    def _tick(self, k: int, res: AgentResult) -> float:
        t_s = float(self.folder.t_s[0])
        samples1 = self.folder.take()
        p = samples1.p[0]
        self._publish(t_s, p)
        if self.lockstep:
            self._wait_neighbours(t_s, res)
        else:
            self._handle(self.bus.events(0.0), res)
            self._wait_neighbours_briefly(t_s, res)
        self._apply_lost(t_s, res)
        nbrs = self._neighbour_states(t_s, res)
        cmd = self.row.command(t_s, p, bool(samples1.mask[0]), nbrs)
        sp = setpoint_batch(cmd, self.sysids, np.full(len(self.sysids), self.type_mask))
        self.station.link.send_setpoints(sp)
        self._last_sp = sp
        if self.on_tick is not None:
            self.on_tick(Tick(k, t_s, samples1, _one(cmd, self.row.index), sp))
        self._watch(t_s, nbrs)
        return t_s

    def run(self) -> AgentResult:
        res = AgentResult()
        self.station.listen(positions=self._collect)
        self.station.stop_stream()
        self.station.set_ticking(False)
        t_prev = -np.inf
        cpu0 = time.process_time()
        try:
            first = True
            while True:
                if not first and not self._wait_own_sample(t_prev, res):
                    break
                first = False
                t_prev = self._tick(res.ticks, res)
                res.ticks += 1
                res.t_s = t_prev
                self._status(t_prev)
                if t_prev >= self.duration_s - 1e-9:
                    break
        except _Fault as exc:
            res.reason, res.fault = "fault", str(exc)
        finally:
            res.cpu_s = time.process_time() - cpu0
            self.station.set_ticking(True)
            self.station.unlisten(self._collect)
        if res.operator and res.reason == "completed":
            res.reason = "operator"
        res.lost = sorted(self._lost)
        return res

    def _status(self, t_s: float) -> None:
        now = time.monotonic()
        if self.publish_status is not None and now - self._status_wall >= self.status_period_s:
            self._status_wall = now
            self.publish_status("formation", sorted(self._lost))


def _one(cmd: Command, i: int) -> Command:
    """The command as a one-vehicle fleet (what this agent's own record holds)."""
    r = slice(i, i + 1)
    return Command(cmd.t_s, cmd.active[r], cmd.u[r], cmd.theta[r], cmd.theta_dot[r], cmd.phi[r],
                   cmd.vd_hat[r], cmd.p_hat[r], cmd.v_hat[r], cmd.acceleration[r], cmd.velocity[r],
                   cmd.saturated[r])

