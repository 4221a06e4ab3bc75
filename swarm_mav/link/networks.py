"""Several MAVLink networks behind one Link, vehicles keyed by (network, sysid).

`NetworkLink([link0, link1, ...])` is itself a `Link`: network j is ``links[j]`` (its own sockets,
its own sysid space 1..255). Everything it hands out names a vehicle by its key
``j * 256 + sysid`` (`swarm_mav.vehicle_key`): events, position batches, `vehicles()`, the frame
tap; everything it is given (commands, setpoint batches) is routed by key to network j with the
plain sysid. Network 0's keys are its sysids, so one network behind a NetworkLink behaves exactly
like the link itself.

One poll drains every network; a poll with a timeout waits on all of them at once (each network's
selector is itself selectable, so a datagram on any network wakes it).
"""

from __future__ import annotations

import dataclasses
import selectors
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from swarm_mav.errors import LinkError
from swarm_mav.link import codec
from swarm_mav.link.base import Direction, FrameTap, Link, VehicleInfo
from swarm_mav.link.codec import _LPN_FRAME_LEN, DecodeStats
from swarm_mav.link.events import (
    Event,
    LinkCounters,
    PollResult,
    PositionBatch,
    SetpointBatch,
    _ro,
)
from swarm_mav.link.packing import decode_packed_positions, is_packed_positions
from swarm_mav.vehicle_key import NETWORK_STRIDE, describe_vehicle

__all__ = ["NetworkLink"]


