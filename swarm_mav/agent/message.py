"""The agents' state message: what vehicle i tells the vehicles that listen to it, once per tick.

Encoding: a fixed little-endian `struct` layout, version byte first::

    offset size  field
    0      1     version (STATE_VERSION = 1)
    1      1     flags (bit 0 airborne, bit 1 ready, bit 2 formation, bit 3 holding)
    2      1     n, the formation dimension (2 or 3)
    3      1     sysid
    4      4     mission hash (first 4 bytes of the mission file's SHA-256)
    8      4     seq, uint32, +1 per message
    12     8     t_s, float64: mission time of the sample (the vehicle's own clock)
    20     24    p, 3 x float64: mission-frame NED position of that sample (m)
    44     8n    phi, n x float64
    44+8n  8n    vd_hat, n x float64

76 bytes in 2D, 92 in 3D. Why this and not CBOR / protobuf / JSON: the fields never change shape
within a version, so a fixed layout needs no schema compiler and no new dependency; it carries
float64 bit for bit (JSON would round-trip too, but at three times the size and twenty times the
decode cost), decodes with one `struct.unpack_from`, and the version byte lets a later layout
coexist: a receiver refuses a version it does not know rather than misreading it.
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass

import numpy as np

from swarm_mav.errors import SwarmMavError

__all__ = [
    "FLAG_AIRBORNE",
    "FLAG_FORMATION",
    "FLAG_HOLDING",
    "FLAG_READY",
    "STATE_VERSION",
    "MessageError",
    "StateMessage",
    "decode",
    "encode",
    "mission_hash",
]

STATE_VERSION = 1
FLAG_AIRBORNE, FLAG_READY, FLAG_FORMATION, FLAG_HOLDING = 1, 2, 4, 8
_HEAD = struct.Struct("<BBBB4sId3d")


class MessageError(SwarmMavError, ValueError):
    """A state message that cannot be read: wrong version, length, mission or a non-finite field."""


def mission_hash(mission_text: str) -> bytes:
    """The 4-byte mission identity every agent compares: SHA-256 of the mission file's text."""
    return hashlib.sha256(mission_text.encode("utf-8")).digest()[:4]


@dataclass(frozen=True, eq=False)
class StateMessage:
    sysid: int
    seq: int
    t_s: float
    p: np.ndarray  # (3,) mission frame NED
    phi: np.ndarray  # (n,)
    vd_hat: np.ndarray  # (n,)
    flags: int = 0
    mission: bytes = b"\0\0\0\0"

    @property
    def dimension(self) -> int:
        return int(self.phi.shape[0])


def encode(msg: StateMessage) -> bytes:
    n = msg.dimension
    body = struct.pack(f"<{2 * n}d", *msg.phi.tolist(), *msg.vd_hat.tolist())
    return _HEAD.pack(STATE_VERSION, msg.flags & 0xFF, n, msg.sysid, msg.mission, msg.seq & 0xFFFFFFFF,
                      msg.t_s, *msg.p.tolist()) + body


def decode(data: bytes, *, mission: bytes | None = None) -> StateMessage:
    """Read one message; MessageError names what is wrong (and never returns NaN or Inf)."""
    if len(data) < _HEAD.size:
        raise MessageError(f"state message of {len(data)} bytes, expected at least {_HEAD.size}")
    if data[0] != STATE_VERSION:
        raise MessageError(f"state message version {data[0]}, this agent reads version {STATE_VERSION}")
    _, flags, n, sysid, mhash, seq, t_s, *p = _HEAD.unpack_from(data)
    if n not in (2, 3) or len(data) != _HEAD.size + 16 * n:
        raise MessageError(f"state message from sysid {sysid}: {len(data)} bytes for dimension {n}, "
                           f"expected {_HEAD.size + 16 * n} and n in (2, 3)")
    if mission is not None and mhash != mission:
        raise MessageError(f"state message from sysid {sysid} is for mission {mhash.hex()}, "
                           f"this agent flies {mission.hex()}")
    rest = struct.unpack_from(f"<{2 * n}d", data, _HEAD.size)
    if not all(math.isfinite(x) for x in (t_s, *p, *rest)):
        raise MessageError(f"state message from sysid {sysid} seq {seq} has a non-finite field")
    return StateMessage(sysid, seq, t_s, np.array(p), np.array(rest[:n]), np.array(rest[n:]), flags, mhash)
