"""A tick's and a telemetry batch's arrays as the recorder's producer hands them to its writer.

The producer copies what the loop gives it into one float64 block and one int64 block per item
(`pack_tick`, `pack_telemetry`), rather than into a copy per field: in process mode each array
costs its own pickling and unpickling (~2 us each), and a tick of 14 float fields and 3 int
ones was some 21 arrays. The writer takes the fields back as views of the blocks
(`unpack_tick`, `unpack_telemetry`), with the values, shapes and dtypes the per-field copies had,
so the messages written are the same bytes. In process mode with the writer's shared ring
(record.child) a tick's float fields are instead each copied once into the ring (`pack_tick`'s
`place`): one copy a field, where the block would be one copy into it and one into the ring.
A tick's pumps (`pack_pumps`) are one telemetry item's blocks and all their frames' bytes, which
the writer cuts back into each pump's telemetry and raw-frame items (`unpack_pumps`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["pack_pumps", "pack_telemetry", "pack_tick", "unpack_pumps", "unpack_telemetry", "unpack_tick"]

# a tick's float fields, in block order: the (N, dim) ones, then the setpoint's
TICK_FIELDS = ("p_hat", "v_hat", "covariance", "phi", "theta", "theta_dot", "u", "vd_hat", "position")
SETPOINT_FLOATS = ("position", "velocity", "acceleration")  # (N, 3) each; then yaw, yaw_rate: (N,)


def _block(n: int, rows: list[Any], columns: list[Any]) -> tuple[tuple[int, ...], np.ndarray]:
    """One (n, W) float64 copy of `rows` ((n, ...) arrays reshaped to (n, -1), or None) followed by
    `columns` (scalars or (n,), broadcast): each field's width (-1 for None) and the block."""
    two_d = [None if x is None else np.asarray(x, dtype=float).reshape(n, -1) for x in rows]
    widths = tuple(-1 if a is None else a.shape[1] for a in two_d) + (1,) * len(columns)
    parts = [a for a in two_d if a is not None]
    for x in columns:
        c = np.asarray(x, dtype=float)
        parts.append(c.reshape(n, 1) if c.shape == (n,) else np.full((n, 1), c))
    block = np.concatenate(parts, axis=1) if parts else np.empty((n, 0))  # (one copy, not one per field)
    return widths, block


def _fields(widths: tuple[int, ...], block: np.ndarray | list[np.ndarray]) -> list[np.ndarray | None]:
    if isinstance(block, list):  # (pack_tick's `place`: the fields' own copies)
        given = iter(block)
        return [None if w < 0 else next(given) for w in widths]
    out: list[np.ndarray | None] = []
    at = 0
    for w in widths:
        if w < 0:
            out.append(None)
        else:
            out.append(block[:, at:at + w])
            at += w
    return out


def pack_tick(t_ns: int, tick: int, sysids: np.ndarray, fields: list[Any], setpoint: Any, t_s: float | None,
              active_pairs: np.ndarray | None, place: Callable[[np.ndarray], np.ndarray] | None = None
              ) -> tuple[Any, ...]:
    """The item of one tick: fields are TICK_FIELDS' values ((N, ...) arrays or None); setpoint a
    SetpointBatch or None. place: copy each float field on its own with it ((n, w) each; the
    writer process's shared ring, where one copy a field is cheaper than the block and its copy
    into the ring) instead of into one block."""
    n = sysids.size
    columns: list[Any] = []
    ints = None
    if setpoint is not None:
        fields = [*fields, setpoint.position, setpoint.velocity, setpoint.acceleration]
        columns = [setpoint.yaw, setpoint.yaw_rate]
        ints = np.empty((n, 3), dtype=np.int64)
        ints[:, 0] = setpoint.time_boot_ms
        ints[:, 1] = setpoint.type_mask
        ints[:, 2] = setpoint.coordinate_frame
    if place is None:
        widths, block = _block(n, fields, columns)
        return ("tick", t_ns, tick, sysids, widths, block, ints, t_s, active_pairs)
    two_d = [None if x is None else np.asarray(x, dtype=float).reshape(n, -1) for x in fields]
    cols = [np.asarray(x, dtype=float) for x in columns]
    cols = [c.reshape(n, 1) if c.shape == (n,) else np.full((n, 1), c) for c in cols]
    widths = tuple(-1 if a is None else a.shape[1] for a in two_d) + (1,) * len(cols)
    own = [place(a) for a in [*two_d, *cols] if a is not None]
    return ("tick", t_ns, tick, sysids, widths, own, ints, t_s, active_pairs)


