"""FlightRecorder: write a swarm-mav flight record (MCAP, JSON channels) without blocking the loop.

The control loop only copies its arrays and puts one item on a bounded queue; a writer thread (its
`mcap_sink.McapSink`) turns items into JSON messages and MCAP chunks. When the queue is full the item is dropped, and
the records it would have produced are counted (per kind). The count is returned by `close()`
and written to `/events` at the end, so a slow disk never loses data silently.

`mode="process"` runs the writer in a forked child process instead, so its JSON and MCAP work
does not take the GIL from the control loop (on 2 cores in lockstep it runs on the idle core).
The producer pickles batches of items and sends them on a non-blocking AF_UNIX SOCK_SEQPACKET
socket (`record.child`); what the socket will not take waits in a spool in the producer's memory
(at most `spool_bytes`, 1 GiB by default) and goes out as the socket drains, so a writer that falls
behind loses nothing and catches up at close; only past that cap are batches dropped and counted as
above. `close()` sends the drop count to the child, which writes it to `/events` and finishes the
file. The child dies with its parent (PR_SET_PDEATHSIG), flushing its current chunk first.

Chunks are zstd-compressed (lz4 or none on request), indexed, and also flushed every
`flush_interval_s` of wall time, so a process killed with SIGKILL leaves every chunk written up to
then readable (see `reader.open_record`).

Typical use by the coordinator::

    with FlightRecorder(out_dir / "run.mcap", mission_text, source="run") as rec:
        rec.event("phase", "fly", t_ns=t0)
        for each received position sample, in arrival order:
            rec.telemetry(sysid, t_ns, time_boot_ms=..., position_vehicle=..., position_mission=..., tick=k)
        each tick k:
            rec.tick(t_ns, k, sysids, p_hat=..., v_hat=..., phi=..., theta=..., theta_dot=..., u=...,
                     vd_hat=..., setpoint=tick.setpoints, position=p_measured)
    stats = rec.stats
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from swarm_mav.errors import RecordError
from swarm_mav.link.events import SetpointBatch  # the wire batch: a tick's setpoints are recorded as sent
from swarm_mav.record.child import RING_MIN, SPOOL_BYTES, WriterProcess
from swarm_mav.record.items import pack_pumps, pack_telemetry, pack_tick
from swarm_mav.record.mcap_sink import COMPRESSION, FLUSH, P_FLUSH, McapSink, software_versions

__all__ = ["FlightRecorder", "RecordStats", "SetpointBatch", "software_versions"]



@dataclass
class RecordStats:
    """What a recorder wrote and what it had to drop."""

    path: str
    messages: int = 0
    dropped: int = 0
    dropped_by_kind: dict[str, int] = field(default_factory=dict)
    by_kind: dict[str, int] = field(default_factory=dict)
    bytes: int = 0
    log_start_ns: int | None = None
    log_end_ns: int | None = None
    spooled_batches: int = 0  # process mode: batches that waited in the producer's spool
    spool_peak_bytes: int = 0  # the most the spool held
    close_s: float = 0.0  # process mode: wall time close() took (the writer catching up, the footer)
    writer_behind: int = 0  # times the spool passed record.child.BEHIND_BYTES

    def summary(self) -> str:
        span = ""
        if self.log_start_ns is not None and self.log_end_ns is not None:
            span = f", {(self.log_end_ns - self.log_start_ns) / 1e9:.1f} s of log time"
        drop = f", {self.dropped} records DROPPED ({dict(self.dropped_by_kind)})" if self.dropped else ", 0 dropped"
        return f"{self.path}: {self.messages} messages, {self.bytes} bytes{span}{drop}"


_STOP = object()
def _t(t_ns: Any) -> int:
    t = int(t_ns)
    if t < 0:
        raise RecordError(f"record log time must be >= 0 ns, got {t}")
    return t


class EventText(Protocol):
    """An event's text made by the writer, off the control path (e.g. `SafetyEventRows`)."""

    def text(self) -> str: ...


def _event_text(text: Any) -> str | EventText:
    """The event's text as the writer takes it: an EventText as it is (its text() is called there),
    anything else as str (an object whose `text` is a plain attribute, such as a StatusText, too)."""
    return text if not isinstance(text, str) and callable(getattr(text, "text", None)) else str(text)


