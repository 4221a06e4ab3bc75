"""sitl_mock: a mock PX4/ArduPilot autopilot that simulates double integrators and speaks MAVLink 2 over UDP/TCP.

Public API::

    from sitl_mock import MockConfig, MockFleet, free_udp_ports, free_tcp_ports

    with MockFleet(MockConfig(vehicles=3, base_port=free_udp_ports(1)[0], prearm_s=0)) as fleet:
        fleet.endpoints          # ["udpin:127.0.0.1:P", ...], one per vehicle
        fleet.true_positions()   # (N, 3) local NED of each vehicle (its own home frame)
        fleet.true_positions("mission")

The command line (`sitl-mock`, see `sitl_mock.cli`) runs the same server as a process.
"""

from __future__ import annotations

import sys
import threading
from typing import Literal

import numpy as np

from sitl_mock.config import MockConfig
from sitl_mock.ports import free_tcp_ports, free_udp_ports
from sitl_mock.server import Endpoint, MockServer

__all__ = ["MockConfig", "MockFleet", "Endpoint", "free_udp_ports", "free_tcp_ports"]

Frame = Literal["local", "mission"]


class MockFleet:
    """Run a mock fleet in a background thread for the duration of a ``with`` block."""

    def __init__(self, config: MockConfig) -> None:
        self.config = config
        self.server: MockServer | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def __enter__(self) -> MockFleet:
        self.server = MockServer(self.config)
        # an in-process client and the mock's thread hand the GIL over at every datagram; the default
        # 5 ms switch interval would make each lockstep round trip cost ~15 ms (restored on exit)
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, 0.0002))
        ready = threading.Event()

        def target() -> None:
            try:
                self.server.run(ready=ready.set)  # type: ignore[union-attr]
            except BaseException as exc:  # surfaced by __exit__ / the next accessor
                self._error = exc
                ready.set()

        self._thread = threading.Thread(target=target, name="sitl-mock", daemon=True)
        self._thread.start()
        ready.wait(10.0)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.server is not None:
            self.server.stop()
        if self._thread is not None:
            self._thread.join(10.0)
        if self.server is not None:
            self.server.close()
        sys.setswitchinterval(self._switch_interval)
        if self._error is not None and not exc[0]:
            raise self._error

    @property
    def _srv(self) -> MockServer:
        if self.server is None:
            raise RuntimeError("MockFleet is not running; use it in a with block")
        if self._error is not None:
            raise RuntimeError(f"the mock's loop failed: {self._error!r}") from self._error
        return self.server

    @property
    def endpoints(self) -> list[str]:
        """The pymavlink connection string of each vehicle, in vehicle order."""
        return [e.connect for e in self._srv.endpoints]

    @property
    def endpoint_info(self) -> list[Endpoint]:
        return list(self._srv.endpoints)

    def _state(self, name: str, frame: Frame) -> np.ndarray:
        srv = self._srv
        with srv.lock:
            value = getattr(srv.core.plant, name).copy()
            if frame == "mission" and name == "p":
                value += srv.core.home_offset
        return value

    def true_positions(self, frame: Frame = "local") -> np.ndarray:
        """(N, 3) true positions: local NED about each vehicle's home, or in the mission frame."""
        return self._state("p", frame)

    def true_velocities(self, frame: Frame = "local") -> np.ndarray:
        """(N, 3) true NED velocities (the same in both frames: they differ by a translation)."""
        return self._state("v", frame)

    def true_accelerations(self) -> np.ndarray:
        """(N, 3) the acceleration applied over the last step (NED)."""
        return self._state("a", "local")

    def sim_time_s(self) -> float:
        return self._srv.core.t_us * 1e-6

    def modes(self) -> np.ndarray:
        with self._srv.lock:
            return self._srv.core.custom_mode.copy()

    def armed(self) -> np.ndarray:
        with self._srv.lock:
            return self._srv.core.armed.copy()

    def statustexts(self) -> list[tuple[int, float, str]]:
        """[(vehicle number, sim time s, text)] of every STATUSTEXT sent so far."""
        with self._srv.lock:
            return [(i + 1, t * 1e-6, s) for i, t, s in self._srv.core.statustext_log]

    def rejected_frames(self) -> tuple[int, int]:
        """(unsigned, wrongly signed) frames rejected by signing so far."""
        srv = self._srv
        return int(srv.rejected_unsigned.sum()), int(srv.rejected_bad_signature.sum())
