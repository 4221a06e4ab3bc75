"""One UDP socket for a whole network of mock vehicles, as a MAVLink router serves one (``--router``).

A large swarm is wired as networks of up to 250 vehicles, each one radio or router port to the
ground station (Skybrush; mavlink-router). Frames then travel several to a datagram: MAVLink over
UDP is a byte stream cut into datagrams, and PX4, ArduPilot, mavlink-router and pymavlink all parse
each datagram frame by frame. With ``--router`` the mock's vehicles share one socket: a step's
telemetry of every vehicle goes out in datagrams of at most ``MAX_DATAGRAM`` bytes (whole frames,
never split), and each frame that arrives goes to the vehicle its target_system names (0, or a
message without a target, such as a GCS HEARTBEAT or TIMESYNC: every vehicle), as a router forwards.
At 250 vehicles and 50 Hz that is about 10 datagrams a step instead of 250 each way; on loopback
(``--max-datagram 65000``, what `swarm-mav run` asks of its embedded mock) one.
"""

from __future__ import annotations

import socket
from collections.abc import Iterable

import numpy as np

from sitl_mock.codec import SMALL_BATCH_MAX_ROWS, batch_crc, crc16, mavlink, payload_dtype
from sitl_mock.transport import UdpLink
from swarm_mav.link.packing import MAX_DATAGRAM, pack_datagrams
from swarm_mav.link.targets import target_in_payload

__all__ = ["MAX_DATAGRAM", "RouterLink", "looks_like_setpoints", "setpoint_frames"]

_SP = mavlink.MAVLink_set_position_target_local_ned_message
_SP_SIZE = payload_dtype(_SP).itemsize  # 53
_SP_FRAME = 12 + _SP_SIZE
# an unsigned MAVLink 2 frame of a whole SET_POSITION_TARGET_LOCAL_NED: magic, length, incompat, then msgid
_SP_HEAD = np.array([0xFD, _SP_SIZE, 0], dtype=np.uint8)
_SP_MSGID = np.frombuffer(int(_SP.id).to_bytes(3, "little"), dtype=np.uint8)
_SP_TARGET = 10 + payload_dtype(_SP).fields["target_system"][1]  # type: ignore[index]  # its frame offset
_SP_EXTRA = bytes((int(_SP.crc_extra),))
_SP_PREFIX, _SP_ID = bytes(_SP_HEAD), bytes(_SP_MSGID)


def looks_like_setpoints(data: bytes) -> bool:
    """Whole SET_POSITION_TARGET_LOCAL_NED frames by length, and the first one by its header: worth
    `setpoint_frames` (which checks every frame)."""
    return bool(data) and not len(data) % _SP_FRAME and data[:3] == _SP_PREFIX and data[7:10] == _SP_ID


def setpoint_frames(data: bytes) -> np.ndarray | None:
    """(k, frame length) uint8 rows when ``data`` is k whole, unsigned MAVLink 2
    SET_POSITION_TARGET_LOCAL_NED frames back to back, every CRC good (a ground station's tick to a
    network, link.packing, or several such datagrams joined); None for anything else (the general
    path splits and counts it)."""
    n = len(data)
    if n == 0 or n % _SP_FRAME:
        return None
    end = _SP_FRAME - 2
    if n // _SP_FRAME <= SMALL_BATCH_MAX_ROWS:  # a few: header and the C CRC per frame, on the bytes
        for o in range(0, n, _SP_FRAME):
            if (data[o:o + 3] != _SP_PREFIX or data[o + 7:o + 10] != _SP_ID
                    or crc16(data[o + 1:o + end] + _SP_EXTRA) != data[o + end] | data[o + end + 1] << 8):
                return None
        return np.frombuffer(data, dtype=np.uint8).reshape(-1, _SP_FRAME)
    a = np.frombuffer(data, dtype=np.uint8).reshape(-1, _SP_FRAME)
    if not ((a[:, :3] == _SP_HEAD).all() and (a[:, 7:10] == _SP_MSGID).all()):
        return None
    crc = a[:, end].astype(np.uint16) | (a[:, end + 1].astype(np.uint16) << 8)
    return a if bool((batch_crc(a[:, 1:end], _SP_EXTRA[0]) == crc).all()) else None  # every CRC in one pass


class RouterLink(UdpLink):
    """The one socket of every vehicle of a ``--router`` mock. ``rows``: sysid -> vehicle index."""

    kind = "udp"

    def __init__(self, bind_host: str, remote: tuple[str, int], sysids: Iterable[int],
                 max_datagram: int = MAX_DATAGRAM) -> None:
        super().__init__(-1, bind_host, remote)
        self.max_datagram = max_datagram
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.rows = {int(s): i for i, s in enumerate(sysids)}
        self.all_rows = list(range(len(self.rows)))
        self.row_of = np.full(256, -1, dtype=np.int64)  # sysid -> vehicle row (-1: none here)
        self.row_of[list(self.rows)] = list(self.rows.values())

    def send_packed(self, chunks: Iterable[bytes]) -> None:
        """Send the chunks (each one vehicle's frames of this step) back to back, at most
        max_datagram bytes a datagram (a chunk larger than that goes alone): link.packing's rule."""
        for datagram in pack_datagrams(list(chunks), self.max_datagram)[0]:
            self.send(datagram)

    def setpoint_rows(self, frames: np.ndarray) -> np.ndarray | None:
        """(k,) the vehicle row each `setpoint_frames` row is for, or None when one targets system 0
        (every vehicle) or a system not behind this socket (the general path handles those)."""
        rows = self.row_of[frames[:, _SP_TARGET]]
        return None if np.count_nonzero(rows < 0) else rows

    def rows_for(self, msgid: int, payload: bytes) -> list[int]:
        """The vehicle rows a frame is for: its target_system's, or every vehicle's (0, none, truncated)."""
        target = target_in_payload(msgid, payload)
        if target == 0:
            return self.all_rows
        row = self.rows.get(target)
        return [] if row is None else [row]
