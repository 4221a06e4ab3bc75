"""A lost TCP connection to an ArduPilot-style vehicle is dialled again with backoff, as MAVProxy
does (issue 9). Real sockets: the mock's TCP server process is stopped, so the connection closes,
and started again on the same port; the link reports both and the vehicle's heartbeats resume on
the new connection. Whether the vehicle counts as lost stays the watch's decision."""

from __future__ import annotations

import time

from swarm_mav.coordinator.mockproc import MockProcess
from swarm_mav.link.events import Heartbeat, StatusText
from swarm_mav.link.pymavlink import PymavlinkLink


def _poll_until(link: PymavlinkLink, want, timeout_s: float) -> list:
    seen: list = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        seen += link.poll(0.05).events
        if want(seen):
            return seen
    raise AssertionError(f"not seen within {timeout_s} s: {[type(e).__name__ for e in seen][-20:]}")


def test_lost_tcp_connection_is_dialled_again() -> None:
    from sitl_mock.ports import free_tcp_ports

    port = free_tcp_ports(1, stride=10)[0]
    args = ["--vehicles", "1", "--autopilot", "ardupilot", "--base-port", str(port)]
    beat = lambda evs: any(isinstance(e, Heartbeat) and e.sysid == 1 for e in evs)  # noqa: E731
    texts = lambda evs: [e.text for e in evs if isinstance(e, StatusText) and e.sysid == 0]  # noqa: E731
    link = PymavlinkLink([f"tcp:127.0.0.1:{port}"])
    try:
        with MockProcess(args):
            link.open()
            _poll_until(link, beat, 20.0)
        # the mock's process is gone: the connection closes, and redials are refused (backing off)
        seen = _poll_until(link, lambda evs: any("connection closed" in t for t in texts(evs)), 10.0)
        assert any("reconnecting" in t for t in texts(seen))
        with MockProcess(args):  # a vehicle on the same port again

            def back(evs: list) -> bool:
                k = next((i for i, e in enumerate(evs) if isinstance(e, StatusText) and "reconnected" in e.text), None)
                return k is not None and beat(evs[k:])

            _poll_until(link, back, 30.0)
    finally:
        link.close()
