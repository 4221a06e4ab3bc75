"""Import real autopilot logs (MAVLink tlog, PX4 ULog, ArduPilot dataflash BIN) into a flight record.

Each format is parsed (`swarm_mav.record.log_formats`) into the same samples:
- positions (local NED, metres) -> /vehicle/<sysid>/telemetry (position_vehicle = position_mission:
  the mission frame of an imported flight is the autopilot's own local NED frame);
- the autopilot's own velocity estimate -> /vehicle/<sysid>/autopilot_estimate, for comparison only.
  Where a log has none, the report says why (`velocity_absent_reason`).

Real logs are damaged; the import survives it and counts it (`ImportReport`), and never writes the
damage on as if it were flight:
- corrupt packets: bytes the parser had to skip (pymavlink BAD_DATA, DFReader's bad headers and
  skips, pyulog flags); DFReader's own prints of them are captured and counted, not shown;
- reboots: the boot clock going backwards by more than `REBOOT_BACKSTEP_S`;
- backward time: a smaller step back; the samples older than the newest kept one are dropped;
- non-finite positions or velocities (NaN, Inf): dropped and counted;
- position jumps (`swarm_mav.record.log_damage`): kept, as the log has them, counted, and marked by
  an event so that `report` restarts its observer there;
- gaps: position intervals longer than max(`GAP_MIN_S`, 10 x the median interval);
- duplicate timestamps: a position sample with the same time as the previous one (dropped);
- truncation: a message cut off by the end of the file (where, and how many bytes of it are
  missing), and a log that ends while the vehicle is still armed.

Log time is the vehicle's boot clock, unwrapped across reboots: each new boot segment is shifted so
that it continues from the previous one by the receive-time gap (tlog) or 1 s (no receive time).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.errors import RecordError
from swarm_mav.record.log_damage import monotonic_keep, position_jumps
from swarm_mav.record.log_formats import EKF_MESSAGES, PARSERS, LogFacts, Sample
from swarm_mav.record.writer import FlightRecorder, RecordStats

__all__ = ["ImportReport", "import_log", "FORMATS"]

FORMATS = ("tlog", "ulg", "bin")
REBOOT_BACKSTEP_S = 5.0
GAP_MIN_S = 2.0


@dataclass
class ImportReport:
    """What an import found. Counts are over the whole log; times are log time (s) from the first position."""

    source: str
    format: str
    output: str = ""
    messages: int = 0
    corrupt_packets: int = 0
    bad_headers: int = 0
    reboots: int = 0
    gaps: list[tuple[float, float]] = field(default_factory=list)  # (start_s, length_s)
    duplicate_timestamps: int = 0
    # (sysid, t_s, back_s, samples dropped) and (sysid, t_s, distance_m, dt_s)
    backward_steps: list[tuple[int, float, float, int]] = field(default_factory=list)
    position_jumps: list[tuple[int, float, float, float]] = field(default_factory=list)
    nonfinite_positions: int = 0
    nonfinite_velocities: int = 0
    invalid_flagged: int = 0
    truncated: str = ""
    position_samples: int = 0
    autopilot_estimates: int = 0
    position_source: str = ""
    velocity_source: str = ""
    velocity_absent_reason: str = ""
    sysids: list[int] = field(default_factory=list)
    duration_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def longest_gap_s(self) -> float:
        return max((g[1] for g in self.gaps), default=0.0)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["longest_gap_s"] = self.longest_gap_s
        return d

    def _damage(self) -> str:
        jumps = ""
        if self.position_jumps:
            sysid, t, d, dt = max(self.position_jumps, key=lambda j: j[2])
            jumps = f" (largest {d:.0f} m in {dt:.2f} s at {t:.1f} s, vehicle {sysid})"
        back = ""
        if self.backward_steps:
            sysid, t, b, _ = max(self.backward_steps, key=lambda s: s[2])
            back = (f" (largest {b:.2f} s at {t:.1f} s, vehicle {sysid}; {sum(s[3] for s in self.backward_steps)} "
                    f"samples older than the newest dropped)")
        return (f"  damage: {self.corrupt_packets} corrupt packets, {self.reboots} reboots (boot clock reset), "
                f"{len(self.gaps)} gaps (longest {self.longest_gap_s:.1f} s), "
                f"{self.duplicate_timestamps} duplicate timestamps, "
                f"{len(self.backward_steps)} backward time steps{back}, "
                f"{len(self.position_jumps)} position jumps{jumps}, "
                f"{self.nonfinite_positions} NaN/Inf positions and {self.nonfinite_velocities} NaN/Inf "
                f"velocities dropped")

    def summary(self) -> str:
        vel = (f"{self.autopilot_estimates} autopilot velocity estimates"
               + (f" from {self.velocity_source}" if self.velocity_source else "")
               + (f" ({self.velocity_absent_reason})" if self.velocity_absent_reason else ""))
        lines = [
            f"imported {self.source} ({self.format}) -> {self.output}",
            f"  vehicles {self.sysids}, {self.position_samples} position samples from {self.position_source}, "
            f"{vel}, {self.duration_s:.1f} s of log time",
            self._damage(),
        ]
        if self.bad_headers:
            lines.append(f"  note: DFReader found {self.bad_headers} bad headers (counted above, not printed)")
        if self.invalid_flagged:
            lines.append(f"  note: {self.invalid_flagged} positions flagged invalid by the estimator were dropped")
        if self.truncated:
            lines.append(f"  truncated: {self.truncated}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


# ---------------------------------------------------------------------------- timeline
def _unwrap(samples: list[Sample], rep: ImportReport) -> np.ndarray:
    """Monotonic log time (µs) of every sample, unwrapping each vehicle's boot-clock resets."""
    back_us = int(REBOOT_BACKSTEP_S * 1e6)
    t_out = np.zeros(len(samples), dtype=np.int64)
    state: dict[int, list[Any]] = {}  # sysid -> [offset, segment max boot_us, last t, last rx, last boot_us]
    for i, s in enumerate(samples):
        st = state.get(s.sysid)
        if st is None:
            st = state[s.sysid] = [0, s.boot_us, None, None, s.boot_us]
        offset, seg_max, last_t, last_rx, last_boot = st
        if s.boot_us < seg_max - back_us:  # the boot clock went back: a reboot
            rep.reboots += 1
            dt_us = int(round((s.rx_s - last_rx) * 1e6)) if (s.rx_s and last_rx) else 1_000_000
            offset = last_t + max(dt_us, 1) - s.boot_us
            seg_max = s.boot_us
            rep.notes.append(f"vehicle {s.sysid}: boot clock reset (reboot) after log time {last_t / 1e6:.1f} s: "
                             f"time_boot {last_boot // 1000} ms -> {s.boot_us // 1000} ms ({s.source})")
        t_out[i] = s.boot_us + offset
        state[s.sysid] = [offset, max(seg_max, s.boot_us), int(t_out[i]), s.rx_s, s.boot_us]
    return t_out


