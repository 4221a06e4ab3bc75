"""A recorded flight played to the live view: every message of a record, as recorded, in log-time
order, paced by the server's rate (`replay --serve --live`).

The bytes, schemas and encodings are the file's own, so the viewer sees exactly what a Foxglove
user opening run.mcap would, at the recorded speed (or `--rate`). A record written before the
live view existed has no /swarm/scene; `swarm-mav replay` writes a record that has one.
"""

from __future__ import annotations

import threading
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from swarm_mav.errors import RecordError
from swarm_mav.live.server import LiveServer

__all__ = ["PlaybackThread", "advertise_record", "publish_record"]


def advertise_record(path: str | Path, live: LiveServer) -> int:
    """Create the record's channels on the server before playing (so a viewer can subscribe,
    e.g. during --live-wait); returns how many. Needs the file's summary (a finished record)."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except (McapError, OSError, ValueError) as exc:
        raise RecordError(f"{path}: cannot read the record's channels ({exc})") from exc
    if summary is None:
        return 0  # an unfinished file: channels appear as they are played
    n = 0
    for ch in summary.channels.values():
        sc = summary.schemas.get(ch.schema_id)
        if sc is not None:
            live.channel(ch.topic, sc.name, sc.encoding, sc.data, ch.message_encoding)
            n += 1
    return n


def publish_record(path: str | Path, live: LiveServer, stop: threading.Event | None = None) -> int:
    """Publish every message of the MCAP file at `path` to `live`; returns how many. Stops early
    when `stop` is set. A damaged file ends the playback with a RecordError naming it."""
    n = 0
    try:
        with open(path, "rb") as f:
            for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
                if stop is not None and stop.is_set():
                    break
                if schema is None:
                    continue  # schemaless channels are not swarm-mav's; Foxglove needs a schema
                live.publish(channel.topic, schema.name, schema.encoding, schema.data,
                             channel.message_encoding, msg.data, msg.log_time)
                n += 1
    except (McapError, OSError, ValueError) as exc:
        raise RecordError(f"{path}: cannot play the record to the live view ({exc})") from exc
    return n


class PlaybackThread(threading.Thread):
    """publish_record in a thread, beside `replay --serve` (which paces MAVLink the same way)."""

    def __init__(self, path: str | Path, live: LiveServer) -> None:
        super().__init__(name="live-playback", daemon=True)
        self.path, self.live = path, live
        self.stop_event = threading.Event()
        self.published = 0
        self.error: RecordError | None = None

    def run(self) -> None:
        try:
            self.published = publish_record(self.path, self.live, self.stop_event)
        except RecordError as exc:  # reported by the command after join()
            self.error = exc

    def stop(self) -> None:
        self.stop_event.set()
        self.join()
