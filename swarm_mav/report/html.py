"""One self-contained HTML page: figures inlined as base64 PNG, the mission, metrics and events."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["write_html"]

MAX_EVENTS = 2000

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
h1{font-size:1.5em} h2{font-size:1.15em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
pre{background:#f6f6f6;padding:.8em;overflow-x:auto;font-size:.85em}
table{border-collapse:collapse;font-size:.85em} td,th{border:1px solid #ddd;padding:.25em .5em;text-align:left}
.warn{background:#fff4d6;border-left:4px solid #e0a800;padding:.5em .8em;margin:.4em 0}
figure{margin:1em 0} img{max-width:100%}
"""


def _scalars(metrics: dict[str, Any], prefix: str = "") -> list[tuple[str, str]]:
    """Flatten the short, human-sized entries of metrics for the summary table."""
    rows: list[tuple[str, str]] = []
    for k, v in metrics.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and len(v) <= 40:
            rows += _scalars(v, key + ".")
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v) and len(v) <= 10:
            for i, x in enumerate(v):
                rows += _scalars(x, f"{key}[{i}].")
        elif isinstance(v, float):
            rows.append((key, f"{v:.6g}"))
        elif isinstance(v, (int, str, bool)) or v is None:
            rows.append((key, str(v)))
        elif isinstance(v, list) and len(v) <= 12 and all(not isinstance(x, (list, dict)) for x in v):
            rows.append((key, json.dumps(v)))
    return rows


def write_html(path: str | Path, *, title: str, mission_text: str, metrics: dict[str, Any],
               events: Sequence[dict[str, Any]], figures: Sequence[Path], warnings: Sequence[str]) -> Path:
    e = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
             f"<style>{_CSS}</style></head><body><h1>{e(title)}</h1>"]
    for w in warnings:
        parts.append(f"<div class='warn'>warning: {e(w)}</div>")
    parts.append("<h2>Summary</h2><table>")
    parts += [f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in _scalars(metrics)]
    parts.append("</table><h2>Figures</h2>")
    for fig in figures:
        data = base64.b64encode(Path(fig).read_bytes()).decode()
        parts.append(f"<figure><img alt='{e(fig.stem)}' src='data:image/png;base64,{data}'>"
                     f"<figcaption>{e(fig.name)}</figcaption></figure>")
    parts.append(f"<h2>Mission</h2><pre>{e(mission_text) or '(none)'}</pre>")
    parts.append(f"<h2>Events ({len(events)})</h2>"
                 "<table><tr><th>t [s]</th><th>kind</th><th>vehicle</th><th>text</th></tr>")
    for ev in list(events)[:MAX_EVENTS]:
        sysid = "" if ev.get("sysid") is None else str(ev["sysid"])
        parts.append(f"<tr><td>{ev.get('t_ns', 0) / 1e9:.3f}</td><td>{e(str(ev.get('kind', '')))}</td>"
                     f"<td>{e(sysid)}</td><td>{e(str(ev.get('text', '')))}</td></tr>")
    parts.append("</table>")
    if len(events) > MAX_EVENTS:
        parts.append(f"<p>... {len(events) - MAX_EVENTS} more events in the record.</p>")
    parts.append("</body></html>\n")
    out = Path(path)
    out.write_text("".join(parts), encoding="utf-8")
    return out
