"""One tick's formation as a `foxglove.SceneUpdate` for Foxglove's 3D panel. Pure: no I/O, no clocks.

Entities (all in the frame `mission_enu`: the mission frame's NED turned to Foxglove's z-up ENU,
x east, y north, z up, as on /swarm/poses):

| id                 | what                                                                 |
|--------------------|----------------------------------------------------------------------|
| vehicle/<sysid>    | an arrow along the vehicle's estimated horizontal velocity + its label |
| slot/<sysid>       | a translucent sphere at its slot: formation position + delta_i(t)    |
| trail/<sysid>      | its positions over the last seconds, a line strip                    |
| graph              | the communication graph's edges (i receives from j), a line list     |
| geofence           | the fence cylinder about the mission origin: floor and ceiling rings |
| safety/active      | the pairs whose separation constraint is active (the safety filter)  |

Colours follow matplotlib's tab10 cycle by vehicle index, as in the trajectories figure; a
vehicle out of the formation (lost) is grey.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    Duration,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from swarm_mav.record.schema import POSES_FRAME_ID, SCENE_TOPIC

__all__ = ["FENCE_SEGMENTS", "SCENE_TOPIC", "TAB10", "SceneState", "heading", "ned_to_enu", "scene_update",
           "trail_lines", "vehicle_colors"]

# matplotlib's tab10, the default colour cycle of the figures
TAB10 = np.array([
    [0.122, 0.467, 0.706], [1.000, 0.498, 0.055], [0.173, 0.627, 0.173], [0.839, 0.153, 0.157],
    [0.580, 0.404, 0.741], [0.549, 0.337, 0.294], [0.890, 0.467, 0.761], [0.498, 0.498, 0.498],
    [0.737, 0.741, 0.133], [0.090, 0.745, 0.812],
])
_GREY = (0.6, 0.6, 0.6)
FENCE_SEGMENTS = 72  # points on each geofence ring
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_ORIGIN = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY)


@dataclass(frozen=True, eq=False)
class SceneState:
    """What one scene shows. Positions are mission-frame NED metres, rows by vehicle index.

    t_ns : log time; sysids : (N,); p : (N, 3) positions; v : (N, 3) velocity estimates (the
    arrows' heading); slot : (N, 3) formation position + delta_i(t); active : (N,) bool, in the
    formation; trails : N arrays (M_i, 3), oldest first; edges : (E, 2) vehicle indices (i, j),
    i receives from j; fence : (radius_m, max_altitude_m) or None; active_pairs : (K, 2)
    vehicle indices whose safety constraint is active, or None before the safety filter exists;
    yaw : (N,) arrow headings (ENU, rad) or None to take them from v.
    """

    t_ns: int
    sysids: np.ndarray
    p: np.ndarray
    v: np.ndarray
    slot: np.ndarray
    active: np.ndarray
    trails: list[np.ndarray]
    edges: np.ndarray
    fence: tuple[float, float] | None = None
    active_pairs: np.ndarray | None = None
    arrow_length_m: float = 0.6
    yaw: np.ndarray | None = None  # (N,) ENU headings (rad); None: from v
    # trail_lines(trails, vehicle_colors(active)) made beforehand, or None: made here (the painter
    # keeps them from scene to scene while the trails and colours stay the same)
    trail_lines: list[list[LinePrimitive]] | None = None


def ned_to_enu(p_ned: np.ndarray) -> np.ndarray:
    """(..., 3) NED -> ENU (x east, y north, z up); non-finite entries become 0 (Foxglove's
    schemas have no NaN for a position that is not known)."""
    p = np.asarray(p_ned, dtype=float)
    enu = np.stack([p[..., 1], p[..., 0], -p[..., 2]], axis=-1)
    return np.where(np.isfinite(enu), enu, 0.0)


def heading(v_ned: np.ndarray) -> np.ndarray:
    """(N,) ENU yaw (rad, from east, counter-clockwise) of horizontal NED velocities."""
    v = np.asarray(v_ned, dtype=float)
    north, east = v[:, 0], v[:, 1]
    if np.count_nonzero(np.isfinite(v[:, :2])) == 2 * len(v):  # ned_to_enu would change nothing
        return np.arctan2(north, east)
    enu = ned_to_enu(v)
    return np.arctan2(enu[:, 1], enu[:, 0])


def _color(rgb: tuple[float, float, float] | np.ndarray, a: float = 1.0) -> Color:
    return Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=a)


def _points(enu: np.ndarray) -> list[Point3]:
    return [Point3(x=x, y=y, z=z) for x, y, z in enu.tolist()]


def _yaw_quaternions(yaw: np.ndarray) -> list[Quaternion]:
    """Rotations about z (ENU) by the (N,) yaws (rad): each arrow's +x turned to its heading (the
    sines and cosines over the array, as scene_bytes takes them)."""
    qz, qw = np.sin(yaw / 2).tolist(), np.cos(yaw / 2).tolist()
    return [Quaternion(x=0.0, y=0.0, z=z, w=w) for z, w in zip(qz, qw, strict=True)]


def _entity(ts: Timestamp, eid: str, **primitives: object) -> SceneEntity:
    return SceneEntity(timestamp=ts, frame_id=POSES_FRAME_ID, id=eid, lifetime=Duration(sec=0, nsec=0),
                       frame_locked=False, **primitives)  # type: ignore[arg-type]


def vehicle_colors(active: np.ndarray) -> np.ndarray:
    """(N, 3) RGB of each vehicle: tab10 by index, grey out of the formation."""
    act = np.asarray(active, dtype=bool)
    rgb = TAB10[np.arange(len(act)) % len(TAB10)].copy()
    rgb[~act] = _GREY
    return rgb


def _vehicles(s: SceneState, ts: Timestamp, rgb: np.ndarray) -> list[SceneEntity]:
    p = ned_to_enu(s.p)
    yaw = heading(s.v) if s.yaw is None else np.asarray(s.yaw, dtype=float)
    L = float(s.arrow_length_m)
    out = []
    quats = _yaw_quaternions(yaw)
    for i, sid in enumerate(s.sysids.tolist()):
        pos = Vector3(x=p[i, 0], y=p[i, 1], z=p[i, 2])
        arrow = ArrowPrimitive(pose=Pose(position=pos, orientation=quats[i]),
                               shaft_length=0.65 * L, shaft_diameter=0.12 * L, head_length=0.35 * L,
                               head_diameter=0.3 * L, color=_color(rgb[i]))
        label = TextPrimitive(pose=Pose(position=Vector3(x=p[i, 0], y=p[i, 1], z=p[i, 2] + 0.5 * L),
                                        orientation=_IDENTITY),
                              billboard=True, font_size=14.0, scale_invariant=True,
                              color=_color((1.0, 1.0, 1.0)), text=str(sid))
        out.append(_entity(ts, f"vehicle/{sid}", arrows=[arrow], texts=[label]))
    return out


def _slots(s: SceneState, ts: Timestamp, rgb: np.ndarray) -> list[SceneEntity]:
    g = ned_to_enu(s.slot)
    d = 0.5 * float(s.arrow_length_m)
    return [_entity(ts, f"slot/{sid}", spheres=[SpherePrimitive(
                pose=Pose(position=Vector3(x=g[i, 0], y=g[i, 1], z=g[i, 2]), orientation=_IDENTITY),
                size=Vector3(x=d, y=d, z=d), color=_color(rgb[i], 0.3))])
            for i, sid in enumerate(s.sysids.tolist())]


def _line(kind: LinePrimitiveLineType, enu: np.ndarray, rgb: tuple[float, float, float] | np.ndarray,
          a: float = 1.0, thickness: float = 2.0) -> LinePrimitive:
    return LinePrimitive(type=kind, pose=_ORIGIN,
                         thickness=thickness, scale_invariant=True, points=_points(enu),
                         color=_color(rgb, a))


def trail_lines(trails: list[np.ndarray], rgb: np.ndarray) -> list[list[LinePrimitive]]:
    """Each trail ((M_i, 3) NED, oldest first) as its entity's lines: one strip, none under two points."""
    lengths = [len(tr) for tr in trails]
    flat = np.concatenate([np.asarray(tr, dtype=float).reshape(-1, 3) for tr in trails]) if sum(lengths) else \
        np.empty((0, 3))
    enu = ned_to_enu(flat).tolist()  # one conversion for every trail
    out, at = [], 0
    for i in range(len(trails)):
        pts, at = enu[at:at + lengths[i]], at + lengths[i]
        out.append([LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_ORIGIN, thickness=1.5,
                                  scale_invariant=True, points=[Point3(x=x, y=y, z=z) for x, y, z in pts],
                                  color=_color(rgb[i], 0.8))] if len(pts) >= 2 else [])
    return out


