"""The recorder's writer process (`FlightRecorder(mode="process")`): the socket to it, the
producer's batching, spool and fragments, the child's loop, and closing it.

The producer pickles batches of items (ndarrays as their bytes) and sends each batch on a
non-blocking AF_UNIX SOCK_SEQPACKET socket, in fragments of at most `_FRAG` bytes (the first byte
of each says whether more follow). When the socket would block (the writer fell behind: a busy
machine, a starved idle-priority writer, a stopped one), the batch's fragments wait in a FIFO
spool in this process's memory and go out, in order, as the socket drains: every later send
first drains the spool, never blocking. Only a batch that would take the spool past its cap
(`spool_bytes`, default `SPOOL_BYTES` = 1 GiB, ~45 s of a 1,000-vehicle flight's record) is
dropped, counted per kind and reported at close. close() sends the rest of the spool blocking
(the writer catches up after the flight), then the stop message with the drop count. The child
dies with its parent (PR_SET_PDEATHSIG), closing its current chunk first.

The items' large arrays (a 1,000-vehicle tick's blocks, a telemetry batch's, a raw batch's bytes)
do not go through the socket: the pickler copies each into `_Ring`, memory shared with the child
(an anonymous MAP_SHARED mapping made before the fork), and pickles only where it is; the child
unpickles a view of it and, once it has written the batch, gives the space back. So a batch costs
the producer one copy of its arrays and one small send, instead of a copy into bytes, one into the
pickle, and the kernel's, over a send per 64 kB. A full ring (a writer far behind) only means the
next arrays are pickled inline as before, behind the ring's in the same order.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import mmap
import os
import pickle
import select
import signal
import socket
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from swarm_mav.errors import RecordError
from swarm_mav.record.mcap_sink import P_FLUSH, McapSink

__all__ = ["RING_BYTES", "RING_MIN", "SPOOL_BYTES", "SpoolStats", "WriterProcess"]

_P_STOP = "__stop__"  # control message (pickled, so a tag rather than a sentinel object)
_FRAG = 1 << 16  # bytes per SEQPACKET message; a longer batch is sent as several fragments
_MORE, _LAST = b"\x01", b"\x00"  # first byte of each fragment
_CLOSE_TIMEOUT_S = 120.0  # close() waits this long for the child to drain and finish
# items go in batches: one syscall and one wake-up of the child per batch
_BATCH_ITEMS = 64
_BATCH_S = 0.02  # wall time an item may wait in the producer's batch (while calls keep coming)
SPOOL_BYTES = 1 << 30  # the producer keeps at most this many unsent bytes before it drops a batch
# backlog_hook(True) once the spool passes BEHIND_BYTES, backlog_hook(False) once it is back under
# CAUGHT_UP_BYTES (run raises an idle-priority writer's priority in between: coordinator/placement.py)
BEHIND_BYTES, CAUGHT_UP_BYTES = 128 << 20, 16 << 20
RING_BYTES = 32 << 20  # the shared ring of the items' arrays (~1.4 s of a 1,000-vehicle flight); 0: none
RING_MIN = 4096  # an array of fewer bytes is pickled inline (a small fleet's never touch the ring)
_RING_ALIGN = 64


def _nd(data: bytes, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    return np.frombuffer(data, dtype=dtype).reshape(shape)


class _ItemPickler(pickle.Pickler):
    """Pickles ndarrays as (bytes, dtype, shape): ndarray's own reduce costs ~11 us per small array."""

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is np.ndarray:
            return _nd, (obj.tobytes(), obj.dtype.str, obj.shape)
        return NotImplemented


def _pickle_items(items: list[Any]) -> bytes:
    buf = io.BytesIO()
    _ItemPickler(buf, protocol=5).dump(items)
    return buf.getvalue()


