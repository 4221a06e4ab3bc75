"""The agents' Zenoh shell: keys, publishers, subscribers, liveliness and the fault injector.

Keys, under ``swarm-mav/<mission>`` (the mission name, with characters Zenoh reserves replaced):

- ``<sysid>/state``  each tick, `swarm_mav.agent.message` (binary); subscribed by in-neighbours only
- ``<sysid>/status`` a few per second, `swarm_mav.agent.roster.Status` (JSON); subscribed by all
- ``<sysid>/alive``  a liveliness token: Zenoh itself tells everyone when the agent goes
- ``operator``       `swarm-mav fleet start|hold|land`

Zenoh delivers on its own threads; callbacks only append to a queue, and the agent's loop drains
it (`events`), so everything the loop decides happens on one thread. Multicast scouting is off:
an agent talks to the endpoints it is given (loopback by default) and nothing else.
"""

from __future__ import annotations

import heapq
import json
import queue
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm_mav.agent.message import MessageError, StateMessage, decode, encode
from swarm_mav.agent.roster import Status, StatusError
from swarm_mav.errors import LinkError

__all__ = [
    "DEFAULT_ENDPOINT",
    "Bus",
    "BusEvent",
    "Faults",
    "mission_key",
    "open_router",
    "operator_publish",
    "zenoh_config",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # zenohd's default port, on loopback


def mission_key(name: str) -> str:
    """``swarm-mav/<mission>``, with the characters Zenoh reserves in keys replaced by '_'."""
    return "swarm-mav/" + (re.sub(r"[^A-Za-z0-9_.\-]", "_", name) or "_")


def zenoh_config(connect: Sequence[str] = (), listen: Sequence[str] = (), mode: str = "client") -> Any:
    import zenoh

    for e in list(connect) + list(listen):
        if not re.match(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$", e):
            raise LinkError(f"Zenoh endpoint {e!r} is not of the form tcp/HOST:PORT (or udp/, tls/, quic/)")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def _open(conf: Any, what: str) -> Any:
    import zenoh

    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:  # unreachable router, bad locator
        raise LinkError(f"cannot open the Zenoh session ({what}): {exc}") from None


def open_router(port: int) -> Any:
    """A Zenoh router on 127.0.0.1:port, in this process (what `run --agents` starts)."""
    return _open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"], mode="router"), f"router on port {port}")


@dataclass(frozen=True)
class BusEvent:
    kind: str  # 'state' | 'status' | 'alive' | 'operator' | 'bad'
    sysid: int
    payload: Any  # StateMessage | Status | bool | dict | str (what was wrong)


class Faults:
    """Receive-side fault injection for neighbour state messages: each is dropped with probability
    `drop`, the rest are delivered `delay_s` late (wall time, as a network would). Seeded."""

    def __init__(self, drop: float = 0.0, delay_s: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= drop < 1.0:
            raise ValueError(f"drop fraction must be in [0, 1), got {drop}")
        if not delay_s >= 0.0:
            raise ValueError(f"added delay must be >= 0 s, got {delay_s}")
        self.drop, self.delay_s = drop, delay_s
        self.rng = np.random.default_rng(seed)
        self.dropped = 0

    @property
    def active(self) -> bool:
        return self.drop > 0 or self.delay_s > 0

    def admit(self) -> bool:
        if self.drop > 0 and self.rng.random() < self.drop:
            self.dropped += 1
            return False
        return True


class Bus:
    """One agent's Zenoh session. listen_state : the in-neighbours' sysids."""

    def __init__(self, conf: Any, key: str, sysid: int, listen_state: Iterable[int], *,
                 faults: Faults | None = None, clock: Callable[[], float] = time.monotonic,
                 reliable_state: bool = False) -> None:
        import zenoh

        self.key, self.sysid = key, int(sysid)
        self.faults = faults or Faults()
        self.clock = clock
        self._q: queue.SimpleQueue[BusEvent] = queue.SimpleQueue()
        self._late: list[tuple[float, int, BusEvent]] = []
        self._n = 0
        self.received = 0
        self.session = _open(conf, f"agent sysid {sysid}")
        s = self.session
        try:
            # express: each tick's state goes out at once rather than waiting to be batched. Real
            # time drops a state when the link is congested (the next one is fresher); lockstep
            # blocks instead, because every neighbour waits for exactly this tick's state
            congestion = zenoh.CongestionControl.BLOCK if reliable_state else zenoh.CongestionControl.DROP
            self._state_pub = s.declare_publisher(f"{key}/{self.sysid}/state", express=True,
                                                  congestion_control=congestion)
            self._status_pub = s.declare_publisher(f"{key}/{self.sysid}/status")
            self._subs = [s.declare_subscriber(f"{key}/{int(j)}/state", self._on_state) for j in listen_state]
            self._subs.append(s.declare_subscriber(f"{key}/*/status", self._on_status))
            self._subs.append(s.declare_subscriber(f"{key}/operator", self._on_operator))
            self._subs.append(s.liveliness().declare_subscriber(f"{key}/*/alive", self._on_alive, history=True))
            self._token = s.liveliness().declare_token(f"{key}/{self.sysid}/alive")
        except BaseException:
            s.close()
            raise

    # ------------------------------------------------------------------ zenoh threads

    def _sender(self, sample: Any) -> int:
        try:
            return int(str(sample.key_expr)[len(self.key) + 1:].split("/", 1)[0])
        except ValueError:
            return -1

    def _on_state(self, sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except MessageError as exc:
            self._q.put(BusEvent("bad", self._sender(sample), str(exc)))
            return
        self._q.put(BusEvent("state", msg.sysid, msg))

    def _on_status(self, sample: Any) -> None:
        try:
            st = Status.decode(sample.payload.to_bytes())
        except StatusError as exc:
            self._q.put(BusEvent("bad", self._sender(sample), str(exc)))
            return
        if st.sysid != self.sysid:
            self._q.put(BusEvent("status", st.sysid, st))

    def _on_operator(self, sample: Any) -> None:
        try:
            cmd = json.loads(sample.payload.to_bytes())
            self._q.put(BusEvent("operator", -1, {"command": str(cmd["command"]), "id": str(cmd["id"])}))
        except (ValueError, KeyError, TypeError) as exc:
            self._q.put(BusEvent("bad", -1, f"unreadable operator command: {exc}"))

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        sid = self._sender(sample)
        if sid != self.sysid and sid >= 0:
            self._q.put(BusEvent("alive", sid, sample.kind == zenoh.SampleKind.PUT))

    # ------------------------------------------------------------------ the agent's thread

    def publish_state(self, msg: StateMessage) -> None:
        self._state_pub.put(encode(msg))

    def publish_status(self, st: Status) -> None:
        self._status_pub.put(st.encode())

    def _admit(self, ev: BusEvent, out: list[BusEvent]) -> None:
        if ev.kind != "state" or not self.faults.active:
            out.append(ev)
            return
        if not self.faults.admit():
            return
        if self.faults.delay_s > 0:
            self._n += 1
            heapq.heappush(self._late, (self.clock() + self.faults.delay_s, self._n, ev))
        else:
            out.append(ev)

    def events(self, timeout_s: float = 0.0) -> list[BusEvent]:
        """What arrived (and, with an added delay, what is now due); waits up to timeout_s for
        the first event when there is none."""
        out: list[BusEvent] = []
        deadline = self.clock() + timeout_s
        while True:
            try:
                while True:
                    self._admit(self._q.get_nowait(), out)
            except queue.Empty:
                pass
            now = self.clock()
            while self._late and self._late[0][0] <= now:
                out.append(heapq.heappop(self._late)[2])
            left = deadline - now
            if out or left <= 0:
                break
            wait = min(left, self._late[0][0] - now) if self._late else left
            try:
                self._admit(self._q.get(timeout=max(wait, 1e-4)), out)
            except queue.Empty:
                pass
        self.received += sum(1 for e in out if e.kind == "state")
        return out

    def close(self) -> None:
        try:
            self._token.undeclare()
        finally:
            self.session.close()


def operator_publish(conf: Any, key: str, command: str, command_id: str,
                     acked: Callable[[dict[int, Status]], bool], timeout_s: float) -> dict[int, Status]:
    """`fleet` command: publish `command` until `acked(statuses)` or the timeout; returns the
    latest status of every agent heard."""
    s = _open(conf, "operator")
    seen: dict[int, Status] = {}

    def on_status(sample: Any) -> None:
        try:
            st = Status.decode(sample.payload.to_bytes())
        except StatusError:
            return
        seen[st.sysid] = st

    try:
        sub = s.declare_subscriber(f"{key}/*/status", on_status)
        pub = s.declare_publisher(f"{key}/operator")
        body = json.dumps({"command": command, "id": command_id}).encode()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pub.put(body)
            time.sleep(0.2)  # re-sent at 5 Hz: a command is a state the agents converge to
            if acked(dict(seen)):
                break
        sub.undeclare()
        return dict(seen)
    finally:
        s.close()
