"""One fleet record from the agents' own records.

Each agent's run.mcap holds one vehicle: its telemetry, estimate, controller state, setpoints and
events on its own vehicle's telemetry clock, and a one-vehicle ``control_start``. The merge puts
every agent's rows on one timeline (each agent's mission time 0 at the same log time) and writes
a fleet ``control_start`` (the agents' own clock origins, starting samples, altitudes, frame
offsets and flavours, in mission order), so the result is a `run` record: `report` reads it and
`replay` feeds it through the central core. A lockstep fleet replays bit for bit (every agent
ticks on the same step with its neighbours' same-tick state); a real-time one does not, because
each agent used its neighbours' data as it happened to arrive, which no central tick sees.
Raw MAVLink frames stay in the agents' records.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.errors import RecordError
from swarm_mav.record import schema as S
from swarm_mav.record.control_start import CONTROL_START_EVENT
from swarm_mav.record.reader import open_record

__all__ = ["AgentRecord", "agent_records", "merge_records"]


@dataclass
class AgentRecord:
    path: Path
    mission_text: str
    complete: bool
    start: dict[str, Any] | None  # the one-vehicle control_start, parsed
    rows: list[tuple[str, dict[str, Any]]]  # (kind, row) telemetry / estimate / controller / setpoint
    events: list[dict[str, Any]]

    @property
    def sysid(self) -> int | None:
        return None if self.start is None else int(self.start["sysids"][0])


def agent_records(paths: list[str | Path]) -> list[Path]:
    """The agents' run.mcap files: given directly, or found as <dir>/agent-*/run.mcap."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("agent-*/run.mcap"), key=lambda q: int(q.parent.name.split("-")[-1])
                           if q.parent.name.split("-")[-1].isdigit() else 0)
            if not found and (p / "run.mcap").is_file():
                found = [p / "run.mcap"]
            if not found:
                raise RecordError(f"{p}: no agent-*/run.mcap (nor run.mcap) in this directory")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise RecordError(f"{p}: no such record or directory")
    return out


def _read(path: Path) -> AgentRecord:
    with open_record(path) as rec:
        if rec.source != "agent":
            raise RecordError(f"{path} is a {rec.source or 'unknown'} record, not an agent's (swarm-mav agent)")
        rows = list(rec.rows_of(("telemetry", "estimate", "controller", "setpoint"), order="file"))
        events = rec.topic(S.EVENTS_TOPIC)
        starts = [e for e in events if e.get("kind") == CONTROL_START_EVENT]
        start = json.loads(starts[0]["text"]) if starts else None
        return AgentRecord(path, rec.mission_text, rec.complete, start, rows, events)


def _fleet_start(recs: list[AgentRecord], sysids: list[int], t_ns: int) -> dict[str, Any]:
    by = {r.sysid: r.start for r in recs if r.start is not None}
    missing = [s for s in sysids if s not in by]
    if missing:
        raise RecordError(f"no agent record reached formation control for vehicle sysid {missing}: the fleet "
                          "record needs every vehicle's control_start")
    pick = lambda key: [by[s][key][0] for s in sysids]
    return {"sysids": sysids, "boot0_ms": pick("boot0_ms"), "start_ms": pick("start_ms"),
            "clock_source": ",".join(sorted({str(by[s].get("clock_source", "")) for s in sysids})),
            "flavours": pick("flavours"), "p0": pick("p0"), "z_ref_m": pick("z_ref_m"),
            "offsets": pick("offsets"), "t_ns": t_ns}


def _arr(v: Any, width: int = 3) -> np.ndarray:
    """A recorded vector (JSON null for non-finite entries) as floats."""
    if v is None:
        return np.full(width, np.nan)
    return np.array([np.nan if x is None else x for x in v], dtype=float)


def _items(r: AgentRecord, shift: int) -> list[tuple[int, int, int, str, Any]]:
    """(t_ns, order, sysid, what, payload) of one agent's rows, re-timed by `shift`."""
    out: list[tuple[int, int, int, str, Any]] = []
    ticks: dict[int, dict[str, dict[str, Any]]] = {}
    for kind, row in r.rows:
        sid = int(row["sysid"])
        if kind == "telemetry":
            out.append((int(row["t_ns"]) + shift, 0, sid, "telemetry", row))
        elif row.get("tick") is not None:
            ticks.setdefault(int(row["tick"]), {})[kind] = row
    for k, kinds in ticks.items():
        if "setpoint" not in kinds:
            continue  # a tick cut short by the end of a killed agent's file
        sp = kinds["setpoint"]
        out.append((int(sp["t_ns"]) + shift, 1, int(sp["sysid"]), "tick", (k, kinds)))
    for e in r.events:
        if e.get("kind") != CONTROL_START_EVENT:
            out.append((int(e.get("t_ns", 0)) + shift, 2, int(e.get("sysid") or 0), "event", e))
    return out


