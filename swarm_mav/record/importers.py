"""Import real autopilot logs (MAVLink tlog, PX4 ULog, ArduPilot dataflash BIN) into a flight record.

Each format is parsed into the same samples:
- positions (local NED, metres) -> /vehicle/<sysid>/telemetry (position_vehicle = position_mission:
  the mission frame of an imported flight is the autopilot's own local NED frame);
- the autopilot's own velocity estimate -> /vehicle/<sysid>/autopilot_estimate, for comparison only.

Real logs are damaged; the import survives it and counts it (`ImportReport`):
- corrupt packets: bytes the parser had to skip (pymavlink BAD_DATA, DFReader skips, pyulog flags);
- reboots: the boot clock going backwards by more than `REBOOT_BACKSTEP_S`;
- gaps: position intervals longer than max(`GAP_MIN_S`, 10 x the median interval);
- duplicate timestamps: a position sample with the same boot time as the previous one (dropped).

Log time is the vehicle's boot clock, unwrapped across reboots: each new boot segment is shifted so
that it continues from the previous one by the receive-time gap (tlog) or 1 s (no receive time).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np

from swarm_mav.errors import RecordError
from swarm_mav.record.writer import FlightRecorder, RecordStats

__all__ = ["ImportReport", "import_log", "FORMATS"]

FORMATS = ("tlog", "ulg", "bin")
REBOOT_BACKSTEP_S = 5.0
GAP_MIN_S = 2.0
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius


@dataclass
class _Sample:
    sysid: int
    boot_us: int
    rx_s: float | None  # receive time in the log (tlog only), seconds
    kind: str  # "pos" | "vel" | "clock"
    source: str  # message name
    value: tuple[float, ...] = ()


@dataclass
class ImportReport:
    """What an import found. Counts are over the whole log; gaps are (start_s, length_s) in log time."""

    source: str
    format: str
    output: str = ""
    messages: int = 0
    corrupt_packets: int = 0
    reboots: int = 0
    gaps: list[tuple[float, float]] = field(default_factory=list)
    duplicate_timestamps: int = 0
    position_samples: int = 0
    autopilot_estimates: int = 0
    position_source: str = ""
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

    def summary(self) -> str:
        lines = [
            f"imported {self.source} ({self.format}) -> {self.output}",
            f"  vehicles {self.sysids}, {self.position_samples} position samples from {self.position_source}, "
            f"{self.autopilot_estimates} autopilot velocity estimates, {self.duration_s:.1f} s of log time",
            f"  damage: {self.corrupt_packets} corrupt packets, {self.reboots} reboots (boot clock reset), "
            f"{len(self.gaps)} gaps (longest {self.longest_gap_s:.1f} s), "
            f"{self.duplicate_timestamps} duplicate timestamps",
        ]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


# ---------------------------------------------------------------------------- parsers
def _parse_tlog(path: Path, rep: ImportReport) -> list[_Sample]:
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(str(path), robust_parsing=True, dialect="ardupilotmega")
    except Exception as exc:  # pymavlink raises bare Exceptions for unreadable files
        raise RecordError(f"{path}: pymavlink cannot open it as a tlog ({exc})") from exc
    out: list[_Sample] = []
    wanted = {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"}
    first_fix: dict[int, tuple[float, float, float]] = {}
    try:
        while True:
            msg = conn.recv_match()
            if msg is None:
                break
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                rep.corrupt_packets += 1
                continue
            rep.messages += 1
            tb = getattr(msg, "time_boot_ms", None)
            if tb is None or msg.get_srcComponent() != 1:
                continue  # only the autopilot's own boot clock counts
            sysid = msg.get_srcSystem()
            rx = float(getattr(msg, "_timestamp", 0.0)) or None
            boot_us = int(tb) * 1000
            if mtype not in wanted:
                out.append(_Sample(sysid, boot_us, rx, "clock", mtype))
            elif mtype == "LOCAL_POSITION_NED":
                out.append(_Sample(sysid, boot_us, rx, "pos", mtype, (msg.x, msg.y, msg.z)))
                out.append(_Sample(sysid, boot_us, rx, "vel", mtype, (msg.vx, msg.vy, msg.vz)))
            else:  # GLOBAL_POSITION_INT: degE7, mm, cm/s
                lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
                if msg.lat == 0 and msg.lon == 0:
                    out.append(_Sample(sysid, boot_us, rx, "clock", mtype))
                    continue
                lat0, lon0, alt0 = first_fix.setdefault(sysid, (lat, lon, alt))
                out.append(_Sample(sysid, boot_us, rx, "gpos", mtype, _ned(lat, lon, alt, lat0, lon0, alt0)))
                out.append(_Sample(sysid, boot_us, rx, "vel", mtype, (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)))
    finally:
        conn.close()
    return out


def _ned(lat: float, lon: float, alt: float, lat0: float, lon0: float, alt0: float) -> tuple[float, float, float]:
    """Flat-earth local NED about (lat0, lon0, alt0): fine over a flight's few km."""
    north = math.radians(lat - lat0) * EARTH_RADIUS_M
    east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return north, east, -(alt - alt0)


