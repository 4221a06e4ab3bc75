"""The scene's protobuf bytes written with numpy: `scene_update(s).encode()`, without its objects.

`scene.scene_update` builds a `foxglove.SceneUpdate` out of foxglove-sdk's message objects: some
fifteen per vehicle (poses, vectors, quaternions, colours, arrow, text, sphere, line) and one
`Point3` per trail point. At 1,000 vehicles that is ~35,000 objects a scene (~70 ms of the
writer's CPU in one burst every 2 s); at 6 vehicles ~0.4 ms a scene, 10 times a second. Here
the vehicles' entities are rows of a uint8 array, field after field as protobuf lays them out
(`_Rows`), and the message is the kept bytes of those rows in order (one boolean-mask copy).
Each kind of entity's layout is built once and kept (`_kept_entities`): while the same fields
are left out (the same values are 0, the same trail points shown) the lengths are the same, so
a scene only writes its values' bytes into the kept rows: a dozen numpy calls per kind of
entity, whatever N is (~0.15 ms a scene at N = 6, ~3 ms at 1,000; a new layout ~15 ms there).

The bytes are those foxglove-sdk writes for the same scene (tests/live/test_scene_bytes.py
checks them against `scene_update(...).encode()`): fields in number order, a submessage always
written (even when empty), a scalar left out when it is its default (0, -0.0, false), lengths as
varints. Field numbers are those of foxglove's .proto files (the schemas in record.schema); the
geofence and the lines' fixed fields are encoded by foxglove-sdk itself.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np
from foxglove.messages import LinePrimitive, LinePrimitiveLineType, SceneEntity

from swarm_mav.live.scene import _ORIGIN, SceneState, _fence_lines, heading, ned_to_enu, vehicle_colors
from swarm_mav.record.schema import POSES_FRAME_ID

__all__ = ["scene_bytes"]

_U8 = np.uint8
_LEN, _F64 = 2, 1  # wire types: length-delimited, 64-bit
_ENTITIES = 2  # SceneUpdate.entities
_ARROWS, _SPHERES, _LINES, _TEXTS = 7, 9, 11, 13  # SceneEntity's primitive lists
_TRUE = b"\x01"


# data (R, w) uint8, keep (R, w) bool, and the doubles it holds: values (R, k), their bytes' columns (8k,) in the part
_Part = tuple[np.ndarray, np.ndarray, "tuple[np.ndarray, np.ndarray] | None"]
_VALUE_COLS = np.arange(1, 9)  # a double field's value bytes (after its tag)


class _Rows:
    """R rows of protobuf fragments, kept as their leaf parts in order (concatenated once, in
    `bytes`): each part is data (R, w) uint8, keep (R, w) bool (the bytes written) and, for
    double fields, the values it holds and where (else None); n (R,) is how many bytes each row writes."""

    __slots__ = ("n", "parts")

    def __init__(self, parts: list[_Part], n: np.ndarray) -> None:
        self.parts, self.n = parts, n

    def padded(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, W) data and keep of the whole rows."""
        if len(self.parts) == 1:
            return self.parts[0][0], self.parts[0][1]
        return (np.concatenate([d for d, _, _ in self.parts], axis=1),
                np.concatenate([k for _, k, _ in self.parts], axis=1))

    def bytes(self) -> bytes:
        data, keep = self.padded()
        return data[keep].tobytes()  # row after row, each row's kept bytes in order


def _tag(field: int, wire: int) -> int:
    return field << 3 | wire


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        out.append((n & 0x7F) | (0x80 if n >= 0x80 else 0))
        n >>= 7
        if not n:
            return bytes(out)


def _field(field: int, body: bytes) -> bytes:
    """A length-delimited field: tag, varint length, body."""
    return bytes([_tag(field, _LEN)]) + _varint(len(body)) + body


def _timestamp(t_ns: int) -> bytes:
    """google.protobuf.Timestamp of a log time >= 0: seconds (1) and nanos (2), varints, 0 left out."""
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return (bytes([_tag(1, 0)]) + _varint(sec) if sec else b"") + (bytes([_tag(2, 0)]) + _varint(nsec) if nsec else b"")


