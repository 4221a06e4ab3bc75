"""`report`: figures, metrics.json and one self-contained HTML page from a flight record.

Two kinds of record:
- swarm-mav's own (simulate, run, replay): estimates and controller states are on the record. The
  figures are the paper's Figs. 3-10 style (`swarm_mav.report.figures`), on the tick grid; positions are
  the latest telemetry sample at each tick; the velocity-estimate error is measured against the
  finite-difference velocity of the telemetry (a record holds no true velocity); delta(t) and
  v_d(t) come from the recorded mission (its t_ns is mission time 0).
- imported logs: only positions and the autopilot's own velocity. `kalman_vs_autopilot` runs
  swarm-mav's position-only Kalman observer (`control.observers.KalmanBank`, batched path) over
  the recorded positions, with the log's timestamps and u = 0 (the input is unknown), and compares
  it with the autopilot's estimate: RMSE, median and 95th percentile of the error, per axis and
  horizontally, and a figure. The observer starts afresh after each gap and at each position jump
  (`record.log_damage.segment_starts`), so that one estimator reset in the log does not smear a
  velocity spike over the comparison. Where a vehicle has no autopilot estimate, the report says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.errors import RecordError, SwarmMavError
from swarm_mav.record import schema
from swarm_mav.record.log_damage import segment_starts
from swarm_mav.record.reader import FlightRecordReader, open_record
from swarm_mav.report.html import write_html
from swarm_mav.report.import_defaults import DEFAULT_ACCEL_NOISE_STD_MPS2, DEFAULT_POSITION_NOISE_STD_M
from swarm_mav.report.metrics import formation_error, write_metrics
from swarm_mav.report.swarm_figures import closest_pairs, worst_vehicles
from swarm_mav.safety import min_separation
from swarm_mav.vehicle_key import describe_vehicle

__all__ = ["make_report", "kalman_vs_autopilot", "velocity_reference_absent", "KalmanComparison",
           "DEFAULT_ACCEL_NOISE_STD_MPS2", "DEFAULT_POSITION_NOISE_STD_M", "SETTLE_SAMPLES"]

# samples after the start and after each gap that the RMSE skips: the filter has no velocity yet
SETTLE_SAMPLES = 5
GAP_S = 2.0


def _error_stats(err: np.ndarray) -> dict[str, float]:
    """RMSE, median and 95th percentile of |err| (one axis or a norm); robust beside the RMSE, which a
    few spikes can dominate."""
    a = np.abs(err[np.isfinite(err)])
    if a.size == 0:
        return {"rmse": math.nan, "median": math.nan, "p95": math.nan}
    return {"rmse": float(np.sqrt(np.mean(a ** 2))), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95))}


@dataclass
class KalmanComparison:
    """Kalman v_hat against the autopilot's velocity, at the autopilot's samples (one vehicle)."""

    sysid: int
    source: str
    t_s: np.ndarray  # (T,) log time, s
    v_kalman: np.ndarray  # (T, 3)
    v_autopilot: np.ndarray  # (T, 3)
    used: np.ndarray  # (T,) bool: in the statistics (not settling after start, a gap or a jump)
    rmse_mps: tuple[float, ...]  # per axis (north, east, down)
    accel_noise_std_mps2: float
    position_noise_std_m: float
    restarts: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # where the observer restarted

    def axis_stats(self) -> list[dict[str, float]]:
        err = self.v_kalman[self.used] - self.v_autopilot[self.used]
        return [_error_stats(err[:, a]) for a in range(err.shape[1])]

    def horizontal_stats(self) -> dict[str, float]:
        err = self.v_kalman[self.used, :2] - self.v_autopilot[self.used, :2]
        return _error_stats(np.linalg.norm(err, axis=1))

    def to_dict(self) -> dict[str, Any]:
        axes = ("north", "east", "down")
        stats = self.axis_stats()
        return {
            "sysid": self.sysid, "autopilot_source": self.source,
            "rmse_mps": dict(zip(axes, self.rmse_mps)),
            "median_abs_error_mps": {a: st["median"] for a, st in zip(axes, stats)},
            "p95_abs_error_mps": {a: st["p95"] for a, st in zip(axes, stats)},
            "rmse_horizontal_mps": math.hypot(self.rmse_mps[0], self.rmse_mps[1]),
            "horizontal_error_mps": self.horizontal_stats(),
            "samples": int(self.t_s.size), "samples_in_rmse": int(self.used.sum()),
            "observer_restarts_s": [round(float(self.t_s[k]), 3) for k in self.restarts],
            "settle_samples_skipped_after_start_gaps_and_jumps": SETTLE_SAMPLES, "gap_s": GAP_S,
            "observer": "KalmanBank (batched), u = 0", "accel_noise_std_mps2": self.accel_noise_std_mps2,
            "position_noise_std_m": self.position_noise_std_m,
        }


def _pick_estimate(ap: dict[str, Any]) -> tuple[str, np.ndarray, np.ndarray]:
    """(source, t_ns, velocity) of the autopilot estimate to compare with: the EKF's own velocity from
    the position message (LOCAL_POSITION_NED / XKF1 / NKF1 / EKF1 / vehicle_local_position) first."""
    sources = ap["source"]
    own = ("LOCAL_POSITION_NED", "XKF1", "NKF1", "EKF1", "vehicle_local_position")
    pick = max(set(sources), key=lambda s: (s in own, sources.count(s)))
    sel = np.array([s == pick for s in sources])
    return pick, ap["t_ns"][sel], ap["velocity_ned"][sel]


def _observe(pos: np.ndarray, t_s: np.ndarray, starts: np.ndarray, accel_noise_std_mps2: float,
             position_noise_std_m: float) -> np.ndarray:
    """v_hat at every sample: one KalmanBank run per segment. After a gap it starts from rest; after a
    position jump or a step back in time it keeps the velocity it had (the vehicle did not change
    speed; its estimator's position, or its clock, did)."""
    from swarm_mav.control.observers import KalmanBank

    n = pos.shape[1]
    v_hat = np.zeros_like(pos)
    mask, u = np.ones(1, dtype=bool), np.zeros((1, n))
    bounds = list(starts) + [pos.shape[0]]
    for a, b in zip(bounds[:-1], bounds[1:]):
        gap = a == 0 or t_s[a] - t_s[a - 1] > GAP_S  # else a jump or a step back in time
        v0 = np.zeros((1, n)) if gap else v_hat[a - 1:a]
        bank = KalmanBank(pos[a:a + 1], v0, accel_noise_std_mps2=accel_noise_std_mps2,
                          position_noise_std_m=position_noise_std_m, initial_position_std_m=position_noise_std_m,
                          initial_velocity_std_mps=5.0, t0_s=t_s[a])
        v_hat[a] = bank.v_hat[0]
        for k in range(a + 1, b):
            bank.step(pos[k:k + 1], t_s[k:k + 1], mask, u)
            v_hat[k] = bank.v_hat[0]
    return v_hat


def _backward_steps(rec: FlightRecordReader, sysid: int, t0_s: float) -> tuple[float, ...]:
    """Log times (s) after which the import dropped this vehicle's samples that went back in time (its
    times count from the first position sample of the log, t0_s here)."""
    steps = (rec.mission.get("extra", {}).get("import") or {}).get("backward_steps") or []
    return tuple(t0_s + float(step[1]) for step in steps if int(step[0]) == sysid)


def kalman_vs_autopilot(rec: FlightRecordReader, *, accel_noise_std_mps2: float = DEFAULT_ACCEL_NOISE_STD_MPS2,
                        position_noise_std_m: float = DEFAULT_POSITION_NOISE_STD_M) -> list[KalmanComparison]:
    """Run the position-only Kalman observer over each vehicle's telemetry and compare it with the
    autopilot's own velocity estimate from the same message."""
    tel = rec.series("telemetry")
    ap = rec.series("autopilot_estimate")
    out: list[KalmanComparison] = []
    t0_s = min((float(ts["t_ns"][0]) / 1e9 for ts in tel.values() if ts["t_ns"].size), default=0.0)
    for sysid, ts in tel.items():
        if sysid not in ap or ts["t_ns"].size < 2:
            continue
        pos = ts["position_vehicle"]
        t_s = ts["t_ns"] / 1e9
        pick, ap_t, ap_v = _pick_estimate(ap[sysid])
        n = pos.shape[1]
        starts = segment_starts(t_s, pos, GAP_S, _backward_steps(rec, sysid, t0_s))
        v_hat = _observe(pos, t_s, starts, accel_noise_std_mps2, position_noise_std_m)
        # the autopilot sample with the same log time as each position sample
        j = np.clip(np.searchsorted(ap_t, ts["t_ns"]), 0, max(ap_t.size - 1, 0))
        match = ap_t[j] == ts["t_ns"] if ap_t.size else np.zeros(pos.shape[0], dtype=bool)
        if not match.any():
            continue
        used = np.ones(pos.shape[0], dtype=bool)
        for s0 in starts:
            used[s0:s0 + SETTLE_SAMPLES] = False
        used &= match
        if not used.any():
            continue  # nothing to compare once the observer has settled: velocity_reference_absent says so
        va = np.full_like(pos, np.nan)
        va[match] = ap_v[j[match], :n]
        err = v_hat[used] - va[used]
        rmse = tuple(_error_stats(err[:, a])["rmse"] for a in range(n))
        out.append(KalmanComparison(sysid, pick, t_s, v_hat, va, used, rmse,
                                    accel_noise_std_mps2, position_noise_std_m, restarts=starts[1:]))
    return out


def velocity_reference_absent(rec: FlightRecordReader, comps: list[KalmanComparison]) -> dict[int, str]:
    """sysid -> why there is no autopilot velocity to measure the observer against, for every vehicle
    with telemetry but no comparison."""
    have = {c.sysid for c in comps}
    ap = rec.series("autopilot_estimate")
    why_log = (rec.mission.get("extra", {}).get("import") or {}).get("velocity_absent_reason", "")
    out: dict[int, str] = {}
    for sysid in rec.series("telemetry"):
        if sysid in have:
            continue
        if sysid not in ap:
            out[sysid] = why_log or "the record holds no autopilot velocity estimate for this vehicle"
        else:
            out[sysid] = (f"no autopilot velocity sample shares a timestamp with a position sample once the "
                          f"observer has settled ({SETTLE_SAMPLES} samples after the start and each restart)")
    return out


# ---------------------------------------------------------------------------- swarm-mav records
def _mission_core(rec: FlightRecordReader) -> Any:
    """The scenario of the recorded mission, or None (imported logs, or a mission this version
    cannot read: the report then shows what needs no mission)."""
    text = rec.mission_text
    if not text.strip() or rec.source == "import":
        return None
    try:
        from swarm_mav.mission import parse_mission_text
        from swarm_mav.scenario import build_scenario

        return build_scenario(parse_mission_text(text), check=False)
    except (SwarmMavError, ValueError, TypeError, ImportError, AttributeError) as exc:
        rec.warnings.append(f"the recorded mission could not be rebuilt ({exc}); figures without delta(t)")
        return None


def _grid(rec: FlightRecordReader, dimension: int | None = None) -> dict[str, Any] | None:
    """Tick-grid arrays (t : (T,), p, v_fd, v_hat, vd_hat, u : (T, N, n)) of a swarm-mav record.
    n is the mission's dimension when given (a planar run also records the held z axis)."""
    est = rec.series("estimate")
    if not est:
        return None
    tel = rec.series("telemetry")
    ctl = rec.series("controller")
    sysids = sorted(est)
    t_ns = np.unique(np.concatenate([est[s]["t_ns"] for s in sysids]))
    T, N = t_ns.size, len(sysids)
    n = dimension or est[sysids[0]]["p_hat"].shape[1]

    def on_grid(series: dict[int, dict[str, Any]], key: str) -> np.ndarray | None:
        if not series or all(key not in series.get(s, {}) for s in sysids):
            return None
        a = np.full((T, N, n), np.nan)
        for i, s in enumerate(sysids):
            if s in series and key in series[s] and series[s][key].ndim == 2 and series[s][key].shape[1] >= n:
                k = np.searchsorted(t_ns, series[s]["t_ns"])
                a[k, i] = series[s][key][:, :n]
        return a

    p = np.full((T, N, n), np.nan)
    v_fd = np.full((T, N, n), np.nan)
    rows: dict[int, np.ndarray] = {}  # per vehicle: the telemetry row each tick used, -1 for none
    grid_tick = _grid_ticks(est, sysids, t_ns)
    for i, s in enumerate(sysids):
        if s not in tel:
            continue
        tt = tel[s]["t_ns"]
        pm = tel[s]["position_mission"][:, :n]
        if grid_tick is not None and "tick" in tel[s]:  # the sample each tick folded in, exactly
            tk = np.where(tel[s]["tick"] < 0, -1, tel[s]["tick"])
            k = np.searchsorted(tk, grid_tick, side="right") - 1
        else:
            k = np.searchsorted(tt, t_ns, side="right") - 1  # latest sample at or before each tick
        ok = k >= 0
        p[ok, i] = pm[k[ok]]
        rows[s] = np.where(ok, k, -1)
        if tt.size >= 3:
            vel = np.gradient(pm, tt / 1e9, axis=0)
            for a in range(n):
                v_fd[:, i, a] = np.interp(t_ns, tt, vel[:, a], left=np.nan, right=np.nan)
    return {"t_ns": t_ns, "sysids": sysids, "p": p, "v_fd": v_fd, "v_hat": on_grid(est, "v_hat"),
            "vd_hat": on_grid(ctl, "vd_hat"), "u": on_grid(ctl, "u"), "rows": rows, "tel": tel}


def _swarm_report(rec: FlightRecordReader, out: Path, metrics: dict[str, Any]) -> list[Path]:
    from swarm_mav.report.figures import make_figures

    scen = _mission_core(rec)
    g = _grid(rec, scen.dimension if scen is not None else None)
    if g is None:
        return []
    t0 = _mission_time_zero(rec)
    keep = g["t_ns"] >= t0  # a run's take-off is on the record's clock too: mission time starts later
    g = {k: (v[keep] if isinstance(v, np.ndarray) and v.shape[:1] == keep.shape else v) for k, v in g.items()}
    g["rows"] = {s: r[keep] for s, r in g["rows"].items()}
    t = (g["t_ns"] - t0) / 1e9
    T, N, n = g["p"].shape
    delta = np.zeros((T, N, n))
    v_d = np.zeros((T, n))
    edges: list[tuple[int, int]] = []
    if scen is not None and scen.n_vehicles == N and scen.dimension == n:
        delta = np.stack([scen.law.formation.delta(float(x)) for x in t])
        v_d = np.stack([scen.law.reference.v_d(float(x)) for x in t])
        edges = list(scen.graph.edges())
    # hold the first position back to the start so the figures have no NaN at a vehicle's first tick
    p = _ffill(g["p"])
    v_hat = _ffill(g["v_hat"])
    v_fd = np.nan_to_num(_ffill(g["v_fd"]))
    vd_hat = g["vd_hat"]
    if vd_hat is not None and np.isnan(vd_hat).all():
        vd_hat = None
    acted, frac = _safety_events(rec, t0, g["t_ns"], g["sysids"], p)
    sysids = list(rec.sysids)[:N] if len(rec.sysids) >= N else list(range(1, N + 1))
    marks = _flight_events(rec, t0, float(t[-1]) if T else 0.0)
    paths = make_figures(out, t, p, v_fd, v_hat, delta, v_d, None if vd_hat is None else _ffill(vd_hat),
                         edges=edges, title=scen.mission.name if scen is not None else rec.path.name,
                         names=[describe_vehicle(s) for s in sysids], events=marks,
                         min_separation_m=scen.mission.safety.min_separation_m if scen is not None else None,
                         acted=acted)
    ferr = formation_error(p, delta)
    metrics["key"] = _key_figures(t, p, ferr, sysids, marks,
                                  scen.mission.safety.min_separation_m if scen is not None else None)
    metrics["key"]["worst_vehicles"] = [{"vehicle": name, "distance_from_formation_m": d} for name, d in
                                        worst_vehicles(p[-1], delta[-1], [describe_vehicle(s) for s in sysids])]
    metrics["swarm"] = {
        "vehicles": N, "dimension": n, "ticks": T, "duration_s": float(t[-1] - t[0]) if T else 0.0,
        "mission_rebuilt": scen is not None,
        "formation_error_m": {"start": float(ferr[0]), "end": float(ferr[-1]), "max": float(ferr.max())},
        "velocity_estimate_error_vs_telemetry_fd_mps": {
            "max": float(np.nanmax(np.linalg.norm(v_hat - v_fd, axis=-1))),
            "end": float(np.nanmax(np.linalg.norm(v_hat[-1] - v_fd[-1], axis=-1))),
        },
        **_vs_autopilot(rec, g),
        "final_positions": p[-1].tolist(),
        "min_separation_m": float(np.nanmin([min_separation(x) for x in p])) if N >= 2 else None,
        "safety_filter_active_fraction": frac,
        "peak_acceleration_mps2": (None if g["u"] is None or np.isnan(g["u"]).all()
                                   else float(np.nanmax(np.linalg.norm(g["u"], axis=-1)))),
    }
    return paths


def _vs_autopilot(rec: FlightRecordReader, g: dict[str, Any]) -> dict[str, Any]:
    """The observer's velocity error against the autopilot's own EKF velocity (from the raw frames):
    RMSE, median, 95th percentile and max over vehicles and ticks; or why there is no such reference."""
    from swarm_mav.report.autopilot_velocity import SOURCE, autopilot_velocities, velocity_on_grid

    vel, why = autopilot_velocities(rec)
    if g["v_hat"] is None:
        why = why or "the record holds no observer estimates"
    if why:
        return {"velocity_estimate_error_vs_autopilot_mps": None, "velocity_reference_absent": why}
    T, N, n = g["p"].shape
    v_ap = velocity_on_grid(g["tel"], g["sysids"], g["rows"], vel, T, n)
    err = np.linalg.norm(g["v_hat"] - v_ap, axis=-1).ravel()
    err = err[np.isfinite(err)]
    if err.size == 0:
        return {"velocity_estimate_error_vs_autopilot_mps": None,
                "velocity_reference_absent": "no tick's position sample has an autopilot velocity beside it"}
    return {"velocity_estimate_error_vs_autopilot_mps": {**_error_stats(err), "max": float(err.max()),
                                                         "samples": int(err.size), "source": SOURCE}}


def _safety_events(rec: FlightRecordReader, t0_ns: int, t_ns: np.ndarray, sysids: list[int],
                   p: np.ndarray) -> tuple[list[tuple[float, np.ndarray]], float]:
    """The record's `safety` events as (mission time, positions of the vehicles the filter changed)
    on the tick grid, and the fraction of vehicle-ticks where it acted."""
    from swarm_mav.record.safety_events import SAFETY_EVENT, parse_safety_event

    col = {s: i for i, s in enumerate(sysids)}
    acted, n = [], 0
    for ev in rec.topic(schema.EVENTS_TOPIC):
        if ev.get("kind") != SAFETY_EVENT:
            continue
        e = parse_safety_event(ev["text"])
        k = min(int(np.searchsorted(t_ns, int(ev["t_ns"]))), len(t_ns) - 1)
        idx = [col[s] for s in e["sysids"] if s in col]
        n += len(idx)
        if idx and t_ns[k] >= t0_ns:
            acted.append(((int(t_ns[k]) - t0_ns) / 1e9, p[k, idx]))
    total = p.shape[0] * p.shape[1]
    return acted, (n / total if total else 0.0)
def _captions(figures: list[Path]) -> dict[str, str]:
    if not figures:
        return {}
    from swarm_mav.report.figures import CAPTIONS

    out = dict(CAPTIONS)
    for f in figures:
        if f.stem.startswith("kalman_vs_autopilot_"):
            out[f.stem] = ("The autopilot's own velocity estimate against swarm-mav's position-only Kalman "
                           "observer, per axis, and the size of the difference (bottom). Red dashes: where the "
                           "observer restarted, after a gap, a position jump or a step back in time.")
    return out


FLIGHT_EVENT_KINDS = ("link", "reboot", "separation", "geofence", "fault")


def _flight_events(rec: FlightRecordReader, t0_ns: int, t_end_s: float) -> list[tuple[float, str]]:
    """(mission time s, label) of what happened in flight: lost vehicles, reboots, separation and
    geofence warnings, faults, and mode changes during control (failsafes), for the time axes."""
    out: list[tuple[float, str]] = []
    for ev in rec.topic(schema.EVENTS_TOPIC):
        t = (int(ev.get("t_ns", 0)) - t0_ns) / 1e9
        kind, sid = ev.get("kind"), ev.get("sysid")
        who = f"{describe_vehicle(int(sid))} " if sid is not None else ""
        if kind in FLIGHT_EVENT_KINDS and t >= 0:
            out.append((t, f"{who}{'lost' if kind == 'link' else kind}"))
        elif kind == "mode" and 0.5 < t < t_end_s - 0.5:  # not the switches into and out of control
            out.append((t, f"{who}→ {str(ev.get('text', '')).split('-> ')[-1]}"))
    return out


def _key_figures(t: np.ndarray, p: np.ndarray, ferr: np.ndarray, sysids: list[int],
                 marks: list[tuple[float, str]], min_separation_m: float | None) -> dict[str, Any]:
    """What a reader wants first: settling, steady error, closest approach, lost vehicles."""
    from swarm_mav.report.metrics import settling_time

    N = p.shape[1]
    key: dict[str, Any] = {"settling_time_s": {f"{tol:g}": settling_time(t, ferr, tol) for tol in (0.01, 0.001)},
                           "final_formation_error_m": float(ferr[-1]) if ferr.size else None}
    tail = t >= t[-1] - 0.1 * (t[-1] - t[0]) if t.size else np.zeros(0, bool)
    key["steady_formation_error_m"] = float(ferr[tail].max()) if tail.any() else None
    if N >= 2 and t.size:
        dist, pair = closest_pairs(p)  # a k-d tree per tick: no (T, N^2) array at N = 1,000
        k = int(np.argmin(dist))
        key["closest_approach"] = {"distance_m": float(dist[k]), "t_s": float(t[k]),
                                   "sysids": [sysids[int(pair[k, 0])], sysids[int(pair[k, 1])]],
                                   "vehicles": [describe_vehicle(sysids[int(i)]) for i in pair[k]],
                                   "min_separation_m": min_separation_m}
    named = {describe_vehicle(s): s for s in sysids}
    key["lost_vehicles"] = sorted({named[lbl[:-len(" lost")]] for _, lbl in marks
                                   if lbl.endswith(" lost") and lbl[:-len(" lost")] in named})
    return key


def _grid_ticks(est: dict[int, dict[str, Any]], sysids: list[int], t_ns: np.ndarray) -> np.ndarray | None:
    """The control tick of each grid time (from the estimates' tick column), or None."""
    ticks = np.full(t_ns.size, -1.0)
    for s in sysids:
        if "tick" not in est[s]:
            return None
        ticks[np.searchsorted(t_ns, est[s]["t_ns"])] = est[s]["tick"]
    return None if np.any(ticks < 0) else ticks


def _control_start(rec: FlightRecordReader) -> Any:
    """The record's control_start event (a run or sampled simulate), or None."""
    from swarm_mav.record.control_start import CONTROL_START_EVENT, ControlStart

    for e in rec.topic("/events"):
        if e.get("kind") == CONTROL_START_EVENT:
            return ControlStart.parse(e["text"], str(rec.path))
    return None


def _mission_time_zero(rec: FlightRecordReader) -> int:
    """Log time (ns) of mission time 0: the control_start event of a run or sampled simulate,
    else the /mission message."""
    start = _control_start(rec)
    return start.t_ns if start is not None else int(rec.mission.get("t_ns", 0))


def _ffill(a: np.ndarray | None) -> np.ndarray:
    """Fill NaN along time with the previous value (the first valid value backwards)."""
    if a is None:
        return np.zeros((0,))
    out = a.copy()
    for k in range(1, out.shape[0]):
        m = np.isnan(out[k])
        out[k][m] = out[k - 1][m]
    for k in range(out.shape[0] - 2, -1, -1):
        m = np.isnan(out[k])
        out[k][m] = out[k + 1][m]
    return out


# ---------------------------------------------------------------------------- imported logs
def _import_figures(rec: FlightRecordReader, comps: list[KalmanComparison], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    tel = rec.series("telemetry")
    fig, ax = plt.subplots(figsize=(6.5, 6))
    for sysid, ts in tel.items():
        p = ts["position_vehicle"]
        line, = ax.plot(p[:, 1], p[:, 0], lw=0.8, label=f"vehicle {sysid}")
        ax.plot(p[0, 1], p[0, 0], "o", color=line.get_color(), ms=6)
        ax.plot(p[-1, 1], p[-1, 0], "s", color=line.get_color(), ms=6)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Trajectory (o start, ■ end), autopilot local NED")
    ax.grid(alpha=0.3)
    ax.legend()
    paths.append(_save(fig, out / "trajectories.png"))
    for c in comps:
        fig, axs = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
        for a, name in enumerate(("north", "east", "down")[: c.v_kalman.shape[1]]):
            axs[a].plot(c.t_s, c.v_autopilot[:, a], lw=0.8, label=f"autopilot ({c.source})")
            axs[a].plot(c.t_s, c.v_kalman[:, a], lw=0.8, label="swarm-mav Kalman (positions only)")
            axs[a].set_ylabel(f"v {name} [m/s]")
            st = c.axis_stats()[a]
            axs[a].set_title(f"{name}: RMSE {st['rmse']:.3f}, median {st['median']:.3f}, "
                             f"95th percentile {st['p95']:.3f} m/s", fontsize=9)
            axs[a].grid(alpha=0.3)
        axs[0].legend(loc="upper right", fontsize=8)
        err = np.linalg.norm(c.v_kalman - c.v_autopilot, axis=1)
        axs[3].plot(c.t_s, np.where(c.used, err, np.nan), lw=0.8, color="k")
        for m, k in enumerate(c.restarts):
            axs[3].axvline(c.t_s[k], ls="--", lw=0.6, color="tab:red",
                           label="observer restart (gap, position jump or time step back)" if m == 0 else None)
        if c.restarts.size:
            axs[3].legend(loc="upper right", fontsize=8)
        axs[3].set_ylabel("|error| [m/s]")
        axs[3].set_xlabel("log time [s]")
        axs[3].grid(alpha=0.3)
        fig.suptitle(f"Vehicle {c.sysid}: velocity estimate, Kalman vs the autopilot")
        paths.append(_save(fig, out / f"kalman_vs_autopilot_{c.sysid}.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------- entry point
def make_report(record_path: str | Path, out_dir: str | Path, *,
                accel_noise_std_mps2: float = DEFAULT_ACCEL_NOISE_STD_MPS2,
                position_noise_std_m: float = DEFAULT_POSITION_NOISE_STD_M) -> dict[str, Any]:
    """Write figures, metrics.json and report.html into out_dir; return the metrics."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordError(f"cannot create the output directory {out}: {exc.strerror}") from exc
    with open_record(record_path) as rec:
        topics = rec.topics
        metrics: dict[str, Any] = {
            "record": str(rec.path), "source": rec.source, "complete": rec.complete,
            "versions": rec.versions, "topics": topics, "vehicles": rec.sysids,
            "events": sum(n for t, n in topics.items() if t == schema.EVENTS_TOPIC),
        }
        if "import" in rec.mission.get("extra", {}):
            metrics["import"] = rec.mission["extra"]["import"]
        figures = _swarm_report(rec, out, metrics)
        comps = []
        if not figures and rec.series("telemetry"):
            comps = kalman_vs_autopilot(rec, accel_noise_std_mps2=accel_noise_std_mps2,
                                        position_noise_std_m=position_noise_std_m)
            metrics["kalman_vs_autopilot"] = [c.to_dict() for c in comps]
            absent = velocity_reference_absent(rec, comps)
            if absent:
                metrics["velocity_reference_absent"] = {str(k): v for k, v in absent.items()}
                rec.warnings += [f"vehicle {k}: no autopilot velocity to measure the observer against: {v}"
                                 for k, v in absent.items()]
            figures = _import_figures(rec, comps, out)
        if not figures:
            rec.warnings.append("the record holds no telemetry or estimates: nothing to plot")
        metrics["warnings"] = list(rec.warnings)
        events = rec.topic(schema.EVENTS_TOPIC)
        write_metrics(out, metrics)
        write_html(out / "report.html", title=f"swarm-mav report: {rec.path.name}", mission_text=rec.mission_text,
                   metrics=metrics, events=events, figures=figures, warnings=rec.warnings,
                   captions=_captions(figures))
    return metrics

