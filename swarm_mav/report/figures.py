"""PNG figures in the style of the paper's Figs. 3-10, from recorded arrays (simulate, run, report).

Import this module only where figures are wanted: it loads matplotlib with the Agg backend.
Inputs are the arrays of `swarm_mav.report.metrics` (t : (T,), p, v_hat, delta, vd_hat : (T, N, n),
v_d : (T, n)). Every vehicle keeps one colour in every figure, and a legend names it (above
MANY_VEHICLES, percentile bands over the fleet replace the per-vehicle lines); events
(shape changes and changes of v_d, found from delta and v_d themselves, plus whatever the caller
passes: lost vehicles, failsafes, separation warnings) are marked on every time axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from swarm_mav.report.metrics import formation_error  # noqa: E402
from swarm_mav.report.swarm_figures import MANY_VEHICLES, band, final_scatter  # noqa: E402

__all__ = ["make_figures", "schedule_events", "separation_figure", "CAPTIONS"]

AXES = ("x (north)", "y (east)", "z (down)")
MAX_LINES = 30  # vehicles / edges drawn per panel; a larger fleet is sampled
LEGEND_MAX = 12  # vehicles named in a legend

CAPTIONS = {
    "separation": "Closest approach: the smallest distance between any two vehicles at each time, with "
                  "safety.min_separation_m dashed; orange marks the ticks (left) and places (right) where the "
                  "safety filter changed a command.",
    "formation_error": "Formation error. Top panels: the offset error p_i - p_j - (delta_i - delta_j) along "
                       "each edge of the communication graph (i listens to j), per axis; it goes to zero "
                       "when every vehicle holds its place. Bottom: the largest error between any two "
                       "vehicles, on a log scale. Dashed lines mark shape changes, changes of the flock "
                       "velocity v_d and flight events.",
    "velocity_estimate_error": "Velocity-estimate error: the norm over vehicles of v_hat - v per axis "
                               "(the paper's Fig. 3). The observer starts from zero, so it peaks early "
                               "and decays at the observer's rate.",
    "estimated_velocities": "Each vehicle's estimated velocity v_hat, per axis: what the inner loop of "
                            "the controller uses instead of a measured velocity.",
    "trajectories": "Paths in the horizontal plane (north up, east right): circle at the start, square "
                    "at the end, one colour per vehicle. Above 40 vehicles: start (grey) and end positions, "
                    "coloured by each vehicle's final distance from the formation, the centroid's path, and "
                    "the five worst vehicles circled and named.",
    "reference_estimates": "Each vehicle's estimate of the flock velocity v_d (distributed observer): "
                           "only the pinned vehicles are told v_d (dashed black); the others learn it "
                           "from their neighbours.",
}


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _colours(n_vehicles: int) -> list[Any]:
    cmap = plt.get_cmap("tab10" if n_vehicles <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n_vehicles)]


def _peaks(t: np.ndarray, rate: np.ndarray) -> list[float]:
    """Times of the local maxima of `rate` above 10% of its largest value (and not ~0)."""
    if rate.size < 3 or not np.isfinite(rate).all() or rate.max() < 1e-6:
        return []
    top = 0.1 * rate.max()
    k = np.flatnonzero((rate[1:-1] >= rate[:-2]) & (rate[1:-1] > rate[2:]) & (rate[1:-1] > top)) + 1
    return [float(t[i]) for i in k]


def schedule_events(t: np.ndarray, delta: np.ndarray, v_d: np.ndarray) -> list[tuple[float, str]]:
    """(time, label) of the mission's own changes: where the formation offsets move fastest (a
    shape change) and where v_d changes fastest."""
    if t.size < 3:
        return []
    shape_rate = np.linalg.norm(np.gradient(delta, t, axis=0), axis=-1).max(axis=1)
    vd_rate = np.linalg.norm(np.gradient(v_d, t, axis=0), axis=-1)
    return ([(x, "shape change") for x in _peaks(t, shape_rate)]
            + [(x, "v_d changes") for x in _peaks(t, vd_rate)])


def _mark(axs: Sequence[plt.Axes], events: Sequence[tuple[float, str]]) -> None:
    """Dashed vertical lines at the events, labelled once at the top of the first panel."""
    for k, (x, label) in enumerate(events[:20]):
        for ax in axs:
            ax.axvline(x, color="0.45", ls="--", lw=0.8, zorder=0)
        axs[0].annotate(label, (x, 1.0), xycoords=("data", "axes fraction"), xytext=(2, 2 + 9 * (k % 3)),
                        textcoords="offset points", fontsize=7, color="0.3", va="bottom")
    if len(events):  # the labels sit above the first panel: lift its title (set before) over them
        axs[0].set_title(axs[0].get_title(), pad=8 + 9 * min(3, len(events)))


def _vehicle_legend(ax: plt.Axes, names: Sequence[str], colours: Sequence[Any],
                    extra: str | None = None) -> None:
    """Name each vehicle's colour (the first LEGEND_MAX), plus one dashed black `extra` line."""
    from matplotlib.lines import Line2D

    shown = list(range(min(len(names), LEGEND_MAX)))
    handles = [Line2D([], [], color=colours[i], lw=1.5) for i in shown]
    labels = [names[i] for i in shown]
    if len(names) > LEGEND_MAX:
        labels[-1] = f"{labels[-1]} … ({len(names)} in all)"
    if extra is not None:
        handles.append(Line2D([], [], color="k", ls="--", lw=1.2))
        labels.append(extra)
    ax.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)


