"""The writer-side painter: recorder items in, scene and plot messages out.

It runs where the record is written (the recorder's writer thread or process), never in the
control loop: the loop only hands the recorder the arrays it already has, and everything here
(slots, trails, distances, protobuf encoding) costs the writer's time, not the tick's.

State it keeps, all from what the record already carries: each vehicle's newest position and
sample time (link health), its autopilot mode (from the "mode" events), and a ring of recent
positions (the trails). Given the mission's formation and reference, it turns each tick into

- /swarm/status   (JSON) every tick up to STATUS_EVERY_TICK_MAX vehicles, then at
  STATUS_VEHICLES_PER_S / N Hz of log time (10 Hz at 1,000 vehicles: a status there costs the
  writer ~2.5 ms, its k-d tree, hull and link table): formation error, closest approach,
  reference estimate error, link health per vehicle (see `status`; `fresh`: a sample since the
  previous status). In the writer process (`defer_statuses`) the whole fleet's statuses of a
  batch of items are computed at once when it ends (`take_statuses`): the same bytes, each at
  its tick's log time;
- /swarm/scene    (foxglove.SceneUpdate, protobuf) at `scene_rate_hz` of log time (by default
  10 Hz up to 50 vehicles, then 500 / N Hz, so a large swarm's scenes cost the writer no more);
- /swarm/vehicles (JSON) with each scene: the vehicles table;
- /log            (foxglove.Log, protobuf) one per /events message, for Foxglove's Log panel.

The safety filter's active pairs enter through `on_tick(active_pairs=...)` ((K, 2) sysid pairs);
each scene draws the pairs active at any tick since the previous scene.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import groupby
from typing import Any

import numpy as np
import orjson
from foxglove.messages import Log, LogLevel, Timestamp

from swarm_mav.control.formation import Formation
from swarm_mav.control.reference import Reference
from swarm_mav.live.scene import (
    SCENE_TOPIC,
    SceneState,
    heading,
    ned_to_enu,
    scene_update,
    trail_lines,
    vehicle_colors,
)
from swarm_mav.live.scene_bytes import scene_bytes
from swarm_mav.live.status import (
    SMALL_FLEET,
    STATUS_TOPIC,
    VEHICLES_TOPIC,
    swarm_status,
    swarm_statuses,
    vehicles_table,
)
from swarm_mav.record.schema import LOG_TOPIC
from swarm_mav.vehicle_key import KEY_SPACE, describe_vehicle

__all__ = ["LOG_TOPIC", "LiveMessage", "LivePainter", "PainterSetup", "event_log"]

# event kinds that are the operator's business: the rest are information
_WARNING_KINDS = {"failsafe", "link_lost", "geofence", "warning", "separation"}
_ERROR_KINDS = {"fault", "error"}
MAX_SCENE_RATE_HZ = 10.0
SCENE_VEHICLES_PER_S = 500.0  # scene rate = min(10 Hz, this / N): 10 Hz up to 50 vehicles, 5 Hz at 100
HOVER_SPEED_MPS = 0.05  # below this horizontal speed an arrow keeps its last heading
STATUS_EVERY_TICK_MAX = 200  # vehicles: up to this many, a status every tick
STATUS_VEHICLES_PER_S = 10_000.0  # above, the status rate is this / N Hz (10 Hz at 1,000)

# (topic, kind, bytes): kind names the schema (record.schema.SCHEMA_NAME_BY_KIND)
LiveMessage = tuple[str, str, bytes]


@dataclass(frozen=True, eq=False)
class PainterSetup:
    """What the painter needs of the mission. sysids : (N,) the fleet in mission order;
    formation, reference : the mission's delta(t) and v_d(t); partial : True when some vehicles
    estimate v_d (the distributed observer), so the reference estimate error means something;
    edges : (E, 2) fleet indices (i, j), i receives from j; fence : (radius_m, max_altitude_m);
    z_hold_m : (N,) NED altitude of each slot for planar missions, or None (take the vehicle's)."""

    sysids: np.ndarray
    formation: Formation
    reference: Reference
    partial: bool
    edges: np.ndarray
    fence: tuple[float, float] | None = None

    @classmethod
    def from_scenario(cls, scenario: Any, keep: Any = None) -> PainterSetup:
        """The mission's fleet, or only the vehicles at fleet indices `keep` (an agent's record
        holds its own vehicle): their slots, and the graph's edges between them."""
        m = scenario.mission
        law = scenario.law
        ids = np.asarray(m.vehicles.keys, dtype=np.int64)  # (network, sysid) keys, as the recorder is given
        edges = np.asarray(law.graph.edges(), dtype=np.int64).reshape(-1, 2)
        formation = law.formation
        if keep is not None:
            keep = np.asarray(keep, dtype=np.int64)
            new = np.full(len(ids), -1, dtype=np.int64)
            new[keep] = np.arange(len(keep))
            edges = new[edges]
            edges = edges[(edges >= 0).all(axis=1)]
            ids, formation = ids[keep], formation.select(keep)
        return cls(ids, formation, law.reference, law.pins is not None, edges,
                   (float(m.safety.geofence_radius_m), float(m.safety.max_altitude_m)))


def event_log(t_ns: int, kind: str, sysid: int | None, text: str) -> bytes:
    """One /events record as a foxglove.Log message (name: the event kind and vehicle)."""
    level = (LogLevel.Error if kind in _ERROR_KINDS else
             LogLevel.Warning if kind in _WARNING_KINDS else LogLevel.Info)
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    name = kind if sysid is None else f"{kind} {describe_vehicle(int(sysid))}"
    return Log(timestamp=Timestamp(sec, nsec), level=level, message=text, name=name, file="", line=0).encode()


def _json(obj: Any) -> bytes:
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)


