"""Two vehicles answering with one system id are refused before anything arms, with both named.

Two `sitl-mock` processes (PX4 flavour) both fly a vehicle with system id 2. They reach the ground
station through a small UDP router, as vehicles do through mavlink-router or MAVProxy. Through one
router socket, both vehicles have one source address, so only their two boot clocks give them away.
Through two sockets, they have two source addresses as well.
"""

from __future__ import annotations

import selectors
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarm_mav.cli import main as cli_main
from swarm_mav.coordinator.mockproc import MockProcess


class Router:
    """Forward every datagram from the mocks to the GCS port, from one socket (shared=True) or one
    per mock, and every datagram from the GCS to every mock address heard. Loopback only."""

    def __init__(self, gcs_port: int, n_inputs: int, shared: bool) -> None:
        self.gcs = ("127.0.0.1", gcs_port)
        self.inputs = [self._sock() for _ in range(n_inputs)]
        ups = [self._sock()] if shared else [self._sock() for _ in range(n_inputs)]
        self.up_of = {i: ups[0 if shared else i] for i in range(n_inputs)}
        self.ups = ups
        self.heard: dict[int, set[tuple[str, int]]] = {i: set() for i in range(n_inputs)}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def _sock() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        return s

    def port(self, i: int) -> int:
        return int(self.inputs[i].getsockname()[1])

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for i, s in enumerate(self.inputs):
            sel.register(s, selectors.EVENT_READ, ("in", i))
        for s in self.ups:
            sel.register(s, selectors.EVENT_READ, ("up", s))
        while not self._stop.is_set():
            for key, _ in sel.select(0.05):
                kind, ref = key.data
                try:
                    data, addr = key.fileobj.recvfrom(65535)  # type: ignore[union-attr]
                except BlockingIOError:
                    continue
                if kind == "in":
                    self.heard[ref].add(addr)
                    self.up_of[ref].sendto(data, self.gcs)
                else:
                    for i, addrs in self.heard.items():
                        if self.up_of[i] is ref:
                            for a in addrs:
                                self.inputs[i].sendto(data, a)
        sel.close()

    def __enter__(self) -> Router:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in self.inputs + self.ups:
            s.close()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(params=["one router socket", "two router sockets"])
def clash(request: pytest.FixtureRequest, mission_file) -> Iterator[tuple[Path, str]]:
    shared = request.param == "one router socket"
    gcs = _free_udp_port()
    fleet = mission_file("paper_formation", {
        "name": "clash", "duration_s": 12.0, "vehicles.count": 2, "vehicles.sysids": [1, 2],
        "vehicles.initial_positions": [[0.0, 0.0], [0.0, 10.0]],
        "vehicles.connection": f"udpin:127.0.0.1:{gcs}",
        "formation": {"type": "constant", "shape": {"kind": "line", "spacing_m": 4.0}},
        "graph": {"topology": "complete"}, "reference": {"type": "zero"},
    })
    intruder = mission_file("paper_formation", {
        "name": "intruder", "vehicles.count": 2, "vehicles.sysids": [2, 7],  # a mission has two at least
        "vehicles.initial_positions": [[20.0, 0.0], [20.0, 10.0]],
        "formation": {"type": "constant", "shape": {"kind": "line", "spacing_m": 4.0}},
        "graph": {"topology": "complete"}, "reference": {"type": "zero"},
    })
    with Router(gcs, 2, shared) as router, \
            MockProcess(["--mission", str(fleet), "--gcs-port", str(router.port(0)), "--prearm-s", "0"]), \
            MockProcess(["--mission", str(intruder), "--gcs-port", str(router.port(1)), "--prearm-s", "0"]):
        yield fleet, request.param


def test_two_vehicles_with_one_sysid_are_refused_before_arming(clash, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    mission, how = clash
    code = cli_main(["run", str(mission), "--connect", "--yes", "--out", str(tmp_path / "o"),
                     "--connect-timeout", "20"])
    out, err = capsys.readouterr()
    assert code == 1, out + err
    assert err.count("\n") == 1 and "Traceback" not in err, out + err
    assert "system id 2" in err and "more than one vehicle" in err
    if how == "one router socket":
        assert "two boot clocks interleave" in err  # one address: only the clocks tell
    else:  # the clocks, or both source addresses when a heartbeat of each came in the listening time
        assert "two boot clocks interleave" in err or err.count("127.0.0.1:") >= 2
    assert "arming" not in out.lower()