class NetworkLink:
    """A Link over several networks (module docstring). links : one opened-or-not Link each."""

    def __init__(self, links: Sequence[Link]) -> None:
        if not links:
            raise LinkError("a multi-network link needs at least one network")
        self._links = list(links)
        self._outer: selectors.BaseSelector | None = None
        self._tap: FrameTap | None = None

    # ------------------------------------------------------------------ lifecycle
    @property
    def networks(self) -> list[Link]:
        return list(self._links)

    def open(self) -> NetworkLink:
        if self._outer is not None:
            return self
        opened: list[Link] = []
        try:
            for link in self._links:
                link.open()
                opened.append(link)
            self._outer = selectors.DefaultSelector()
            for j, link in enumerate(self._links):
                inner = getattr(link, "_sel", None)
                if inner is None or not hasattr(inner, "fileno"):
                    raise LinkError(f"network {j}: its link backend cannot be waited on with the others "
                                    f"(multi-network missions fly with the pymavlink backend)")
                self._outer.register(inner, selectors.EVENT_READ, j)
        except BaseException:
            for link in opened:
                link.close()
            if self._outer is not None:
                self._outer.close()
                self._outer = None
            raise
        return self

    def close(self) -> None:
        if self._outer is not None:
            self._outer.close()
            self._outer = None
        for link in self._links:
            link.close()

    def __enter__(self) -> NetworkLink:  # noqa: PYI034 - the Link protocol spells it so
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ identity
    @property
    def counters(self) -> LinkCounters:  # type: ignore[override]
        """The networks' counters summed (a fresh snapshot object)."""
        total = LinkCounters()
        for link in self._links:
            c = link.counters
            for name in ("frames_in", "frames_out", "bytes_in", "bytes_out", "malformed",
                         "signature_failures", "unsigned_in", "send_errors"):
                setattr(total, name, getattr(total, name) + getattr(c, name))
            for msg, n in c.per_msg_in.items():
                total.per_msg_in[msg] = total.per_msg_in.get(msg, 0) + n
        return total

    @property
    def on_frame(self) -> FrameTap | None:
        return self._tap

    @on_frame.setter
    def on_frame(self, tap: FrameTap | None) -> None:
        self._tap = tap
        for j, link in enumerate(self._links):
            link.on_frame = None if tap is None else _keyed_tap(tap, j * NETWORK_STRIDE)

    def _route(self, key: int) -> tuple[Link, int]:
        net, sysid = divmod(int(key), NETWORK_STRIDE)
        if not 0 <= net < len(self._links):
            raise LinkError(f"{describe_vehicle(key)}: there are only {len(self._links)} networks")
        return self._links[net], sysid

    def vehicles(self) -> dict[int, VehicleInfo]:
        out: dict[int, VehicleInfo] = {}
        for j, link in enumerate(self._links):
            base = j * NETWORK_STRIDE
            for sysid, info in link.vehicles().items():
                out[base + sysid] = info if base == 0 else dataclasses.replace(info, sysid=base + sysid)
        return out

    def local_addresses(self) -> list[str]:
        return [a for link in self._links for a in link.local_addresses()]

    def time_boot_ms(self) -> int:
        return int(self._links[0].time_boot_ms())  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ receive
    def poll(self, timeout_s: float = 0.0) -> PollResult:
        if self._outer is None:
            raise LinkError("link is not open")
        # only the networks with something to read (a poll of an idle one costs ~50 us: at 50 Hz a
        # 1,000-vehicle run pumps a dozen times a tick), and any that has a connection to re-dial
        ready = {key.data for key, _ in self._outer.select(0.0)}
        if not ready and timeout_s > 0:
            ready = {key.data for key, _ in self._outer.select(timeout_s)}
        polled = [(j, link) for j, link in enumerate(self._links) if j in ready or getattr(link, "redialling", False)]
        if len(polled) > 1 and all(hasattr(link, "gather") for _, link in polled):
            return _poll_joint(polled)
        return _merge([(j, link.poll(0.0)) for j, link in polled])

    # ------------------------------------------------------------------ send
    def send_setpoints(self, batch: SetpointBatch) -> int:
        """Each network its own vehicles' rows (plain sysids). The batch is checked once, whole
        (``codec.check_setpoints``): a refused field refuses the tick before any network's is sent."""
        keys = np.asarray(batch.sysid, dtype=np.int64)
        if len(keys) == 0:
            return self._links[0].send_setpoints(batch)
        nets = keys // NETWORK_STRIDE
        in_order = bool((nets[1:] >= nets[:-1]).all())  # the coordinator's batch: each network's rows together
        lo, hi = (int(nets[0]), int(nets[-1])) if in_order else (int(nets.min()), int(nets.max()))
        if lo < 0 or hi >= len(self._links):
            bad = int(keys[(nets < 0) | (nets >= len(self._links))][0])
            raise LinkError(f"setpoint for {describe_vehicle(bad)}: there are only {len(self._links)} networks")
        if hi == 0:
            return self._links[0].send_setpoints(batch)
        fields = [np.asarray(getattr(batch, f)) for f in _FIELDS]
        plain = keys - nets * NETWORK_STRIDE
        checked = None
        if all(hasattr(link, "send_checked") for link in self._links):
            checked = codec.check_setpoints(SetpointBatch(plain, *fields))
        sent = 0
        for j, sel in _by_network(nets, in_order, lo, hi):
            sub = SetpointBatch(plain[sel], *(f[sel] for f in fields))
            link = self._links[j]
            sent += link.send_setpoints(sub) if checked is None else link.send_checked(sub, checked[sel])  # type: ignore[attr-defined]
        return sent

    def send_heartbeat(self) -> None:
        for link in self._links:
            link.send_heartbeat()

    def send_command_long(self, sysid: int, command: int, params: Sequence[float] = (),
                          confirmation: int = 0) -> None:
        link, sid = self._route(sysid)
        link.send_command_long(sid, command, params, confirmation)

    def set_mode(self, sysid: int, mode_name: str) -> None:
        link, sid = self._route(sysid)
        link.set_mode(sid, mode_name)

    def arm(self, sysid: int, force: bool = False) -> None:
        link, sid = self._route(sysid)
        link.arm(sid, force)

    def disarm(self, sysid: int, force: bool = False) -> None:
        link, sid = self._route(sysid)
        link.disarm(sid, force)

    def takeoff(self, sysid: int, alt_m: float) -> None:
        link, sid = self._route(sysid)
        link.takeoff(sid, alt_m)

    def land(self, sysid: int) -> None:
        link, sid = self._route(sysid)
        link.land(sid)

    def set_message_interval(self, sysid: int, msg_id: int, rate_hz: float) -> None:
        link, sid = self._route(sysid)
        link.set_message_interval(sid, msg_id, rate_hz)

    def request_message(self, sysid: int, msg_id: int) -> None:
        link, sid = self._route(sysid)
        link.request_message(sid, msg_id)

    def send_timesync(self, sysid: int, ts1_ns: int | None = None) -> None:
        link, sid = self._route(sysid)
        link.send_timesync(sid, ts1_ns)

    def send_timesyncs(self, sysids: Iterable[int]) -> None:
        by_network: dict[int, list[int]] = {}
        for key in sysids:
            net, sid = divmod(int(key), NETWORK_STRIDE)
            by_network.setdefault(net, []).append(sid)
        for net, sids in by_network.items():  # (_route: a network that is not there is an error)
            self._route(net * NETWORK_STRIDE + sids[0])[0].send_timesyncs(sids)

    def __getattr__(self, name: str) -> Any:
        """Per-vehicle extras of the backend (send_message, send_param_set ...), routed by key."""
        if name.startswith("_") or name not in ("send_message", "send_param_set"):
            raise AttributeError(name)

        def routed(sysid: int, *args: Any, **kwargs: Any) -> Any:
            link, sid = self._route(sysid)
            return getattr(link, name)(sid, *args, **kwargs)
        return routed


