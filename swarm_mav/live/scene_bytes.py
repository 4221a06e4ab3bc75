"""The scene's protobuf bytes written with numpy: `scene_update(s).encode()`, without its objects.

`scene.scene_update` builds a `foxglove.SceneUpdate` out of foxglove-sdk's message objects: some
fifteen per vehicle (poses, vectors, quaternions, colours, arrow, text, sphere, line) and one
`Point3` per trail point. At 1,000 vehicles that is ~35,000 objects a scene (~70 ms of the
writer's CPU in one burst every 2 s); at 6 vehicles ~0.4 ms a scene, 10 times a second. Here
the vehicles' entities are rows of a uint8 array, field after field as protobuf lays them out
(`_Rows`), and the message is the kept bytes of those rows in order (one boolean-mask copy): a
few numpy calls per field, whatever N is.

The bytes are those foxglove-sdk writes for the same scene (tests/live/test_scene_bytes.py
checks them against `scene_update(...).encode()`): fields in number order, a submessage always
written (even when empty), a scalar left out when it is its default (0, -0.0, false), lengths as
varints. Field numbers are those of foxglove's .proto files (the schemas in record.schema);
constant parts (timestamps, frame id, poses at the origin, the geofence) are encoded by
foxglove-sdk itself.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from foxglove.messages import LinePrimitive, LinePrimitiveLineType, SceneEntity

from swarm_mav.live.scene import _ORIGIN, SceneState, _fence_lines, heading, ned_to_enu, vehicle_colors
from swarm_mav.record.schema import POSES_FRAME_ID

__all__ = ["scene_bytes", "trail_rows"]

_U8 = np.uint8
_LEN, _F64 = 2, 1  # wire types: length-delimited, 64-bit
_ENTITIES = 2  # SceneUpdate.entities
_ARROWS, _SPHERES, _LINES, _TEXTS = 7, 9, 11, 13  # SceneEntity's primitive lists
_TRUE = b"\x01"


class _Rows:
    """R rows of protobuf fragments, kept as their leaf parts in order (concatenated once, in
    `bytes`): each part is data (R, w) uint8 and keep (R, w) bool, the bytes written; n (R,) is
    how many bytes each row writes."""

    __slots__ = ("n", "parts")

    def __init__(self, parts: list[tuple[np.ndarray, np.ndarray]], n: np.ndarray) -> None:
        self.parts, self.n = parts, n

    def bytes(self) -> bytes:
        if len(self.parts) == 1:
            data, keep = self.parts[0]
        else:
            data = np.concatenate([d for d, _ in self.parts], axis=1)
            keep = np.concatenate([k for _, k in self.parts], axis=1)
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


def _const(r: int, b: bytes) -> _Rows:
    data = np.frombuffer(b, dtype=_U8).reshape(1, -1).repeat(r, axis=0)
    return _Rows([(data, np.ones(data.shape, dtype=bool))], np.full(r, len(b), dtype=np.int64))


def _double(field: int, x: Any, r: int) -> _Rows:
    """A double field on each of r rows (x : (r,) or a scalar); left out where it is 0 or -0.0."""
    x = np.asarray(x, dtype="<f8")
    if x.ndim == 0:  # a constant: written or not on every row
        return _const(r, bytes([_tag(field, _F64)]) + x.tobytes()) if x != 0 else _const(r, b"")
    data = np.empty((r, 9), dtype=_U8)
    data[:, 0] = _tag(field, _F64)
    data[:, 1:] = np.ascontiguousarray(x).view(_U8).reshape(r, 8)
    nz = x != 0
    return _Rows([(data, np.repeat(nz[:, None], 9, axis=1))], 9 * nz.astype(np.int64))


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
    parts = [(head, hkeep), *body.parts]
    if present is not None:
        parts = [(d, k & present[:, None]) for d, k in parts]
        size = np.where(present, size, 0)
    return _Rows(parts, size)


def _vec3(field: int, xyz: np.ndarray) -> _Rows:
    """A Vector3 / Point3 submessage on each row of the (r, 3) array."""
    r = len(xyz)
    return _message(field, _cat(_double(1, xyz[:, 0], r), _double(2, xyz[:, 1], r), _double(3, xyz[:, 2], r)))


def _color(field: int, rgb: np.ndarray, a: float) -> _Rows:
    r = len(rgb)
    return _message(field, _cat(_double(1, rgb[:, 0], r), _double(2, rgb[:, 1], r), _double(3, rgb[:, 2], r),
                                _double(4, a, r)))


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
    return _Rows([(data, keep)], lens)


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
    return _Rows([(data.reshape(r, L * 29), keep.reshape(r, L * 29))], n)


@lru_cache(maxsize=8)
def _line_head(line_list: bool, thickness: float) -> bytes:
    """LinePrimitive's fields before its points (type, pose at the origin, thickness, scale_invariant)."""
    kind = LinePrimitiveLineType.LineList if line_list else LinePrimitiveLineType.LineStrip
    return LinePrimitive(type=kind, pose=_ORIGIN, thickness=thickness, scale_invariant=True).encode()