def _position_kind(samples: list[Sample]) -> tuple[str, str]:
    """(kind, source) of the one position stream to import: the local NED source with the most samples
    (EKF3 before EKF2 before the old EKF on a tie), else positions from the global fix."""
    counts: dict[tuple[str, str], int] = {}
    for s in samples:
        if s.kind in ("pos", "gpos"):
            counts[(s.kind, s.source)] = counts.get((s.kind, s.source), 0) + 1
    if not counts:
        return "pos", ""
    rank = {name: k for k, name in enumerate(EKF_MESSAGES)}
    return max(counts, key=lambda ks: (ks[0] == "pos" and counts[ks] >= 2, counts[ks], -rank.get(ks[1], 9)))


def _finite(samples: list[Sample], idx: list[int]) -> tuple[list[int], int]:
    ok = [i for i in idx if all(np.isfinite(samples[i].value))]
    return ok, len(idx) - len(ok)


def _clean_positions(samples: list[Sample], t_all: np.ndarray, pos_i: list[int], rep: ImportReport) -> list[int]:
    """Drop non-finite, backward and duplicate position samples (counted), per vehicle; find gaps and jumps."""
    pos_i, rep.nonfinite_positions = _finite(samples, pos_i)
    if len(pos_i) < 2:
        return pos_i
    t0 = int(t_all[pos_i].min())
    keep: list[int] = []
    for sysid in sorted({samples[i].sysid for i in pos_i}):
        mine = [i for i in pos_i if samples[i].sysid == sysid]
        t = t_all[mine]
        ok, steps = monotonic_keep(t)
        rep.backward_steps += [(sysid, round((s.t_s - t0) / 1e6, 3), round(s.back_s / 1e6, 3), s.dropped)
                               for s in steps]
        mine = [i for i, k in zip(mine, ok) if k]
        t = t_all[mine]
        dup = np.concatenate([[False], np.diff(t) == 0])
        rep.duplicate_timestamps += int(dup.sum())
        mine = [i for i, d in zip(mine, dup) if not d]
        ts = (t_all[mine] - t0) / 1e6
        dt = np.diff(ts)
        if dt.size:
            thresh = max(GAP_MIN_S, 10 * float(np.median(dt)))
            rep.gaps += [(round(float(ts[j]), 3), round(float(dt[j]), 3)) for j in np.flatnonzero(dt > thresh)]
        p = np.array([samples[i].value for i in mine], dtype=float)
        rep.position_jumps += [(sysid, round(j.t_s, 3), round(j.distance_m, 3), round(j.dt_s, 3))
                               for j in position_jumps(ts, p)]
        keep += mine
    return keep


