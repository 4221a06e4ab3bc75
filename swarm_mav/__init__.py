"""swarm-mav: a MAVLink bridge that flies PX4 and ArduPilot vehicles in formation and flocking."""

from __future__ import annotations

__version__ = "0.1.0"
