"""One self-contained HTML page: figures inlined as base64 PNG, the mission, metrics and events."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from swarm_mav.vehicle_key import describe_vehicle

__all__ = ["verdict", "write_html"]

MAX_EVENTS = 2000

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
h1{font-size:1.5em} h2{font-size:1.15em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
pre{background:#f6f6f6;padding:.8em;overflow-x:auto;font-size:.85em}
table{border-collapse:collapse;font-size:.85em} td,th{border:1px solid #ddd;padding:.25em .5em;text-align:left}
.warn{background:#fff4d6;border-left:4px solid #e0a800;padding:.5em .8em;margin:.4em 0}
figure{margin:1em 0} img{max-width:100%} figcaption{font-size:.85em;color:#444}
.verdict{font-size:1.1em} td pre{margin:0;padding:0;background:none}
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


def _fmt_s(x: float | None) -> str:
    return "not reached" if x is None else f"{x:.2f} s"


def _count(n: int, one: str, many: str | None = None) -> str:
    return "" if n == 0 else f"{n} {one if n == 1 else (many or one + 's')}"


def _import_verdict(imp: dict[str, Any], comps: list[dict[str, Any]]) -> tuple[str, list[tuple[str, str]]]:
    """An imported log's verdict: how damaged it is, and how the position-only observer compares."""
    jumps, backs = imp.get("position_jumps") or [], imp.get("backward_steps") or []
    damage = [_count(len(jumps), "position jump"), _count(len(backs), "step back in time", "steps back in time"),
              _count(int(imp.get("reboots") or 0), "reboot"), _count(len(imp.get("gaps") or []), "gap"),
              "truncated" if imp.get("truncated") else ""]
    found = [d for d in damage if d]
    words = (f"Imported {imp.get('format', '')}: " + (", ".join(found) if found else "no damage found")
             + f"; {imp.get('corrupt_packets', 0)} corrupt packets")
    rows = [("positions", f"{imp.get('position_samples', 0)} from {imp.get('position_source', '')}, "
                          f"{imp.get('duration_s', 0):.1f} s"),
            ("autopilot velocity", imp.get("velocity_source") or f"none: {imp.get('velocity_absent_reason', '')}")]
    rows += [("largest position jump", f"{max(j[2] for j in jumps):.1f} m")] if jumps else []
    rows += [("truncated", str(imp["truncated"]))] if imp.get("truncated") else []
    for c in comps:
        h = c["horizontal_error_mps"]
        rows.append((f"observer vs autopilot, vehicle {c['sysid']} (horizontal)",
                     f"RMSE {h['rmse']:.3f}, median {h['median']:.3f}, 95th percentile {h['p95']:.3f} m/s; "
                     f"{len(c['observer_restarts_s'])} observer restarts"))
    return words + ".", rows


def verdict(metrics: dict[str, Any]) -> tuple[str, list[tuple[str, str]]]:
    """(one-sentence verdict, key figures) from metrics["key"] (see flight_report._key_figures)."""
    key = metrics.get("key")
    if not key and metrics.get("import"):
        return _import_verdict(metrics["import"], metrics.get("kalman_vs_autopilot") or [])
    if not key:
        return ("No formation data in this record: see the figures and the events below.", [])
    settle = key["settling_time_s"].get("0.01")
    final = key.get("final_formation_error_m")
    lost = key.get("lost_vehicles") or []
    ok = settle is not None and final is not None and final < 0.01 and not lost
    words = (f"The formation was reached: within 0.01 m from {settle:.2f} s" if ok else
             "The formation was not held: " + ("vehicles were lost" if lost else "the error ended above 0.01 m"))
    rows = [("settling to 0.01 m / 0.001 m", f"{_fmt_s(settle)} / {_fmt_s(key['settling_time_s'].get('0.001'))}"),
            ("formation error at the end", f"{final:.3g} m" if final is not None else "-"),
            ("steady error (last 10% of the flight, max)",
             f"{key['steady_formation_error_m']:.3g} m" if key.get("steady_formation_error_m") is not None else "-")]
    ca = key.get("closest_approach")
    if ca:
        limit = ca.get("min_separation_m")
        under = limit is not None and ca["distance_m"] < limit
        a, b = ca.get("vehicles") or [describe_vehicle(int(x)) for x in ca["sysids"]]
        rows.append(("closest approach", f"{ca['distance_m']:.3g} m, {a} and {b} "
                     f"at t = {ca['t_s']:.2f} s" + (f" (under min_separation_m {limit:g} m)" if under else "")))
        if under:
            words += f"; two vehicles came {ca['distance_m']:.2g} m close at {ca['t_s']:.1f} s"
    rows.append(("lost vehicles", ", ".join(describe_vehicle(int(s)) for s in lost) if lost else "none"))
    worst = key.get("worst_vehicles") or []
    if worst:
        rows.append(("furthest from the formation at the end",
                     ", ".join(f"{w['vehicle']} ({w['distance_from_formation_m']:.3g} m)" for w in worst)))
    return words + ".", rows


