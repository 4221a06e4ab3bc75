"""What keeps figures and reports readable and prompt at N = 1,000: the formation error's diameter
from the convex hull, the closest pair from a k-d tree, percentile bands in place of N lines, a
scatter of final positions, and the worst vehicles named.

A vehicle's own formation error is its distance from the formation's consensus,
``d_i = ||(p_i - delta_i) - mean_j (p_j - delta_j)||``: zero for every vehicle exactly when the
formation is held (up to the common translation the law leaves free), and largest for the
vehicles that hold the rest back. The formation error (the diameter max_ij ||e_i - e_j||) is at
most twice its maximum. Pure numpy and scipy; the drawing helpers take matplotlib axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

__all__ = ["MANY_VEHICLES", "BANDS", "band", "closest_pairs", "final_scatter", "point_set_diameter",
           "vehicle_errors", "worst_vehicles"]

MANY_VEHICLES = 40  # above this, bands and a scatter replace one line per vehicle
BANDS = ((5.0, 95.0, 0.18), (25.0, 75.0, 0.35))  # percentiles and fill opacity
DIAMETER_DIRECT_MAX = 64  # below, every pair; above, the convex hull's vertices only


def point_set_diameter(x: np.ndarray) -> float:
    """max_ij ||x_i - x_j|| of x : (N, n). The farthest pair are vertices of the convex hull, so
    above DIAMETER_DIRECT_MAX points only those are compared (exact). A flat set (on a line or a
    plane) is hulled in its own span. NaN rows (a vehicle not heard yet) are left out."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x).all(axis=1)]
    if x.shape[0] < 2:
        return 0.0
    if x.shape[0] <= DIAMETER_DIRECT_MAX:
        return float(pdist(x).max())
    c = x - x.mean(axis=0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    rank = int(np.count_nonzero(s > 1e-9 * max(float(s[0]), 1e-300)))
    if rank == 0:
        return float(pdist(x[:2]).max())
    if rank == 1:
        u = c @ vt[0]
        return float(np.linalg.norm(x[int(np.argmax(u))] - x[int(np.argmin(u))]))
    try:
        hull = ConvexHull(c @ vt[:rank].T)
    except QhullError:  # numerically degenerate after all: every pair
        return float(pdist(x).max())
    return float(pdist(x[hull.vertices]).max())


def closest_pairs(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T,) distance of the closest two vehicles at each sample and (T, 2) which (i < j), of
    p : (T, N, n) (the live view's k-d tree per sample, O(T N log N)); NaN rows are left out;
    distance inf and pair (-1, -1) with fewer than two."""
    from swarm_mav.live.status import closest_approach

    T = p.shape[0]
    dist, pair = np.full(T, np.inf), np.full((T, 2), -1, dtype=np.int64)
    for k in range(T):
        ok = np.flatnonzero(np.isfinite(p[k]).all(axis=1))
        close = closest_approach(p[k, ok])
        if close is not None:
            dist[k], pair[k] = close[0], (ok[close[1]], ok[close[2]])
    return dist, pair


def vehicle_errors(p: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(..., N) each vehicle's distance from the formation consensus (module docstring)."""
    e = np.asarray(p, dtype=float) - np.asarray(delta, dtype=float)
    return np.linalg.norm(e - np.nanmean(e, axis=-2, keepdims=True), axis=-1)


def worst_vehicles(p_last: np.ndarray, delta_last: np.ndarray, names: Sequence[str], k: int = 5
                   ) -> list[tuple[str, float]]:
    """The k vehicles furthest from the formation at the end, worst first: (name, metres)."""
    d = vehicle_errors(p_last, delta_last)
    order = np.argsort(-np.nan_to_num(d, nan=-1.0), kind="stable")[:k]
    return [(names[i], float(d[i])) for i in order]


def band(ax: Any, t: np.ndarray, y: np.ndarray, color: Any = "C0", label: str = "") -> None:
    """Median of y (T, M) over its M columns, the 25-75 and 5-95 percentile bands, the extremes."""
    lead = f"{label} " if label else ""
    for lo, hi, alpha in BANDS:
        ax.fill_between(t, np.nanpercentile(y, lo, axis=1), np.nanpercentile(y, hi, axis=1), color=color,
                        alpha=alpha, lw=0, label=f"{lead}{lo:g}-{hi:g} %")
    ax.plot(t, np.nanmedian(y, axis=1), color=color, lw=1.2, label=f"{lead}median")
    ax.plot(t, np.nanmax(y, axis=1), color=color, lw=0.7, ls="--", label=f"{lead}max")
    ax.plot(t, np.nanmin(y, axis=1), color=color, lw=0.7, ls=":", label=f"{lead}min")


def final_scatter(ax: Any, p: np.ndarray, delta: np.ndarray, names: Sequence[str], k: int = 5) -> None:
    """Start (grey) and end positions (coloured by each vehicle's final error), the centroid's
    path, and the k worst vehicles circled and named. East to the right, north up (NED)."""
    import matplotlib.pyplot as plt

    d = vehicle_errors(p[-1], delta[-1])
    ax.scatter(p[0, :, 1], p[0, :, 0], s=4, c="0.75", label="start")
    sc = ax.scatter(p[-1, :, 1], p[-1, :, 0], s=6, c=d, cmap="viridis", label="end")
    plt.colorbar(sc, ax=ax, label="final distance from the formation [m]")
    centroid = np.nanmean(p, axis=1)
    ax.plot(centroid[:, 1], centroid[:, 0], "k-", lw=1.0, label="centroid")
    for i in np.argsort(-np.nan_to_num(d, nan=-1.0), kind="stable")[:k]:
        ax.plot(p[-1, i, 1], p[-1, i, 0], "o", mfc="none", mec="r", ms=9)
        ax.annotate(names[i], (p[-1, i, 1], p[-1, i, 0]), textcoords="offset points", xytext=(6, 4),
                    fontsize=7, color="r")
    ax.legend(loc="best", fontsize=7, markerscale=2)
