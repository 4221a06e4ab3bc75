"""Where each vehicle is: the link's vehicle table, and the route a setpoint takes to each sysid.

A vehicle is discovered by its autopilot HEARTBEAT (component 1). It is answered at the address it
sends from (``udpin``, ``tcpin``) or at the configured one (``udpout``, ``tcp``, serial); when it
moves (a reboot, a new port) its route follows. The send path reads the routes as arrays indexed
by sysid, so a tick's setpoints need no per-vehicle lookups.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm_mav.errors import LinkError
from swarm_mav.link import mmsg
from swarm_mav.link.base import VehicleInfo
from swarm_mav.link.transports import StreamTransport, Transport, UdpTransport

__all__ = ["Vehicle", "Routes"]


@dataclass
class Vehicle:
    sysid: int
    transport: Transport
    peer: Any
    autopilot: str = "generic"
    vehicle_type: int = 0
    mode: str = ""
    armed: bool = False
    last_heartbeat_s: float = 0.0
    home_amsl_m: float = math.nan
    seen_at: tuple[str, ...] = ()  # every address it has sent a HEARTBEAT from, oldest first

    def target(self) -> tuple[Callable[[bytes, Any], Any], Any]:
        """(sendto, peer): how a frame reaches this vehicle, bound once per route change."""
        return self.transport.sendto, self.peer

    def info(self) -> VehicleInfo:
        return VehicleInfo(self.sysid, self.autopilot, self.vehicle_type, self.mode, self.armed,
                           self.last_heartbeat_s, self.transport.describe(self.peer), self.seen_at)


class Routes:
    """The vehicle table and, per sysid, how its frames go out.

    targets : sysid -> (sendto, peer); known : (256,) discovered; batch_index : (256,) index into
    ``batchers`` of the socket that can send a tick in one sendmmsg, -1 for one send per datagram;
    sockaddr : (256, 16) each peer as a struct sockaddr_in for sendmmsg; address : (256,) the same as
    one number (equal numbers, equal sockaddrs) to tell cheaply whether a batch goes to one address."""

    def __init__(self) -> None:
        self.vehicles: dict[int, Vehicle] = {}
        self.targets: dict[int, tuple[Callable[[bytes, Any], Any], Any]] = {}
        self.known = np.zeros(256, dtype=bool)
        self.batch_index = np.full(256, -1, dtype=np.int64)
        self.sockaddr = np.zeros((256, 16), dtype=np.uint8)
        self.address = np.full(256, -1, dtype=np.int64)  # sockaddr as a number: one per distinct peer
        self._address_ids: dict[bytes, int] = {}
        self.batchers: list[UdpTransport] = []

    def use_batchers(self, transports: list[Transport]) -> None:
        """The sockets that can take a tick's setpoints in one sendmmsg; routes bound before are stale."""
        self.batchers = [t for t in transports if isinstance(t, UdpTransport) and t.batch is not None]
        for i, t in enumerate(self.batchers):
            t.batch_index = i
        self.batch_index[:] = -1

    def heard(self, sysid: int, transport: Transport, peer: Any) -> Vehicle:
        """The autopilot of ``sysid`` sent a HEARTBEAT from ``peer`` on ``transport``: discover it, or
        follow it if it moved. A stream is its own transport."""
        tr = peer if isinstance(peer, StreamTransport) else transport
        v = self.vehicles.get(sysid)
        if v is None:
            v = Vehicle(sysid, tr, peer)
            self.vehicles[sysid] = v
            self.bind(v)
        elif v.transport is not tr or v.peer != peer:
            v.transport, v.peer = tr, peer  # follow a vehicle that moved (reboot, new port)
            self.bind(v)
        else:
            return v
        where = tr.describe(peer)
        if where not in v.seen_at:
            v.seen_at += (where,)
        return v

    def bind(self, v: Vehicle) -> None:
        """Route setpoints to v where it now is: its bound (sendto, peer) and, behind an IPv4 UDP
        socket that can batch, its sockaddr for sendmmsg."""
        self.targets[v.sysid] = v.target()
        self.known[v.sysid] = True
        tr = v.transport
        if isinstance(tr, UdpTransport) and tr.batch is not None and tr.batch_index >= 0 and isinstance(v.peer, tuple):
            name = mmsg.sockaddr_in(v.peer)
            self.sockaddr[v.sysid] = np.frombuffer(name, dtype=np.uint8)
            self.address[v.sysid] = self._address_ids.setdefault(name, len(self._address_ids))
            self.batch_index[v.sysid] = tr.batch_index
        else:
            self.batch_index[v.sysid] = -1

    def vehicle(self, sysid: int) -> Vehicle:
        v = self.vehicles.get(sysid)
        if v is None:
            raise LinkError(f"vehicle sysid {sysid} has not been discovered (no HEARTBEAT from it yet)")
        return v