class LivePainter:
    """Stateful; feed it in record order. Call `on_telemetry`, `on_event` and `on_tick` with
    what the recorder writes, and write what `on_tick` returns."""

    def __init__(self, setup: PainterSetup, *, scene_rate_hz: float | None = None, trail_s: float = 5.0,
                 trail_hz: float = 4.0) -> None:
        self.setup = setup
        self._pairs: list[np.ndarray] = []  # active safety pairs (sysids) since the last scene
        N = len(setup.sysids)
        if scene_rate_hz is None:  # a scene costs the writer ~0.1 ms per vehicle: bound it
            scene_rate_hz = min(MAX_SCENE_RATE_HZ, SCENE_VEHICLES_PER_S / max(N, 1))
        self.scene_rate_hz = float(scene_rate_hz)
        self.status_rate_hz = None if N <= STATUS_EVERY_TICK_MAX else STATUS_VEHICLES_PER_S / N  # None: every tick
        self._status_period_ns = 0 if self.status_rate_hz is None else int(1e9 / self.status_rate_hz)
        self._next_status_ns: int | None = None
        # defer_statuses: a tick's status is only noted, and computed with the others noted when
        # `take_statuses` is called (the writer process: at the end of each batch it receives)
        self.defer_statuses = False
        self._deferred: list[tuple[Any, ...]] = []
        self._done: list[tuple[int, LiveMessage]] = []
        self._index = np.full(KEY_SPACE, -1, dtype=np.int64)  # by vehicle key (network, sysid)
        self._index[setup.sysids] = np.arange(N)
        self._order = np.arange(N)
        self._delta_at: tuple[float, np.ndarray] | None = None  # (t_s, delta(t_s)) of the latest tick
        self.p = np.full((N, 3), np.nan)
        self.v = np.zeros((N, 3))
        self.yaw = np.zeros(N)  # arrow headings (ENU rad), held while a vehicle hovers
        self.last_sample_ns = np.full(N, -1, dtype=np.int64)
        self._fresh = np.zeros(N, dtype=bool)
        self.modes: dict[int, str] = {}
        self._scene_period_ns = int(1e9 / scene_rate_hz) if scene_rate_hz > 0 else 0
        self._next_scene_ns: int | None = None
        self._trail_len = max(2, round(trail_s * trail_hz))
        self._trail_period_ns = int(1e9 / trail_hz)
        self._trail = np.full((self._trail_len, N, 3), np.nan)  # ring, oldest at self._trail_head
        self._trail_head = 0
        self._trail_count = 0
        self._next_trail_ns: int | None = None
        self._trail_version = 0  # counts the ring's samples: with the colours, the key of _lines
        self._lines: tuple[tuple[int, bytes], Any] | None = None  # the latest scene's trail lines (scene)
        self._ring: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None  # the same for scene_bytes

    # ------------------------------------------------------------------ inputs

    def on_telemetry(self, t_ns: Any, sysids: Any) -> None:
        """Samples arrived (record log times (M,), sysids (M,)): link health."""
        i = self._index[np.asarray(sysids, dtype=np.int64)]
        t = t_ns if isinstance(t_ns, np.ndarray) and t_ns.shape == i.shape and t_ns.dtype == np.int64 \
            else np.broadcast_to(np.asarray(t_ns, dtype=np.int64), i.shape)
        if np.count_nonzero(i < 0):  # not in the mission
            ok = i >= 0
            i, t = i[ok], t[ok]
        if len(set(i.tolist())) == len(i):  # each vehicle once: maximum.at's result, without its cost
            self.last_sample_ns[i] = np.maximum(self.last_sample_ns[i], t)
        else:
            np.maximum.at(self.last_sample_ns, i, t)
        self._fresh[i] = True

    def on_event(self, t_ns: int, kind: str, sysid: int | None, text: str) -> list[LiveMessage]:
        """An /events record: its /log line. Mode events ("sysid 3: POSCTL -> OFFBOARD") also
        keep the table's mode column."""
        if kind == "mode" and sysid is not None and "->" in text:
            self.modes[int(sysid)] = text.rsplit("->", 1)[1].strip()
        return [(LOG_TOPIC, "log", event_log(t_ns, kind, sysid, text))]

    def on_tick(self, t_ns: int, t_s: float, tick: int, sysids: Any, position: Any, v_hat: Any = None,
                vd_hat: Any = None, active_pairs: Any = None) -> list[LiveMessage]:
        """One control tick: the vehicles in the formation (sysids (M,)), their measured
        positions (M, 3) mission-frame NED, velocity estimates (M, 3) and reference estimates
        (M, n); mission time t_s; active_pairs (K, 2) sysids or None. Returns the messages."""
        ids = np.asarray(sysids, dtype=np.int64)
        rows = self._index[ids]
        N = len(self.setup.sysids)
        whole = len(rows) == N and np.array_equal(rows, self._order)  # the fleet, in mission order
        ok = None if whole else rows >= 0
        if ok is not None:
            rows = rows[ok]
        active = np.zeros(N, dtype=bool)
        active[rows] = True
        pos = np.asarray(position, dtype=float).reshape(-1, 3)
        self.p[rows] = pos if ok is None else pos[ok]
        if v_hat is not None:
            v = np.asarray(v_hat, dtype=float).reshape(len(ids), -1)
            self.v[rows] = v[:, :3] if ok is None else v[ok, :3]
            moving = np.hypot(self.v[:, 0], self.v[:, 1]) > HOVER_SPEED_MPS  # at rest: keep the heading
            self.yaw = np.where(moving, heading(self.v), self.yaw)
        self._sample_trail(t_ns)
        if active_pairs is not None:  # a pair active for one tick between two scenes still shows
            # (a copy: in the writer process the tick's arrays are the shared ring's, reused after the batch)
            self._pairs.append(np.array(active_pairs, dtype=np.int64).reshape(-1, 2))
        out = []
        if self._next_status_ns is None or t_ns >= self._next_status_ns:
            self._next_status_ns = t_ns + self._status_period_ns
            status = self._status(t_ns, t_s, tick, rows, active, vd_hat, len(ids), ok)
            if status is not None:
                out.append((STATUS_TOPIC, "status", _json(status)))
            self._fresh[:] = False
        if self._next_scene_ns is None or t_ns >= self._next_scene_ns:
            self._next_scene_ns = t_ns + self._scene_period_ns
            pairs = np.unique(np.concatenate(self._pairs), axis=0) if self._pairs else None
            self._pairs = []
            out.append((SCENE_TOPIC, "scene", self.scene_bytes(t_ns, t_s, active, pairs)))
            out.append((VEHICLES_TOPIC, "vehicles", _json(vehicles_table(
                t_ns, self.setup.sysids, self.modes, self.p, self.v, active, self._age_s(t_ns)))))
        return out

    # ------------------------------------------------------------------ pieces

    def slots(self, t_s: float, active: np.ndarray) -> np.ndarray:
        """(N, 3) NED: the formation's position (the mean of p_i - delta_i over the formation)
        plus each delta_i(t) on the formation axes; off them, the vehicle's own coordinate."""
        delta = self._delta(t_s)
        n = delta.shape[1]
        slot = self.p.copy()
        live = active & np.isfinite(self.p).all(axis=1)
        if np.count_nonzero(live) == len(live):  # the whole fleet: the same mean without the masked copies
            centre = (self.p[:, :n] - delta).mean(axis=0)
            slot[:, :n] = centre + delta
        elif live.any():
            centre = (self.p[live, :n] - delta[live]).mean(axis=0)
            slot[:, :n] = centre + delta
        return slot

    def _age_s(self, t_ns: int) -> np.ndarray:
        age = (t_ns - self.last_sample_ns) / 1e9
        seen = self.last_sample_ns >= 0
        return age if np.count_nonzero(seen) == len(seen) else np.where(seen, age, np.nan)

    def _status(self, t_ns: int, t_s: float, tick: int, rows: np.ndarray, active: np.ndarray,
                vd_hat: Any, m: int, ok: np.ndarray | None) -> dict[str, Any] | None:
        """ok : (m,) which of the tick's m rows are the mission's vehicles, None for all of them.
        None: kept for `take_statuses` (defer_statuses, the whole fleet)."""
        delta = self._delta(t_s)
        vd_full = v_d = None
        if self.setup.partial and vd_hat is not None:
            vd = np.asarray(vd_hat, dtype=float).reshape(m, -1)
            vd = vd if ok is None else vd[ok]
            vd_full = np.zeros((len(self.setup.sysids), vd.shape[1]))
            vd_full[rows] = vd
            v_d = np.asarray(self.setup.reference.v_d(t_s), dtype=float)
        if self.defer_statuses and ok is None and 2 <= len(rows) < SMALL_FLEET:
            self._deferred.append((t_ns, tick, self.p.copy(), delta, self._age_s(t_ns), self._fresh.copy(),
                                   vd_full, v_d))
            return None
        return swarm_status(t_ns, tick, self.setup.sysids, self.p, delta, active, self._age_s(t_ns),
                            self._fresh, vd_full, v_d)

    def take_statuses(self) -> list[tuple[int, LiveMessage]]:
        """The statuses kept by defer_statuses since the last call, as (log time, message), in tick order."""
        self._take_deferred()
        done, self._done = self._done, []
        return done

    def _take_deferred(self) -> None:
        """Compute the kept statuses: at once for each run of ticks that all have a reference
        estimate or all have none."""
        kept, self._deferred = self._deferred, []
        for with_vd, run in groupby(kept, key=lambda k: k[6] is not None):
            t_ns, ticks, p, delta, age, fresh, vd, v_d = zip(*run, strict=True)
            msgs = swarm_statuses(list(t_ns), list(ticks), self.setup.sysids, np.stack(p), np.stack(delta),
                                  np.stack(age), np.stack(fresh), np.stack(vd) if with_vd else None,
                                  np.stack(v_d) if with_vd else None)
            self._done.extend((t, (STATUS_TOPIC, "status", _json(msg))) for t, msg in zip(t_ns, msgs, strict=True))

    def _delta(self, t_s: float) -> np.ndarray:
        """The formation's delta(t_s), kept for the tick's scene (the status computes it first)."""
        if self._delta_at is None or self._delta_at[0] != t_s:
            self._delta_at = (t_s, np.asarray(self.setup.formation.delta(t_s), dtype=float))
        return self._delta_at[1]

    def _sample_trail(self, t_ns: int) -> None:
        if self._next_trail_ns is not None and t_ns < self._next_trail_ns:
            return
        self._next_trail_ns = t_ns + self._trail_period_ns
        slot = (self._trail_head + self._trail_count) % self._trail_len
        self._trail[slot] = self.p
        self._trail_version += 1
        if self._trail_count < self._trail_len:
            self._trail_count += 1
        else:
            self._trail_head = (self._trail_head + 1) % self._trail_len

    def trails(self) -> list[np.ndarray]:
        """Each vehicle's recent positions, oldest first (unknown ones left out)."""
        order = (self._trail_head + np.arange(self._trail_count)) % self._trail_len
        ring = self._trail[order]  # (L, N, 3)
        return [ring[np.isfinite(ring[:, i]).all(axis=1), i] for i in range(ring.shape[1])]

    def _state(self, t_ns: int, t_s: float, active: np.ndarray, active_pairs: Any,
               trails: list[np.ndarray]) -> SceneState:
        pairs = None
        if active_pairs is not None:
            pr = self._index[np.asarray(active_pairs, dtype=np.int64).reshape(-1, 2)]
            pairs = pr[(pr >= 0).all(axis=1)]
        return SceneState(t_ns=t_ns, sysids=self.setup.sysids, p=self.p, v=self.v, slot=self.slots(t_s, active),
                          active=active, trails=trails, edges=self.setup.edges, fence=self.setup.fence,
                          active_pairs=pairs, yaw=self.yaw)

    def scene(self, t_ns: int, t_s: float, active: np.ndarray, active_pairs: Any = None) -> Any:
        """The scene as foxglove-sdk's SceneUpdate (its objects; what `scene_bytes` encodes)."""
        trails = self.trails()
        key = (self._trail_version, np.asarray(active, dtype=bool).tobytes())
        if self._lines is None or self._lines[0] != key:  # the trails move at trail_hz, scenes come faster
            self._lines = (key, trail_lines(trails, vehicle_colors(active)))
        return scene_update(replace(self._state(t_ns, t_s, active, active_pairs, trails), trail_lines=self._lines[1]))

    def scene_bytes(self, t_ns: int, t_s: float, active: np.ndarray, active_pairs: Any = None) -> bytes:
        """`scene(...).encode()`, written with numpy (live.scene_bytes): what on_tick writes."""
        if self._ring is None or self._ring[0] != self._trail_version:  # the trails move at trail_hz
            order = (self._trail_head + np.arange(self._trail_count)) % self._trail_len
            ring = self._trail[order].transpose(1, 0, 2)  # (N, L, 3), oldest first
            self._ring = (self._trail_version, (ned_to_enu(ring), np.isfinite(ring).all(axis=2)))
        # (the trails are given as the ring: the state's list stays empty)
        return scene_bytes(self._state(t_ns, t_s, active, active_pairs, []), trails=self._ring[1])