_FRAME = _field(2, POSES_FRAME_ID.encode())  # SceneEntity.frame_id
_LIFETIME = _field(4, b"")  # SceneEntity.lifetime: Duration 0 (shown until replaced)


def _const(r: int, b: bytes) -> _Rows:
    data = np.frombuffer(b, dtype=_U8).reshape(1, -1).repeat(r, axis=0)
    return _Rows([(data, np.ones(data.shape, dtype=bool), None)], np.full(r, len(b), dtype=np.int64))


def _double(field: int, x: Any, r: int) -> _Rows:
    """A double field on each of r rows (x : (r,) or a scalar); left out where it is 0 or -0.0."""
    x = np.asarray(x, dtype="<f8")
    if x.ndim == 0:  # a constant: written or not on every row
        return _const(r, bytes([_tag(field, _F64)]) + x.tobytes()) if x != 0 else _const(r, b"")
    data = np.empty((r, 9), dtype=_U8)
    data[:, 0] = _tag(field, _F64)
    data[:, 1:] = np.ascontiguousarray(x).view(_U8).reshape(r, 8)
    nz = x != 0
    return _Rows([(data, np.repeat(nz[:, None], 9, axis=1), (x[:, None], _VALUE_COLS))], 9 * nz.astype(np.int64))


def _cat(*parts: _Rows) -> _Rows:
    return _Rows([leaf for p in parts for leaf in p.parts], sum(p.n for p in parts))  # type: ignore[arg-type]


def _message(field: int, body: _Rows, present: np.ndarray | None = None) -> _Rows:
    """A submessage field on each row: tag, varint length, body; present : (r,) bool, the rows
    that have it (None: all)."""
    n = body.n
    r = len(n)
    top = int(n.max()) if r else 0
    if top >= 1 << 28:
        raise ValueError("a scene submessage over 256 MB")
    width = len(_varint(top))
    head = np.empty((r, 1 + width), dtype=_U8)
    head[:, 0] = _tag(field, _LEN)
    if width == 1:
        head[:, 1] = n
        hkeep = np.ones(head.shape, dtype=bool)
        size = n + 2
    else:
        hkeep = np.ones((r, 1 + width), dtype=bool)
        for k in range(width):  # varint: 7 bits a byte, the top bit set on every byte but the last
            head[:, 1 + k] = ((n >> (7 * k)) & 0x7F) | np.where(n >= 1 << (7 * (k + 1)), 0x80, 0)
            if k:
                hkeep[:, 1 + k] = n >= 1 << (7 * k)
        size = n + np.count_nonzero(hkeep, axis=1)
    parts: list[_Part] = [(head, hkeep, None), *body.parts]
    if present is not None:
        parts = [(d, k & present[:, None], src) for d, k, src in parts]
        size = np.where(present, size, 0)
    return _Rows(parts, size)


def _vec3(field: int, xyz: np.ndarray) -> _Rows:
    """A Vector3 / Point3 submessage on each row of the (r, 3) array."""
    r = len(xyz)
    return _message(field, _cat(_double(1, xyz[:, 0], r), _double(2, xyz[:, 1], r), _double(3, xyz[:, 2], r)))


def _color(field: int, rgb: Any, a: float, r: int) -> _Rows:
    """Color on each of r rows: rgb (r, 3), or one (3,) colour for every row."""
    rgb = np.asarray(rgb, dtype=float)
    c = [rgb[..., k] for k in range(3)]  # (r,) columns, or scalars
    return _message(field, _cat(_double(1, c[0], r), _double(2, c[1], r), _double(3, c[2], r), _double(4, a, r)))


def _pose(field: int, xyz: np.ndarray, qz: Any, qw: Any) -> _Rows:
    """Pose(position=xyz, orientation=Quaternion(0, 0, qz, qw)) on each row."""
    r = len(xyz)
    return _message(field, _cat(_vec3(1, xyz), _message(2, _cat(_double(3, qz, r), _double(4, qw, r)))))


