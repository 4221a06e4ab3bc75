"""The ground station's I/O pump: poll the link, fold events, keep the newest positions, and keep
the vehicles fed (GCS heartbeat, the lockstep tick, a setpoint stream) while phases wait.

Phases (take-off, mode changes, landing) are written as "send, then wait until the heartbeat
says so"; `Station.wait_for` is that wait, with a deadline and an error that names the vehicles
that did not comply and what they said (STATUSTEXT, COMMAND_ACK results).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from swarm_mav.coordinator.fleet import Fleet
from swarm_mav.coordinator.latest import LatestSamples, Sample
from swarm_mav.errors import Interrupted, LinkTimeout, VehicleRefused
from swarm_mav.link.base import Link
from swarm_mav.link.events import Event, Heartbeat, PollResult, PositionBatch, SetpointBatch
from swarm_mav.link.masks import MAV_RESULT
from swarm_mav.link.sysid_clash import BootClocks
from swarm_mav.vehicle_key import describe_vehicle, describe_vehicles

__all__ = ["Station", "Sample"]

HEARTBEAT_PERIOD_S = 1.0
STREAM_PERIOD_S = 0.05  # 20 Hz, as MAVSDK re-sends offboard setpoints: PX4 wants > 2 Hz
WAIT_LINE_S = 5.0  # a patient wait says what each vehicle still waits for this often


class Station:
    """The ground station's state and its one I/O pump.

    It owns what the link delivers: the fleet state (events folded), each vehicle's newest
    position (`latest`, one reboot rule: `flight.is_reboot`), and, while the control loop runs, the
    queue of every position sample in arrival order (`queue_samples` / `take_samples`). Others
    see the traffic through listeners (`listen`): the recorder, the control loop. The operator's
    stop request is asked through `stop()`; `finish_uninterruptible()` makes the way down run to
    the end whatever is pressed.
    """

    def __init__(self, link: Link, fleet: Fleet, sysids: list[int], *, lockstep: bool = False,
                 dry_run: bool = False, stop: Callable[[], bool] = lambda: False, patience_s: float = 180.0,
                 silence_s: float = 15.0, notify: Callable[[str], None] | None = None) -> None:
        self.link, self.fleet, self.sysids = link, fleet, sysids
        self.lockstep, self.dry_run = lockstep, dry_run
        self._stop_requested = stop  # the operator's Ctrl-C / SIGTERM
        # Patient waits (EKF origin, pre-arm): a vehicle that keeps heartbeating may take this long;
        # one silent for silence_s is given up on. notify shows what each vehicle still waits for.
        self.patience_s, self.silence_s, self.notify = patience_s, silence_s, notify
        self.latest = LatestSamples()  # key -> Sample (coordinator/latest.py)
        self.addresses: dict[int, set[str]] = {}  # where each sysid's heartbeats come from
        self.track_addresses = True  # for the pre-flight duplicate check; off once it has run
        self.clocks = BootClocks()  # the same check from the position stream: two boot clocks in one sysid
        self.stream: SetpointBatch | None = None  # re-sent while phases wait (PX4 before OFFBOARD)
        self.stream_sends = 0
        self._ticking = True  # lockstep: answer each telemetry step; off while the control loop's setpoints do it
        self._event_listeners: list[Callable[[list[Event]], None]] = []
        self._position_listeners: list[Callable[[PositionBatch], None]] = []
        self._pump_listeners: list[Callable[[], None]] = []
        self._queue: list[PositionBatch] | None = None
        self._step_ms = -1
        self._last_heartbeat_s = -float("inf")
        self._last_stream_s = -float("inf")

    # ------------------------------------------------------------------ listeners and state

    def listen(self, *, events: Callable[[list[Event]], None] | None = None,
               positions: Callable[[PositionBatch], None] | None = None,
               after_pump: Callable[[], None] | None = None) -> None:
        """Call `events` with each poll's events, `positions` with each poll's samples (in arrival
        order), `after_pump` after every pump. Listeners are called in the order they were added."""
        for fn, listeners in ((events, self._event_listeners), (positions, self._position_listeners),
                              (after_pump, self._pump_listeners)):
            if fn is not None:
                listeners.append(fn)  # type: ignore[arg-type]

    def unlisten(self, fn: Callable[..., None]) -> None:
        for listeners in (self._event_listeners, self._position_listeners, self._pump_listeners):
            if fn in listeners:
                listeners.remove(fn)

    def stop(self) -> bool:
        """Has the operator asked to stop (Ctrl-C / SIGTERM)?"""
        return self._stop_requested()

    def finish_uninterruptible(self) -> None:
        """From now on `stop()` is False: the way down runs to the end, whatever the operator presses."""
        self._stop_requested = lambda: False

    def queue_samples(self, on: bool) -> None:
        """Start (empty) or stop keeping every position sample for `take_samples`."""
        self._queue = [] if on else None

    def take_samples(self) -> PositionBatch:
        """The samples queued since the last call, in arrival order."""
        if not self._queue:
            return PositionBatch.empty()
        batch = PositionBatch.concat(self._queue) if len(self._queue) > 1 else self._queue[0]
        self._queue = []
        return batch

    def has_queued_samples(self) -> bool:
        return bool(self._queue)

    def set_ticking(self, on: bool) -> None:
        """Lockstep: whether the station answers each telemetry step (off while the control loop's
        own setpoints mark each step done)."""
        self._ticking = on

    # ------------------------------------------------------------------ pumping

    def pump(self, timeout_s: float = 0.0) -> PollResult:
        """One poll: fold events, remember positions, keep heartbeats / ticks / stream going."""
        result = self.link.poll(timeout_s)
        if result.events:
            self.fleet.fold(result.events)
            if self.track_addresses:
                self._note_addresses(result.events)
            for on_events in self._event_listeners:
                on_events(result.events)
        pos = result.positions
        new_step = False
        if len(pos):
            self._note_latest(pos)
            if self.track_addresses:
                self.clocks.add(pos.sysid, pos.time_boot_ms, pos.xyz)
            if self._queue is not None:
                self._queue.append(pos)
            for on_positions in self._position_listeners:
                on_positions(pos)
            newest = max(pos.time_boot_ms.tolist())  # a lockstep step is new once the fleet's newest timestamp moves on
            new_step, self._step_ms = newest > self._step_ms, max(newest, self._step_ms)
        self.keep_alive(new_step=new_step)
        for after_pump in self._pump_listeners:
            after_pump()
        return result

    def _note_addresses(self, events: list[Event]) -> None:
        beats = [ev for ev in events if isinstance(ev, Heartbeat) and ev.compid == 1]
        known = self.link.vehicles() if beats else {}
        for ev in beats:
            if ev.sysid in known:
                info = known[ev.sysid]
                self.addresses.setdefault(ev.sysid, set()).update(info.addresses or (info.address,))

    def _note_latest(self, pos: PositionBatch) -> None:
        self.latest.update(pos)

    def keep_alive(self, *, new_step: bool = False) -> None:
        now = time.monotonic()
        if now - self._last_heartbeat_s >= HEARTBEAT_PERIOD_S:
            self.link.send_heartbeat()
            self._last_heartbeat_s = now
        if self.lockstep and not self._ticking:
            return
        due = new_step if self.lockstep else now - self._last_stream_s >= STREAM_PERIOD_S
        if not due:
            return
        self._last_stream_s = now
        if self.stream is not None and not self.dry_run:
            self.link.send_setpoints(self.stream)
            self.stream_sends += 1
        elif self.lockstep and new_step:
            self.link.send_timesyncs(self.sysids)  # "step done" without a setpoint (sitl_mock lockstep protocol)

    def stop_stream(self) -> None:
        self.stream = None

    def start_stream(self, batch: SetpointBatch, *, min_sends: int = 10, timeout_s: float = 5.0) -> None:
        """Stream `batch` and pump until it has gone out `min_sends` times (PX4 rejects OFFBOARD
        until it has seen a recent setpoint: COM_OF_LOSS_T, 'above 2 Hz')."""
        self.stream = batch
        target = self.stream_sends + min_sends
        deadline = time.monotonic() + timeout_s
        while self.stream_sends < target and time.monotonic() < deadline and not self.dry_run:
            self.pump(0.01)

    # ------------------------------------------------------------------ waiting

    def wait_for(self, done: Callable[[int], bool], sysids: Iterable[int], *, timeout_s: float,
                 what: str, resend: Callable[[int], None] | None = None, retry_s: float = 1.0,
                 command: int | None = None, patient: bool = False, flag: str | None = None) -> None:
        """Pump until done(sysid) for every sysid, re-sending every `retry_s` to those not done.

        patient: the wait goes on past timeout_s, up to `patience_s`, while every pending vehicle
        keeps heartbeating (an EKF settling, a GPS fix coming), with a line every few seconds
        saying what each one still waits for; a vehicle silent for `silence_s` ends it.
        Raises VehicleRefused when a vehicle answered `command` with a final refusal, and
        LinkTimeout naming the vehicles still not done, what they said, and the flag (`flag`,
        or --wait-max for a patient wait) that gives them longer.
        """
        pending = [s for s in sysids if not done(s)]
        start = time.monotonic()
        deadline = start + (max(timeout_s, self.patience_s) if patient else timeout_s)
        last_send = {s: start for s in pending}
        shown = start
        while pending:
            if self.stop():
                raise Interrupted(f"{what}: interrupted by the operator")
            now = time.monotonic()
            if patient:
                self._check_patience(what, pending, start, now, deadline, command, flag)
                if self.notify is not None and now - shown >= WAIT_LINE_S:
                    shown = now
                    self.notify(f"still {what} ({now - start:.0f} s, at most {deadline - start:.0f} s): "
                                + self.describe_some(pending, command))
            elif now >= deadline:
                hint = f" (raise it with {flag})" if flag else ""
                raise LinkTimeout(f"{what}: no confirmation within {timeout_s:g} s{hint} from "
                                  + self.describe_some(pending, command))
            self.pump(min(max(deadline - now, 0.0), 0.02))
            pending = [s for s in pending if not done(s)]
            for s in pending:
                if command is not None:
                    result = self.fleet.get(s).acks.get(command)
                    if result in (2, 3):  # DENIED, UNSUPPORTED: retrying will not help
                        raise VehicleRefused(f"{what}: refused by {self.describe(s, command)}")
                if resend is not None and time.monotonic() - last_send[s] >= retry_s:
                    resend(s)
                    last_send[s] = time.monotonic()

    def _check_patience(self, what: str, pending: list[int], start: float, now: float, deadline: float,
                        command: int | None, flag: str | None) -> None:
        """LinkTimeout if a pending vehicle fell silent (or never spoke) for silence_s, or the
        patient wait's deadline has passed."""
        silent = [s for s in pending
                  if now - max(start, self.fleet.get(s).last_heartbeat_s or -float("inf")) > self.silence_s]
        if silent:
            raise LinkTimeout(f"{what}: no heartbeat for {self.silence_s:g} s (raise it with "
                              f"{flag or '--connect-timeout'}) from " + self.describe_some(silent, command))
        if now >= deadline:
            raise LinkTimeout(f"{what}: not ready within {deadline - start:g} s although still heartbeating "
                              f"(raise it with --wait-max) from " + self.describe_some(pending, command))

    def describe_some(self, sysids: list[int], command: int | None = None, shown: int = 5) -> str:
        """The first `shown` vehicles described, the rest as ranges (1,000 lines help nobody)."""
        head = "; ".join(self.describe(s, command) for s in sysids[:shown])
        rest = list(sysids[shown:])
        return head + (f"; and {len(rest)} more: {describe_vehicles(rest)}" if rest else "")

    def describe(self, sysid: int, command: int | None = None) -> str:
        """'vehicle sysid 3 (mode LOITER, disarmed; ack TEMPORARILY_REJECTED; said "PreArm: ...")'."""
        v = self.fleet.get(sysid)
        if v.heartbeats == 0:
            return f"vehicle {describe_vehicle(sysid)} (no heartbeat)"
        parts = [f"mode {v.mode}", "armed" if v.armed else "disarmed"]
        if command is not None and command in v.acks:
            parts.append(f"ack {MAV_RESULT.get(v.acks[command], v.acks[command])}")
        if v.statustext:
            parts.append(f'said "{v.statustext[-1]}"')
        return f"vehicle {describe_vehicle(sysid)} ({'; '.join(parts)})"

    def duplicated_sysids(self) -> dict[int, str]:
        """System id -> what shows that two vehicles share it: heartbeats from more than one address,
        or two boot clocks interleaving in its positions (one router, one radio: one address)."""
        out = {s: f"heartbeats from {' and '.join(sorted(a))}" for s, a in self.addresses.items() if len(a) > 1}
        for s, why in self.clocks.clashes().items():
            out[s] = f"{out[s]}; {why}" if s in out else why
        return out

    def altitude_m(self, sysid: int) -> float:
        return self.latest.altitude_m(sysid)