class _Ring:
    """Bytes shared by the producer and the forked child, used as a FIFO of the items' arrays.

    Positions are absolute byte counts (offset = position % size). The producer allocates at
    `head`; the child writes into the header how far it has written (`released`: the end of the
    last array of the last batch it finished), which is all the producer may reuse. Arrays are
    allocated in the order they are sent, so the child's last one covers every earlier one."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.mm = mmap.mmap(-1, _RING_ALIGN + size)  # anonymous and MAP_SHARED: the child sees it
        self.data = np.frombuffer(self.mm, dtype=np.uint8, count=size, offset=_RING_ALIGN)
        self._released = np.frombuffer(self.mm, dtype=np.int64, count=1)
        self.head = 0  # producer: the next free position
        self._floor = 0  # producer: every position before it is free (the start of its lap, once empty)
        self.placed: dict[int, tuple[int, np.ndarray]] = {}  # producer: id -> (position, array) of `place`
        self.seen = 0  # child: the end of the last array it unpickled

    @property
    def in_use(self) -> int:
        """Bytes the child has not given back yet."""
        return self.head - max(int(self._released[0]), self._floor)

    def put(self, a: np.ndarray) -> int | None:
        """Copy `a` in; its position, or None if the ring has no room (the child is behind)."""
        placed = self.placed.get(id(a))
        if placed is not None and placed[1] is a:  # copied in by `place`
            return placed[0]
        n = a.nbytes
        pos = self.head
        off = pos % self.size
        released = max(int(self._released[0]), self._floor)
        # never across the end; and when the child has given everything back, from the start again
        # (the same few MB over and over stay in the caches; a lap of the whole ring would not)
        if off and (off + n > self.size or released == pos):
            empty = released == pos
            pos += self.size - off
            off = 0
            if empty:  # (the skipped end is free too: nothing of it will be read)
                released = self._floor = pos
        end = pos + n
        if end - released > self.size:
            return None
        np.copyto(self.data[off:off + n].view(a.dtype).reshape(a.shape), a)
        self.head = end + (-end) % _RING_ALIGN
        return pos

    def place(self, a: np.ndarray) -> np.ndarray | None:
        """Producer: a copy of `a` in the ring (not copied again when pickled: `put` knows it), or
        None if there is no room. Noted until the next `forget`."""
        pos = self.put(a)
        if pos is None:
            return None
        off = pos % self.size
        v = self.data[off:off + a.nbytes].view(a.dtype).reshape(a.shape)
        self.placed[id(v)] = (pos, v)
        return v

    def forget(self) -> None:
        """The placed arrays are pickled (or were never put in an item): stop noting them."""
        self.placed.clear()

    def view(self, pos: int, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
        """Child: the array at `pos` (a view: valid until `release`)."""
        dt = np.dtype(dtype)
        n = dt.itemsize * int(np.prod(shape, dtype=np.int64))
        off = pos % self.size
        end = pos + n
        self.seen = max(self.seen, end + (-end) % _RING_ALIGN)  # (as the producer's head moved)
        return self.data[off:off + n].view(dt).reshape(shape)

    def release(self) -> None:
        """Child: every array unpickled so far is written; the producer may reuse its space (all
        of it, when `released` reaches its head)."""
        self._released[0] = self.seen


_CHILD_RING: _Ring | None = None  # the child's ring (set in _child_main), for _ring_nd


def _ring_nd(pos: int, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    assert _CHILD_RING is not None, "a ring array outside the writer process"
    return _CHILD_RING.view(pos, dtype, shape)


class _RingPickler(pickle.Pickler):
    """Pickles a large ndarray as its place in the ring (copied there), others as _ItemPickler does."""

    def __init__(self, file: io.BytesIO, ring: _Ring) -> None:
        super().__init__(file, protocol=5)
        self.ring = ring

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is np.ndarray:
            if obj.nbytes >= RING_MIN and not obj.dtype.hasobject:
                pos = self.ring.put(obj)
                if pos is not None:
                    return _ring_nd, (pos, obj.dtype.str, obj.shape)
            return _nd, (obj.tobytes(), obj.dtype.str, obj.shape)
        return NotImplemented


def _exit_text(status: int) -> str:
    """A waitpid status in words."""
    if os.WIFSIGNALED(status):
        return f"was killed by signal {os.WTERMSIG(status)}"
    return f"exited with code {os.WEXITSTATUS(status)}"


Consume = Callable[[tuple[Any, ...], float], float]  # (item, next flush time) -> next flush time
Counts = list[tuple[str, int]]  # a batch's records per kind (what is lost if it never arrives)


class SpoolStats:
    """What the spool held: batches left waiting by a send, its peak in bytes after a send, batches
    dropped past its cap, and the seconds close() took to send the rest and have the file finished."""

    def __init__(self, cap_bytes: int) -> None:
        self.cap_bytes = cap_bytes
        self.spooled = 0
        self.peak_bytes = 0
        self.dropped_batches = 0
        self.close_s = 0.0
        self.behind = 0  # times the spool passed BEHIND_BYTES (backlog_hook(True) calls)


class WriterProcess:
    """A forked child that writes `sink`'s file with `consume`; the parent's end of its socket.
    drop : called with (kind, n) for every record lost (past the spool's cap, or the child died).
    drop_when_full : True (real time): never block; a batch the socket will not take waits in the
        spool, up to `spool_bytes`. False: every send blocks until the child takes it."""

    def __init__(self, sink: McapSink, consume: Consume, *, buffer_bytes: int, drop_when_full: bool,
                 drop: Callable[[str, int], None], spool_bytes: int = SPOOL_BYTES,
                 ring_bytes: int | None = None) -> None:
        self._drop = drop
        ring_bytes = RING_BYTES if ring_bytes is None else ring_bytes
        self.ring = _Ring(ring_bytes) if ring_bytes > 0 else None
        sink.file.flush()  # nothing buffered here may be written twice (by us and by the child)
        parent_end, child_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        parent_end.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, max(buffer_bytes, 2 * _FRAG))
        parent_pid = os.getpid()
        pid = os.fork()
        if pid == 0:  # child: never returns
            code = 1
            try:
                parent_end.close()
                _child_main(sink, consume, child_end, parent_pid, self.ring)
                code = 0
            except BaseException:  # the parent only sees the socket close: say why here
                traceback.print_exc()
            finally:
                os._exit(code)
        child_end.close()
        sink.writer.disconnect()  # the child owns the file and the MCAP writer state from here
        sink.file.close()
        sink.writer = None  # type: ignore[assignment]
        self.sock = parent_end
        self.sock.setblocking(not drop_when_full)
        self.pid = pid
        # unsent fragments in order, (first byte, the rest); a batch's counts ride on its last
        # fragment (those records are lost if it never goes out)
        self.spool: deque[tuple[bytes, memoryview, Counts | None]] = deque()
        self.spool_stats = SpoolStats(int(spool_bytes))
        self._spool_bytes = 0
        self.batch: list[Any] = []
        self._batch_counts: Counts = []
        self._batch_deadline = 0.0
        self._send_error: BaseException | None = None
        self.backlog_hook: Callable[[bool], None] | None = None
        self._behind = False

    @property
    def backlog_bytes(self) -> int:
        """Bytes of batches waiting in the spool (the writer is that far behind)."""
        return self._spool_bytes

    def _pickle(self, items: list[Any]) -> bytes:
        if self.ring is None:
            return _pickle_items(items)
        buf = io.BytesIO()
        try:
            _RingPickler(buf, self.ring).dump(items)
        finally:
            self.ring.forget()
        return buf.getvalue()

    def place(self, a: np.ndarray) -> np.ndarray:
        """A copy of `a` for an item: in the ring when it is large and there is room (then the
        pickler does not copy it again), else a plain one."""
        if self.ring is not None and a.nbytes >= RING_MIN and not a.dtype.hasobject:
            v = self.ring.place(a)
            if v is not None:
                return v
        return np.array(a)

    def put(self, item: tuple[Any, ...], kind: str, n: int, also: tuple[str, int] | None = None) -> None:
        """Queue one item (n records of `kind`, and also[1] of also[0]); the batch goes out when
        full, on a flush, or when it is _BATCH_S old."""
        if not self.batch:
            self._batch_deadline = time.monotonic() + _BATCH_S
        self.batch.append(item)
        self._batch_counts.append((kind, n))
        if also is not None:
            self._batch_counts.append(also)
        if len(self.batch) >= _BATCH_ITEMS or item[0] == P_FLUSH or time.monotonic() >= self._batch_deadline:
            self.send_batch()

    def send_batch(self) -> None:
        """Send the batched items as one message, after whatever the spool holds; what the socket
        will not take now waits in the spool. Past the spool's cap the batch is dropped and counted."""
        if not self.batch:
            return
        data, counts = self._pickle(self.batch), self._batch_counts
        self.batch, self._batch_counts = [], []
        if not (self._send_error is None and (not self.spool or self._drain()) and self._send_now(data, counts)):
            self._spool_or_drop(data, counts)
        if self.spool and self.spool[-1][2] is counts:  # (some of) this batch waits
            stats = self.spool_stats
            stats.spooled += 1
            stats.peak_bytes = max(stats.peak_bytes, self._spool_bytes)
        self._watch_backlog()

    def _watch_backlog(self) -> None:
        """Tell backlog_hook when the spool passes BEHIND_BYTES and when it is back under CAUGHT_UP_BYTES."""
        behind = self._spool_bytes > (CAUGHT_UP_BYTES if self._behind else BEHIND_BYTES)
        if self.backlog_hook is None or behind == self._behind:
            return
        self._behind = behind
        self.spool_stats.behind += self._behind
        self.backlog_hook(self._behind)

    def _spool_or_drop(self, data: bytes, counts: Counts) -> None:
        """Spool a batch the socket would not take, or past the cap drop it and count its records."""
        stats = self.spool_stats
        if self._send_error is not None or self._spool_bytes + len(data) > stats.cap_bytes:
            stats.dropped_batches += self._send_error is None
            for kind, n in counts:
                if n:  # (a flush request carries no records)
                    self._drop(kind, n)
            return
        self._spool_frags(memoryview(data), counts)

    def _send_now(self, data: bytes, counts: Counts) -> bool:
        """Send a batch straight away (the spool is empty); False if the socket took none of it.
        A batch cut by a full socket spools its other fragments (it is owed in full)."""
        try:
            if len(data) <= _FRAG:
                self.sock.sendmsg([_LAST, data])
                return True
            view = memoryview(data)
            self.sock.sendmsg([_MORE, view[:_FRAG]])
        except BlockingIOError:
            return False
        except OSError as exc:  # the child died: count what is lost, report at close
            self._lost(exc)
            return False
        self._spool_frags(view[_FRAG:], counts)
        self._drain()
        return True

    def _spool_frags(self, view: memoryview, counts: Counts | None) -> None:
        """Append a batch's (remaining) fragments to the spool."""
        n = len(view)
        for i in range(0, n, _FRAG):
            last = i + _FRAG >= n
            self.spool.append((_LAST if last else _MORE, view[i:i + _FRAG], counts if last else None))
        self._spool_bytes += n

    def _drain(self) -> bool:
        """Send spooled fragments until the socket would block; True once the spool is empty."""
        spool = self.spool
        try:
            while spool:
                tag, frag, _ = spool[0]
                self.sock.sendmsg([tag, frag])
                spool.popleft()
                self._spool_bytes -= len(frag)
        except BlockingIOError:
            return False
        except OSError as exc:
            self._lost(exc)
            return False
        return True

    def _lost(self, exc: BaseException) -> None:
        """The child is gone: every spooled batch is lost; count it, report at close."""
        self._send_error = self._send_error or exc
        for _, _, counts in self.spool:
            for kind, n in counts or ():
                if n:
                    self._drop(kind, n)
        self.spool.clear()
        self._spool_bytes = 0

    def close(self, dropped_so_far: Callable[[], dict[str, int]]
              ) -> tuple[dict[str, int], dict[str, int], int | None, int | None, str | None]:
        """Send the spool, the last batch and the stop message with the drop count (blocking: the
        writer catches up now); wait for the child to finish the file. Returns (dropped per kind,
        written per kind, log start, log end, error text or None)."""
        t0 = time.monotonic()
        sock = self.sock
        sock.setblocking(True)
        sock.settimeout(_CLOSE_TIMEOUT_S)  # per send: a writer that takes nothing this long is stuck
        self.send_batch()  # behind the spool; blocking now: close is not on the control path
        self._drain()
        dropped = dropped_so_far()
        try:
            if self._send_error is not None:
                raise self._send_error
            sock.sendmsg([_LAST, pickle.dumps([(_P_STOP, dropped)], protocol=5)])
            reply = sock.recv(1 << 20)
            if not reply:
                raise RecordError("the writer process exited before finishing the file")
            written, log_start, log_end, err = pickle.loads(reply)
        except (OSError, RecordError) as exc:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
            written, log_start, log_end, err = {}, None, None, f"writer process failed: {exc}"
        finally:
            sock.close()
            _, status = os.waitpid(self.pid, 0)
        if err is not None and err.startswith("writer process failed") and status:
            err += f" (the writer process {_exit_text(status)}; its traceback, if any, is on stderr)"
        self.spool_stats.close_s = time.monotonic() - t0
        return dropped, written, log_start, log_end, err


def _child_setup(sink: McapSink, sock: socket.socket, parent_pid: int) -> list[bool]:
    """Signals and file descriptors of the child; returns its `stopping` flag."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG: die with the coordinator
    stopping = [False]

    def on_term(signum: int, frame: Any) -> None:
        if os.getppid() == parent_pid:  # a group-wide SIGTERM: the coordinator will close() us
            return
        stopping[0] = True  # PR_SET_PDEATHSIG: the coordinator is gone
        raise InterruptedError

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the coordinator, which closes us
    keep = {sock.fileno(), sink.fileno(), 0, 1, 2}
    for fd in os.listdir("/proc/self/fd"):  # drop inherited sockets and pipes (e.g. to the mock)
        if int(fd) not in keep:
            with contextlib.suppress(OSError):
                os.close(int(fd))
    if os.getppid() != parent_pid:
        stopping[0] = True
    return stopping


def _child_main(sink: McapSink, consume: Consume, sock: socket.socket, parent_pid: int,
                ring: _Ring | None) -> None:
    """The writer process: receive batches, write them, finish the file on the stop message."""
    global _CHILD_RING
    _CHILD_RING = ring
    stopping = _child_setup(sink, sock, parent_pid)
    sink.defer_statuses()  # a batch's /swarm/status computed at once, at its end (McapSink.end_batch)
    next_flush = time.monotonic() + sink.flush_interval_s
    parts: list[bytes] = []
    poller = select.poll()  # not select.select: a 1,000-vehicle coordinator holds fds past 1,024
    poller.register(sock, select.POLLIN)
    try:
        while not stopping[0]:
            timeout_ms = max(0.0, next_flush - time.monotonic()) * 1000.0
            if poller.poll(timeout_ms):
                frag = sock.recv(_FRAG + 1)
                if not frag:  # the parent exited without close(): keep what is written
                    break
                parts.append(frag[1:])
                if frag[:1] == _MORE:
                    continue
                batch = pickle.loads(b"".join(parts))
                parts = []
                if batch[0][0] == _P_STOP:
                    result = sink.finish(batch[0][1])
                    sock.setblocking(True)
                    sock.sendall(pickle.dumps(result, protocol=5))
                    return
            else:
                batch = [(P_FLUSH,)]
            try:
                if sink.error is None:
                    for item in batch:
                        next_flush = consume(item, next_flush)
                    sink.end_batch()
            except InterruptedError:
                raise
            except BaseException as exc:  # keep draining so the producer never blocks
                sink.error = exc
            if ring is not None:  # (after end_batch: nothing written refers to the batch's arrays now)
                ring.release()
    except InterruptedError:
        pass
    # killed parent (SIGTERM from PDEATHSIG) or parent gone: close the current chunk, no footer
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with contextlib.suppress(OSError, ValueError):  # a full disk: keep what is already written
        sink.end_batch()
        sink.writer.flush()
        sink.file.flush()