def _write_tick(rec: Any, t_ns: int, sid: int, k: int, kinds: dict[str, dict[str, Any]]) -> None:
    from swarm_mav.link.events import SetpointBatch

    sp, est, ctl = kinds["setpoint"], kinds.get("estimate"), kinds.get("controller")
    recorded = SetpointBatch.make([sid], int(sp["type_mask"]), position=_arr(sp["position"])[None],
                                  velocity=_arr(sp["velocity"])[None], acceleration=_arr(sp["acceleration"])[None],
                                  yaw=float(sp["yaw"]), yaw_rate=float(sp["yaw_rate"]),
                                  time_boot_ms=int(sp["time_boot_ms"]), coordinate_frame=int(sp["coordinate_frame"]))
    vec = lambda row, key: None if row is None or row.get(key) is None else _arr(row[key])[None]
    rec.tick(t_ns, k, [sid], p_hat=vec(est, "p_hat"), v_hat=vec(est, "v_hat"), phi=vec(ctl, "phi"),
             theta=vec(ctl, "theta"), theta_dot=vec(ctl, "theta_dot"), u=vec(ctl, "u"),
             vd_hat=vec(ctl, "vd_hat"), setpoint=recorded)


def merge_records(paths: list[str | Path], out_path: str | Path) -> dict[str, Any]:
    """Merge agent records into one fleet record at out_path. Returns what was merged."""
    from swarm_mav.record.writer import FlightRecorder

    files = agent_records(paths)
    recs = [_read(p) for p in files]
    texts = {r.mission_text for r in recs}
    if len(texts) != 1:
        raise RecordError("the agent records are of different mission files: "
                          + ", ".join(str(r.path) for r in recs))
    sysids_seen = [r.sysid for r in recs if r.sysid is not None]
    if len(set(sysids_seen)) != len(sysids_seen):
        raise RecordError(f"two agent records fly the same vehicle (sysids {sorted(sysids_seen)})")
    import yaml

    from swarm_mav.mission import parse_mission

    mission = parse_mission(yaml.safe_load(recs[0].mission_text), text=recs[0].mission_text)
    sysids = [int(s) for s in mission.vehicles.sysids]
    c_ns = max(int(r.start["t_ns"]) for r in recs if r.start is not None) if sysids_seen else 0
    fleet_start = _fleet_start(recs, sysids, c_ns)
    items: list[tuple[int, int, int, str, Any]] = []
    for r in recs:
        items += _items(r, c_ns - int(r.start["t_ns"]) if r.start is not None else 0)
    items.sort(key=lambda it: it[:3])
    extra = {"agents": [{"record": str(r.path), "sysid": r.sysid, "complete": r.complete} for r in recs]}
    rec = FlightRecorder(out_path, recs[0].mission_text, source="run", drop_when_full=False, extra=extra)
    try:
        rec.event("merge", f"fleet record merged from {len(recs)} agent records", t_ns=0)
        start_written = False
        for t_ns, _, sid, what, payload in items:
            if not start_written and t_ns >= c_ns:
                rec.event(CONTROL_START_EVENT, json.dumps(fleet_start), t_ns=c_ns)
                start_written = True
            if what == "telemetry":
                rec.telemetry(sid, t_ns, time_boot_ms=int(payload["time_boot_ms"]),
                              position_vehicle=_arr(payload["position_vehicle"]),
                              position_mission=_arr(payload["position_mission"]),
                              receive_ns=payload.get("receive_ns"), tick=payload.get("tick"))
            elif what == "tick":
                _write_tick(rec, t_ns, sid, *payload)
            else:
                rec.event(str(payload.get("kind")), str(payload.get("text", "")), sysid=payload.get("sysid"), t_ns=t_ns)
        if not start_written:
            rec.event(CONTROL_START_EVENT, json.dumps(fleet_start), t_ns=c_ns)
    finally:
        rec.close()
    return {"records": [str(p) for p in files], "sysids": sysids,
            "incomplete": [str(r.path) for r in recs if not r.complete], "out": str(out_path)}
