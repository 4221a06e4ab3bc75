"""Whom a MAVLink frame is for: its target_system, read from the payload by the message's layout.

What a router forwards by (a frame without a target, or with target 0, is for every system), and
what names the vehicle of an outgoing frame kept in a datagram of several (the record's reader).
Offsets come from pymavlink's own struct formats (wire order), so every message of the dialect is known.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import re
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["target_in_payload", "target_system_of"]


def _offsets() -> dict[int, int]:
    """msgid -> byte offset of target_system in the payload, for the messages that have one."""
    out: dict[int, int] = {}
    for msgid, cls in mavlink2.mavlink_map.items():
        names = list(cls.ordered_fieldnames)
        if "target_system" not in names:
            continue
        tokens = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))
        if len(tokens) != len(names):  # one struct item per field; anything else is not routed by target
            continue
        k = names.index("target_system")
        out[msgid] = struct.calcsize("<" + "".join(n + c for n, c in tokens[:k]))
    return out


_TARGET_OFFSET = _offsets()


def target_in_payload(msgid: int, payload: bytes) -> int:
    """A payload's target_system; 0 when the message has none or the payload was cut before it (a
    truncated MAVLink 2 payload is zero-extended: the target is then 0). 0 is for every system."""
    off = _TARGET_OFFSET.get(msgid)
    return payload[off] if off is not None and off < len(payload) else 0


def target_system_of(frame: bytes) -> int:
    """A whole frame's target_system (MAVLink 1 or 2); 0 when it has none or its payload was cut
    before it (a truncated MAVLink 2 payload is zero-extended: the target is then 0)."""
    if frame[0] == 0xFD:
        hl, plen, mid = 10, frame[1], frame[7] | frame[8] << 8 | frame[9] << 16
    else:
        hl, plen, mid = 6, frame[1], frame[5]
    return target_in_payload(mid, frame[hl:hl + plen])