def _clean_velocities(samples: list[Sample], t_all: np.ndarray, facts: LogFacts, rep: ImportReport) -> list[int]:
    vel_i = [i for i, s in enumerate(samples) if s.kind == "vel"]
    vel_i, rep.nonfinite_velocities = _finite(samples, vel_i)
    keep: list[int] = []
    for key in sorted({(samples[i].sysid, samples[i].source) for i in vel_i}):
        mine = [i for i in vel_i if (samples[i].sysid, samples[i].source) == key]
        ok, _ = monotonic_keep(t_all[mine])  # the same back steps as the positions, already counted
        keep += [i for i, k in zip(mine, ok) if k]
    sources = sorted({samples[i].source for i in keep})
    rep.velocity_source = ", ".join(sources)
    if not keep:
        rep.velocity_absent_reason = facts.velocity_absent_reason or (
            f"all {rep.nonfinite_velocities} velocity samples were NaN or Inf" if rep.nonfinite_velocities
            else "the log holds no velocity estimate")
    return keep


def _truncation(facts: LogFacts, samples: list[Sample], keep: list[int], t_all: np.ndarray, t0: int) -> str:
    """What the end of the file says about a cut: a partial message, a vehicle still armed."""
    last = max(keep, key=lambda i: int(t_all[i]))
    t_end = (int(t_all[last]) - t0) / 1e6
    first = min(keep, key=lambda i: int(t_all[i]))
    height = round(samples[first].value[2] - samples[last].value[2], 1) + 0.0  # NED: up is -z; no "-0.0"
    parts = []
    if facts.cut_at_byte is not None:
        parts.append(f"the file ends inside a message: it starts at byte {facts.cut_at_byte:,} of "
                     f"{facts.file_bytes:,} and {facts.cut_missing_bytes} bytes of it are missing")
    if facts.armed_at_end:
        parts.append(f"the vehicle was still armed when the log ends, {height:.1f} m above its first position: "
                     f"the rest of the flight (at least the landing and disarming) is not in the log")
    if not parts:
        return ""
    return f"the last position is at log time {t_end:.1f} s; " + "; ".join(parts)


def _open_log(src: Path, fmt: str | None) -> tuple[str, LogFacts, list[Sample]]:
    fmt = (fmt or src.suffix.lstrip(".")).lower()
    if fmt == "ulog":
        fmt = "ulg"
    if fmt not in PARSERS:
        raise RecordError(f"{src}: unknown log format {fmt!r}; expected one of .tlog, .ulg, .bin")
    if not src.is_file():
        raise RecordError(f"{src}: no such file")
    size = src.stat().st_size
    if size == 0:
        raise RecordError(f"{src}: the log is empty (0 bytes)")
    facts = LogFacts(file_bytes=size)
    return fmt, facts, PARSERS[fmt](src, facts)