def _trails(s: SceneState, ts: Timestamp, rgb: np.ndarray) -> list[SceneEntity]:
    lines = s.trail_lines if s.trail_lines is not None else trail_lines(s.trails, rgb)
    return [_entity(ts, f"trail/{sid}", lines=lines[i]) for i, sid in enumerate(s.sysids.tolist())]


def _pairs(ts: Timestamp, eid: str, p_enu: np.ndarray, pairs: np.ndarray | None,
           rgb: tuple[float, float, float], a: float, thickness: float) -> SceneEntity:
    pr = np.asarray(pairs if pairs is not None else np.empty((0, 2)), dtype=np.int64).reshape(-1, 2)
    if len(pr) == 0:
        return _entity(ts, eid)
    seg = p_enu[pr.ravel()]  # LINE_LIST: consecutive points are one segment
    return _entity(ts, eid, lines=[_line(LinePrimitiveLineType.LineList, seg, rgb, a, thickness)])


@lru_cache(maxsize=8)
def _fence_lines(fence: tuple[float, float]) -> list[LinePrimitive]:
    """The geofence's two rings: the same in every scene of a flight, so built once."""
    radius, ceiling = fence
    ang = np.linspace(0.0, 2 * np.pi, FENCE_SEGMENTS + 1)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros_like(ang)], axis=1)
    top = ring + np.array([0.0, 0.0, ceiling])
    return [_line(LinePrimitiveLineType.LineStrip, ring, (1.0, 0.3, 0.3), 0.8, 2.0),
            _line(LinePrimitiveLineType.LineStrip, top, (1.0, 0.3, 0.3), 0.4, 1.0)]


def _fence(ts: Timestamp, fence: tuple[float, float]) -> SceneEntity:
    return _entity(ts, "geofence", lines=_fence_lines(tuple(fence)))


def scene_update(s: SceneState) -> SceneUpdate:
    """The SceneUpdate of one tick. Every entity keeps its id from tick to tick, so each update
    replaces the previous one in the 3D panel (lifetime 0: shown until replaced)."""
    sec, nsec = divmod(int(s.t_ns), 1_000_000_000)
    ts = Timestamp(sec, nsec)
    rgb = vehicle_colors(s.active)
    p_enu = ned_to_enu(s.p)
    entities = _vehicles(s, ts, rgb) + _slots(s, ts, rgb) + _trails(s, ts, rgb)
    entities.append(_pairs(ts, "graph", p_enu, s.edges, (0.8, 0.8, 0.8), 0.5, 1.0))
    entities.append(_pairs(ts, "safety/active", p_enu, s.active_pairs, (1.0, 0.1, 0.1), 1.0, 4.0))
    if s.fence is not None:
        entities.append(_fence(ts, s.fence))
    return SceneUpdate(deletions=[], entities=entities)