def _per_vehicle(out: Path, name: str, t: np.ndarray, x: np.ndarray, ylabel: str, title: str,
                 names: Sequence[str], colours: Sequence[Any],
                 events: Sequence[tuple[float, str]], reference: np.ndarray | None = None) -> Path:
    T, N, n = x.shape
    fig, axs = plt.subplots(n, 1, figsize=(8, 2.4 * n), sharex=True, squeeze=False)
    axs = axs[:, 0]
    for a in range(n):
        if N > MANY_VEHICLES:  # percentile bands over the fleet, not N lines
            band(axs[a], t, x[:, :, a], label=f"{N} vehicles" if a == 0 else "")
        else:
            for i in range(min(N, MAX_LINES)):
                axs[a].plot(t, x[:, i, a], lw=0.9, color=colours[i])
        if reference is not None:
            axs[a].plot(t, reference[:, a], "k--", lw=1.2)
        axs[a].set_ylabel(f"{ylabel} {AXES[a]}")
        axs[a].grid(alpha=0.3)
    axs[0].set_title(title)
    _mark(list(axs), events)
    if N > MANY_VEHICLES:
        if reference is not None:
            axs[0].plot([], [], "k--", lw=1.2, label="v_d (told to the pinned vehicles)")
        axs[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    else:
        _vehicle_legend(axs[0], names, colours, None if reference is None else "v_d (told to the pinned vehicles)")
    axs[-1].set_xlabel("t [s]")
    return _save(fig, out / f"{name}.png")


def _formation(out: Path, t: np.ndarray, e: np.ndarray, pairs: list[tuple[int, int]], names: Sequence[str],
               colours: Sequence[Any], events: Sequence[tuple[float, str]], suffix: str) -> Path:
    T, N, n = e.shape
    fig, axs = plt.subplots(n + 1, 1, figsize=(8, 2.2 * (n + 1)), sharex=True)
    many = N > MANY_VEHICLES
    ij = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    for a in range(n):
        if many:  # every edge, as percentile bands
            band(axs[a], t, e[:, ij[:, 0], a] - e[:, ij[:, 1], a], label=f"{len(ij)} edges" if a == 0 else "")
        for i, j in ([] if many else pairs):
            axs[a].plot(t, e[:, i, a] - e[:, j, a], lw=0.9, color=colours[i],
                        label=f"{names[i]} ← {names[j]}" if a == 0 else None)
        axs[a].set_ylabel(f"{AXES[a]} [m]")
        axs[a].grid(alpha=0.3)
    if many:
        axs[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    elif len(pairs) <= LEGEND_MAX:
        axs[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, title="edge",
                      title_fontsize=7)
    axs[0].set_title("Formation error along each graph edge, $p_i - p_j - (\\delta_i - \\delta_j)$" + suffix)
    diam = formation_error(e, np.zeros_like(e))  # the diameter, from the convex hull at large N
    axs[n].semilogy(t, np.maximum(diam, 1e-16), color="k")
    axs[n].set_ylabel("largest error\nbetween two vehicles [m]")
    axs[n].set_xlabel("t [s]")
    axs[n].grid(alpha=0.3, which="both")
    _mark(list(axs), events)
    return _save(fig, out / "formation_error.png")


def _trajectories(out: Path, p: np.ndarray, names: Sequence[str], colours: Sequence[Any],
                  suffix: str, delta: np.ndarray) -> Path:
    N = p.shape[1]
    fig, ax = plt.subplots(figsize=(7.5, 6))
    if N > MANY_VEHICLES:  # a scatter of start and end, the worst vehicles named
        final_scatter(ax, p, delta, names)
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"Start and end of {N} vehicles (5 worst circled)" + suffix)
        ax.grid(alpha=0.3)
        return _save(fig, out / "trajectories.png")
    # mission frame is NED: plot east to the right, north up
    for i in range(N):
        ax.plot(p[:, i, 1], p[:, i, 0], lw=0.9, color=colours[i])
        ax.plot(p[0, i, 1], p[0, i, 0], "o", color=colours[i], ms=5)
        ax.plot(p[-1, i, 1], p[-1, i, 0], "s", color=colours[i], ms=6)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Trajectories (● start, ■ end)" + suffix)
    ax.grid(alpha=0.3)
    _vehicle_legend(ax, names, colours)
    return _save(fig, out / "trajectories.png")


def make_figures(out_dir: str | Path, t: np.ndarray, p: np.ndarray, v: np.ndarray, v_hat: np.ndarray,
                 delta: np.ndarray, v_d: np.ndarray, vd_hat: np.ndarray | None = None,
                 edges: Sequence[tuple[int, int]] = (), title: str = "", *,
                 names: Sequence[str] | None = None, events: Sequence[tuple[float, str]] = (),
                 min_separation_m: float | None = None,
                 acted: Sequence[tuple[float, np.ndarray]] = ()) -> list[Path]:
    """Write the figures into out_dir and return their paths (captions: `CAPTIONS[path.stem]`).

    velocity_estimate_error.png (Figs. 3, 7), formation_error.png (Fig. 4), estimated_velocities.png
    (Figs. 5, 9), trajectories.png (Figs. 6, 10) and, under partial information,
    reference_estimates.png (Fig. 8). names : (N,) vehicle labels (default "vehicle 1"...);
    events : (time s, label) marked on the time axes, besides the mission's own shape and v_d changes.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    T, N, n = p.shape
    names = list(names) if names is not None else [f"vehicle {i + 1}" for i in range(N)]
    colours = _colours(N)
    marks = sorted(schedule_events(t, delta, v_d) + list(events))
    suffix = f" — {title}" if title else ""
    paths: list[Path] = []

    ev = np.linalg.norm(v_hat - v, axis=1)  # (T, n)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for a in range(n):
        ax.plot(t, ev[:, a], label=f"$\\|e_{{v{'xyz'[a]}}}\\|$, {AXES[a]}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("velocity-estimate error [m/s]")
    ax.set_title("Velocity-estimate error, norm over vehicles" + suffix)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _mark([ax], marks)
    paths.append(_save(fig, out / "velocity_estimate_error.png"))

    shown = None if N > MANY_VEHICLES else MAX_LINES  # bands use every edge
    pairs = list(edges)[:shown] or [(i, (i - 1) % N) for i in range(N)][:shown]
    paths.append(_formation(out, t, p - delta, pairs, names, colours, marks, suffix))
    paths.append(_per_vehicle(out, "estimated_velocities", t, v_hat, "$\\hat v$ [m/s]",
                              "Estimated velocities" + suffix, names, colours, marks))
    paths.append(_trajectories(out, p, names, colours, suffix, delta))
    if vd_hat is not None:
        paths.append(_per_vehicle(out, "reference_estimates", t, vd_hat, "$\\hat v^d$ [m/s]",
                                  "Flock-velocity estimates, distributed observer" + suffix, names, colours,
                                  marks, reference=v_d))
    if N >= 2:  # separation.png: the closest pair against min_separation_m, where the safety filter acted
        paths.append(separation_figure(out, t, p, min_separation_m, acted, title))
    return paths


def separation_figure(out_dir: str | Path, t: np.ndarray, p: np.ndarray, min_separation_m: float | None,
                      acted: Sequence[tuple[float, np.ndarray]] = (), title: str = "") -> Path:
    """separation.png: the closest pair over time with min_separation_m drawn, the ticks where the
    safety filter acted marked below it; and, in the plane, where it acted. p : (T, N, n);
    acted : (t_s, positions (k, >= 2) of the vehicles it changed) per tick where it acted."""
    from swarm_mav.safety import min_separation

    sep = np.array([min_separation(pk) for pk in p])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    ax.plot(t, sep, lw=1.0, label="closest pair")
    if min_separation_m is not None:
        ax.axhline(min_separation_m, color="r", ls="--", lw=1.0, label=f"min_separation_m = {min_separation_m:g}")
    if len(acted):
        ta = np.array([a[0] for a in acted])
        ax.plot(ta, np.zeros_like(ta), "|", color="tab:orange", ms=8, label="filter acted")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("closest approach [m]")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    ax.set_title("Closest approach" + (f" — {title}" if title else ""))
    for i in range(p.shape[1]):
        bx.plot(p[:, i, 1], p[:, i, 0], lw=0.6, color="0.7")
    if len(acted):
        where = np.concatenate([np.asarray(a[1])[:, :2] for a in acted])
        bx.plot(where[:, 1], where[:, 0], ".", ms=2, color="tab:orange", label="filter acted")
        bx.legend(loc="upper right")
    bx.set_xlabel("east [m]")
    bx.set_ylabel("north [m]")
    bx.set_aspect("equal", adjustable="datalim")
    bx.set_title("Where the safety filter acted")
    bx.grid(alpha=0.3)
    return _save(fig, Path(out_dir) / "separation.png")
