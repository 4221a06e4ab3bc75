"""A Foxglove WebSocket client for tests, built on the `websockets` package.

It speaks the protocol as a viewer does: offer the subprotocol, read the server's `serverInfo`
and `advertise` JSON messages, send `subscribe` with the advertised channel ids, and decode the
binary `messageData` frames (opcode 1, u32 subscription id, u64 log time ns, payload).
Runs its own asyncio loop in a thread, so tests stay synchronous.
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading
from dataclasses import dataclass, field
from typing import Any

import websockets

# foxglove-sdk 0.30 serves `foxglove.sdk.v1`; older servers speak `foxglove.websocket.v1`
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 1


@dataclass
class Received:
    topic: str
    log_time: int
    data: bytes


@dataclass
class FoxgloveClient:
    """Connect to `url`, subscribe to `topics` once all are advertised, collect messages until
    the server closes or `stop()`. stall=True: subscribe and then never read (a frozen viewer);
    `disconnect_after` messages (or on stall, seconds of wall time never used: see stop())."""

    url: str
    topics: list[str]
    stall: bool = False
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    received: list[Received] = field(default_factory=list)
    subprotocol: str | None = None
    error: BaseException | None = None

    def __post_init__(self) -> None:
        self.subscribed = threading.Event()
        self._stop: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=self._main, daemon=True)
        self._ready = threading.Event()
        self._arrived = threading.Condition()

    def start(self) -> FoxgloveClient:
        self._thread.start()
        self._ready.wait(10)
        return self

    def _main(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(self._session())
        except Exception as exc:  # noqa: BLE001 - the test reads and reports it
            self.error = exc
        finally:
            self._ready.set()
            self.subscribed.set()
            self._loop.close()

    async def _session(self) -> None:
        self._stop = asyncio.Event()
        self._ready.set()
        async with websockets.connect(self.url, subprotocols=SUBPROTOCOLS,  # type: ignore[arg-type]
                                      max_size=None, open_timeout=30) as ws:
            self.subprotocol = ws.subprotocol
            by_id = await self._subscribe(ws)
            self.subscribed.set()
            if self.stall:
                await self._stop.wait()  # read nothing: the server's queue for us fills
                return
            reader = asyncio.ensure_future(self._read(ws, by_id))
            stopper = asyncio.ensure_future(self._stop.wait())
            await asyncio.wait({reader, stopper}, return_when=asyncio.FIRST_COMPLETED)
            reader.cancel()
            stopper.cancel()

    async def _subscribe(self, ws: Any) -> dict[int, str]:
        while not all(t in self.channels for t in self.topics):
            msg = json.loads(await ws.recv())
            if msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
        subs = [{"id": k, "channelId": self.channels[t]["id"]} for k, t in enumerate(self.topics)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        return {k: t for k, t in enumerate(self.topics)}

    async def _read(self, ws: Any, by_id: dict[int, str]) -> None:
        try:
            async for frame in ws:
                if isinstance(frame, bytes) and frame[0] == OP_MESSAGE_DATA:
                    _, sub, t = struct.unpack_from("<BIQ", frame)
                    with self._arrived:
                        self.received.append(Received(by_id[sub], t, bytes(frame[13:])))
                        self._arrived.notify_all()
        except websockets.ConnectionClosed:
            return

    def wait_until(self, predicate: Any, timeout: float) -> bool:
        """Block until predicate(received) is true (re-checked at each message), or timeout."""
        with self._arrived:
            return self._arrived.wait_for(lambda: predicate(self.received), timeout)

    def stop(self) -> None:
        """Disconnect (if still connected) and wait for the client thread."""
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass  # the loop already finished
        self._thread.join(30)

    def join(self, timeout: float) -> None:
        """Wait for the server to end the session."""
        self._thread.join(timeout)
