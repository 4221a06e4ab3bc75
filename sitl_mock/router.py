"""One UDP socket for a whole network of mock vehicles, as a MAVLink router serves one (``--router``).

A large swarm is wired as networks of up to 250 vehicles, each one radio or router port to the
ground station (Skybrush; mavlink-router). Frames then travel several to a datagram: MAVLink over
UDP is a byte stream cut into datagrams, and PX4, ArduPilot, mavlink-router and pymavlink all parse
each datagram frame by frame. With ``--router`` the mock's vehicles share one socket: a step's
telemetry of every vehicle goes out in datagrams of at most ``MAX_DATAGRAM`` bytes (whole frames,
never split), and each frame that arrives goes to the vehicle its target_system names (0, or a
message without a target, such as a GCS HEARTBEAT or TIMESYNC: every vehicle), as a router forwards.
At 250 vehicles and 50 Hz that is about 10 datagrams a step instead of 250 each way.
"""

from __future__ import annotations

import socket
from collections.abc import Iterable

from sitl_mock.transport import UdpLink
from swarm_mav.link.packing import MAX_DATAGRAM
from swarm_mav.link.targets import target_in_payload

__all__ = ["MAX_DATAGRAM", "RouterLink"]


class RouterLink(UdpLink):
    """The one socket of every vehicle of a ``--router`` mock. ``rows``: sysid -> vehicle index."""

    kind = "udp"

    def __init__(self, bind_host: str, remote: tuple[str, int], sysids: Iterable[int]) -> None:
        super().__init__(-1, bind_host, remote)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.rows = {int(s): i for i, s in enumerate(sysids)}
        self.all_rows = list(range(len(self.rows)))

    def send_packed(self, chunks: Iterable[bytes]) -> None:
        """Send the chunks (each one vehicle's frames of this step) back to back, at most
        MAX_DATAGRAM bytes a datagram (a chunk larger than that goes alone)."""
        parts: list[bytes] = []
        size = 0
        for c in chunks:
            if parts and size + len(c) > MAX_DATAGRAM:
                self.send(b"".join(parts))
                parts, size = [], 0
            parts.append(c)
            size += len(c)
        if parts:
            self.send(b"".join(parts))

    def rows_for(self, msgid: int, payload: bytes) -> list[int]:
        """The vehicle rows a frame is for: its target_system's, or every vehicle's (0, none, truncated)."""
        target = target_in_payload(msgid, payload)
        if target == 0:
            return self.all_rows
        row = self.rows.get(target)
        return [] if row is None else [row]
