"""metrics.json from recorded arrays, shared by `simulate`, `run`, `replay` and `report`; and the one
function that writes it (`write_metrics`).

All inputs are arrays sampled at times t : (T,) (s, increasing; `simulate` uses 0.1 s):
p, v, v_hat, delta, delta_dot, vd_hat : (T, N, n); v_d : (T, n). Pure numpy; no I/O.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.safety import min_separation

__all__ = ["formation_error", "settling_time", "fitted_decay_rate", "compute_metrics", "write_metrics", "METRICS_FILE"]

METRICS_FILE = "metrics.json"


def formation_error(p: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(T,) max_ij ||p_ij - delta_ij||: the diameter of the points p_i - delta_i at each sample
    (every pair up to 64 vehicles, the convex hull's vertices beyond: same pairs, O(N log N))."""
    from swarm_mav.report.swarm_figures import point_set_diameter

    e = p - delta
    if e.shape[1] < 2:
        return np.zeros(e.shape[0])
    return np.array([point_set_diameter(e_t) for e_t in e])


def settling_time(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """First time after which err stays below tol, interpolated log-linearly between the samples
    around the last crossing. None if err is above tol at the last sample; t[0] if never above."""
    above = np.flatnonzero(err >= tol)
    if above.size == 0:
        return float(t[0])
    k = int(above[-1])
    if k == err.size - 1:
        return None
    e0, e1 = float(err[k]), float(err[k + 1])
    if e0 > 0 and e1 > 0 and e0 != e1:
        frac = math.log(e0 / tol) / math.log(e0 / e1)
    else:
        frac = 1.0
    return float(t[k] + min(max(frac, 0.0), 1.0) * (t[k + 1] - t[k]))


def fitted_decay_rate(t: np.ndarray, err: np.ndarray, floor: float = 1e-9) -> float | None:
    """Least-squares slope of -ln(err) over the tail: from where err first falls below 1% of its
    initial value until it reaches the numerical floor. Positive means decaying (e^{-rate t})."""
    if err.size < 3 or not err[0] > 0:
        return None
    start = np.flatnonzero(err < 0.01 * err[0])
    if start.size == 0:
        return None
    sel = np.arange(int(start[0]), err.size)
    sel = sel[err[sel] > floor]
    if sel.size < 3 or t[sel[-1]] - t[sel[0]] <= 0:
        return None
    slope = np.polyfit(t[sel], np.log(err[sel]), 1)[0]
    return float(-slope)


def _norms(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x, axis=-1)


def compute_metrics(t: np.ndarray, p: np.ndarray, v: np.ndarray, v_hat: np.ndarray,
                    delta: np.ndarray, delta_dot: np.ndarray, v_d: np.ndarray,
                    vd_hat: np.ndarray | None = None, *, u: np.ndarray | None = None,
                    certificate_decay_rate: float | None = None,
                    tolerances_m: tuple[float, ...] = (0.01, 0.001),
                    extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The metrics.json dictionary (plain JSON types). Keys:

    t; formation_error (max_ij ||p_ij - delta_ij||); velocity_estimate_error (max_i ||v_hat_i - v_i||);
    velocity_estimate_error_axes ((T, n) per-axis norms over vehicles, the paper's Fig. 3);
    velocity_tracking_error (max_i ||v_i - (v_d + delta_dot_i)||); reference_estimate_error
    (max_i ||vd_hat_i - v_d||, or None); settling_time_s {"0.01": s, "0.001": s}; decay_rate (fitted,
    1/s, positive = decaying); certificate_decay_rate; final_positions; final_centroid;
    peak_acceleration_mps2 (max_i ||u_i||, when u is given); min_separation (the closest pair at each
    sample) and min_separation_m (its minimum; the loops lower it to the closest pair at any tick).
    """
    t = np.asarray(t, dtype=float)
    ferr = formation_error(p, delta)
    ve = v_hat - v
    out: dict[str, Any] = {
        "t": np.round(t, 9).tolist(),
        "formation_error": ferr.tolist(),
        "velocity_estimate_error": _norms(ve).max(axis=1).tolist(),
        "velocity_estimate_error_axes": np.linalg.norm(ve, axis=1).tolist(),
        "velocity_tracking_error": _norms(v - (v_d[:, None, :] + delta_dot)).max(axis=1).tolist(),
        "reference_estimate_error": (None if vd_hat is None else
                                     _norms(vd_hat - v_d[:, None, :]).max(axis=1).tolist()),
        "settling_time_s": {f"{tol:g}": settling_time(t, ferr, tol) for tol in tolerances_m},
        "decay_rate": fitted_decay_rate(t, ferr),
        "certificate_decay_rate": certificate_decay_rate,
        "final_positions": p[-1].tolist(),
        "final_centroid": p[-1].mean(axis=0).tolist(),
    }
    if u is not None:
        out["peak_acceleration_mps2"] = float(_norms(u).max())
    sep = np.array([min_separation(pk) for pk in p])
    out["min_separation"] = [None if not np.isfinite(x) else float(x) for x in sep]
    out["min_separation_m"] = float(sep.min()) if np.isfinite(sep).any() else None
    if extra:
        out.update(extra)
    tick_sep = out.get("min_separation_tick_m")
    if tick_sep is not None and (out["min_separation_m"] is None or tick_sep < out["min_separation_m"]):
        out["min_separation_m"] = float(tick_sep)
    return out


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def write_metrics(out_dir: str | Path, metrics: dict[str, Any]) -> Path:
    """Write ``out_dir/metrics.json`` (strict JSON: NaN or Inf is an error, numpy scalars and arrays
    become numbers and lists). Every command writes its metrics through here."""
    path = Path(out_dir) / METRICS_FILE
    path.write_text(json.dumps(metrics, indent=1, allow_nan=False, default=_plain) + "\n", encoding="utf-8")
    return path
