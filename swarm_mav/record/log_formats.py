"""The three log readers of `swarm-mav import`: MAVLink tlog (pymavlink), PX4 ULog (pyulog) and
ArduPilot dataflash BIN (pymavlink's DFReader). Each turns a file into `Sample`s and fills in what it
can tell about the file itself (`LogFacts`): corrupt bytes, a message cut off at the end of the file,
whether the vehicle was armed when the log ends, and why no velocity estimate is in it.

Where each reader finds positions and the autopilot's velocity estimate:
- tlog: LOCAL_POSITION_NED (x..vz), else GLOBAL_POSITION_INT (converted to local NED); the armed flag
  of the autopilot's HEARTBEAT (base_mode bit 7, MAV_MODE_FLAG_SAFETY_ARMED).
- ULog: vehicle_local_position (x..vz, with the estimator's xy_valid / v_xy_valid flags where logged);
  vehicle_status.arming_state (2 = armed).
- BIN: the EKF's own position and velocity, in EKF1 (EKF of Copter 3.3 and older), NKF1 (EKF2) or
  XKF1 (EKF3), core 0; else POS (lat/lon, no velocity); ARM.ArmState, or EV ids 10/11 in older logs.
"""

from __future__ import annotations

import math
import mmap
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from swarm_mav.errors import RecordError
from swarm_mav.record.capture import captured_output

__all__ = ["Sample", "LogFacts", "PARSERS", "EKF_MESSAGES"]

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius
EKF_MESSAGES = ("XKF1", "NKF1", "EKF1")  # newest first: EKF3, EKF2, the EKF of Copter <= 3.3
_DF_HEAD = b"\xa3\x95"


@dataclass
class Sample:
    sysid: int
    boot_us: int
    rx_s: float | None  # receive time in the log (tlog only), seconds
    kind: str  # "pos" (local NED) | "gpos" (from a global fix) | "vel" | "clock"
    source: str  # message name
    value: tuple[float, ...] = ()


@dataclass
class LogFacts:
    """What a reader found out about the file, beyond its samples."""

    messages: int = 0
    corrupt_packets: int = 0
    bad_headers: int = 0  # dataflash "bad header" prints, captured and counted
    cut_at_byte: int | None = None  # a message starts here and runs past the end of the file
    cut_missing_bytes: int = 0  # how many bytes of it are missing
    file_bytes: int = 0
    armed_at_end: bool | None = None  # None: the log does not say
    invalid_flagged: int = 0  # samples the estimator itself marked invalid (ULog xy_valid = 0)
    velocity_absent_reason: str = ""
    notes: list[str] = field(default_factory=list)


def _ned(lat: float, lon: float, alt: float, lat0: float, lon0: float, alt0: float) -> tuple[float, float, float]:
    """Flat-earth local NED about (lat0, lon0, alt0): fine over a flight's few km."""
    north = math.radians(lat - lat0) * EARTH_RADIUS_M
    east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return north, east, -(alt - alt0)


# ---------------------------------------------------------------------------- tlog
def _mavlink_cut(leftover: bytes) -> int:
    """Missing bytes of a MAVLink packet that starts the leftover bytes, or 0 if they start none."""
    if len(leftover) < 2 or leftover[0] not in (0xFD, 0xFE):
        return 0
    payload = leftover[1]
    need = 6 + payload + 2 if leftover[0] == 0xFE else 10 + payload + 2 + (13 if len(leftover) > 2
                                                                          and leftover[2] & 1 else 0)
    return max(need - len(leftover), 0)