class FlightRecorder:
    """Write a flight record. A context manager; `close()` returns `RecordStats`.

    Parameters
    ----------
    path : output file (parent directories are created).
    mission_text : the mission YAML verbatim; stored in /mission.
    queue_size : bound of the item queue. One `tick()` or one single record is one item.
    source : "simulate" | "run" | "replay" | "import": stored in /mission.
    drop_when_full : True (live loops): a full queue drops and counts. False (offline import or
        replay): the caller waits for the writer instead.
    compression : "zstd" (default), "lz4" or "none".
    chunk_size : uncompressed bytes per chunk before it is written.
    flush_interval_s : a chunk is also closed and flushed at least this often (wall time), which
        bounds what a SIGKILL can lose.
    start_t_ns : log time of the /mission message.
    extra : JSON-able dict stored with the mission (e.g. import damage, vehicle origins).
    mode : "thread" (default): the writer is a thread of this process. "process": a forked child
        process (Linux), which keeps the writer's work off this process's GIL. In process mode the
        bound is `buffer_bytes` of socket buffer rather than `queue_size` items.
    buffer_bytes : process mode: SO_SNDBUF of the item socket.
    spool_bytes : process mode, drop_when_full: batches the socket will not take wait in memory up
        to this many bytes (record/child.py); past it they are dropped and counted.
    ring_bytes : process mode: the memory shared with the child for the items' large arrays
        (record/child.py; default `child.RING_BYTES`; 0: every array goes through the socket).
    painter, live : the live view's LivePainter and LiveServer (swarm_mav.live, McapSink; thread mode).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        mission_text: str,
        *,
        queue_size: int = 8192,
        source: str = "run",
        drop_when_full: bool = True,
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
        flush_interval_s: float = 1.0,
        start_t_ns: int = 0,
        extra: dict[str, Any] | None = None,
        per_vehicle_max: int = 32,
        poses_rate_hz: float = 10.0,
        mode: str = "thread",
        buffer_bytes: int = 4 << 20,
        spool_bytes: int = SPOOL_BYTES,
        ring_bytes: int | None = None,
        painter: Any = None, live: Any = None,
    ) -> None:
        if mode not in ("thread", "process") or (live is not None and mode != "thread"):  # a live server: this process
            raise RecordError(f"recorder mode must be thread or process (thread with a live view), got {mode!r}")
        if compression not in COMPRESSION:
            raise RecordError(f"compression must be zstd, lz4 or none, got {compression!r}")
        if queue_size < 1:
            raise RecordError(f"queue_size must be >= 1, got {queue_size}")
        if spool_bytes < 0:
            raise RecordError(f"spool_bytes must be >= 0, got {spool_bytes}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._drop_when_full = drop_when_full
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._drop_lock = threading.Lock()
        self._dropped: Counter[str] = Counter()
        self._closed = False
        self.stats: RecordStats | None = None

        mission = {
            "t_ns": _t(start_t_ns),
            "mission_yaml": mission_text,
            "source": source,
            "versions": software_versions(),
            "extra": extra or {},
        }
        self._sink = McapSink(self.path, mission, compression=compression, chunk_size=chunk_size,
                              flush_interval_s=flush_interval_s, per_vehicle_max=per_vehicle_max,
                              poses_rate_hz=poses_rate_hz, painter=painter, live=live)
        self._mode = mode
        self._place: Any = None  # process mode with its shared ring: a tick's fields copied there one by one
        if mode == "thread":
            self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
            self._thread.start()
        else:
            self._start_child(int(buffer_bytes), int(spool_bytes), ring_bytes)

    # ------------------------------------------------------------------ producer side (cheap)
    def _put(self, item: tuple[Any, ...], kind: str, n: int, also: tuple[str, int] | None = None) -> None:
        """Queue one item of n records of `kind` (and also[1] of kind also[0]): what a drop counts."""
        if self._closed:
            raise RecordError(f"the record {self.path} is closed")
        if self._mode == "process":
            self._child.put((P_FLUSH,) if item[0] is FLUSH else item, kind, n, also)
            return
        if not self._drop_when_full:
            self._queue.put(item)
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._drop_lock:
                self._dropped[kind] += n
                if also is not None and also[1]:
                    self._dropped[also[0]] += also[1]

    def telemetry(self, sysid: int, t_ns: int, *, time_boot_ms: int, position_vehicle: Any,
                  position_mission: Any, receive_ns: int | None = None, tick: int | None = None) -> None:
        """One decoded position sample, called in arrival order (the order replay must feed)."""
        self._put(("one", "telemetry", int(sysid), _t(t_ns),
                   {"tick": None if tick is None else int(tick), "time_boot_ms": int(time_boot_ms),
                    "position_vehicle": np.array(position_vehicle, dtype=float),
                    "position_mission": np.array(position_mission, dtype=float),
                    "receive_ns": None if receive_ns is None else int(receive_ns)}), "telemetry", 1)

    def telemetry_batch(self, t_ns: Any, sysids: Any, *, time_boot_ms: Any, position_vehicle: Any,
                        position_mission: Any, receive_ns: Any = None, tick: int | None = None) -> None:
        """Several samples at once, rows in arrival order. t_ns: scalar or (M,) per sample."""
        sys_a = np.array(sysids, dtype=np.int64).ravel()
        item = pack_telemetry(t_ns, sys_a, time_boot_ms, position_vehicle, position_mission, receive_ns,
                              None if tick is None else int(tick))
        if sys_a.size and item[1][0].min() < 0:
            raise RecordError("record log time must be >= 0 ns")
        self._put(item, "telemetry", sys_a.size)

    def estimate(self, sysid: int, t_ns: int, *, p_hat: Any, v_hat: Any, covariance: Any = None,
                 tick: int | None = None) -> None:
        self._put(("one", "estimate", int(sysid), _t(t_ns),
                   {"tick": None if tick is None else int(tick), "p_hat": np.array(p_hat, dtype=float),
                    "v_hat": np.array(v_hat, dtype=float),
                    "covariance": None if covariance is None else np.array(covariance, dtype=float)}),
                  "estimate", 1)

    def controller(self, sysid: int, t_ns: int, *, phi: Any, theta: Any, theta_dot: Any, u: Any,
                   vd_hat: Any = None, tick: int | None = None) -> None:
        self._put(("one", "controller", int(sysid), _t(t_ns),
                   {"tick": None if tick is None else int(tick), "phi": np.array(phi, dtype=float),
                    "theta": np.array(theta, dtype=float),
                    "theta_dot": np.array(theta_dot, dtype=float), "u": np.array(u, dtype=float),
                    "vd_hat": None if vd_hat is None else np.array(vd_hat, dtype=float)}),
                  "controller", 1)

    def setpoint(self, sysid: int, t_ns: int, *, time_boot_ms: int, type_mask: int,
                 coordinate_frame: int, position: Any, velocity: Any, acceleration: Any,
                 yaw: float = 0.0, yaw_rate: float = 0.0, tick: int | None = None) -> None:
        self._put(("one", "setpoint", int(sysid), _t(t_ns),
                   {"tick": None if tick is None else int(tick), "time_boot_ms": int(time_boot_ms),
                    "type_mask": int(type_mask),
                    "coordinate_frame": int(coordinate_frame),
                    "position": np.array(position, dtype=float), "velocity": np.array(velocity, dtype=float),
                    "acceleration": np.array(acceleration, dtype=float), "yaw": float(yaw),
                    "yaw_rate": float(yaw_rate)}),
                  "setpoint", 1)

    def autopilot_estimate(self, sysid: int, t_ns: int, *, source: str, velocity_ned: Any,
                           time_boot_ms: int | None = None) -> None:
        """The autopilot's own velocity (import only; for comparison, never for control)."""
        fields: dict[str, Any] = {"source": source, "velocity_ned": np.array(velocity_ned, dtype=float)}
        if time_boot_ms is not None:
            fields["time_boot_ms"] = int(time_boot_ms)
        self._put(("one", "autopilot_estimate", int(sysid), _t(t_ns), fields), "autopilot_estimate", 1)

    def raw(self, direction: str, sysid: int, t_ns: int, data: bytes) -> None:
        """One MAVLink frame; direction "in" (received) or "out" (sent)."""
        if direction not in ("in", "out"):
            raise RecordError(f"raw frame direction must be 'in' or 'out', got {direction!r}")
        t = _t(t_ns)
        self._put(("raw", direction, t, [(int(sysid), t, bytes(data))]), "raw", 1)

    def raw_batch(self, direction: str, t_ns: int, sysids: Sequence[int], frames: Sequence[bytes],
                  frame_t_ns: Sequence[int] | None = None) -> None:
        """Many frames (a tick's worth) as one /mavlink/raw message; frames[i] is from/to sysids[i]."""
        if direction not in ("in", "out"):
            raise RecordError(f"raw frame direction must be 'in' or 'out', got {direction!r}")
        t = _t(t_ns)
        # one item of three arrays and one bytes (not a tuple per frame: at 1,000 vehicles 2,000 frames
        # a tick, whose objects cost more to build and pickle than the frames' bytes to copy)
        sys_a = np.array(sysids, dtype=np.int64).ravel()
        lens = np.fromiter(map(len, frames), dtype=np.int32, count=len(frames))
        times = None if frame_t_ns is None else np.array(frame_t_ns, dtype=np.int64).ravel()
        if sys_a.size != lens.size or (times is not None and times.size != lens.size):
            raise RecordError(f"raw_batch: {lens.size} frames but {sys_a.size} sysids"
                              + ("" if times is None else f" and {times.size} times"))
        blob = np.frombuffer(b"".join(frames), dtype=np.uint8)  # (an array: process mode shares it, record.child)
        self._put(("raw_batch", direction, t, sys_a, times, lens, blob), "raw", lens.size)

    def pumps(self, order: str, telemetry: dict[str, Any] | None, ends: list[int],
              raw: list[tuple[str, int, list[int], list[bytes]]]) -> None:
        """Several pumps' `telemetry_batch` and `raw_batch` calls as one item, written as those calls
        would be, in `order` ("t": the next telemetry batch, rows telemetry[...][prev end:ends[i]];
        "r": the next of raw, (direction, log time, sysids, frames)). telemetry: telemetry_batch's
        arguments (t_ns (M,), sysids, time_boot_ms, position_vehicle, position_mission, receive_ns, tick)."""
        if any(direction not in ("in", "out") for direction, _, _, _ in raw):
            raise RecordError("raw frame direction must be 'in' or 'out'")
        if any(len(sids) != len(frs) for _, _, sids, frs in raw):
            raise RecordError("pumps: a raw batch with more or fewer sysids than frames")
        raw = [(direction, _t(t), sids, frs) for direction, t, sids, frs in raw]
        args = None
        if telemetry is not None:
            tel = telemetry
            tick = tel["tick"]
            args = (tel["t_ns"], np.array(tel["sysids"], dtype=np.int64).ravel(), tel["time_boot_ms"],
                    tel["position_vehicle"], tel["position_mission"], tel["receive_ns"],
                    None if tick is None else int(tick))
        item = pack_pumps(order, args, ends, raw)
        if item[2] is not None and item[2][1].shape[1] and item[2][1][0].min() < 0:
            raise RecordError("record log time must be >= 0 ns")
        self._put(item, "telemetry", ends[-1] if ends else 0, ("raw", sum(len(frs) for _, _, _, frs in raw)))

    def event(self, kind: str, text: str | EventText, sysid: int | None = None, t_ns: int | None = None) -> None:
        """Mode change, ack, failsafe, link loss, warning... t_ns defaults to the latest log time.
        text: a string, or an EventText whose text() the writer calls."""
        self._put(("event", str(kind), None if sysid is None else int(sysid),
                   None if t_ns is None else _t(t_ns), _event_text(text)), "event", 1)

    def tick(self, t_ns: int, tick: int, sysids: Sequence[int] | np.ndarray, *,
             p_hat: Any = None, v_hat: Any = None, covariance: Any = None,
             phi: Any = None, theta: Any = None, theta_dot: Any = None, u: Any = None,
             vd_hat: Any = None, setpoint: SetpointBatch | None = None, position: Any = None,
             t_s: float | None = None, active_pairs: Any = None) -> None:
        """Everything one control tick produced for N vehicles, as (N, dim) arrays.

        Writes /vehicle/<sysid>/estimate when p_hat is given (covariance: (N, m, m), (N, m) or
        None), /controller when phi is given (vd_hat optional), /setpoint when setpoint is given,
        and /swarm/poses (at most poses_rate_hz) from `position` (measured, mission frame NED) or
        else p_hat. One queue item: the control thread only copies the arrays. If it is dropped,
        its N rows per kind are counted (the poses view is not). The painter gets t_s (mission time)
        and active_pairs ((K, 2) sysids whose safety constraint is active, or None).
        """
        sys_a = np.array(sysids, dtype=np.int64).ravel()
        n = sys_a.size
        if n == 0:
            return
        item = pack_tick(_t(t_ns), int(tick), sys_a, [p_hat, v_hat, covariance, phi, theta, theta_dot, u, vd_hat,
                                                      position], setpoint, t_s,
                         None if active_pairs is None else np.array(active_pairs, dtype=np.int64).reshape(-1, 2),
                         self._place if n * 16 >= RING_MIN else None)  # (N, 2) fields in the ring: placed
        count = n * ((p_hat is not None) + (phi is not None) + (setpoint is not None))
        self._put(item, "tick", count)

    def flush(self) -> None:
        """Ask the writer thread to close the current chunk soon (non-blocking)."""
        self._put((FLUSH,), "flush", 0)

    @property
    def dropped(self) -> int:
        with self._drop_lock:
            return sum(self._dropped.values())

    # ------------------------------------------------------------------ process mode
    @property
    def child_pid(self) -> int | None:
        """The writer process's pid (mode "process"), or None (thread mode)."""
        return getattr(self, "_pid", None)

    def on_backlog(self, hook: Any) -> None:
        """Process mode: hook(True) when the writer falls far behind (its spool passes
        record.child.BEHIND_BYTES), hook(False) when it has caught up again; called on the producer's thread."""
        if self._mode == "process":
            self._child.backlog_hook = hook

    @property
    def backlog_bytes(self) -> int:
        """Process mode: bytes waiting in the producer's spool for the writer (0: it keeps up)."""
        return self._child.backlog_bytes if self._mode == "process" else 0

    def _start_child(self, buffer_bytes: int, spool_bytes: int, ring_bytes: int | None) -> None:
        def drop(kind: str, n: int) -> None:
            with self._drop_lock:
                self._dropped[kind] += n

        self._child = WriterProcess(self._sink, self._consume, buffer_bytes=buffer_bytes,
                                    drop_when_full=self._drop_when_full, drop=drop, spool_bytes=spool_bytes,
                                    ring_bytes=ring_bytes)
        self._pid = self._child.pid
        self._place = None if self._child.ring is None else self._child.place

    def _close_process(self) -> tuple[dict[str, int], int | None, int | None, str | None]:
        def dropped() -> dict[str, int]:
            with self._drop_lock:
                return dict(self._dropped)

        dropped_now, written, log_start, log_end, err = self._child.close(dropped)
        self._sink.written = Counter(written)
        self._sink.log_start, self._sink.log_end = log_start, log_end
        return dropped_now, log_start, log_end, err

    def _run(self) -> None:
        sink = self._sink
        next_flush = time.monotonic() + sink.flush_interval_s
        while True:
            timeout = max(0.0, next_flush - time.monotonic())
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = (FLUSH,)
            if item is _STOP:
                return
            try:
                if sink.error is None:
                    next_flush = self._consume(item, next_flush)
            except BaseException as exc:  # keep draining so the producer never blocks; report at close
                sink.error = exc

    def _consume(self, item: tuple[Any, ...], next_flush: float) -> float:
        """Write one item (or honour a flush request) and close the chunk when it is due; the
        thread and the child process share this. Returns the next flush time."""
        sink = self._sink
        if item[0] is FLUSH or item[0] == P_FLUSH:
            sink.writer.flush()
        else:
            self._handle(item)
        if time.monotonic() >= next_flush:
            sink.writer.flush()
            next_flush = time.monotonic() + sink.flush_interval_s
        return next_flush

    def _handle(self, item: tuple[Any, ...]) -> None:
        self._sink.handle(item)

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> RecordStats:
        """Drain the queue, write the drop count to /events, finish the summary and footer."""
        if self.stats is not None:
            return self.stats
        self._closed = True
        if self._mode == "process":
            dropped, _, _, err = self._close_process()
            total = sum(dropped.values())
            if err is not None:
                raise RecordError(f"writing the record {self.path} failed: {err}")
        else:
            self._queue.put(_STOP)  # blocking: close is not on the control path
            self._thread.join()
            dropped = dict(self._dropped)
            total = sum(dropped.values())
            self._sink.finish(dropped)
            if self._sink.error is not None:
                raise RecordError(f"writing the record {self.path} failed: {self._sink.error}") from self._sink.error
        self.stats = RecordStats(
            path=str(self.path),
            messages=sum(self._sink.written.values()),
            dropped=total,
            dropped_by_kind=dropped,
            by_kind=dict(self._sink.written),
            bytes=self.path.stat().st_size,
            log_start_ns=self._sink.log_start,
            log_end_ns=self._sink.log_end,
        )
        if self._mode == "process":
            spool = self._child.spool_stats
            self.stats.spooled_batches, self.stats.spool_peak_bytes = spool.spooled, spool.peak_bytes
            self.stats.close_s, self.stats.writer_behind = spool.close_s, spool.behind
        return self.stats

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


