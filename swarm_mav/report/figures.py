"""PNG figures in the style of the paper's Figs. 3-10, from recorded arrays (simulate, report).

Import this module only where figures are wanted: it loads matplotlib with the Agg backend.
Inputs are the arrays of `swarm_mav.report.metrics` (t : (T,), p, v_hat, delta, vd_hat : (T, N, n), v_d : (T, n)).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["make_figures"]

AXES = ("x (north)", "y (east)", "z (down)")


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def make_figures(out_dir: str | Path, t: np.ndarray, p: np.ndarray, v: np.ndarray, v_hat: np.ndarray,
                 delta: np.ndarray, v_d: np.ndarray, vd_hat: np.ndarray | None = None,
                 edges: Sequence[tuple[int, int]] = (), title: str = "") -> list[Path]:
    """Write the figures into out_dir and return their paths.

    velocity_estimate_error.png (Figs. 3, 7: ||e_v|| per axis over vehicles), formation_error.png
    (Fig. 4: p_ij - delta_ij per axis along the graph's edges, and the max norm), estimated_velocities.png
    (Figs. 5, 9), trajectories.png (Figs. 6, 10: plane, start o, end square) and, under partial
    information, reference_estimates.png (Fig. 8).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    T, N, n = p.shape
    paths: list[Path] = []
    suffix = f" — {title}" if title else ""

    ev = np.linalg.norm(v_hat - v, axis=1)  # (T, n)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for a in range(n):
        ax.plot(t, ev[:, a], label=f"$\\|e_{{v{'xyz'[a]}}}\\|$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("velocity-estimate error [m/s]")
    ax.set_title("Velocity-estimate error norms" + suffix)
    ax.legend()
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out / "velocity_estimate_error.png"))

    e = p - delta
    pairs = list(edges)[:30] or [(i, (i - 1) % N) for i in range(N)][:30]
    fig, axs = plt.subplots(n + 1, 1, figsize=(7, 2.2 * (n + 1)), sharex=True)
    for a in range(n):
        for i, j in pairs:
            axs[a].plot(t, e[:, i, a] - e[:, j, a], lw=0.9)
        axs[a].set_ylabel(f"{AXES[a]} [m]")
        axs[a].grid(alpha=0.3)
    axs[0].set_title("Formation errors $p_{ij} - \\delta_{ij}$ along the graph's edges" + suffix)
    diam = np.array([np.max(np.linalg.norm(et[:, None] - et[None], axis=-1)) for et in e])
    axs[n].semilogy(t, np.maximum(diam, 1e-16), color="k")
    axs[n].set_ylabel("max$_{ij}$ norm [m]")
    axs[n].set_xlabel("t [s]")
    axs[n].grid(alpha=0.3, which="both")
    paths.append(_save(fig, out / "formation_error.png"))

    fig, axs = plt.subplots(n, 1, figsize=(7, 2.4 * n), sharex=True)
    for a in range(n):
        for i in range(min(N, 30)):
            axs[a].plot(t, v_hat[:, i, a], lw=0.9)
        axs[a].set_ylabel(f"$\\hat v$ {AXES[a]} [m/s]")
        axs[a].grid(alpha=0.3)
    axs[0].set_title("Estimated velocities" + suffix)
    axs[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "estimated_velocities.png"))

    fig, ax = plt.subplots(figsize=(6.5, 6))
    # mission frame is NED: plot east to the right, north up
    for i in range(N):
        line, = ax.plot(p[:, i, 1], p[:, i, 0], lw=0.9)
        ax.plot(p[0, i, 1], p[0, i, 0], "o", color=line.get_color(), ms=5)
        ax.plot(p[-1, i, 1], p[-1, i, 0], "s", color=line.get_color(), ms=6)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Trajectories (o start, ■ end)" + suffix)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out / "trajectories.png"))

    if vd_hat is not None:
        fig, axs = plt.subplots(n, 1, figsize=(7, 2.4 * n), sharex=True)
        for a in range(n):
            for i in range(min(N, 30)):
                axs[a].plot(t, vd_hat[:, i, a], lw=0.9)
            axs[a].plot(t, v_d[:, a], "k--", lw=1.2, label="$v_d$")
            axs[a].set_ylabel(f"$\\hat v^d$ {AXES[a]} [m/s]")
            axs[a].grid(alpha=0.3)
            axs[a].legend(loc="upper right")
        axs[0].set_title("Reference-velocity estimates (24)" + suffix)
        axs[-1].set_xlabel("t [s]")
        paths.append(_save(fig, out / "reference_estimates.png"))
    return paths
