"""MAVLink at the edge: connection strings, masks, frames, and the link backends.

The coordinator uses ``open_link`` (or a backend class) and the event types; it never sees a
pymavlink message object. The MAVSDK backend is imported on demand (it loads libcmavsdk).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from swarm_mav.errors import LinkError
from swarm_mav.link.base import FrameTap, Link, VehicleInfo, wait_heartbeats
from swarm_mav.link.budget import LinkBudget, frame_bytes, link_budget
from swarm_mav.link.codec import load_signing_key
from swarm_mav.link.endpoints import Endpoint, parse_endpoint
from swarm_mav.link.events import (
    CommandAck,
    Event,
    ExtendedState,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    LinkCounters,
    LocalPosition,
    Malformed,
    Origin,
    ParamValue,
    PollResult,
    PositionBatch,
    SetpointBatch,
    StatusText,
    Timesync,
)
from swarm_mav.link.frames import Geodetic, MissionFrame
from swarm_mav.link.masks import decode_mode, encode_mode, role_mode, type_mask_for

__all__ = [
    "open_link", "Link", "VehicleInfo", "FrameTap", "wait_heartbeats",
    "Endpoint", "parse_endpoint", "load_signing_key",
    "Heartbeat", "LocalPosition", "GlobalPosition", "HomePosition", "Origin", "CommandAck", "StatusText",
    "ExtendedState", "Timesync", "ParamValue", "Malformed", "Event", "PositionBatch", "SetpointBatch",
    "PollResult", "LinkCounters",
    "Geodetic", "MissionFrame", "type_mask_for", "role_mode", "decode_mode", "encode_mode",
    "LinkBudget", "link_budget", "frame_bytes",
]


def open_link(backend: str, connections: Sequence[str] | str, **kwargs: Any) -> Link:
    """Create (not yet opened) a link: backend 'pymavlink' (default) or 'mavsdk'. Use it as a
    context manager: ``with open_link("pymavlink", ["udpin:127.0.0.1:14540"]) as link: ...``"""
    if backend == "pymavlink":
        from swarm_mav.link.pymavlink import PymavlinkLink
        return PymavlinkLink(connections, **kwargs)
    if backend == "mavsdk":
        from swarm_mav.link.mavsdk import MavsdkLink
        return MavsdkLink(connections, **kwargs)
    raise LinkError(f"unknown link backend {backend!r}; use 'pymavlink' or 'mavsdk'")
