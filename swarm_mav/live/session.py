"""One flight's record with its live view: what `run`, `replay` and the per-vehicle agent share.

`open_record_with_view` makes the FlightRecorder with the mission's painter (the live view's
channels are always recorded) and, for --live, the Foxglove server it publishes to, announced to
the operator and, with --live-wait, held until a viewer subscribes. `close_record_with_view`
finishes the file first (so its last messages are published) and then stops the server.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["close_record_with_view", "open_record_with_view"]


def open_record_with_view(path: str | Path, mission_text: str, scenario: Any, *, source: str,
                          say: Callable[[str], None], live: str | None = None, live_wait_s: float = 0.0,
                          rate: float | None = None, keep: np.ndarray | None = None,
                          **recorder_options: Any) -> tuple[Any, Any]:
    """(FlightRecorder, LiveServer or None). keep : fleet indices this record holds (an agent:
    its own vehicle), default all. rate : pacing of an offline source (replay)."""
    from swarm_mav.live.painter import LivePainter, PainterSetup
    from swarm_mav.record.writer import FlightRecorder

    server = None
    if live is not None:
        from swarm_mav.live.server import start_live

        server = start_live(live, say, rate=rate)
    try:
        recorder = FlightRecorder(path, mission_text, source=source, live=server,
                                  painter=LivePainter(PainterSetup.from_scenario(scenario, keep=keep)),
                                  **recorder_options)
    except BaseException:
        if server is not None:
            server.close(linger_s=0.0)
        raise
    if server is not None and live_wait_s > 0:
        from swarm_mav.live.server import wait_for_viewer

        wait_for_viewer(server, live_wait_s, say)
    return recorder, server


def close_record_with_view(recorder: Any, server: Any) -> Any:
    """Finish the record, then stop the live server. Returns the recorder's stats."""
    try:
        return recorder.close()
    finally:
        if server is not None:
            server.close()