def _chunks(chunks: list[bytes]) -> _Rows:
    """Ready-made bytes of each row (of any length) as padded rows."""
    lens = np.array([len(c) for c in chunks], dtype=np.int64)
    keep = np.arange(int(lens.max()) if len(chunks) else 0)[None, :] < lens[:, None]
    data = np.zeros(keep.shape, dtype=_U8)
    data[keep] = np.frombuffer(b"".join(chunks), dtype=_U8)
    return _Rows([(data, keep, None)], lens)


@lru_cache(maxsize=32)
def _strings(field: int, fmt: str, keys: bytes) -> _Rows:
    """A string field fmt.format(key) for each vehicle key (int64 bytes): kept, as the fleet is."""
    return _chunks([_field(field, fmt.format(k).encode()) for k in np.frombuffer(keys, dtype=np.int64).tolist()])


def _points(field: int, pts: np.ndarray, present: np.ndarray) -> _Rows:
    """A repeated Point3 field: row i's points pts[i, j] where present[i, j] ((R, L, 3), (R, L));
    each point tag, length, then x, y, z (1, 2, 3) each left out where 0 (at most 29 bytes)."""
    r, L = present.shape
    xyz = np.ascontiguousarray(pts, dtype="<f8").reshape(r * L, 3)
    data = np.empty((r * L, 2 + 27), dtype=_U8)
    data[:, 0] = _tag(field, _LEN)
    nz = xyz != 0
    size = 9 * np.count_nonzero(nz, axis=1)
    data[:, 1] = size
    cells = data[:, 2:].reshape(r * L, 3, 9)
    cells[:, :, 0] = [_tag(1, _F64), _tag(2, _F64), _tag(3, _F64)]
    cells[:, :, 1:] = xyz.view(_U8).reshape(r * L, 3, 8)
    keep = np.empty((r * L, 29), dtype=bool)
    keep[:, :2] = present.reshape(r * L, 1)
    keep[:, 2:] = (nz & present.reshape(r * L, 1)).repeat(9, axis=1)
    n = np.where(present, (size + 2).reshape(r, L), 0).sum(axis=1)
    cols = (np.arange(L)[:, None, None] * 29 + 2 + np.arange(3)[None, :, None] * 9 + _VALUE_COLS).ravel()
    return _Rows([(data.reshape(r, L * 29), keep.reshape(r, L * 29), (xyz.reshape(r, L * 3), cols))], n)


@lru_cache(maxsize=8)
def _line_head(line_list: bool, thickness: float) -> bytes:
    """LinePrimitive's fields before its points (type, pose at the origin, thickness, scale_invariant)."""
    kind = LinePrimitiveLineType.LineList if line_list else LinePrimitiveLineType.LineStrip
    return LinePrimitive(type=kind, pose=_ORIGIN, thickness=thickness, scale_invariant=True).encode()


def _lines(line_list: bool, pts: np.ndarray, present: np.ndarray, rgb: Any, a: float,
           thickness: float, drawn: np.ndarray) -> _Rows:
    """SceneEntity.lines with one line of the present points on each row where `drawn`, else none;
    rgb (R, 3) or one colour."""
    r = len(present)
    body = _cat(_const(r, _line_head(line_list, thickness)), _points(5, pts, present), _color(6, rgb, a, r))
    return _message(_LINES, body, present=drawn)