def _tlog_message(msg: object, out: list[Sample], facts: LogFacts, first_fix: dict[int, tuple[float, ...]]) -> None:
    mtype = msg.get_type()  # type: ignore[attr-defined]
    if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != 6:  # type: ignore[attr-defined]
        facts.armed_at_end = bool(msg.base_mode & 128)  # type: ignore[attr-defined]
    tb = getattr(msg, "time_boot_ms", None)
    if tb is None or msg.get_srcComponent() != 1:  # type: ignore[attr-defined]
        return  # only the autopilot's own boot clock counts
    sysid = msg.get_srcSystem()  # type: ignore[attr-defined]
    rx = float(getattr(msg, "_timestamp", 0.0)) or None
    boot_us = int(tb) * 1000
    m = msg
    if mtype == "LOCAL_POSITION_NED":
        out.append(Sample(sysid, boot_us, rx, "pos", mtype, (m.x, m.y, m.z)))  # type: ignore[attr-defined]
        out.append(Sample(sysid, boot_us, rx, "vel", mtype, (m.vx, m.vy, m.vz)))  # type: ignore[attr-defined]
    elif mtype == "GLOBAL_POSITION_INT" and (m.lat or m.lon):  # type: ignore[attr-defined]
        lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3  # type: ignore[attr-defined]  # degE7, mm
        lat0, lon0, alt0 = first_fix.setdefault(sysid, (lat, lon, alt))
        out.append(Sample(sysid, boot_us, rx, "gpos", mtype, _ned(lat, lon, alt, lat0, lon0, alt0)))
        out.append(Sample(sysid, boot_us, rx, "vel", mtype,  # cm/s
                          (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01)))  # type: ignore[attr-defined]
    else:
        out.append(Sample(sysid, boot_us, rx, "clock", mtype))


def _parse_tlog(path: Path, facts: LogFacts) -> list[Sample]:
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(str(path), robust_parsing=True, dialect="ardupilotmega")
    except Exception as exc:  # pymavlink raises bare Exceptions for unreadable files
        raise RecordError(f"{path}: pymavlink cannot open it as a tlog ({exc})") from exc
    out: list[Sample] = []
    first_fix: dict[int, tuple[float, ...]] = {}
    try:
        while True:
            msg = conn.recv_match()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                facts.corrupt_packets += 1
                continue
            facts.messages += 1
            _tlog_message(msg, out, facts, first_fix)
        leftover = bytes(conn.mav.buf[conn.mav.buf_index:])
    finally:
        conn.close()
    missing = _mavlink_cut(leftover)
    if missing:
        facts.cut_at_byte, facts.cut_missing_bytes = facts.file_bytes - len(leftover), missing
    return out


# ---------------------------------------------------------------------------- ULog
def _ulog_cut(path: Path) -> tuple[int, int] | None:
    """(byte, missing bytes) of a ULog message that runs past the end of the file: walk the message
    headers (uint16 size, uint8 type; PX4's "ULog File Format") from the end of the 16-byte header."""
    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
        pos, end = 16, len(data)
        while pos + 3 <= end:
            size = struct.unpack_from("<H", data, pos)[0]
            if pos + 3 + size > end:
                return pos, pos + 3 + size - end
            pos += 3 + size
        return (pos, 3 - (end - pos)) if pos < end else None


def _ulog_positions(d: object, sysid: int, facts: LogFacts, out: list[Sample]) -> None:
    f = d.data  # type: ignore[attr-defined]
    n = len(f["timestamp"])
    facts.messages += n
    has_vel = all(k in f for k in ("vx", "vy", "vz"))
    xy_ok = f.get("xy_valid")
    v_ok = f.get("v_xy_valid")
    for i in range(n):
        t = int(f["timestamp"][i])
        if xy_ok is not None and not xy_ok[i]:
            facts.invalid_flagged += 1
        else:
            out.append(Sample(sysid, t, None, "pos", "vehicle_local_position",
                              (float(f["x"][i]), float(f["y"][i]), float(f["z"][i]))))
        if has_vel and (v_ok is None or v_ok[i]):
            out.append(Sample(sysid, t, None, "vel", "vehicle_local_position",
                              (float(f["vx"][i]), float(f["vy"][i]), float(f["vz"][i]))))
    if not has_vel:
        facts.velocity_absent_reason = "vehicle_local_position in this log has no vx / vy / vz fields"
    elif v_ok is not None and n and not any(v_ok):
        facts.velocity_absent_reason = "the estimator flagged every velocity invalid (v_xy_valid = 0)"