def _lines(line_list: bool, pts: np.ndarray, present: np.ndarray, rgb: np.ndarray, a: float,
           thickness: float, drawn: np.ndarray) -> _Rows:
    """SceneEntity.lines with one line of the present points on each row where `drawn`, else none."""
    r = len(present)
    body = _cat(_const(r, _line_head(line_list, thickness)), _points(5, pts, present), _color(6, rgb, a))
    return _message(_LINES, body, present=drawn)


def trail_rows(points_enu: np.ndarray, present: np.ndarray, rgb: np.ndarray) -> _Rows:
    """The trails' `lines` field, one row per vehicle: points_enu (N, L, 3) ENU, oldest first, of
    which present (N, L) are shown; one strip, none under two points (as scene.trail_lines)."""
    return _lines(False, points_enu, present, rgb, 0.8, 1.5,
                  np.count_nonzero(present, axis=1) >= 2)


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
    lifetime = _field(4, b"")
    head = _const(r, ts + _field(2, POSES_FRAME_ID.encode()))
    return _message(_ENTITIES, _cat(head, ids, _const(r, lifetime), *primitives)).bytes()


def _pair_entity(ts: bytes, eid: str, p_enu: np.ndarray, pairs: np.ndarray | None, rgb: tuple[float, float, float],
                 a: float, thickness: float) -> bytes:
    pr = np.asarray(pairs if pairs is not None else np.empty((0, 2)), dtype=np.int64).reshape(-1, 2)
    ids = _chunks([_field(3, eid.encode())])
    if len(pr) == 0:
        return _entities(ts, ids)
    seg = p_enu[pr.ravel()][None]  # LINE_LIST: consecutive points are one segment
    lines = _lines(True, seg, np.ones(seg.shape[:2], dtype=bool),
                   np.array([rgb], dtype=float), a, thickness, np.ones(1, dtype=bool))
    return _entities(ts, ids, lines)


def scene_bytes(s: SceneState, trails: _Rows | None = None) -> bytes:
    """`scene_update(s).encode()`. trails : `trail_rows(...)` of s's trails made beforehand (the
    painter keeps them while the trails and colours stay the same), or None: made here."""
    ts = _field(1, _timestamp(int(s.t_ns)))
    n = len(s.sysids)
    keys = np.asarray(s.sysids, dtype=np.int64).tobytes()
    rgb = vehicle_colors(s.active)
    p = ned_to_enu(s.p)
    yaw = heading(s.v) if s.yaw is None else np.asarray(s.yaw, dtype=float)
    L = float(s.arrow_length_m)
    arrow = _cat(_pose(1, p, np.sin(yaw / 2), np.cos(yaw / 2)), _double(2, 0.65 * L, n), _double(3, 0.12 * L, n),
                 _double(4, 0.35 * L, n), _double(5, 0.3 * L, n), _color(6, rgb, 1.0))
    label_at = np.stack([p[:, 0], p[:, 1], p[:, 2] + 0.5 * L], axis=1)
    white = np.ones((n, 3))
    label = _cat(_pose(1, label_at, 0.0, 1.0), _const(n, bytes([_tag(2, 0)]) + _TRUE), _double(3, 14.0, n),
                 _const(n, bytes([_tag(4, 0)]) + _TRUE), _color(5, white, 1.0), _strings(6, "{}", keys))
    d = 0.5 * L
    sphere = _cat(_pose(1, ned_to_enu(s.slot), 0.0, 1.0), _vec3(2, np.full((n, 3), d)), _color(3, rgb, 0.3))
    if trails is None:
        pts, present = _padded(s.trails)
        trails = trail_rows(ned_to_enu(pts), present, rgb)
    out = [_entities(ts, _strings(3, "vehicle/{}", keys), _message(_ARROWS, arrow), _message(_TEXTS, label)),
           _entities(ts, _strings(3, "slot/{}", keys), _message(_SPHERES, sphere)),
           _entities(ts, _strings(3, "trail/{}", keys), trails),
           _pair_entity(ts, "graph", p, s.edges, (0.8, 0.8, 0.8), 0.5, 1.0),
           _pair_entity(ts, "safety/active", p, s.active_pairs, (1.0, 0.1, 0.1), 1.0, 4.0)]
    if s.fence is not None:
        out.append(_field(_ENTITIES, ts + _fence_rest(tuple(s.fence))))
    return b"".join(out)