def _padded(trails: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(N, L, 3) NED points and (N, L) present of N trails ((M_i, 3) each)."""
    L = max((len(t) for t in trails), default=0)
    pts = np.zeros((len(trails), L, 3))
    present = np.arange(L)[None, :] < np.array([len(t) for t in trails], dtype=np.int64)[:, None]
    if present.any():
        pts[present] = np.concatenate([np.asarray(t, dtype=float).reshape(-1, 3) for t in trails])
    return pts, present


@lru_cache(maxsize=8)
def _fence_rest(fence: tuple[float, float]) -> bytes:
    """The geofence entity's fields after its timestamp: the same in every scene of a flight."""
    from foxglove.messages import Duration

    return SceneEntity(frame_id=POSES_FRAME_ID, id="geofence", lifetime=Duration(sec=0, nsec=0),
                       frame_locked=False, lines=_fence_lines(fence)).encode()


def _entities(ts: bytes, ids: _Rows, *primitives: _Rows) -> bytes:
    """One SceneUpdate.entities field per row: timestamp, frame id, id, lifetime 0, primitives."""
    r = len(ids.n)
    return _message(_ENTITIES, _cat(_const(r, ts + _FRAME), ids, _const(r, _LIFETIME), *primitives)).bytes()


def _pair_entity(ts: bytes, eid: str, p_enu: np.ndarray, pairs: np.ndarray | None, rgb: tuple[float, float, float],
                 a: float, thickness: float) -> bytes:
    """One entity of line segments between the pairs' vehicles (none without pairs)."""
    pr = np.asarray(pairs if pairs is not None else np.empty((0, 2)), dtype=np.int64).reshape(-1, 2)
    seg = p_enu[pr.ravel()].reshape(1, -1)  # LINE_LIST: consecutive points are one segment

    def body(v: np.ndarray) -> _Rows:
        pts = v.reshape(1, -1, 3)
        head = _cat(_const(1, _FRAME + _field(3, eid.encode()) + _LIFETIME))
        if pts.shape[1] == 0:
            return head
        return _cat(head, _lines(True, pts, np.ones(pts.shape[:2], dtype=bool), rgb, a,
                                 thickness, np.ones(1, dtype=bool)))

    return _kept_entities(ts, seg, ("pairs", eid, rgb, a, thickness), body)


_KEPT_MAX = 16  # layouts kept (a 1,000-vehicle one holds ~2 MB)
_kept: dict[tuple[Any, ...], tuple[np.ndarray, np.ndarray, np.ndarray, slice]] = {}


def _kept_entities(ts: bytes, values: np.ndarray, key: tuple[Any, ...], body: Callable[[np.ndarray], _Rows]) -> bytes:
    """The entities (one a row) whose body (after the timestamp) `body(values)` builds from the
    (R, D) values, its double fields in column order. Built once for each layout (`key`, the
    timestamp's length and which values are 0: the same fields left out, so the same lengths),
    then the values' and the timestamp's bytes are written into the kept rows."""
    v = np.ascontiguousarray(values, dtype="<f8")
    r = len(v)
    full = (key, len(ts), v.shape, (v != 0).tobytes())
    got = _kept.pop(full, None)
    if got is None:
        rows = _message(_ENTITIES, _cat(_const(r, ts), body(v)))
        offsets = np.cumsum([0] + [d.shape[1] for d, _, _ in rows.parts])
        srcs = [(int(o), src) for o, (_, _, src) in zip(offsets, rows.parts, strict=False) if src is not None]
        held = np.concatenate([x for _, (x, _) in srcs], axis=1) if srcs else np.empty((r, 0))
        if not np.array_equal(held, v):
            raise AssertionError("a kept scene layout's double fields are not its values' columns, in order")
        cols = np.concatenate([o + c for o, (_, c) in srcs]) if srcs else np.empty(0, dtype=np.int64)
        head = rows.parts[0][0].shape[1]
        data, keep = rows.padded()
        if len(_kept) >= _KEPT_MAX:  # the least recently used goes
            _kept.pop(next(iter(_kept)))
        got = (np.array(data), np.array(keep), cols, slice(head, head + len(ts)))
    _kept[full] = got  # (last: the most recently used)
    data, keep, cols, ts_at = got
    data = data.copy()
    data[:, cols] = v.view(_U8).reshape(r, -1)
    data[:, ts_at] = np.frombuffer(ts, dtype=_U8)
    return data[keep].tobytes()


def _vehicle_body(keys: bytes, L: float) -> Callable[[np.ndarray], _Rows]:
    """vehicle/<key>: arrow and label; values (N, 11): ENU position, quaternion z and w, RGB, label position."""
    def body(v: np.ndarray) -> _Rows:
        n = len(v)
        arrow = _cat(_pose(1, v[:, 0:3], v[:, 3], v[:, 4]), _double(2, 0.65 * L, n), _double(3, 0.12 * L, n),
                     _double(4, 0.35 * L, n), _double(5, 0.3 * L, n), _color(6, v[:, 5:8], 1.0, n))
        label = _cat(_pose(1, v[:, 8:11], 0.0, 1.0), _const(n, bytes([_tag(2, 0)]) + _TRUE), _double(3, 14.0, n),
                     _const(n, bytes([_tag(4, 0)]) + _TRUE), _color(5, (1.0, 1.0, 1.0), 1.0, n),
                     _strings(6, "{}", keys))
        return _cat(_const(n, _FRAME), _strings(3, "vehicle/{}", keys), _const(n, _LIFETIME),
                    _message(_ARROWS, arrow), _message(_TEXTS, label))
    return body


def _slot_body(keys: bytes, L: float) -> Callable[[np.ndarray], _Rows]:
    """slot/<key>: a sphere; values (N, 6): ENU position, RGB."""
    def body(v: np.ndarray) -> _Rows:
        n, d = len(v), 0.5 * L
        size = _message(2, _cat(_double(1, d, n), _double(2, d, n), _double(3, d, n)))
        sphere = _cat(_pose(1, v[:, 0:3], 0.0, 1.0), size, _color(3, v[:, 3:6], 0.3, n))
        return _cat(_const(n, _FRAME), _strings(3, "slot/{}", keys), _const(n, _LIFETIME), _message(_SPHERES, sphere))
    return body


def _trail_body(keys: bytes, present: np.ndarray) -> Callable[[np.ndarray], _Rows]:
    """trail/<key>: one strip of the present points, none under two; values (N, 3 L + 3): the
    points (ENU, oldest first), RGB."""
    def body(v: np.ndarray) -> _Rows:
        n, L = present.shape
        lines = _lines(False, v[:, :3 * L].reshape(n, L, 3), present, v[:, 3 * L:], 0.8, 1.5,
                       np.count_nonzero(present, axis=1) >= 2)
        return _cat(_const(n, _FRAME), _strings(3, "trail/{}", keys), _const(n, _LIFETIME), lines)
    return body


def scene_bytes(s: SceneState, trails: tuple[np.ndarray, np.ndarray] | None = None) -> bytes:
    """`scene_update(s).encode()`. trails : s's trails as (N, L, 3) ENU points, oldest first, and
    (N, L) which of them are shown (the painter's ring), or None: from s.trails."""
    ts = _field(1, _timestamp(int(s.t_ns)))
    keys = np.asarray(s.sysids, dtype=np.int64).tobytes()
    rgb = vehicle_colors(s.active)
    p = ned_to_enu(s.p)
    yaw = heading(s.v) if s.yaw is None else np.asarray(s.yaw, dtype=float)
    L = float(s.arrow_length_m)
    half = yaw / 2
    vehicles = np.column_stack([p, np.sin(half), np.cos(half), rgb, p[:, 0], p[:, 1], p[:, 2] + 0.5 * L])
    if trails is None:
        ned, present = _padded(s.trails)
        trails = (ned_to_enu(ned), present)
    pts, present = trails
    n, m = present.shape
    out = [_kept_entities(ts, vehicles, ("vehicle", keys, L), _vehicle_body(keys, L)),
           _kept_entities(ts, np.column_stack([ned_to_enu(s.slot), rgb]), ("slot", keys, L), _slot_body(keys, L)),
           _kept_entities(ts, np.concatenate([pts.reshape(n, 3 * m), rgb], axis=1),
                          ("trail", keys, present.tobytes()), _trail_body(keys, present)),
           _pair_entity(ts, "graph", p, s.edges, (0.8, 0.8, 0.8), 0.5, 1.0),
           _pair_entity(ts, "safety/active", p, s.active_pairs, (1.0, 0.1, 0.1), 1.0, 4.0)]
    if s.fence is not None:
        out.append(_field(_ENTITIES, ts + _fence_rest(tuple(s.fence))))
    return b"".join(out)
