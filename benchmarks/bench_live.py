"""What the live view costs the control loop: `run --lockstep` with `--live` and a subscribed
viewer, against the same run without `--live`, and without the live channels at all, at N = 6
and N = 100, all in the same run of this script.

    python benchmarks/bench_live.py [--sizes 6,100] [--seconds 6] [--repeats 1]

Each flight is `run_mission(..., RunOptions(lockstep=True))`, the exact path of
`swarm-mav run --lockstep` (embedded sitl-mock process, real UDP). Configurations:

- bare: the record without the live view's channels (the painter switched off here only);
- record: what `run` writes by default (the painter adds /swarm/scene, /status, /vehicles, /log);
- live: as record, plus `--live 127.0.0.1:PORT` and a viewer process subscribed to the channels
  docs/foxglove-layout.json draws (scene, status, vehicles, log), reading all it is sent;
- live-all: the same viewer subscribed to every channel the server advertises (per-vehicle
  telemetry, estimates, setpoints and raw MAVLink frames included): the worst case.

Tick cost: the coordinator process's CPU over the control phase (time.process_time: the control
loop, the recorder's writer thread and foxglove-sdk's server threads) per control tick, and the
control phase's wall time per tick. Ratios are against `record` (and `bare`) of the same size,
measured in the same run; the order of the configurations rotates between repeats.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import argparse
import io
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Self

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from swarm_mav.coordinator.loop import ControlLoop  # noqa: E402
from swarm_mav.coordinator.progress import Progress  # noqa: E402
from swarm_mav.coordinator.run import RunOptions, run_mission  # noqa: E402
from swarm_mav.live import painter as painter_module  # noqa: E402
from swarm_mav.mission import load_mission  # noqa: E402

CONFIGS = ("bare", "record", "live", "live-all")


def _mission(n: int, seconds: float, d: Path) -> Path:
    if n == 6:
        data = yaml.safe_load((REPO / "missions" / "paper_formation.yaml").read_text())
    else:  # a 10 x 10 grid (4 m) spreading to 5 m while flocking east, on a circulant graph
        data = yaml.safe_load((REPO / "missions" / "swarm24_circulant.yaml").read_text())
        side = round(n ** 0.5)
        data["name"] = f"grid{n}"
        data["vehicles"]["count"] = n
        data["vehicles"]["initial_positions"] = [[4.0 * (i % side), 4.0 * (i // side)] for i in range(n)]
        data["formation"] = {"type": "constant", "shape": {"kind": "grid", "spacing_m": 5.0, "columns": side}}
        data["reference"] = {"type": "constant", "velocity": [0.5, 0.0], "pins": [1, 26, 51, 76][: max(1, n // 25)]}
        data["safety"]["geofence_radius_m"] = 200.0
        data["safety"]["min_separation_m"] = 0.0  # slots are not matched to starts: paths cross
    data["duration_s"] = seconds
    path = d / f"n{n}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


_VIEWER = r"""
import json, sys, time
from websockets.sync.client import connect
url, which = sys.argv[1], sys.argv[2].split(",")
for _ in range(1200):  # until the run's server is up
    try:
        ws = connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], max_size=None)
        break
    except OSError:
        time.sleep(0.05)
n = size = 0
subscribed = set()
with ws:
    try:
        while True:
            frame = ws.recv()
            if isinstance(frame, bytes):
                n += 1
                size += len(frame)
                continue
            msg = json.loads(frame)
            if msg.get("op") != "advertise":
                continue
            new = [c["id"] for c in msg["channels"] if c["id"] not in subscribed
                   and (which == ["all"] or c["topic"] in which)]
            subscribed.update(new)
            if new:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c, "channelId": c} for c in new]}))
    except Exception:
        pass
print(json.dumps({"messages": n, "bytes": size}))
"""
LAYOUT_TOPICS = "/swarm/scene,/swarm/status,/swarm/vehicles,/log"


class _Meter:
    """Wraps ControlLoop.run (here only) to take this process's CPU over the control phase."""

    def __enter__(self) -> Self:
        self._orig, meter = ControlLoop.run, self
        self.cpu = 0.0

        def run(loop_self: ControlLoop) -> Any:
            c0 = time.process_time()
            try:
                return meter._orig(loop_self)
            finally:
                meter.cpu = time.process_time() - c0

        ControlLoop.run = run  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        ControlLoop.run = self._orig  # type: ignore[method-assign]


def fly(mission_path: Path, config: str) -> dict[str, float]:
    mission = load_mission(mission_path)
    viewer = None
    live = None
    real_painter = painter_module.LivePainter
    if config == "bare":
        painter_module.LivePainter = lambda setup, **kw: None  # type: ignore[assignment,misc]
    if config.startswith("live"):
        live = f"127.0.0.1:{_free_port()}"
        which = "all" if config == "live-all" else LAYOUT_TOPICS
        viewer = subprocess.Popen([sys.executable, "-c", _VIEWER, f"ws://{live}", which], stdout=subprocess.PIPE,
                                  text=True)
    try:
        with tempfile.TemporaryDirectory() as d, _Meter() as meter:
            opts = RunOptions(out_dir=Path(d), lockstep=True, mock_args=("--prearm-s=0",), figures=False,
                              live=live, live_wait_s=60.0 if live else 0.0)
            s = run_mission(mission, opts, progress=Progress(io.StringIO()))
            size = (Path(d) / "run.mcap").stat().st_size
    finally:
        painter_module.LivePainter = real_painter  # type: ignore[misc]
    if s.reason != "completed":
        raise SystemExit(f"run did not complete: {s.reason} {s.fault}")
    got = {"messages": 0, "bytes": 0}
    if viewer is not None:
        out, _ = viewer.communicate(timeout=60)
        got = json.loads(out.strip().splitlines()[-1])
    return {"ticks": s.ticks, "cpu_ms": 1e3 * meter.cpu / s.ticks, "wall_ms": 1e3 / s.achieved_rate_hz,
            "late": s.late_ticks, "record_mb": size / 1e6, "viewer_msgs": got["messages"],
            "viewer_mb": got["bytes"] / 1e6}


