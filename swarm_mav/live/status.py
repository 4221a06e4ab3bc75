"""Plot-ready numbers of one tick, and the vehicles table. Pure numpy: no I/O, no clocks.

`/swarm/status` (swarm_mav.SwarmStatus), one message per tick, is what Foxglove's Plot panel
draws: `/swarm/status.formation_error_m`, `.closest_approach_m`, `.reference_estimate_error_mps`,
and per vehicle `/swarm/status.link[:]{sysid==3}.age_s`. The definitions are those of
metrics.json (swarm_mav.report.metrics), so the live plot and the report agree:

- formation error: max_ij ||(p_i - delta_i) - (p_j - delta_j)|| on the formation axes, over the
  vehicles in the formation;
- closest approach: the smallest 3D distance between two vehicles in the formation, and which;
- reference estimate error: max_i ||vd_hat_i - v_d(t)|| (null when the mission has no
  distributed reference observer, i.e. every vehicle is told v_d);
- link health: per vehicle, the age of its newest position sample at the tick (s) and whether
  the tick had a new one.

`/swarm/vehicles` (swarm_mav.SwarmVehicles), at the scene's rate, is the Table panel's list of
vehicles: network, sysid, autopilot mode, in formation, link age, position and speed.

Vehicles are named by (network, sysid) as in the rest of the record: `link[:]{network==1}{sysid==3}`.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from swarm_mav.control.norms import row_norms
from swarm_mav.record.schema import STATUS_TOPIC, VEHICLES_TOPIC
from swarm_mav.vehicle_key import NETWORK_STRIDE

KDTREE_FROM = 400  # vehicles: below, one pdist is cheaper than building a k-d tree
SMALL_FLEET = 64  # vehicles: below, numpy over the pairs beats scipy's pdist (its per-call cost dominates)
HULL_ABOVE = 64  # vehicles: above, the formation error over the convex hull (report.swarm_figures.DIAMETER_DIRECT_MAX)

__all__ = [
    "STATUS_TOPIC",
    "VEHICLES_TOPIC",
    "closest_approach",
    "formation_error_now",
    "swarm_status",
    "swarm_statuses",
    "vehicles_table",
]



@lru_cache(maxsize=8)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


def _condensed(x: np.ndarray) -> np.ndarray:
    """The condensed Euclidean distances of the (N, n) rows, in scipy's pdist order (i < j)."""
    if len(x) >= SMALL_FLEET:
        return pdist(x)
    i, j = _pairs(len(x))
    d = x[i] - x[j]
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def formation_error_now(p: np.ndarray, delta: np.ndarray) -> float:
    """max_ij ||(p_i - delta_i) - (p_j - delta_j)|| for (N, n) rows (0 for fewer than two). Above
    HULL_ABOVE vehicles, over the convex hull's vertices (as metrics.json: exact, and
    O(N log N) rather than the N^2 / 2 pairs: 0.5 ms against 1.7 ms at N = 1,000)."""
    e = np.asarray(p, dtype=float) - np.asarray(delta, dtype=float)
    if len(e) > HULL_ABOVE and np.isfinite(e).all():
        from swarm_mav.report.swarm_figures import point_set_diameter  # (Qhull: large swarms only)

        return point_set_diameter(e)
    return float(_condensed(e).max()) if len(e) >= 2 else 0.0


def closest_approach(p: np.ndarray) -> tuple[float, int, int] | None:
    """(distance, i, j) of the closest two of the (N, 3) positions, i < j; None for fewer than two.
    One condensed distance vector up to KDTREE_FROM vehicles, a k-d tree beyond (O(N log N))."""
    p = np.asarray(p, dtype=float)
    n = len(p)
    if n < 2:
        return None
    if n < KDTREE_FROM:
        d = _condensed(p)
        k = int(np.argmin(d))
        rows, cols = _pairs(n)  # condensed index k is the pair (rows[k], cols[k])
        return float(d[k]), int(rows[k]), int(cols[k])
    dist, idx = cKDTree(p).query(p, k=2)
    i = int(np.argmin(dist[:, 1]))
    j = int(idx[i, 1])
    return float(dist[i, 1]), min(i, j), max(i, j)


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def swarm_status(t_ns: int, tick: int, sysids: np.ndarray, p: np.ndarray, delta: np.ndarray,
                 active: np.ndarray, sample_age_s: np.ndarray, fresh: np.ndarray,
                 vd_hat: np.ndarray | None = None, v_d: np.ndarray | None = None) -> dict[str, Any]:
    """The /swarm/status message. p : (N, 3) mission-frame NED; delta : (N, n) slots on the
    formation axes (the first n of p's); active : (N,) bool; sample_age_s, fresh : (N,)."""
    sysids = np.asarray(sysids, dtype=np.int64)
    act = np.asarray(active, dtype=bool)
    count = np.count_nonzero(act)
    whole = count == len(act)  # the whole fleet (most ticks): no masked copies
    n = np.asarray(delta).shape[1]
    pa = np.asarray(p, dtype=float)
    da = np.asarray(delta, dtype=float)
    if not whole:
        pa, da = pa[act], da[act]
    ferr = formation_error_now(pa[:, :n], da)
    close = closest_approach(pa)
    ref_err = None
    if vd_hat is not None and v_d is not None and count:
        vd = np.asarray(vd_hat, dtype=float)
        ref_err = float(row_norms((vd if whole else vd[act]) - np.asarray(v_d)).max())
    return _status(t_ns, tick, sysids, sysids if whole else sysids[act], int(count), ferr, close, ref_err,
                   sample_age_s, fresh)