def _who(ev: dict[str, Any]) -> str:
    """The vehicle an event names ("sysid 3", "net 1 sysid 3"), or ""."""
    return "" if ev.get("sysid") is None else describe_vehicle(int(ev["sysid"]))


def _mode_table(events: Sequence[dict[str, Any]]) -> str:
    """Every mode change, one row per vehicle: its modes in order, with times."""
    per: dict[str, list[str]] = {}
    for ev in events:
        if ev.get("kind") == "mode":
            text = str(ev.get("text", ""))
            when = f"{ev.get('t_ns', 0) / 1e9:.1f} s"
            per.setdefault(_who(ev), []).append(f"{when}: {text.split(': ', 1)[-1]}")
    if not per:
        return ""
    e = html.escape
    n = sum(len(v) for v in per.values())
    rows = "".join(f"<tr><td>{e(k)}</td><td>{e('; '.join(v))}</td></tr>" for k, v in sorted(per.items()))
    return (f"<details><summary>Mode changes ({n}, every vehicle's arming, take-off, offboard and hold)</summary>"
            f"<table><tr><th>vehicle</th><th>modes (record time)</th></tr>{rows}</table></details>")


def write_html(path: str | Path, *, title: str, mission_text: str, metrics: dict[str, Any],
               events: Sequence[dict[str, Any]], figures: Sequence[Path], warnings: Sequence[str],
               captions: dict[str, str] | None = None) -> Path:
    """The page: verdict and key figures first, then the figures with captions, warnings, the
    mission, mode changes folded into one table, the other events, and every metric (folded)."""
    e = html.escape
    words, rows = verdict(metrics)
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
             f"<style>{_CSS}</style></head><body><h1>{e(title)}</h1>",
             f"<p class='verdict'><b>{e(words)}</b></p>"]
    if rows:
        parts.append("<table>" + "".join(f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in rows) + "</table>")
    for w in warnings:
        parts.append(f"<div class='warn'>warning: {e(w)}</div>")
    parts.append("<h2>Figures</h2>")
    for fig in figures:
        data = base64.b64encode(Path(fig).read_bytes()).decode()
        caption = (captions or {}).get(Path(fig).stem, Path(fig).name)
        parts.append(f"<figure><img alt='{e(fig.stem)}' src='data:image/png;base64,{data}'>"
                     f"<figcaption>{e(caption)}</figcaption></figure>")
    others = [ev for ev in events if ev.get("kind") != "mode"]
    parts.append(f"<h2>Events</h2>{_mode_table(events)}"
                 f"<details open><summary>Other events ({len(others)})</summary>"
                 "<table><tr><th>t [s]</th><th>kind</th><th>vehicle</th><th>text</th></tr>")
    for ev in others[:MAX_EVENTS]:
        sysid = _who(ev)
        parts.append(f"<tr><td>{ev.get('t_ns', 0) / 1e9:.3f}</td><td>{e(str(ev.get('kind', '')))}</td>"
                     f"<td>{e(sysid)}</td><td><pre>{e(str(ev.get('text', '')))}</pre></td></tr>")
    parts.append("</table></details>")
    if len(others) > MAX_EVENTS:
        parts.append(f"<p>... {len(others) - MAX_EVENTS} more events in the record.</p>")
    parts.append(f"<h2>Mission</h2><details><summary>mission YAML</summary>"
                 f"<pre>{e(mission_text) or '(none)'}</pre></details>")
    parts.append("<h2>All metrics</h2><details><summary>every scalar of metrics.json (versions, topics, "
                 "counts)</summary><table>")
    parts += [f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in _scalars(metrics)]
    parts.append("</table></details></body></html>\n")
    out = Path(path)
    out.write_text("".join(parts), encoding="utf-8")
    return out