def _analyse(src: Path, fmt: str, facts: LogFacts, samples: list[Sample], rep: ImportReport
             ) -> tuple[np.ndarray, list[int], list[int]]:
    """(log time of every sample, position samples kept, velocity samples kept), filling in rep."""
    rep.messages, rep.corrupt_packets, rep.bad_headers = facts.messages, facts.corrupt_packets, facts.bad_headers
    rep.invalid_flagged = facts.invalid_flagged
    rep.notes += facts.notes
    t_all = _unwrap(samples, rep)
    kind, source = _position_kind(samples)
    pos_i = [i for i, s in enumerate(samples) if s.kind == kind and s.source == source]
    keep = _clean_positions(samples, t_all, pos_i, rep)
    if len(keep) < 2:
        what = (f"no usable positions ({len(pos_i)} position messages, {rep.nonfinite_positions} of them "
                f"NaN or Inf)" if pos_i else "no position messages")
        raise RecordError(f"{src}: the log holds {what} ("
                          f"looked for LOCAL_POSITION_NED / GLOBAL_POSITION_INT, vehicle_local_position, "
                          f"XKF1 / NKF1 / EKF1 / POS); {rep.messages} messages, {rep.corrupt_packets} corrupt packets")
    rep.position_source = source + ("" if kind == "pos" else " (converted to local NED about the first fix)")
    vel_i = _clean_velocities(samples, t_all, facts, rep)
    t0 = int(t_all[keep].min())
    rep.sysids = sorted({samples[i].sysid for i in keep})
    rep.position_samples, rep.autopilot_estimates = len(keep), len(vel_i)
    rep.duration_s = (int(t_all[keep].max()) - t0) / 1e6
    rep.truncated = _truncation(facts, samples, keep, t_all, t0)
    return t_all, keep, vel_i


def _write(out_path: str | os.PathLike[str], src: Path, fmt: str, rep: ImportReport, samples: list[Sample],
           t_all: np.ndarray, keep: list[int], vel_i: list[int]) -> RecordStats:
    t0 = int(t_all[keep].min())
    mission_text = (f"# imported by swarm-mav from {src.name} ({fmt}); this flight had no swarm-mav mission.\n"
                    f"# frame: the autopilot's local NED ({rep.position_source})\n")
    order = sorted(keep + vel_i, key=lambda i: (int(t_all[i]), i))

    def at(t_s: float) -> int:
        return int((t0 + t_s * 1e6) * 1000)

    with FlightRecorder(out_path, mission_text, source="import", drop_when_full=False,
                        start_t_ns=max(0, t0 * 1000), extra={"import": rep.to_dict()}) as rec:
        rec.event("import", rep.summary().replace("\n", "; "), t_ns=max(0, t0 * 1000))
        for i in order:
            s = samples[i]
            t_ns, tb_ms = int(t_all[i]) * 1000, s.boot_us // 1000
            if s.kind == "vel":
                rec.autopilot_estimate(s.sysid, t_ns, source=s.source, velocity_ned=s.value, time_boot_ms=tb_ms)
            else:
                rec.telemetry(s.sysid, t_ns, time_boot_ms=tb_ms, position_vehicle=s.value, position_mission=s.value,
                              receive_ns=None if s.rx_s is None else int(s.rx_s * 1e9))
        for g0, glen in rep.gaps:
            rec.event("import", f"gap of {glen:.1f} s in positions", t_ns=at(g0))
        for sysid, tj, dist, dtj in rep.position_jumps:
            rec.event("import", f"position jump of {dist:.1f} m in {dtj:.2f} s", sysid=sysid, t_ns=at(tj))
        for sysid, tb, back, dropped in rep.backward_steps:
            rec.event("import", f"time went back {back:.2f} s; {dropped} older samples dropped", sysid=sysid,
                      t_ns=at(tb))
        if rep.truncated:
            rec.event("import", f"truncated: {rep.truncated}", t_ns=int(t_all[keep].max()) * 1000)
    return rec.close()


def import_log(path: str | os.PathLike[str], out_path: str | os.PathLike[str], *,
               fmt: str | None = None) -> tuple[ImportReport, RecordStats]:
    """Convert one log into a flight record at out_path. fmt defaults to the file's extension."""
    src = Path(path)
    fmt, facts, samples = _open_log(src, fmt)
    rep = ImportReport(source=str(src), format=fmt, output=str(out_path))
    t_all, keep, vel_i = _analyse(src, fmt, facts, samples, rep)
    return rep, _write(out_path, src, fmt, rep, samples, t_all, keep, vel_i)