def _parse_ulog(path: Path, facts: LogFacts) -> list[Sample]:
    from pyulog import ULog

    try:
        with open(path, "rb") as fh:  # our handle, so a bad file is closed too
            ulog = ULog(fh, message_name_filter_list=["vehicle_local_position", "vehicle_status"])
    except Exception as exc:  # pyulog raises plain Exceptions on bad headers
        raise RecordError(f"{path}: pyulog cannot read it as a ULog ({exc})") from exc
    if ulog.file_corruption:
        facts.corrupt_packets += 1
        facts.notes.append("pyulog detected file corruption (counted as one corrupt region)")
    else:  # through corruption the header walk is no guide to where the file was cut
        cut = _ulog_cut(path)
        if cut:
            facts.cut_at_byte, facts.cut_missing_bytes = cut
    if ulog.dropouts:
        facts.notes.append(f"{len(ulog.dropouts)} logger dropouts, "
                           f"{sum(d.duration for d in ulog.dropouts) / 1000:.3f} s lost")
    sysid = 1
    try:
        sysid = int(ulog.initial_parameters.get("MAV_SYS_ID", 1))
    except (TypeError, ValueError):
        pass
    out: list[Sample] = []
    for d in ulog.data_list:
        if d.name == "vehicle_local_position" and d.multi_id == 0:
            _ulog_positions(d, sysid, facts, out)
        elif d.name == "vehicle_status" and len(d.data.get("arming_state", ())):
            facts.armed_at_end = int(d.data["arming_state"][-1]) == 2
    return out


# ---------------------------------------------------------------------------- dataflash BIN
def _df_record(m: object, facts: LogFacts, out: list[Sample], first_fix: list[tuple[float, float, float]]) -> None:
    name = m.get_type()  # type: ignore[attr-defined]
    boot_us = int(getattr(m, "TimeUS", 0) or int(getattr(m, "TimeMS", 0)) * 1000)
    if name == "ARM":
        facts.armed_at_end = bool(getattr(m, "ArmState", 0))
    elif name == "EV" and getattr(m, "Id", None) in (10, 11):  # ArduPilot LogEvent ARMED / DISARMED
        facts.armed_at_end = m.Id == 10  # type: ignore[attr-defined]
    elif name in EKF_MESSAGES:
        if int(getattr(m, "C", 0)) != 0:
            return  # EKF core 0 only
        out.append(Sample(1, boot_us, None, "pos", name, (m.PN, m.PE, m.PD)))  # type: ignore[attr-defined]
        out.append(Sample(1, boot_us, None, "vel", name, (m.VN, m.VE, m.VD)))  # type: ignore[attr-defined]
    elif name == "POS":
        lat, lon, alt = float(m.Lat), float(m.Lng), float(m.Alt)  # type: ignore[attr-defined]
        if not first_fix:
            first_fix.append((lat, lon, alt))
        out.append(Sample(1, boot_us, None, "gpos", name, _ned(lat, lon, alt, *first_fix[0])))


def _df_cut(log: object, facts: LogFacts) -> None:
    """A dataflash message whose header is in the file but whose body runs past its end."""
    end, ofs = log.data_len, log.offset  # type: ignore[attr-defined]
    start = ofs - 3
    data = log.data_map  # type: ignore[attr-defined]
    if start >= 0 and end > ofs and bytes(data[start:start + 2]) == _DF_HEAD and data[start + 2] in log.formats:  # type: ignore[attr-defined]
        need = log.formats[data[start + 2]].len  # type: ignore[attr-defined]
        if need > end - start:
            facts.cut_at_byte, facts.cut_missing_bytes = start, need - (end - start)


def _parse_bin(path: Path, facts: LogFacts) -> list[Sample]:
    from pymavlink import DFReader

    out: list[Sample] = []
    types = [*EKF_MESSAGES, "POS", "ARM", "EV"]
    first_fix: list[tuple[float, float, float]] = []
    with captured_output() as printed:  # DFReader and its C indexer print every bad header
        try:
            log = DFReader.DFReader_binary(str(path), zero_time_base=False)
            try:
                while (m := log.recv_match(type=types)) is not None:
                    facts.messages += 1
                    _df_record(m, facts, out, first_fix)
                _df_cut(log, facts)
            finally:
                log.close()
        except Exception as exc:
            raise RecordError(f"{path}: DFReader cannot read it as a dataflash BIN ({exc})") from exc
    facts.bad_headers = printed.count("bad header")
    facts.corrupt_packets += facts.bad_headers + printed.count("Skipped ", "Failed to parse", "bad msg at")
    if not any(s.kind == "vel" for s in out):
        facts.velocity_absent_reason = (
            "the log has no EKF1, NKF1 or XKF1 records, the only messages with the autopilot's velocity "
            "estimate (EKF logging is off in LOG_BITMASK, or the vehicle ran no EKF)")
    return out


PARSERS = {"tlog": _parse_tlog, "ulg": _parse_ulog, "bin": _parse_bin}
