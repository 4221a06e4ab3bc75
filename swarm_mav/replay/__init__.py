"""`replay`: a flight record driven back through a fresh flight core (``check``), from what
``load`` reads; ``serve`` re-emits a record as live MAVLink vehicles."""

from __future__ import annotations

from swarm_mav.flight import Tick
from swarm_mav.record.control_start import CONTROL_START_EVENT, ControlStart
from swarm_mav.replay.check import Mismatch, ReplayCheck, check_record, replay_ticks, setpoints_of, write_replay_record
from swarm_mav.replay.load import SETPOINT_FIELDS, RecordedTick, ReplayInput, heartbeats_in, load_replay

__all__ = [
    "CONTROL_START_EVENT", "ControlStart", "RecordedTick", "ReplayInput", "Tick", "Mismatch",
    "ReplayCheck", "load_replay", "replay_ticks", "setpoints_of", "check_record", "write_replay_record",
    "heartbeats_in", "SETPOINT_FIELDS",
]