def writer_side(n: int, ticks: int, config: str) -> float:
    """The recorder alone, in this process, as `run` feeds it (column form above 32 vehicles):
    CPU ms per tick of writing one tick's records, with the painter and, for live*, the server
    and a viewer process. No flight, so no mock or control noise."""
    import numpy as np

    from swarm_mav.control.formation import ConstantFormation
    from swarm_mav.control.reference import ConstantReference
    from swarm_mav.live.painter import LivePainter, PainterSetup
    from swarm_mav.live.server import LiveServer
    from swarm_mav.record.writer import FlightRecorder, SetpointBatch

    rng = np.random.default_rng(1)
    ids = np.arange(1, n + 1)
    setup = PainterSetup(ids, ConstantFormation(rng.normal(size=(n, 2)) * 20), ConstantReference(np.array([0.5, 0.0])),
                         True, np.array([[i, (i + o) % n] for i in range(n) for o in (1, 2, 5)]), (200.0, 30.0))
    live = viewer = None
    if config.startswith("live"):
        live = LiveServer("127.0.0.1:0")
        viewer = subprocess.Popen([sys.executable, "-c", _VIEWER, live.url,
                                   "all" if config == "live-all" else LAYOUT_TOPICS], stdout=subprocess.PIPE, text=True)
    with tempfile.TemporaryDirectory() as d:
        rec = FlightRecorder(Path(d) / "w.mcap", "bench", drop_when_full=False, live=live,
                             painter=None if config == "bare" else LivePainter(setup))
        if live is not None:
            live.wait_for_subscriber(60)
        p = rng.normal(size=(n, 3)) * 20
        c0 = time.process_time()
        for k in range(ticks):
            t = 1_000_000_000 + k * 20_000_000
            p = p + rng.normal(size=(n, 3)) * 0.01
            rec.telemetry_batch(t, ids, time_boot_ms=20 * k, position_vehicle=p, position_mission=p, tick=k)
            rec.raw_batch("in", t, ids.tolist(), [bytes(62)] * n)
            rec.tick(t, k, ids, p_hat=p, v_hat=p * 0.1, phi=p[:, :2], theta=p[:, :2], theta_dot=p[:, :2],
                     u=p[:, :2], vd_hat=p[:, :2], setpoint=SetpointBatch(20 * k, 0x0C3F, 1, p, p, p), position=p,
                     t_s=k * 0.02)
        rec.close()
        cpu = time.process_time() - c0
    if live is not None:
        live.close()
        assert viewer is not None
        viewer.communicate(timeout=60)
    return 1e3 * cpu / ticks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="6,100")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--writer-only", action="store_true", help="only the writer-side table")
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    print("writer side alone (recorder + painter + server in this process, no flight): CPU ms per tick")
    for n in sizes:
        w = {c: min(writer_side(n, 250, c) for _ in range(max(args.repeats, 2))) for c in CONFIGS}
        print(f"  N = {n:4d}: " + ", ".join(f"{c} {w[c]:.3f} ({w[c] / w['record']:.2f}x)" for c in CONFIGS))
    if args.writer_only:
        return 0
    print(f"run --lockstep, {args.seconds:g} s missions, 50 Hz; per control tick: coordinator CPU and wall")
    with tempfile.TemporaryDirectory() as d:
        for n in sizes:
            path = _mission(n, args.seconds, Path(d))
            res: dict[str, list[dict[str, float]]] = {c: [] for c in CONFIGS}
            for r in range(args.repeats):
                for c in CONFIGS[r % len(CONFIGS):] + CONFIGS[: r % len(CONFIGS)]:
                    res[c].append(fly(path, c))
            best = {c: min(v, key=lambda x: x["cpu_ms"]) for c, v in res.items()}
            base = best["record"]
            print(f"\nN = {n}  ({base['ticks']} ticks)")
            print(f"  {'config':8s} {'CPU ms/tick':>12s} {'wall ms/tick':>13s} {'CPU vs record':>14s} "
                  f"{'wall vs record':>15s} {'late':>5s} {'record MB':>10s} {'viewer msgs':>12s} {'viewer MB':>10s}")
            for c in CONFIGS:
                b = best[c]
                print(f"  {c:8s} {b['cpu_ms']:12.3f} {b['wall_ms']:13.3f} {b['cpu_ms'] / base['cpu_ms']:14.2f} "
                      f"{b['wall_ms'] / base['wall_ms']:15.2f} {int(b['late']):5d} {b['record_mb']:10.2f} "
                      f"{int(b['viewer_msgs']):12d} {b['viewer_mb']:10.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
