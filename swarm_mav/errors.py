"""swarm-mav's exceptions: one base class, and each subclass also refines a builtin."""

from __future__ import annotations

__all__ = [
    "SwarmMavError",
    "MissionError",
    "GraphError",
    "StabilityError",
    "LinkError",
    "LinkTimeout",
    "VehicleRefused",
    "PreflightError",
    "RecordError",
    "Interrupted",
    "LiveError",
]


class SwarmMavError(Exception):
    """Base class of every error swarm-mav raises on purpose."""


class MissionError(SwarmMavError, ValueError):
    """A mission file is malformed. The message names the file and the field path."""

    def __init__(self, message: str, *, path: str | None = None, field: str | None = None) -> None:
        self.path = path
        self.field = field
        where = ": ".join(p for p in (path, field) if p)
        super().__init__(f"{where}: {message}" if where else message)


class GraphError(SwarmMavError, ValueError):
    """The communication graph does not meet a proposition's connectivity requirement."""


class StabilityError(SwarmMavError, ValueError):
    """Gains or observer make the closed loop non-Hurwitz."""


class LinkError(SwarmMavError, OSError):
    """A MAVLink connection failed or was given a bad connection string."""


class LinkTimeout(LinkError, TimeoutError):
    """A vehicle did not answer in time. The message names the vehicle."""


class VehicleRefused(SwarmMavError, RuntimeError):
    """An autopilot refused a command (COMMAND_ACK result or heartbeat never confirmed it)."""


class PreflightError(SwarmMavError, RuntimeError):
    """A pre-flight check failed, so nothing is armed."""


class RecordError(SwarmMavError, ValueError):
    """A flight record or log is unreadable, truncated or of the wrong kind."""


class Interrupted(SwarmMavError):
    """The operator stopped a run (Ctrl-C, SIGTERM) while a phase was waiting on the vehicles."""


class LiveError(SwarmMavError, OSError):
    """The live view (Foxglove WebSocket server) cannot start: a bad --live address or a taken port."""
