"""`replay`: a flight record's telemetry fed back through a fresh `FlightCore`, offline.

The record holds everything the control loop consumed, in the order it consumed it:

- the ``control_start`` event: sysids, each vehicle's clock origin ``boot0_ms``, its starting
  sample (``start_ms``, ``p0``), the altitude it holds ``z_ref_m`` and its frame ``offsets``;
- every telemetry row, in arrival order (``seq``), tagged with the tick it was folded into;
- every setpoint sent, per tick, only for vehicles still in the formation (so the set of sysids
  with a setpoint at tick k is the formation at tick k).

Replay rebuilds `SampleFolder` and `FlightCore` from these, folds tick k's rows, takes the
samples, ticks at ``t_s = max(folder.t_s[core.keep])`` and builds the setpoints exactly as the
coordinator does (`setpoints_of`). Formation changes come from the record (they are decided by
link health on the wall clock, which no replay can reproduce): when the formation shrinks,
``core.drop`` runs before that tick, as the live loop's watch does after the previous one.

`check_record` compares every field bit for bit (floats by their IEEE-754 bits). With another
mission it is an open-loop what-if: same telemetry, other gains / observer / limits.

Pure apart from `load_replay` (reads the file) and `write_replay_record` (writes one).
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.errors import RecordError, SwarmMavError
from swarm_mav.flight import setpoint_batch, Command, FlightCore, SampleFolder, Samples
from swarm_mav.link.events import SetpointBatch
from swarm_mav.link.masks import TYPE_MASK, flavour_of, type_mask_for
from swarm_mav.record import schema as S
from swarm_mav.record.reader import open_record

__all__ = [
    "CONTROL_START_EVENT", "ControlStart", "RecordedTick", "ReplayInput", "ReplayedTick", "Mismatch",
    "ReplayCheck", "load_replay", "replay_ticks", "setpoints_of", "check_record", "write_replay_record",
    "heartbeats_in", "SETPOINT_FIELDS", "whatif_report",
]

# The coordinator's event name (swarm_mav.coordinator.recording.CONTROL_START_EVENT); kept here so
# that replay does not import the coordinator and its sockets.
CONTROL_START_EVENT = "control_start"

SETPOINT_FIELDS = ("time_boot_ms", "type_mask", "coordinate_frame", "velocity", "acceleration",
                   "position", "yaw", "yaw_rate")
_INT_FIELDS = {"time_boot_ms", "type_mask", "coordinate_frame"}
ESTIMATE_FIELDS = ("p_hat", "v_hat")
CONTROLLER_FIELDS = ("phi", "theta", "theta_dot", "u", "vd_hat")
_DROPPED = re.compile(r"dropped (\d+) records")


# ---------------------------------------------------------------------------- inputs

@dataclass(frozen=True, eq=False)
class ControlStart:
    """The control_start event: what replay needs to rebuild the core (arrays over the fleet)."""

    sysids: np.ndarray
    boot0_ms: np.ndarray
    start_ms: np.ndarray
    p0: np.ndarray
    z_ref_m: np.ndarray
    offsets: np.ndarray
    clock_source: str
    t_ns: int
    flavours: tuple[str, ...] | None = None

    @staticmethod
    def parse(text: str, where: str = "the record") -> ControlStart:
        try:
            d = json.loads(text)
            sysids = np.asarray(d["sysids"], dtype=np.int64)
            n = sysids.size
            cs = ControlStart(
                sysids, np.asarray(d["boot0_ms"], dtype=np.int64).reshape(n),
                np.asarray(d["start_ms"], dtype=np.int64).reshape(n),
                np.asarray(d["p0"], dtype=float).reshape(n, 3),
                np.broadcast_to(np.asarray(d["z_ref_m"], dtype=float), (n,)).copy(),
                np.asarray(d.get("offsets", np.zeros((n, 3))), dtype=float).reshape(n, 3),
                str(d.get("clock_source", "")), int(d.get("t_ns", 0)),
                tuple(str(f) for f in d["flavours"]) if d.get("flavours") else None)
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordError(f"{where}: the control_start event is malformed ({exc})") from None
        if cs.flavours is not None and len(cs.flavours) != n:
            raise RecordError(f"{where}: control_start names {len(cs.flavours)} flavours for {n} vehicles")
        return cs

    def to_json(self) -> str:
        d: dict[str, Any] = {
            "sysids": self.sysids.tolist(), "boot0_ms": self.boot0_ms.tolist(),
            "start_ms": self.start_ms.tolist(), "clock_source": self.clock_source,
            "p0": self.p0.tolist(), "z_ref_m": self.z_ref_m.tolist(), "offsets": self.offsets.tolist(),
            "t_ns": self.t_ns}
        if self.flavours is not None:
            d["flavours"] = list(self.flavours)
        return json.dumps(d)


@dataclass(eq=False)
class RecordedTick:
    """Tick k as recorded. index, time_boot_ms : (M,), p : (M, 3): the telemetry rows folded into
    it, in arrival order (index = the vehicle's position in ControlStart.sysids). active : (A,)
    sysids that got a setpoint, in the order sent; setpoint[field] : (A, ...) what was sent.
    estimate / controller[field] : (A, dim) as recorded (NaN where the record has null)."""

    k: int
    index: np.ndarray
    time_boot_ms: np.ndarray
    p: np.ndarray
    active: np.ndarray
    setpoint: dict[str, np.ndarray]
    estimate: dict[str, np.ndarray] = field(default_factory=dict)
    controller: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(eq=False)
class ReplayInput:
    path: Path
    source: str
    complete: bool
    mission_text: str
    start: ControlStart
    flavours: list[str]
    flavour_source: str
    ticks: list[RecordedTick]
    telemetry: list[dict[str, Any]]  # every row, arrival order (for the replay's own record)
    events: list[dict[str, Any]]
    dropped: int | None  # records the recorder dropped (None: unknown, the record is incomplete)
    warnings: list[str] = field(default_factory=list)

    @property
    def n_setpoints(self) -> int:
        return sum(t.active.size for t in self.ticks)


def _nan(v: Any) -> Any:
    if v is None:
        return np.nan
    if isinstance(v, list):
        return [np.nan if x is None else x for x in v]
    return v


def _stack_rows(rows: list[dict[str, Any]], names: Sequence[str]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name in names:
        vals = [r.get(name) for r in rows]
        if name in _INT_FIELDS:
            out[name] = np.array(vals, dtype=np.int64)
        elif all(v is None for v in vals):
            continue
        else:
            width = max(len(v) for v in vals if isinstance(v, list)) if any(isinstance(v, list) for v in vals) else 0
            if width:
                out[name] = np.array([_nan(v) if isinstance(v, list) else [np.nan] * width for v in vals], dtype=float)
            else:
                out[name] = np.array([_nan(v) for v in vals], dtype=float)
    return out


def _not_replayable(rec: Any) -> str:
    path, source = rec.path, rec.source
    extra = rec.mission.get("extra", {}) or {}
    if source == "import":
        return (f"{path} is an imported autopilot log (swarm-mav import): it has the vehicles' positions "
                "but no control ticks, so there is nothing to replay. `swarm-mav report` analyses it, and "
                "`swarm-mav replay --serve` re-emits it as live MAVLink vehicles")
    if source == "simulate" and extra.get("loop") == "continuous":
        return (f"{path} is a continuous-loop simulate record (solve_ivp): its telemetry is the integrator's "
                "output samples, not control ticks, so it cannot be replayed. `swarm-mav report` reads it; "
                "`swarm-mav simulate --loop sampled` and `swarm-mav run` write replayable records")
    if source == "run":
        return (f"{path}: the run ended before formation control started (no control_start event): "
                "nothing was commanded, so there is nothing to replay; `swarm-mav report` reads what is there")
    return (f"{path} ({source or 'unknown'} record) has no control_start event, so it cannot be replayed; "
            "records of `swarm-mav run` and `swarm-mav simulate --loop sampled` can")


def heartbeats_in(rec: Any) -> Iterator[tuple[int, int, dict[str, int]]]:
    """(t_ns, sysid, fields) of every received HEARTBEAT in /mavlink/raw, fields: type, autopilot,
    base_mode, custom_mode, system_status. Parsed from the frame bytes (MAVLink 1 and 2, trailing
    zero bytes truncated by MAVLink 2 restored)."""
    for direction, sysid, t_ns, data in rec.raw_frames():
        if direction != "in" or len(data) < 8:
            continue
        if data[0] == 0xFD and len(data) >= 12:
            msgid = data[7] | data[8] << 8 | data[9] << 16
            compid, payload = data[6], data[10:10 + data[1]]
        elif data[0] == 0xFE:
            msgid, compid, payload = data[5], data[4], data[6:6 + data[1]]
        else:
            continue
        if msgid != 0 or compid != 1:  # HEARTBEAT of the autopilot component
            continue
        p = bytes(payload) + bytes(9 - len(payload)) if len(payload) < 9 else bytes(payload)
        yield t_ns, sysid, {"custom_mode": int.from_bytes(p[0:4], "little"), "type": p[4], "autopilot": p[5],
                            "base_mode": p[6], "system_status": p[7]}


def _flavours(rec: Any, start: ControlStart, first_mask: dict[int, int], mode: str,
              mission_autopilot: str) -> tuple[list[str], str]:
    """Each vehicle's autopilot flavour: control_start's own list, else the recorded HEARTBEATs,
    else the type_mask of its first setpoint, else the mission's vehicles.autopilot."""
    if start.flavours is not None:
        return list(start.flavours), "control_start"
    sysids = [int(s) for s in start.sysids]
    found: dict[int, str] = {}
    if S.RAW_TOPIC in rec.topics:
        for _, sid, hb in heartbeats_in(rec):
            if sid in sysids and sid not in found:
                found[sid] = flavour_of(hb["autopilot"])
                if len(found) == len(sysids):
                    break
    if len(found) == len(sysids):
        return [found[s] for s in sysids], "recorded HEARTBEAT"
    out, by_mask = [], False
    for s in sysids:
        if s in found:
            out.append(found[s])
            continue
        mask = first_mask.get(s)
        match = [f for f in TYPE_MASK if mode in TYPE_MASK[f] and TYPE_MASK[f][mode] == mask]
        if match:
            out.append(mission_autopilot if mission_autopilot in match else match[0])
            by_mask = True
        else:
            out.append(mission_autopilot)
    return out, "recorded type_mask" if by_mask else "mission vehicles.autopilot"


def load_replay(path: str | Path, *, allow_dropped: bool = False, estimates: bool = True) -> ReplayInput:
    """Read what replay needs. RecordError (one line) when the record cannot be replayed."""
    import yaml

    from swarm_mav.mission import parse_mission

    with open_record(path) as rec:
        warnings = list(rec.warnings)
        events = rec.topic(S.EVENTS_TOPIC)
        starts = [e for e in events if e.get("kind") == CONTROL_START_EVENT]
        if not starts:
            raise RecordError(_not_replayable(rec))
        if len(starts) > 1:
            warnings.append(f"{len(starts)} control_start events; replaying from the first")
        start = ControlStart.parse(starts[0]["text"], str(rec.path))
        dropped: int | None = None
        for e in events:
            if e.get("kind") == "recorder":
                m = _DROPPED.search(str(e.get("text", "")))
                if m:
                    dropped = (dropped or 0) + int(m.group(1))
        if dropped:
            msg = (f"{rec.path}: the recorder dropped {dropped} records during the flight (its queue was full), "
                   "so the record is not the whole input and replay cannot reproduce it")
            if not allow_dropped:
                raise RecordError(msg + "; pass --allow-dropped to replay what is there anyway")
            warnings.append(msg + ": replaying what is there, mismatches are expected")
        if not rec.complete:
            warnings.append("the record is incomplete (the run was killed or cut short): replaying the ticks "
                            "that were written completely; the recorder's drop count is unknown")

        index_of = {int(s): i for i, s in enumerate(start.sysids)}
        telemetry: list[dict[str, Any]] = []
        sp_rows: dict[int, list[dict[str, Any]]] = defaultdict(list)
        est_rows: dict[int, list[dict[str, Any]]] = defaultdict(list)
        ctl_rows: dict[int, list[dict[str, Any]]] = defaultdict(list)
        by_kind = {"setpoint": sp_rows, "estimate": est_rows, "controller": ctl_rows}
        kinds = ("telemetry", "setpoint") + (("estimate", "controller") if estimates else ())
        for kind, r in rec.rows_of(kinds, order="file"):  # one pass over the chunks
            if kind == "telemetry":
                telemetry.append(r)
            elif r.get("tick") is not None:
                by_kind[kind][int(r["tick"])].append(r)
        telemetry.sort(key=lambda row: row["seq"])  # arrival order (as telemetry_in_arrival_order)
        text = rec.mission_text
        try:
            mission = parse_mission(yaml.safe_load(text), text=text)
        except (SwarmMavError, yaml.YAMLError, ValueError, TypeError) as exc:
            raise RecordError(f"{rec.path}: the recorded mission cannot be read by this swarm-mav ({exc})") from None
        first_mask = {}
        for k in sorted(sp_rows)[:1]:
            first_mask = {int(r["sysid"]): int(r["type_mask"]) for r in sp_rows[k]}
        flavours, flavour_source = _flavours(rec, start, first_mask, mission.setpoint.mode,
                                             mission.vehicles.autopilot)
        complete, source = rec.complete, rec.source

    # Which ticks were written completely: 0..K contiguous, and in a cut-short record the last
    # one only if something written after it (the next tick's telemetry) survived.
    ks = sorted(sp_rows)
    n_ticks = 0
    while n_ticks < len(ks) and ks[n_ticks] == n_ticks:
        n_ticks += 1
    if n_ticks < len(ks):
        warnings.append(f"setpoints of tick {n_ticks} are missing from the record: replaying ticks 0..{n_ticks - 1}")
    last_tel_tick = max((int(r["tick"]) for r in telemetry if r.get("tick") is not None), default=-1)
    if not complete and n_ticks and last_tel_tick <= n_ticks - 1:
        n_ticks -= 1
        warnings.append(f"tick {n_ticks} may be cut short by the end of the file: replaying ticks 0..{n_ticks - 1}")
    if n_ticks == 0:
        raise RecordError(f"{path}: no complete control tick in the record (control started at log time "
                          f"{start.t_ns / 1e9:.3f} s but no tick's setpoints were written in full)")

    tel_by_tick: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for r in telemetry:
        t = r.get("tick")
        if t is not None and 0 <= int(t) < n_ticks and int(r["sysid"]) in index_of:
            tel_by_tick[int(t)].append(r)
    ticks: list[RecordedTick] = []
    for k in range(n_ticks):
        rows = tel_by_tick.get(k, [])
        idx = np.array([index_of[int(r["sysid"])] for r in rows], dtype=np.int64)
        tb = np.array([int(r["time_boot_ms"]) for r in rows], dtype=np.int64)
        p = np.array([_nan(r["position_mission"]) for r in rows], dtype=float).reshape(len(rows), 3)
        sp = sp_rows[k]
        active = np.array([int(r["sysid"]) for r in sp], dtype=np.int64)
        est = _stack_rows(est_rows.get(k, []), ESTIMATE_FIELDS) if k in est_rows else {}
        ctl = _stack_rows(ctl_rows.get(k, []), CONTROLLER_FIELDS) if k in ctl_rows else {}
        if est and [int(r["sysid"]) for r in est_rows[k]] != active.tolist():
            est = {}
        if ctl and [int(r["sysid"]) for r in ctl_rows[k]] != active.tolist():
            ctl = {}
        ticks.append(RecordedTick(k, idx, tb, p, active, _stack_rows(sp, SETPOINT_FIELDS), est, ctl))
    return ReplayInput(Path(path), source, complete, text, start, flavours, flavour_source, ticks,
                       telemetry, events, dropped, warnings)


# ---------------------------------------------------------------------------- the replay (pure)

setpoints_of = setpoint_batch  # one definition, shared with the live loop


@dataclass(eq=False)
class ReplayedTick:
    k: int
    t_s: float
    samples: Samples
    command: Command
    setpoints: SetpointBatch


def replay_ticks(core: FlightCore, start: ControlStart, ticks: Sequence[RecordedTick],
                 type_mask: np.ndarray) -> Iterator[ReplayedTick]:
    """Drive `core` with the recorded ticks. Raises SwarmMavError if a recorded drop fails the
    certificate of this core's mission, and RecordError if a vehicle rejoins the formation."""
    N = start.sysids.size
    folder = SampleFolder(start.boot0_ms, start.start_ms, start.p0)
    pos = {int(s): i for i, s in enumerate(start.sysids)}
    for t in ticks:
        want = np.zeros(N, dtype=bool)
        want[[pos[int(s)] for s in t.active if int(s) in pos]] = True
        if (want & ~np.isin(np.arange(N), core.keep)).any():
            back = start.sysids[want & ~np.isin(np.arange(N), core.keep)].tolist()
            raise RecordError(f"tick {t.k}: vehicle sysid {back} rejoined the formation, which the "
                              "coordinator never does: the record is inconsistent")
        lost = ~want
        if lost[core.keep].any():
            core.drop(lost)
        if t.index.size:
            folder.fold(t.index, t.time_boot_ms, t.p)
        keep = core.keep
        t_s = float(folder.t_s[keep].max())
        samples = folder.take()
        cmd = core.tick(t_s, samples)
        yield ReplayedTick(t.k, t_s, samples, cmd, setpoints_of(cmd, start.sysids, type_mask))


@dataclass(frozen=True)
class Mismatch:
    tick: int
    sysid: int | None
    field: str
    recorded: Any
    replayed: Any

    def text(self) -> str:
        who = f", sysid {self.sysid}" if self.sysid is not None else ""
        return f"tick {self.tick}{who}, {self.field}: recorded {self.recorded!r}, replayed {self.replayed!r}"


def _bits_equal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise: every element has the same IEEE-754 bits (so -0.0 != 0.0 and NaN == same NaN)."""
    a64 = np.ascontiguousarray(a, dtype=np.float64)
    b64 = np.ascontiguousarray(b, dtype=np.float64)
    eq = a64.view(np.uint64) == b64.view(np.uint64)
    return eq.reshape(eq.shape[0], -1).all(axis=1) if eq.ndim > 1 else eq


def _value(x: Any) -> Any:
    return x.tolist() if isinstance(x, np.ndarray) else (x.item() if isinstance(x, np.generic) else x)


def _compare(k: int, active: np.ndarray, recorded: dict[str, np.ndarray], replayed: dict[str, np.ndarray],
             names: Sequence[str]) -> tuple[int, Mismatch | None]:
    """(rows that differ, first difference) between recorded and replayed rows of one tick."""
    bad = np.zeros(active.size, dtype=bool)
    first: Mismatch | None = None
    first_row = 0
    for name in names:
        if name not in recorded or name not in replayed:
            continue
        r, p = recorded[name], replayed[name]
        if r.ndim == 2 and p.ndim == 2 and r.shape[1] != p.shape[1]:
            w = min(r.shape[1], p.shape[1])
            r, p = r[:, :w], p[:, :w]
        if name in _INT_FIELDS:
            ok = np.asarray(r, dtype=np.int64) == np.asarray(p, dtype=np.int64)
        else:
            ok = _bits_equal(r, p)
        ok = ok.reshape(active.size, -1).all(axis=1)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            if first is None or i < first_row:
                first, first_row = Mismatch(k, int(active[i]), name, _value(r[i]), _value(p[i])), i
        bad |= ~ok
    return int(bad.sum()), first


@dataclass(eq=False)
class ReplayCheck:
    """What `check_record` found. identical: every recorded setpoint reproduced bit for bit."""

    ticks: int
    setpoints: int
    mismatched_setpoints: int
    first_mismatch: Mismatch | None
    state_rows: int  # estimate + controller rows compared
    mismatched_state_rows: int
    first_state_mismatch: Mismatch | None
    replayed: list[ReplayedTick]
    error: str | None = None  # replay could not go on (e.g. a drop failed the certificate)

    @property
    def identical(self) -> bool:
        return self.mismatched_setpoints == 0 and self.error is None and self.setpoints > 0

    def verdict(self) -> str:
        head = f"{self.ticks} ticks, {self.setpoints} setpoints"
        if self.error:
            return f"{head}: replay stopped: {self.error}"
        if self.identical:
            state = ""
            if self.state_rows:
                state = ("; estimates and controller state identical too" if not self.mismatched_state_rows
                         else f"; but {self.mismatched_state_rows} of {self.state_rows} estimate/controller rows "
                              f"differ, first at {self.first_state_mismatch.text()}")  # type: ignore[union-attr]
            return f"{head}: identical (bit for bit: {', '.join(SETPOINT_FIELDS)}){state}"
        assert self.first_mismatch is not None
        return (f"{head}: MISMATCH in {self.mismatched_setpoints} setpoints; the first at "
                f"{self.first_mismatch.text()}")


def _sp_dict(sp: SetpointBatch) -> dict[str, np.ndarray]:
    return {"time_boot_ms": np.asarray(sp.time_boot_ms), "type_mask": np.asarray(sp.type_mask),
            "coordinate_frame": np.asarray(sp.coordinate_frame), "velocity": np.asarray(sp.velocity),
            "acceleration": np.asarray(sp.acceleration), "position": np.asarray(sp.position),
            "yaw": np.asarray(sp.yaw, dtype=float), "yaw_rate": np.asarray(sp.yaw_rate, dtype=float)}


def _state_dict(cmd: Command, rows: np.ndarray) -> dict[str, np.ndarray]:
    return {"p_hat": cmd.p_hat[rows], "v_hat": cmd.v_hat[rows], "phi": cmd.phi[rows], "theta": cmd.theta[rows],
            "theta_dot": cmd.theta_dot[rows], "u": cmd.u[rows], "vd_hat": cmd.vd_hat[rows]}


def check_record(inp: ReplayInput, scenario: Any, *, z_ref_m: np.ndarray | None = None,
                 type_mask: np.ndarray | None = None, keep: bool = True) -> ReplayCheck:
    """Replay `inp` through a fresh FlightCore of `scenario` and compare with the record.

    z_ref_m, type_mask : default the recorded ones (control_start, the flavours and the mission's
    mode); a what-if passes its own. keep : keep every ReplayedTick (for writing and figures)."""
    start = inp.start
    z_ref = start.z_ref_m if z_ref_m is None else z_ref_m
    if type_mask is None:
        mode = scenario.mission.setpoint.mode
        type_mask = np.array([type_mask_for(f, mode) for f in inp.flavours], dtype=np.int64)
    if scenario.n_vehicles != start.sysids.size:
        raise RecordError(f"the mission has {scenario.n_vehicles} vehicles, the record {start.sysids.size}")
    core = FlightCore(scenario, z_ref_m=z_ref)
    pos = {int(s): i for i, s in enumerate(start.sysids)}
    n_sp = bad_sp = n_state = bad_state = 0
    first = first_state = None
    out: list[ReplayedTick] = []
    error = None
    done = 0
    it = replay_ticks(core, start, inp.ticks, type_mask)
    for t in inp.ticks:
        try:
            rt = next(it)
        except SwarmMavError as exc:
            error = f"at tick {t.k}: {exc}"
            break
        done += 1
        if keep:
            out.append(rt)
        n_sp += t.active.size
        got = rt.setpoints
        order = {int(s): i for i, s in enumerate(np.asarray(got.sysid))}
        if sorted(order) != sorted(int(s) for s in t.active):
            bad_sp += t.active.size
            if first is None:
                first = Mismatch(t.k, None, "vehicles", sorted(int(s) for s in t.active), sorted(order))
            continue
        rows = np.array([order[int(s)] for s in t.active], dtype=np.int64)
        rep = {k: (v[rows] if np.ndim(v) else np.full(rows.size, v)) for k, v in _sp_dict(got).items()}
        nb, fm = _compare(t.k, t.active, t.setpoint, rep, SETPOINT_FIELDS)
        bad_sp += nb
        if first is None and fm is not None:
            first = fm
        if t.estimate or t.controller:
            fleet_rows = np.array([pos[int(s)] for s in t.active], dtype=np.int64)
            state = _state_dict(rt.command, fleet_rows)
            recorded = {**t.estimate, **t.controller}
            nb, fm = _compare(t.k, t.active, recorded, state, ESTIMATE_FIELDS + CONTROLLER_FIELDS)
            n_state += t.active.size
            bad_state += nb
            if first_state is None and fm is not None:
                first_state = fm
    return ReplayCheck(done, n_sp, bad_sp, first, n_state, bad_state, first_state,
                       out, error)


# ---------------------------------------------------------------------------- the replay's own record

def write_replay_record(path: str | Path, inp: ReplayInput, replayed: Sequence[ReplayedTick], *,
                        mission_text: str | None = None, extra: dict[str, Any] | None = None,
                        start: ControlStart | None = None, view: dict[str, Any] | None = None) -> Any:
    """DIR/run.mcap of a replay: the recorded events and telemetry (same ticks, same order) and the
    replayed estimates, controller state and setpoints, on the recorded log times. Returns stats.

    view: {"scenario", "live", "live_wait_s", "rate", "say"}: the record gets the live view's
    channels (swarm_mav.live) and, with "live", is served to Foxglove while written, paced at
    "rate" x the recorded speed (the replay waits for the writer: nothing is dropped)."""
    from swarm_mav.record.writer import FlightRecorder
    from swarm_mav.record.writer import SetpointBatch as RecordedSetpoints

    start = start or inp.start
    ex = {"replay_of": str(inp.path), "replayed_source": inp.source, **(extra or {})}
    by_tick: dict[int, list[dict[str, Any]]] = defaultdict(list)
    order: list[int] = []
    for r in inp.telemetry:
        t = -1 if r.get("tick") is None else int(r["tick"])
        if t not in by_tick:
            order.append(t)
        by_tick[t].append(r)
    text = mission_text if mission_text is not None else inp.mission_text
    server = None
    if view is not None:
        from swarm_mav.live.session import open_record_with_view

        rec, server = open_record_with_view(
            path, text, view["scenario"], source="replay", say=view["say"], live=view.get("live"),
            live_wait_s=view.get("live_wait_s", 0.0), rate=view.get("rate"), drop_when_full=False, extra=ex)
    else:
        rec = FlightRecorder(path, text, source="replay", drop_when_full=False, extra=ex)
    events = [e for e in inp.events if e.get("kind") != "recorder"]  # the replay's recorder counts its own
    if server is not None:  # served live at the recorded pace: every message in log-time order
        events.sort(key=lambda e: int(e.get("t_ns", 0)))
    written = 0  # events written so far

    def events_until(t_ns: float) -> None:
        nonlocal written
        while written < len(events) and int(events[written].get("t_ns", 0)) <= t_ns:
            e = events[written]
            text = start.to_json() if e.get("kind") == CONTROL_START_EVENT else str(e.get("text", ""))
            rec.event(str(e.get("kind", "")), text, sysid=e.get("sysid"), t_ns=int(e.get("t_ns", 0)))
            written += 1

    with _closing_view(rec, server):
        if server is None:  # every event first, as recorded
            events_until(float("inf"))

        def telemetry(rows: list[dict[str, Any]], tick: int) -> None:
            rx = [r.get("receive_ns") for r in rows]
            rec.telemetry_batch(np.array([int(r["t_ns"]) for r in rows], dtype=np.int64),
                                [int(r["sysid"]) for r in rows],
                                time_boot_ms=np.array([int(r["time_boot_ms"]) for r in rows], dtype=np.int64),
                                position_vehicle=np.array([_nan(r["position_vehicle"]) for r in rows], dtype=float),
                                position_mission=np.array([_nan(r["position_mission"]) for r in rows], dtype=float),
                                receive_ns=None if any(x is None for x in rx) else np.array(rx, dtype=np.int64),
                                tick=None if tick == -1 and rows[0].get("tick") is None else tick)

        sysids = start.sysids
        replayed_by_k = {rt.k: rt for rt in replayed}
        done: set[int] = set()
        for t in order:
            events_until(min(int(r["t_ns"]) for r in by_tick[t]))
            telemetry(by_tick[t], t)
            rt = replayed_by_k.get(t)
            if rt is not None:
                events_until(start.t_ns + rt.t_s * 1e9)
                _tick(rec, start, sysids, rt, RecordedSetpoints)
                done.add(t)
        for k in sorted(set(replayed_by_k) - done):  # ticks that folded no telemetry
            _tick(rec, start, sysids, replayed_by_k[k], RecordedSetpoints)
        events_until(float("inf"))
    return rec.stats


def _tick(rec: Any, start: ControlStart, sysids: np.ndarray, rt: ReplayedTick, RecordedSetpoints: Any) -> None:
    cmd, sp = rt.command, rt.setpoints
    active = cmd.active
    rec.tick(start.t_ns + int(round(rt.t_s * 1e9)), rt.k, sysids[active], p_hat=cmd.p_hat[active],
             v_hat=cmd.v_hat[active], phi=cmd.phi[active], theta=cmd.theta[active],
             theta_dot=cmd.theta_dot[active], u=cmd.u[active], vd_hat=cmd.vd_hat[active],
             setpoint=RecordedSetpoints(sp.time_boot_ms, sp.type_mask, sp.coordinate_frame, sp.position,
                                        sp.velocity, sp.acceleration, sp.yaw, sp.yaw_rate),
             position=rt.samples.p[active], t_s=rt.t_s)


@contextmanager
def _closing_view(rec: Any, server: Any) -> Iterator[None]:
    from swarm_mav.live.session import close_record_with_view

    try:
        yield
    finally:
        close_record_with_view(rec, server)


# ---------------------------------------------------------------------------- what-if (open loop)

def _grid(inp: ReplayInput, replayed: Sequence[ReplayedTick]) -> dict[str, np.ndarray]:
    """(K, N, 3) arrays over the replayed ticks, NaN where a vehicle is out of the formation:
    recorded and replayed acceleration / velocity setpoints and estimates."""
    N = inp.start.sysids.size
    pos = {int(s): i for i, s in enumerate(inp.start.sysids)}
    K = len(replayed)
    g = {k: np.full((K, N, 3), np.nan) for k in ("acc_rec", "acc_rep", "vel_rec", "vel_rep",
                                                 "vhat_rec", "vhat_rep", "phat_rec", "phat_rep")}
    g["t"] = np.array([rt.t_s for rt in replayed])
    g["saturated"] = np.zeros((K, N), dtype=bool)
    for j, rt in enumerate(replayed):
        t = inp.ticks[j]
        rows = np.array([pos[int(s)] for s in t.active], dtype=np.int64)
        g["acc_rec"][j, rows] = t.setpoint["acceleration"]
        g["vel_rec"][j, rows] = t.setpoint["velocity"]
        if "v_hat" in t.estimate:
            g["vhat_rec"][j, rows] = t.estimate["v_hat"]
            g["phat_rec"][j, rows] = t.estimate["p_hat"]
        a = rt.command.active
        g["acc_rep"][j, a] = rt.command.acceleration[a]
        g["vel_rep"][j, a] = rt.command.velocity[a]
        g["vhat_rep"][j, a] = rt.command.v_hat[a]
        g["phat_rep"][j, a] = rt.command.p_hat[a]
        g["saturated"][j] = rt.command.saturated
    return g


def _diff_stats(rec: np.ndarray, rep: np.ndarray, sysids: np.ndarray) -> dict[str, Any]:
    d = np.linalg.norm(rec - rep, axis=-1)  # (K, N)
    ok = np.isfinite(d)
    if not ok.any():
        return {"rms_difference": None, "max_difference": None}

    def peak(a: np.ndarray) -> float | None:
        n = np.linalg.norm(a, axis=-1)
        return float(np.nanmax(n)) if np.isfinite(n).any() else None

    return {
        "rms_difference": float(np.sqrt(np.mean(d[ok] ** 2))),
        "max_difference": float(d[ok].max()),
        "per_vehicle_rms_difference": {int(s): float(np.sqrt(np.mean(d[ok[:, i], i] ** 2))) if ok[:, i].any() else None
                                       for i, s in enumerate(sysids)},
        "recorded_peak": peak(rec), "replayed_peak": peak(rep),
    }


def whatif_report(inp: ReplayInput, replayed: Sequence[ReplayedTick], out_dir: str | Path, *,
                  recorded_name: str, whatif_name: str, warnings: Sequence[str] = (),
                  figures: bool = True) -> dict[str, Any]:
    """metrics.json and figures comparing recorded with replayed setpoints and estimates."""
    out = Path(out_dir)
    g = _grid(inp, replayed)
    sysids = inp.start.sysids
    metrics: dict[str, Any] = {
        "record": str(inp.path), "recorded_mission": recorded_name, "whatif_mission": whatif_name,
        "open_loop": True,
        "note": ("open loop: the replayed commands never reach the vehicles, the positions are the recorded "
                 "ones; differences say what the other mission would have commanded on the same telemetry"),
        "ticks": len(replayed), "vehicles": sysids.tolist(),
        "duration_s": float(g["t"][-1] - g["t"][0]) if len(replayed) else 0.0,
        "acceleration_setpoint_mps2": _diff_stats(g["acc_rec"], g["acc_rep"], sysids),
        "velocity_setpoint_mps": _diff_stats(g["vel_rec"], g["vel_rep"], sysids),
        "velocity_estimate_mps": _diff_stats(g["vhat_rec"], g["vhat_rep"], sysids),
        "position_estimate_m": _diff_stats(g["phat_rec"], g["phat_rep"], sysids),
        "replayed_saturated_fraction": float(g["saturated"].mean()) if len(replayed) else 0.0,
        "warnings": list(warnings),
    }
    paths: list[str] = []
    if figures and len(replayed):
        paths = [p.name for p in _whatif_figures(out, g, sysids, recorded_name, whatif_name)]
    metrics["figures"] = paths
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return metrics


def _whatif_figures(out: Path, g: dict[str, np.ndarray], sysids: np.ndarray, rec_name: str,
                    rep_name: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = g["t"]
    axes_names = ("north", "east", "down")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    paths = []
    for key, fname, label in (("acc", "setpoints_acceleration.png", "acceleration setpoint (m/s²)"),
                              ("vel", "setpoints_velocity.png", "velocity setpoint (m/s)"),
                              ("vhat", "estimates_velocity.png", "velocity estimate v̂ (m/s)")):
        rec, rep = g[f"{key}_rec"], g[f"{key}_rep"]
        if not (np.isfinite(rec).any() or np.isfinite(rep).any()):
            continue
        if not (np.nan_to_num(rec).any() or np.nan_to_num(rep).any()):
            continue  # e.g. velocity setpoints in acceleration mode: all zero
        fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        for a, ax in enumerate(axs):
            for i, s in enumerate(sysids):
                c = colours[i % len(colours)]
                ax.plot(t, rec[:, i, a], color=c, lw=1.0, label=f"{s} recorded" if a == 0 else None)
                ax.plot(t, rep[:, i, a], color=c, lw=1.0, ls="--", label=f"{s} replayed" if a == 0 else None)
            ax.set_ylabel(f"{axes_names[a]}")
            ax.grid(alpha=0.3)
        axs[0].set_title(f"{label}: recorded ({rec_name}, solid) vs replayed ({rep_name}, dashed)")
        axs[-1].set_xlabel("mission time (s)")
        if len(sysids) <= 12:
            axs[0].legend(ncol=4, fontsize=7)
        fig.tight_layout()
        path = out / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
