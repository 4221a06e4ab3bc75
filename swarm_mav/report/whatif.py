"""`replay --mission OTHER`: metrics.json and figures of an open-loop what-if, recorded against
replayed setpoints and estimates."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mav.flight import Tick
from swarm_mav.replay.load import ReplayInput
from swarm_mav.report.metrics import write_metrics

__all__ = ["whatif_report"]


def _grid(inp: ReplayInput, replayed: Sequence[Tick]) -> dict[str, np.ndarray]:
    """(K, N, 3) arrays over the replayed ticks, NaN where a vehicle is out of the formation:
    recorded and replayed acceleration / velocity setpoints and estimates."""
    N = inp.start.sysids.size
    pos = {int(s): i for i, s in enumerate(inp.start.sysids)}
    K = len(replayed)
    g = {k: np.full((K, N, 3), np.nan) for k in ("acc_rec", "acc_rep", "vel_rec", "vel_rep",
                                                 "vhat_rec", "vhat_rep", "phat_rec", "phat_rep")}
    g["t"] = np.array([rt.t_s for rt in replayed])
    g["saturated"] = np.zeros((K, N), dtype=bool)
    for j, rt in enumerate(replayed):
        t = inp.ticks[j]
        rows = np.array([pos[int(s)] for s in t.active], dtype=np.int64)
        g["acc_rec"][j, rows] = t.setpoint["acceleration"]
        g["vel_rec"][j, rows] = t.setpoint["velocity"]
        if "v_hat" in t.estimate:
            g["vhat_rec"][j, rows] = t.estimate["v_hat"]
            g["phat_rec"][j, rows] = t.estimate["p_hat"]
        a = rt.command.active
        g["acc_rep"][j, a] = rt.command.acceleration[a]
        g["vel_rep"][j, a] = rt.command.velocity[a]
        g["vhat_rep"][j, a] = rt.command.v_hat[a]
        g["phat_rep"][j, a] = rt.command.p_hat[a]
        g["saturated"][j] = rt.command.saturated
    return g


def _diff_stats(rec: np.ndarray, rep: np.ndarray, sysids: np.ndarray) -> dict[str, Any]:
    d = np.linalg.norm(rec - rep, axis=-1)  # (K, N)
    ok = np.isfinite(d)
    if not ok.any():
        return {"rms_difference": None, "max_difference": None}

    def peak(a: np.ndarray) -> float | None:
        n = np.linalg.norm(a, axis=-1)
        return float(np.nanmax(n)) if np.isfinite(n).any() else None

    return {
        "rms_difference": float(np.sqrt(np.mean(d[ok] ** 2))),
        "max_difference": float(d[ok].max()),
        "per_vehicle_rms_difference": {int(s): float(np.sqrt(np.mean(d[ok[:, i], i] ** 2))) if ok[:, i].any() else None
                                       for i, s in enumerate(sysids)},
        "recorded_peak": peak(rec), "replayed_peak": peak(rep),
    }


def whatif_report(inp: ReplayInput, replayed: Sequence[Tick], out_dir: str | Path, *,
                  recorded_name: str, whatif_name: str, warnings: Sequence[str] = (),
                  figures: bool = True) -> dict[str, Any]:
    """metrics.json and figures comparing recorded with replayed setpoints and estimates."""
    out = Path(out_dir)
    g = _grid(inp, replayed)
    sysids = inp.start.sysids
    metrics: dict[str, Any] = {
        "record": str(inp.path), "recorded_mission": recorded_name, "whatif_mission": whatif_name,
        "open_loop": True,
        "note": ("open loop: the replayed commands never reach the vehicles, the positions are the recorded "
                 "ones; differences say what the other mission would have commanded on the same telemetry"),
        "ticks": len(replayed), "vehicles": sysids.tolist(),
        "duration_s": float(g["t"][-1] - g["t"][0]) if len(replayed) else 0.0,
        "acceleration_setpoint_mps2": _diff_stats(g["acc_rec"], g["acc_rep"], sysids),
        "velocity_setpoint_mps": _diff_stats(g["vel_rec"], g["vel_rep"], sysids),
        "velocity_estimate_mps": _diff_stats(g["vhat_rec"], g["vhat_rep"], sysids),
        "position_estimate_m": _diff_stats(g["phat_rec"], g["phat_rep"], sysids),
        "replayed_saturated_fraction": float(g["saturated"].mean()) if len(replayed) else 0.0,
        "warnings": list(warnings),
    }
    paths: list[str] = []
    if figures and len(replayed):
        paths = [p.name for p in _whatif_figures(out, g, sysids, recorded_name, whatif_name)]
    metrics["figures"] = paths
    write_metrics(out, metrics)
    return metrics


def _whatif_figures(out: Path, g: dict[str, np.ndarray], sysids: np.ndarray, rec_name: str,
                    rep_name: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = g["t"]
    axes_names = ("north", "east", "down")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    paths = []
    for key, fname, label in (("acc", "setpoints_acceleration.png", "acceleration setpoint (m/s²)"),
                              ("vel", "setpoints_velocity.png", "velocity setpoint (m/s)"),
                              ("vhat", "estimates_velocity.png", "velocity estimate v̂ (m/s)")):
        rec, rep = g[f"{key}_rec"], g[f"{key}_rep"]
        if not (np.isfinite(rec).any() or np.isfinite(rep).any()):
            continue
        if not (np.nan_to_num(rec).any() or np.nan_to_num(rep).any()):
            continue  # e.g. velocity setpoints in acceleration mode: all zero
        fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        for a, ax in enumerate(axs):
            for i, s in enumerate(sysids):
                c = colours[i % len(colours)]
                ax.plot(t, rec[:, i, a], color=c, lw=1.0, label=f"{s} recorded" if a == 0 else None)
                ax.plot(t, rep[:, i, a], color=c, lw=1.0, ls="--", label=f"{s} replayed" if a == 0 else None)
            ax.set_ylabel(f"{axes_names[a]}")
            ax.grid(alpha=0.3)
        axs[0].set_title(f"{label}: recorded ({rec_name}, solid) vs replayed ({rep_name}, dashed)")
        axs[-1].set_xlabel("mission time (s)")
        if len(sysids) <= 12:
            axs[0].legend(ncol=4, fontsize=7)
        fig.tight_layout()
        path = out / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
