"""The live view's server: foxglove-sdk's WebSocket server, fed with the record's own messages.

`LiveServer.publish` takes a message exactly as the recorder writes it into run.mcap (topic,
schema, encoding, bytes, log time) and logs it on a foxglove-sdk channel of the same topic and
schema, so a Foxglove client sees the record's channels while they are written. The SDK owns
the protocol (Foxglove WebSocket, subprotocol `foxglove.sdk.v1` in foxglove-sdk 0.30) and the
sockets; nothing here speaks WebSocket.

Never blocking the flight: `publish` is called on the recorder's writer side, never in the
control loop, and the SDK gives each client a bounded queue that drops the oldest message when
the client does not keep up (a stalled client costs memory up to `backlog` messages, not time).
A message the server could not take (the server stopped, a bad channel) is counted in
`dropped`, never raised into the writer.

Pacing (`rate`): offline sources (replay) publish faster than real time; with `rate` set, each
message waits until its log time, scaled by 1 / rate, has passed on the wall clock since the
first one (the live side is the one place wall time is used). `run` publishes as it flies
(rate None).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Self

import foxglove
from foxglove.websocket import Capability, ServerListener

from swarm_mav.errors import LiveError
from swarm_mav.live.options import DEFAULT_LIVE_ADDRESS

__all__ = [
    "DEFAULT_LIVE_ADDRESS",
    "LiveAddress",
    "LiveServer",
    "parse_live_address",
    "start_live",
    "wait_for_viewer",
]

SUBSCRIBE_SETTLE_S = 0.2  # a viewer's one subscribe request arrives as one callback per channel
DEFAULT_BACKLOG = 1024  # messages a slow client may have queued before the oldest are dropped


@dataclass(frozen=True)
class LiveAddress:
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.host}:{self.port}"


def parse_live_address(text: str | None) -> LiveAddress:
    """'HOST:PORT', ':PORT', 'PORT' or None (the default 127.0.0.1:8765). Port 0: the OS picks."""
    raw = DEFAULT_LIVE_ADDRESS if text in (None, "") else str(text)
    host, sep, port_s = raw.rpartition(":")
    if not sep:
        host, port_s = "", raw
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_s)
    except ValueError:
        raise LiveError(f"--live expects HOST:PORT (e.g. {DEFAULT_LIVE_ADDRESS}), got {raw!r}") from None
    if not 0 <= port <= 65535:
        raise LiveError(f"--live port must be 0..65535, got {port} in {raw!r}")
    return LiveAddress(host, port)


class _Listener(ServerListener):
    """Counts subscriptions so that a caller can wait for its first viewer."""

    def __init__(self) -> None:
        self.subscribed = threading.Event()
        self.subscriptions: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._events = 0

    def on_subscribe(self, client: object, channel: object) -> None:
        with self._lock:
            self.subscriptions[getattr(channel, "topic", "?")] += 1
            self._events += 1
            self._changed.notify_all()
        self.subscribed.set()

    def settle(self, quiet_s: float, deadline: float) -> None:
        """Return once no subscription has come for quiet_s (or at the monotonic deadline): a viewer
        subscribes to several channels in one request, which the SDK reports one channel at a time."""
        with self._lock:
            while True:
                seen = self._events
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._changed.wait(min(quiet_s, left))
                if self._events == seen:  # quiet for quiet_s (or woken without a change): settled
                    return

    def on_unsubscribe(self, client: object, channel: object) -> None:
        with self._lock:
            self.subscriptions[getattr(channel, "topic", "?")] -= 1


class LiveServer:
    """A Foxglove WebSocket server on `address` for one flight (its own foxglove Context, so
    several servers in one process never share channels).

    rate : None (publish as messages come) or a speed factor for offline sources (1.0 = the
    recorded speed). backlog : per-client queue length of the SDK.
    """

    def __init__(self, address: LiveAddress | str | None = None, *, name: str = "swarm-mav",
                 rate: float | None = None, backlog: int = DEFAULT_BACKLOG) -> None:
        addr = address if isinstance(address, LiveAddress) else parse_live_address(address)
        if rate is not None and not rate > 0:
            raise LiveError(f"--rate must be > 0, got {rate}")
        self._context = foxglove.Context()
        self._listener = _Listener()
        try:
            self._server = foxglove.start_server(
                name=name, host=addr.host, port=addr.port, context=self._context,
                server_listener=self._listener, capabilities=[Capability.Time],
                message_backlog_size=int(backlog))
        except (RuntimeError, OSError, ValueError) as exc:  # FoxgloveError arrives as RuntimeError
            raise LiveError(f"cannot serve the live view on {addr}: {exc}") from exc
        self.address = LiveAddress(addr.host, int(self._server.port))
        self.rate = rate
        self._channels: dict[str, foxglove.Channel] = {}
        self._t0: tuple[int, float] | None = None  # (first log time, its wall time) when pacing
        self._clock, self._sleep = time.monotonic, time.sleep  # the one wall clock (tests swap it)
        self.published = 0
        self.dropped = 0
        self._closed = False

    @property
    def url(self) -> str:
        return f"ws://{self.address}"

    def channel(self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
                message_encoding: str) -> foxglove.Channel:
        """The SDK channel of a topic, advertised to clients from its creation on."""
        ch = self._channels.get(topic)
        if ch is None:
            schema = foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
            ch = foxglove.Channel(topic, schema=schema, message_encoding=message_encoding,
                                  context=self._context)
            self._channels[topic] = ch
        return ch

    def publish(self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
                message_encoding: str, data: bytes, log_time_ns: int) -> None:
        """Log one record message to every subscribed client (paced when `rate` is set)."""
        if self._closed:
            self.dropped += 1
            return
        if self.rate is not None:
            self._pace(int(log_time_ns))
        try:
            self.channel(topic, schema_name, schema_encoding, schema_data, message_encoding).log(
                data, log_time=int(log_time_ns))
        except (RuntimeError, ValueError, TypeError):  # never into the writer: count it
            self.dropped += 1
            return
        self.published += 1

    def _pace(self, t_ns: int) -> None:
        now = self._clock()
        if self._t0 is None:
            self._t0 = (t_ns, now)
            return
        due = self._t0[1] + (t_ns - self._t0[0]) / 1e9 / float(self.rate or 1.0)
        if due > now:
            self._sleep(due - now)  # the recorded pace; only an offline source waits on it

    def broadcast_time(self, t_ns: int) -> None:
        """Tell clients the flight's current log time (Foxglove's playback clock)."""
        if not self._closed:
            self._server.broadcast_time(int(t_ns))

    def wait_for_subscriber(self, timeout_s: float, settle_s: float = SUBSCRIBE_SETTLE_S) -> bool:
        """Block until some client subscribes (True), or timeout (False). After the first channel,
        wait until its other channels' subscriptions have come too (settle_s without a new one), so
        that the first message of every channel it asked for reaches it."""
        deadline = time.monotonic() + timeout_s
        if not self._listener.subscribed.wait(timeout_s):
            return False
        self._listener.settle(settle_s, deadline)
        return True

    @property
    def subscriptions(self) -> dict[str, int]:
        return {k: v for k, v in self._listener.subscriptions.items() if v > 0}

    def close(self, linger_s: float = 1.0) -> None:
        """Stop serving. With a viewer subscribed, first give its queue up to linger_s of wall
        time to drain (the SDK drops what is still queued at stop, and has no drain call), so a
        viewer sees the flight's last messages."""
        if not self._closed:
            self._closed = True
            if self.subscriptions and linger_s > 0:
                self._sleep(linger_s)
            self._server.stop()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def start_live(address: str | None, say: Callable[[str], None], *, rate: float | None = None) -> LiveServer:
    """The server for one command's --live, announced to the operator with how to open it."""
    live = LiveServer(address, rate=rate)
    say(f"live view: {live.url} (Foxglove: Open connection > Foxglove WebSocket; layout: "
        "docs/foxglove-layout.json)")
    return live


def wait_for_viewer(live: LiveServer, timeout_s: float, say: Callable[[str], None]) -> bool:
    """--live-wait: hold the start until a viewer subscribes, or timeout_s passes."""
    if timeout_s <= 0:
        return False
    say(f"live view: waiting up to {timeout_s:g} s for a viewer to subscribe")
    seen = live.wait_for_subscriber(timeout_s)
    if not seen:
        say("live view: no viewer subscribed; going on")
    return seen
