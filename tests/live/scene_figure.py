"""Draw a record's scene from its foxglove.SceneUpdate messages alone (matplotlib, top view).

    python tests/live/scene_figure.py RUN.mcap OUT.png

The first and the last /swarm/scene message of the record, decoded with the schema foxglove-sdk
ships (not with swarm-mav's code), side by side: each vehicle's arrow tip and label, its slot
ghost, its trail, the graph's edges, the geofence ring and any active safety pair. East right,
north up, like the trajectories figure, so the two can be compared by eye.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from fox_schemas import decode_protobuf, to_dict
from mcap.reader import make_reader

SCENE_TOPIC = "/swarm/scene"


def scene_messages(path: str | Path) -> list[tuple[int, dict[str, Any]]]:
    """(log time, decoded SceneUpdate) of every /swarm/scene message, in log-time order."""
    out = []
    with open(path, "rb") as f:
        for schema, _, msg in make_reader(f).iter_messages(topics=[SCENE_TOPIC], log_time_order=True):
            assert schema is not None and schema.name == "foxglove.SceneUpdate"
            out.append((msg.log_time, to_dict(decode_protobuf(schema.name, msg.data))))
    return out


def _xy(points: list[dict[str, float]]) -> tuple[list[float], list[float]]:
    return [p.get("x", 0.0) for p in points], [p.get("y", 0.0) for p in points]


def _rgba(c: dict[str, float]) -> tuple[float, float, float, float]:
    return (c.get("r", 0.0), c.get("g", 0.0), c.get("b", 0.0), c.get("a", 0.0))


def draw(ax: Any, update: dict[str, Any], fence: bool = False) -> None:
    """One SceneUpdate on a matplotlib axis (ENU x east, y north)."""
    for e in update.get("entities", []):
        eid = e["id"]
        for line in e.get("lines", []):
            xs, ys = _xy(line.get("points", []))
            if eid == "geofence" and not fence:
                continue
            if line.get("type") == "LINE_LIST":
                for k in range(0, len(xs) - 1, 2):
                    ax.plot(xs[k:k + 2], ys[k:k + 2], color=_rgba(line["color"]), lw=0.8 if eid == "graph" else 2.5)
            else:
                ax.plot(xs, ys, color=_rgba(line["color"]), lw=1.2)
        for s in e.get("spheres", []):
            p = s["pose"]["position"]
            ax.plot(p.get("x", 0.0), p.get("y", 0.0), "o", ms=11, mfc=_rgba(s["color"]), mec="none")
        for a in e.get("arrows", []):
            p, q = a["pose"]["position"], a["pose"]["orientation"]
            z, w = q.get("z", 0.0), q.get("w", 1.0)
            cos_y, sin_y = w * w - z * z, 2 * w * z  # yaw about ENU z
            L = a.get("shaft_length", 0.0) + a.get("head_length", 0.0)
            ax.annotate("", xy=(p.get("x", 0.0) + L * cos_y, p.get("y", 0.0) + L * sin_y),
                        xytext=(p.get("x", 0.0), p.get("y", 0.0)),
                        arrowprops={"arrowstyle": "-|>", "color": _rgba(a["color"]), "lw": 1.5})
        for t in e.get("texts", []):
            p = t["pose"]["position"]
            ax.annotate(t["text"], (p.get("x", 0.0), p.get("y", 0.0)), textcoords="offset points",
                        xytext=(4, 4), fontsize=8)


def render(record: str | Path, out: str | Path) -> list[tuple[int, dict[str, Any]]]:
    scenes = scene_messages(record)
    if not scenes:
        raise SystemExit(f"{record}: no {SCENE_TOPIC} messages")
    fig, axs = plt.subplots(1, 2, figsize=(12, 5.8))
    for ax, (t_ns, update), name in zip(axs, (scenes[0], scenes[-1]), ("first", "last"), strict=True):
        draw(ax, update)
        ax.set_title(f"{name} scene, log time {t_ns / 1e9:.1f} s")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{Path(record).name}: /swarm/scene (foxglove.SceneUpdate) — arrows: vehicles, "
                 "discs: slots, lines: trails and graph edges")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return scenes


if __name__ == "__main__":
    render(sys.argv[1], sys.argv[2])