def unpack_tick(item: tuple[Any, ...]) -> tuple[Any, ...]:
    """(t_ns, tick, sysids, p_hat, v_hat, covariance, phi, theta, theta_dot, u, vd_hat, setpoint,
    position, t_s, active_pairs) of a `pack_tick` item; setpoint is (time_boot_ms, type_mask,
    coordinate_frame, position, velocity, acceleration, yaw, yaw_rate) or None."""
    _, t_ns, tick, sysids, widths, block, ints, t_s, active_pairs = item
    f = _fields(widths, block)
    sp = None
    if ints is not None:
        yaw, yaw_rate = f[12], f[13]
        assert yaw is not None and yaw_rate is not None
        sp = (ints[:, 0], ints[:, 1], ints[:, 2], f[9], f[10], f[11], yaw[:, 0], yaw_rate[:, 0])
    return (t_ns, tick, sysids, *f[:8], sp, f[8], t_s, active_pairs)


def pack_telemetry(t_ns: Any, sysids: np.ndarray, time_boot_ms: Any, position_vehicle: Any, position_mission: Any,
                   receive_ns: Any, tick: int | None) -> tuple[Any, ...]:
    """The item of M samples: log times, sysids, boot times (and receive times) as the rows of one
    int64 block; both positions as one float block."""
    m = sysids.size
    ints = np.empty((3 if receive_ns is None else 4, m), dtype=np.int64)
    ints[0] = t_ns
    ints[1] = sysids
    ints[2] = time_boot_ms
    if receive_ns is not None:
        ints[3] = receive_ns
    widths, block = _block(m, [position_vehicle, position_mission], [])
    return ("telemetry_batch", ints, widths, block, tick)


def unpack_telemetry(item: tuple[Any, ...]) -> tuple[Any, ...]:
    """(t_ns, sysids, time_boot_ms, position_vehicle, position_mission, receive_ns or None, tick)."""
    _, ints, widths, block, tick = item
    pv, pm = _fields(widths, block)
    return ints[0], ints[1], ints[2], pv, pm, ints[3] if len(ints) == 4 else None, tick


def pack_pumps(order: str, telemetry: tuple[Any, ...] | None, ends: list[int],
               raw: list[tuple[str, int, list[int], list[bytes]]]) -> tuple[Any, ...]:
    """The item of several pumps' telemetry batches and raw-frame batches, in their order (order[i]:
    "t" the next telemetry batch, "r" the next raw batch): the samples as one `pack_telemetry`
    item (telemetry: its arguments) cut at `ends`, the frames (raw: (direction, log time,
    sysids, frames) each) as one array of sysids, one of lengths and one of bytes."""
    tel = None if telemetry is None else pack_telemetry(*telemetry)
    sysids = [s for _, _, sids, _ in raw for s in sids]
    frames = [f for _, _, _, frs in raw for f in frs]
    heads = [(direction, t_ns, len(sids)) for direction, t_ns, sids, _ in raw]
    return ("pumps", order, tel, ends, heads, np.array(sysids, dtype=np.int64),
            np.fromiter(map(len, frames), dtype=np.int32, count=len(frames)),
            np.frombuffer(b"".join(frames), dtype=np.uint8))


def unpack_pumps(item: tuple[Any, ...]) -> list[tuple[Any, ...]]:
    """The `telemetry_batch` and `raw_batch` items of a `pack_pumps` item, in their order: the
    same values, shapes and dtypes as each pump's own (as views)."""
    _, order, tel, ends, heads, sysids, lens, blob = item
    out: list[tuple[Any, ...]] = []
    at = frame = byte = 0
    tels, raws = iter(ends), iter(heads)
    for kind in order:
        if kind == "t":
            end = next(tels)
            _, ints, widths, block, tick = tel
            out.append(("telemetry_batch", ints[:, at:end], widths, block[at:end], tick))
            at = end
        else:
            direction, t_ns, n = next(raws)
            size = int(lens[frame:frame + n].sum())
            out.append(("raw_batch", direction, t_ns, sysids[frame:frame + n], None, lens[frame:frame + n],
                        blob[byte:byte + size]))
            frame, byte = frame + n, byte + size
    return out
