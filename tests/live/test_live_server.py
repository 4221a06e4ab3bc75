"""LiveServer (foxglove-sdk's server) against a real WebSocket client on loopback."""

from __future__ import annotations

import orjson
import pytest
from ws_client import FoxgloveClient

from swarm_mav.errors import LiveError
from swarm_mav.live.server import LiveAddress, LiveServer, parse_live_address

SCHEMA = orjson.dumps({"type": "object", "properties": {"k": {"type": "integer"}}})


def test_parse_live_address() -> None:
    assert parse_live_address(None) == LiveAddress("127.0.0.1", 8765)
    assert parse_live_address("0.0.0.0:9000") == LiveAddress("0.0.0.0", 9000)
    assert parse_live_address(":0") == LiveAddress("127.0.0.1", 0)
    assert parse_live_address("8766") == LiveAddress("127.0.0.1", 8766)
    assert parse_live_address("[::1]:8765") == LiveAddress("::1", 8765)
    for bad in ("localhost:web", "127.0.0.1:70000"):
        with pytest.raises(LiveError, match="--live"):
            parse_live_address(bad)


def test_port_taken_is_a_clear_error() -> None:
    with LiveServer("127.0.0.1:0") as a, pytest.raises(
            LiveError, match=f"cannot serve the live view on 127.0.0.1:{a.address.port}"):
        LiveServer(a.address)


def _publish(srv: LiveServer, topic: str, k: int, pad: int = 0) -> bytes:
    data = orjson.dumps({"k": k, "pad": "x" * pad})
    srv.publish(topic, "test.K", "jsonschema", SCHEMA, "json", data, 1_000 + k)
    return data


def test_a_subscribed_client_gets_the_bytes_and_log_times_published() -> None:
    with LiveServer("127.0.0.1:0") as srv:
        for topic in ("/a", "/b", "/c"):
            srv.channel(topic, "test.K", "jsonschema", SCHEMA, "json")  # advertised before a client
        client = FoxgloveClient(srv.url, ["/a", "/b"]).start()
        assert client.subscribed.wait(30) and client.error is None
        assert srv.wait_for_subscriber(30)
        sent = {(topic, 1_000 + k): _publish(srv, topic, k) for k in range(50) for topic in ("/a", "/b", "/c")}
        assert srv.subscriptions == {"/a": 1, "/b": 1}
        assert client.wait_until(lambda got: len(got) >= 100, 60)
    client.join(30)  # the server's stop ends the session
    assert client.error is None, client.error
    assert client.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    got = {(r.topic, r.log_time): r.data for r in client.received}
    assert {t for t, _ in got} <= {"/a", "/b"}  # never what it did not ask for
    assert len(got) == 100 and all(sent[key] == data for key, data in got.items())
    assert client.channels["/a"]["schemaName"] == "test.K" and client.channels["/a"]["encoding"] == "json"


def test_a_stalled_client_never_blocks_publish_nor_starves_another() -> None:
    """A viewer that subscribes and then reads nothing: publishing far more than its queue and its
    socket buffers must still return (else this test hangs and times out), and a reading client
    still gets the newest message."""
    with LiveServer("127.0.0.1:0", backlog=64) as srv:
        srv.channel("/a", "test.K", "jsonschema", SCHEMA, "json")
        stalled = FoxgloveClient(srv.url, ["/a"], stall=True).start()
        reader = FoxgloveClient(srv.url, ["/a"]).start()
        assert stalled.subscribed.wait(30) and reader.subscribed.wait(30)
        for k in range(2000):  # 2000 x 10 kB = 20 MB: far past the socket buffers
            _publish(srv, "/a", k, pad=10_000)
        assert srv.published == 2000 and srv.dropped == 0
        stalled.stop()  # it disconnects mid-stream
        last = _publish(srv, "/a", 2000)
        assert reader.wait_until(lambda got: got and got[-1].data == last, 60)
    reader.join(30)
    assert reader.error is None and stalled.error is None


def test_rate_paces_by_log_time_on_the_wall_clock() -> None:
    slept: list[float] = []
    now = [100.0]
    with LiveServer("127.0.0.1:0", rate=2.0) as srv:
        srv._clock = lambda: now[0]
        srv._sleep = lambda s: (slept.append(s), now.__setitem__(0, now[0] + s))
        for t_ns in (0, 1_000_000_000, 3_000_000_000, 3_000_000_000):
            srv.publish("/a", "test.K", "jsonschema", SCHEMA, "json", b"{}", t_ns)
    assert slept == pytest.approx([0.5, 1.0])  # 1 s and 2 s of log time at 2x; none for a tie
    with pytest.raises(LiveError, match="--rate"):
        LiveServer("127.0.0.1:0", rate=0.0)