_FIELDS = ("time_boot_ms", "coordinate_frame", "type_mask", "position", "velocity", "acceleration", "yaw",
           "yaw_rate")


def _by_network(nets: np.ndarray, in_order: bool, lo: int, hi: int) -> list[tuple[int, slice | np.ndarray]]:
    """(network, its rows) for each network lo..hi in the batch, in network order. The coordinator's
    batch holds each network's vehicles together (in_order): then the rows are slices, and the
    sub-batches views, not copies (a copy of every field for every network cost ~0.1 ms a tick)."""
    if in_order:
        bounds = np.searchsorted(nets, np.arange(lo, hi + 2)).tolist()
        return [(lo + k, slice(a, b)) for k, (a, b) in enumerate(zip(bounds, bounds[1:])) if b > a]
    return [(int(j), np.flatnonzero(nets == j)) for j in np.unique(nets)]


def _poll_joint(polled: list[tuple[int, Any]]) -> PollResult:
    """Several networks polled at once: each one's datagrams gathered and, when every datagram of them
    all is packed LOCAL_POSITION_NED (the networks' steps) unsigned, the positions decoded in one numpy
    pass for all the networks (a pass per network cost ~50 us each at 250 vehicles), each network
    counting and tapping its own; any other poll, or one with a bad frame (its network reports it),
    is handled network by network as `poll` does. The same samples in the same order either way."""
    got = [(j, link, link.gather(0.0)) for j, link in polled]
    datas = [d for _, _, g in got for d in g.datas]
    joint = None
    if datas and not any(link.inbound.checks_signatures for _, link, _ in got) and all(map(is_packed_positions, datas)):
        stats = DecodeStats()
        joint = decode_packed_positions(datas, [t for _, _, g in got for t in g.times], stats)
        if stats.crc_errors:
            joint = None
    if joint is None:
        return _merge([(j, link.finish_poll(g)) for j, link, g in got])
    counts = [sum(map(len, g.datas)) // _LPN_FRAME_LEN for _, _, g in got]
    events = _merge([(j, link.finish_poll(g, k)) for (j, link, g), k in zip(got, counts)]).events
    pb = joint[0]
    sysid = pb.sysid + np.repeat(np.array([j * NETWORK_STRIDE for j, _, _ in got]), counts)
    return PollResult(events, PositionBatch(_ro(sysid), pb.time_boot_ms, pb.xyz, pb.t_recv_s))


def _keyed_tap(tap: FrameTap, base: int) -> FrameTap:
    def keyed(direction: Direction, sysid: int, data: bytes, t_s: float) -> None:
        tap(direction, base + sysid, data, t_s)
    return keyed


def _rekey(events: list[Event], base: int) -> list[Event]:
    """The poll's events in keys. They are this poll's own, fresh from the sub-link and seen by nobody
    yet, so each is re-keyed in place (a frozen dataclass's own __init__ sets its fields this way):
    dataclasses.replace per event cost more than decoding it, at 1,000 vehicles."""
    if base == 0:
        return events
    set_field = object.__setattr__
    for e in events:
        if hasattr(e, "sysid"):
            set_field(e, "sysid", base + e.sysid)
    return events


def _merge(results: list[tuple[int, PollResult]]) -> PollResult:
    """One PollResult in keys: each polled network's events and positions, network by network
    (the positions' sysids re-keyed once, after one concatenation)."""
    if not results:
        return PollResult([], PositionBatch.empty())
    if len(results) == 1 and results[0][0] == 0:
        return results[0][1]
    events: list[Event] = []
    for j, r in results:
        events.extend(_rekey(r.events, j * NETWORK_STRIDE))
    got = [(j, r.positions) for j, r in results if len(r.positions)]
    if not got:
        return PollResult(events, PositionBatch.empty())
    pos = [p for _, p in got]
    sysid = pos[0].sysid + got[0][0] * NETWORK_STRIDE if len(got) == 1 else np.concatenate([p.sysid for p in pos])
    if len(got) > 1 and any(j for j, _ in got):
        sysid += np.repeat(np.array([j * NETWORK_STRIDE for j, _ in got]), [len(p) for p in pos])
    if len(got) == 1:
        return PollResult(events, PositionBatch(_ro(sysid), pos[0].time_boot_ms, pos[0].xyz, pos[0].t_recv_s))
    return PollResult(events, PositionBatch(_ro(sysid), *(_ro(np.concatenate([getattr(p, f) for p in pos]))
                                                          for f in ("time_boot_ms", "xyz", "t_recv_s"))))