def _parse_ulog(path: Path, rep: ImportReport) -> list[_Sample]:
    from pyulog import ULog

    try:
        with open(path, "rb") as fh:  # our handle, so a bad file is closed too
            ulog = ULog(fh, message_name_filter_list=["vehicle_local_position"])
    except Exception as exc:  # pyulog raises plain Exceptions on bad headers
        raise RecordError(f"{path}: pyulog cannot read it as a ULog ({exc})") from exc
    if ulog.file_corruption:
        rep.corrupt_packets += 1
        rep.notes.append("pyulog detected file corruption (counted as one corrupt region)")
    if ulog.dropouts:
        rep.notes.append(f"{len(ulog.dropouts)} logger dropouts, "
                         f"{sum(d.duration for d in ulog.dropouts) / 1000:.3f} s lost")
    sysid = 1
    try:
        sysid = int(ulog.initial_parameters.get("MAV_SYS_ID", 1))
    except (TypeError, ValueError):
        pass
    out: list[_Sample] = []
    for d in ulog.data_list:
        if d.name != "vehicle_local_position" or d.multi_id != 0:
            continue
        f = d.data
        n = len(f["timestamp"])
        rep.messages += n
        for i in range(n):
            t = int(f["timestamp"][i])
            out.append(_Sample(sysid, t, None, "pos", "vehicle_local_position",
                               (float(f["x"][i]), float(f["y"][i]), float(f["z"][i]))))
            if "vx" in f:
                out.append(_Sample(sysid, t, None, "vel", "vehicle_local_position",
                                   (float(f["vx"][i]), float(f["vy"][i]), float(f["vz"][i]))))
    return out


def _parse_bin(path: Path, rep: ImportReport) -> list[_Sample]:
    from pymavlink import DFReader

    err = io.StringIO()
    out: list[_Sample] = []
    try:
        with contextlib.ExitStack() as stack, contextlib.redirect_stderr(err), \
                contextlib.redirect_stdout(io.StringIO()):
            log = DFReader.DFReader_binary(str(path), zero_time_base=False)
            stack.callback(log.close)
            types = {"XKF1", "NKF1", "POS"}
            first_fix: tuple[float, float, float] | None = None
            while True:
                m = log.recv_match(type=list(types))
                if m is None:
                    break
                rep.messages += 1
                name = m.get_type()
                boot_us = int(getattr(m, "TimeUS", 0))
                if name in ("XKF1", "NKF1"):
                    if int(getattr(m, "C", 0)) != 0:
                        continue  # EKF core 0 only
                    out.append(_Sample(1, boot_us, None, "pos", name, (m.PN, m.PE, m.PD)))
                    out.append(_Sample(1, boot_us, None, "vel", name, (m.VN, m.VE, m.VD)))
                else:
                    lat, lon, alt = float(m.Lat), float(m.Lng), float(m.Alt)
                    first_fix = first_fix or (lat, lon, alt)
                    out.append(_Sample(1, boot_us, None, "gpos", name, _ned(lat, lon, alt, *first_fix)))
    except RecordError:
        raise
    except Exception as exc:
        raise RecordError(f"{path}: DFReader cannot read it as a dataflash BIN ({exc})") from exc
    text = err.getvalue()
    rep.corrupt_packets += sum(text.count(k) for k in ("Skipped ", "Failed to parse", "bad header"))
    return out


_PARSERS = {"tlog": _parse_tlog, "ulg": _parse_ulog, "bin": _parse_bin}


