"""A flight record's setpoints and telemetry, per vehicle, on the identification grid.

Times are the record's log time (the mission clock, from the vehicles' own timestamps). Setpoint
fields the type_mask ignores become NaN; positions are LOCAL_POSITION_NED in the vehicle frame
(parallel to the setpoint frame LOCAL_NED), linearly interpolated onto the grid between samples
less than 0.2 s apart.
"""

from __future__ import annotations

import os

import numpy as np

from swarm_mav.errors import RecordError
from swarm_mav.identify.response import DT_S, Track
from swarm_mav.link.masks import field_used

__all__ = ["tracks_from_record", "tracks_from_series"]

MAX_GAP_S = 0.2


def _interp_positions(t_grid: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    out = np.full((len(t_grid), 3), np.nan)
    ok = np.isfinite(p).all(axis=1)
    t, p = t[ok], p[ok]
    if len(t) < 2:
        return out
    for ax in range(3):
        out[:, ax] = np.interp(t_grid, t, p[:, ax])
    j = np.clip(np.searchsorted(t, t_grid), 1, len(t) - 1)
    gap = (t[j] - t[j - 1] > MAX_GAP_S) | (t_grid < t[0]) | (t_grid > t[-1])
    out[gap] = np.nan
    return out


def tracks_from_series(tel: dict, sp: dict) -> dict[int, Track]:
    """Tracks from the reader's `series('telemetry')` and `series('setpoint')` dicts."""
    out: dict[int, Track] = {}
    for sysid, s in sp.items():
        if sysid not in tel or len(s["t_ns"]) < 10:
            continue
        ts = s["t_ns"] / 1e9
        grid = np.arange(ts[0], ts[-1], DT_S)
        idx = np.clip(np.searchsorted(ts, grid, side="right") - 1, 0, len(ts) - 1)
        used = field_used(s["type_mask"].astype(np.int64))  # (T, 11)
        vel = np.where(used[:, 3:6], np.asarray(s["velocity"], float), np.nan)[idx]
        acc = np.where(used[:, 6:9], np.asarray(s["acceleration"], float), np.nan)[idx]
        tt = tel[sysid]["t_ns"] / 1e9
        p = _interp_positions(grid, tt, np.asarray(tel[sysid]["position_vehicle"], float))
        out[int(sysid)] = Track(grid, vel, acc, p)
    return out


def tracks_from_record(path: str | os.PathLike[str]) -> tuple[dict[int, Track], str]:
    """({sysid: Track}, mission YAML text) of a swarm-mav record. RecordError if it has no setpoints."""
    from swarm_mav.record.reader import open_record

    with open_record(path) as rec:
        tel, sp = rec.series("telemetry"), rec.series("setpoint")
        text = rec.mission_text
    tracks = tracks_from_series(tel, sp)
    if not tracks:
        raise RecordError(f"{path}: no vehicle has both setpoints and telemetry to identify a response from")
    return tracks, text
