"""The MCAP file writer behind `McapSink`: foxglove-sdk's (Rust) writer, with the few calls the
sink makes of mcap's Python `Writer` (register a schema and a channel, add a message, flush the
chunk, finish).

Why: a recorded lockstep tick of six vehicles is ~28 messages, and mcap's Python writer spends
about 5.5 us of CPU on each (records built field by field in Python); foxglove-sdk's takes about
1.6 us (benchmarks/bench_writer.py). The file is the same MCAP: chunked, zstd or lz4, with chunk
and data-section CRCs, message indexes, statistics and a summary that mcap's reader uses. Each
message's log and publish times are the record's log time; sequence numbers count per channel.

It writes through a Python file object (`_ForkableFile`), so that a FlightRecorder in process mode
can hand the open writer to its forked child: the parent then turns its copy of the file off, and
whatever its copy of the writer does afterwards (closing when collected) writes nothing.
Compression runs in the calling thread (no worker threads, which a fork would not carry over).

`McapSink` does not use it beside a live server (foxglove-sdk's WebSocket server in the same
process: `run --live`, `replay --live`): there it keeps mcap's Python writer, so that a second
foxglove Context is never created next to the server's (while chasing a viewer that now and then
misses a channel's subscription, tests/live/test_live_run.py; not shown to be the cause).
"""

from __future__ import annotations

import io
from typing import Any, BinaryIO

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

__all__ = ["RustMcapWriter"]

_COMPRESSION = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}


class _ForkableFile(io.RawIOBase):
    """The file the writer writes into; `disconnect()` makes every later write a no-op."""

    def __init__(self, f: BinaryIO) -> None:
        self._f: BinaryIO | None = f
        self._pos = f.tell()

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        n = len(memoryview(data))
        if self._f is not None:
            self._f.write(data)
        self._pos += n
        return n

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        if self._f is not None:
            self._pos = self._f.seek(offset, whence)
        elif whence == io.SEEK_SET:
            self._pos = offset
        elif whence == io.SEEK_CUR:
            self._pos += offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def disconnect(self) -> None:
        self._f = None


class RustMcapWriter:
    """mcap.writer.Writer's calls that McapSink makes, on foxglove-sdk's writer."""

    def __init__(self, f: BinaryIO, *, chunk_size: int, compression: str, profile: str) -> None:
        self._file = _ForkableFile(f)
        self._context = foxglove.Context()  # this file's channels only (not the live server's)
        options = MCAPWriteOptions(compression=_COMPRESSION[compression], chunk_size=chunk_size, profile=profile,
                                   compression_threads=0)
        self._writer = foxglove.open_mcap(self._file, context=self._context, writer_options=options)
        self._schemas: list[foxglove.Schema] = []
        self._channels: list[foxglove.Channel] = []
        self._log: list[Any] = []  # each channel's log(bytes, log_time)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas.append(foxglove.Schema(name=name, encoding=encoding, data=data))
        return len(self._schemas)  # ids from 1, as mcap's

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        ch = foxglove.Channel(topic, message_encoding=message_encoding, schema=self._schemas[schema_id - 1],
                              context=self._context)
        self._channels.append(ch)
        # the SDK's own channel under its Python wrapper, whose log() only dispatches on the type of
        # the message (bytes here, always): ~1 us a message
        base = getattr(ch, "base", None)
        self._log.append(base.log if base is not None else ch.log)
        return len(self._channels) - 1

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        self._log[channel_id](data, log_time)

    def add_messages(self, channel_ids: list[int], log_times: list[int], datas: list[bytes]) -> None:
        """add_message of each (channel, log time, bytes), in order."""
        log = self._log
        for cid, t, data in zip(channel_ids, log_times, datas):
            log[cid](data, t)

    def flush(self) -> None:
        """Close the current chunk and write it out."""
        self._writer.flush()

    def finish(self) -> None:
        self._writer.close()
        self._file.flush()

    def disconnect(self) -> None:
        """Write nothing more (the parent's copy after a fork)."""
        self._file.disconnect()