def _status(t_ns: int, tick: int, sysids: np.ndarray, ids: np.ndarray, count: int, ferr: float,
            close: tuple[float, int, int] | None, ref_err: float | None, sample_age_s: Any, fresh: Any
            ) -> dict[str, Any]:
    """The message from its numbers; ids : the vehicles in the formation (close's indices are theirs)."""
    age = np.asarray(sample_age_s, dtype=float)
    return {
        "t_ns": int(t_ns),
        "tick": int(tick),
        "formation_error_m": _finite(ferr),
        "closest_approach_m": None if close is None else _finite(close[0]),
        "closest_pair": None if close is None else [int(ids[close[1]]) % NETWORK_STRIDE,
                                                    int(ids[close[2]]) % NETWORK_STRIDE],
        "closest_pair_network": None if close is None else [int(ids[close[1]]) // NETWORK_STRIDE,
                                                            int(ids[close[2]]) // NETWORK_STRIDE],
        "reference_estimate_error_mps": _finite(ref_err),
        "vehicles_in_formation": count,
        # NaN ages (never heard) are written as null by the recorder's JSON (orjson)
        "link": [{"network": s // NETWORK_STRIDE, "sysid": s % NETWORK_STRIDE, "age_s": a, "fresh": f}
                 for s, a, f in zip(sysids.tolist(), age.tolist(), np.asarray(fresh, dtype=bool).tolist(),
                                    strict=True)],
    }


def swarm_statuses(t_ns: list[int], ticks: list[int], sysids: np.ndarray, p: np.ndarray, delta: np.ndarray,
                   sample_age_s: np.ndarray, fresh: np.ndarray, vd_hat: np.ndarray | None = None,
                   v_d: np.ndarray | None = None) -> list[dict[str, Any]]:
    """`swarm_status` of K ticks of the whole fleet at once (every vehicle in the formation,
    2 <= N < SMALL_FLEET): p (K, N, 3), delta (K, N, n), sample_age_s and fresh (K, N), vd_hat
    (K, N, m) and v_d (K, m) or None. The same messages bit for bit, with one numpy call per
    step for all K ticks instead of one per tick."""
    K, N, _ = p.shape
    if not 2 <= N < SMALL_FLEET:
        raise ValueError(f"swarm_statuses is for 2 to {SMALL_FLEET - 1} vehicles, got {N}")
    sysids = np.asarray(sysids, dtype=np.int64)
    n = delta.shape[2]
    i, j = _pairs(N)
    e = p[:, :, :n] - delta
    de = e[:, i] - e[:, j]
    ferr = np.sqrt(np.einsum("kpi,kpi->kp", de, de)).max(axis=1).tolist()
    dp = p[:, i] - p[:, j]
    dist = np.sqrt(np.einsum("kpi,kpi->kp", dp, dp))
    k_min = np.argmin(dist, axis=1)
    d_min = dist[np.arange(K), k_min].tolist()
    ref = [None] * K
    if vd_hat is not None and v_d is not None:
        m = vd_hat.shape[2]
        ref = row_norms((vd_hat - v_d[:, None, :]).reshape(K * N, m)).reshape(K, N).max(axis=1).tolist()
    return [_status(t_ns[k], ticks[k], sysids, sysids, N, ferr[k], (d_min[k], int(i[c]), int(j[c])), ref[k],
                    sample_age_s[k], fresh[k]) for k, c in enumerate(k_min.tolist())]


def _column(a: np.ndarray) -> list[float | None]:
    """The (N,) numbers as floats, None where not finite (as `_finite`)."""
    if np.count_nonzero(np.isfinite(a)) == a.size:
        return a.tolist()  # type: ignore[no-any-return]
    return [x if math.isfinite(x) else None for x in a.tolist()]


def vehicles_table(t_ns: int, sysids: np.ndarray, modes: dict[int, str], p: np.ndarray, v: np.ndarray,
                   active: np.ndarray, sample_age_s: np.ndarray) -> dict[str, Any]:
    """The /swarm/vehicles message: one row per vehicle, in sysid order of the mission."""
    keys = np.asarray(sysids, dtype=np.int64).tolist()
    pa = np.asarray(p, dtype=float)
    speed = row_norms(np.asarray(v, dtype=float))
    cols = zip(keys, np.asarray(active, dtype=bool).tolist(), _column(np.asarray(sample_age_s, dtype=float)),
               _column(pa[:, 0]), _column(pa[:, 1]), _column(pa[:, 2]), _column(speed), strict=True)
    rows = [{"network": sid // NETWORK_STRIDE, "sysid": sid % NETWORK_STRIDE, "mode": modes.get(sid, "unknown"),
             "in_formation": act, "link_age_s": age, "north_m": x, "east_m": y, "down_m": z, "speed_mps": sp}
            for sid, act, age, x, y, z, sp in cols]
    return {"t_ns": int(t_ns), "vehicles": rows}