# ---------------------------------------------------------------------------- damage + timeline
def _unwrap(samples: list[_Sample], rep: ImportReport) -> np.ndarray:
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


def import_log(path: str | os.PathLike[str], out_path: str | os.PathLike[str], *,
               fmt: str | None = None) -> tuple[ImportReport, RecordStats]:
    """Convert one log into a flight record at out_path. fmt defaults to the file's extension."""
    src = Path(path)
    fmt = (fmt or src.suffix.lstrip(".")).lower()
    if fmt == "ulog":
        fmt = "ulg"
    if fmt not in _PARSERS:
        raise RecordError(f"{src}: unknown log format {fmt!r}; expected one of .tlog, .ulg, .bin")
    if not src.is_file():
        raise RecordError(f"{src}: no such file")
    if src.stat().st_size == 0:
        raise RecordError(f"{src}: the log is empty (0 bytes)")
    rep = ImportReport(source=str(src), format=fmt, output=str(out_path))
    samples = _PARSERS[fmt](src, rep)
    t_all = _unwrap(samples, rep)

    # the position stream: local NED if the log has it, else positions derived from the global fix
    pos_kinds = [s.kind for s in samples]
    kind = "pos" if pos_kinds.count("pos") >= 2 else "gpos"
    pos_i = [i for i, s in enumerate(samples) if s.kind == kind]
    if len(pos_i) < 2:
        raise RecordError(f"{src}: the log holds no position messages "
                          f"(looked for LOCAL_POSITION_NED / GLOBAL_POSITION_INT, vehicle_local_position, "
                          f"XKF1 / NKF1 / POS); {rep.messages} messages, {rep.corrupt_packets} corrupt packets")
    converted = "" if kind == "pos" else " (converted to local NED about the first fix)"
    rep.position_source = samples[pos_i[0]].source + converted
    vel_i = [i for i, s in enumerate(samples) if s.kind == "vel"]

    # duplicates and gaps, per vehicle, on the position stream
    keep: list[int] = []
    last: dict[int, int] = {}
    for i in pos_i:
        s = samples[i]
        if s.sysid in last and t_all[i] == t_all[last[s.sysid]]:
            rep.duplicate_timestamps += 1
            continue
        last[s.sysid] = i
        keep.append(i)
    sysids = sorted({samples[i].sysid for i in keep})
    t0 = int(t_all[keep].min())
    for sysid in sysids:
        ts = np.array([t_all[i] for i in keep if samples[i].sysid == sysid], dtype=np.int64)
        ts.sort()
        dt = np.diff(ts) / 1e6
        if dt.size:
            thresh = max(GAP_MIN_S, 10 * float(np.median(dt)))
            rep.gaps += [(round((ts[j] - t0) / 1e6, 3), round(float(dt[j]), 3)) for j in np.nonzero(dt > thresh)[0]]
    rep.sysids = sysids
    rep.position_samples = len(keep)
    rep.autopilot_estimates = len(vel_i)
    rep.duration_s = (int(t_all[keep].max()) - t0) / 1e6

    mission_text = (f"# imported by swarm-mav from {src.name} ({fmt}); this flight had no swarm-mav mission.\n"
                    f"# frame: the autopilot's local NED ({rep.position_source})\n")
    order = sorted(keep + vel_i, key=lambda i: (int(t_all[i]), i))
    with FlightRecorder(out_path, mission_text, source="import", drop_when_full=False,
                        start_t_ns=max(0, t0 * 1000), extra={"import": rep.to_dict()}) as rec:
        rec.event("import", rep.summary().replace("\n", "; "), t_ns=max(0, t0 * 1000))
        for i in order:
            s = samples[i]
            t_ns = int(t_all[i]) * 1000
            tb_ms = s.boot_us // 1000
            if s.kind == "vel":
                rec.autopilot_estimate(s.sysid, t_ns, source=s.source, velocity_ned=s.value, time_boot_ms=tb_ms)
            else:
                rec.telemetry(s.sysid, t_ns, time_boot_ms=tb_ms, position_vehicle=s.value,
                              position_mission=s.value,
                              receive_ns=None if s.rx_s is None else int(s.rx_s * 1e9))
        for g0, glen in rep.gaps:
            rec.event("import", f"gap of {glen:.1f} s in positions", t_ns=int((t0 + g0 * 1e6) * 1000))
    return rep, rec.close()
