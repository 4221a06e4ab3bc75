"""The record's writer side alone, fed the exact items a real `run --lockstep` sent it.

    python benchmarks/bench_writer.py --capture OUT.items [--mission missions/paper_flocking.yaml]
        [--duration S]
    python benchmarks/bench_writer.py OUT.items [--repeats 3] [--profile] [--compression lz4]

--capture flies the mission through `run_mission(..., RunOptions(lockstep=True))` (the path of
`swarm-mav run --lockstep`, embedded mock, real UDP) and keeps every batch the recorder's producer
pickled for its writer child, in order, with the mission text (the shared ring off, so that each
batch holds its arrays). It also prints the producer's cost:
the control loop's thread CPU inside the recorder's calls (RunRecorder: samples, raw frames, ticks,
events) per control tick.

Given a capture, it does what the writer child does with those bytes (unpickle each batch, write
each item through `McapSink` with the mission's live painter, finish the file) and prints the CPU
per control tick (time.process_time of this one process, so other load on the machine counts only
through caches), the file size and, with --profile, the top functions. The items are the same for
every configuration and every commit that reads the same item format, so two trees compare
side by side on the same input.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import argparse
import cProfile
import io
import pickle
import pstats
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from swarm_mav.coordinator import recording  # noqa: E402
from swarm_mav.record import child as writer_module  # noqa: E402  (the writer process's pickling)


def capture(mission_path: Path, out: Path, duration_s: float | None) -> None:
    import re

    from swarm_mav.coordinator.progress import Progress
    from swarm_mav.coordinator.run import RunOptions, run_mission
    from swarm_mav.mission import load_mission

    if duration_s is not None:  # a copy beside it (the embedded mock reads the mission file too)
        text = re.sub(r"^duration_s: .*$", f"duration_s: {duration_s:g}", mission_path.read_text(), flags=re.M)
        mission_path = out.with_suffix(".yaml")
        mission_path.write_text(text)
    mission = load_mission(mission_path)
    batches: list[bytes] = []
    orig_pickle = writer_module._pickle_items

    def keep(items: list[Any]) -> bytes:
        data = orig_pickle(items)
        batches.append(data)
        return data

    spent, depth = [0.0], [0]
    by_call: dict[str, float] = {}

    def timed(fn: Any) -> Any:  # the formation phase only (control started), outermost calls only
        def wrapper(self: Any, *a: Any, **k: Any) -> Any:
            if depth[0] or self.control_start_ns is None:
                return fn(self, *a, **k)
            depth[0] += 1
            t0 = time.thread_time()
            try:
                return fn(self, *a, **k)
            finally:
                dt = time.thread_time() - t0
                spent[0] += dt
                by_call[fn.__name__] = by_call.get(fn.__name__, 0.0) + dt
                depth[0] -= 1
        return wrapper

    names = ("on_frame", "on_positions", "flush_raw", "event", "tick")
    saved = {n: getattr(recording.RunRecorder, n) for n in names}
    writer_module._pickle_items = keep  # type: ignore[assignment]
    ring, writer_module.RING_BYTES = writer_module.RING_BYTES, 0  # every array through the socket: kept whole
    for n in names:
        setattr(recording.RunRecorder, n, timed(saved[n]))
    try:
        with tempfile.TemporaryDirectory() as d:
            s = run_mission(mission, RunOptions(out_dir=Path(d), lockstep=True, mock_args=("--prearm-s=0",),
                                                figures=False), progress=Progress(io.StringIO()))
    finally:
        writer_module._pickle_items = orig_pickle  # type: ignore[assignment]
        writer_module.RING_BYTES = ring
        for n in names:
            setattr(recording.RunRecorder, n, saved[n])
    with open(out, "wb") as f:
        pickle.dump({"mission_text": mission.text, "batches": batches, "ticks": s.ticks}, f, protocol=5)
    print(f"captured {len(batches)} batches, {sum(map(len, batches)) / 1e6:.1f} MB, {s.ticks} ticks "
          f"({s.reason}); producer (RunRecorder calls, loop thread CPU, formation phase) "
          f"{1e6 * spent[0] / max(s.ticks, 1):.0f} us per control tick ("
          + ", ".join(f"{name} {1e6 * v / max(s.ticks, 1):.0f}" for name, v in by_call.items())
          + f"); load {os.getloadavg()[0]:.2f}")


class _Unpickler(pickle.Unpickler):
    """Reads captures made before the writer process moved to record/child.py."""

    def find_class(self, module: str, name: str) -> Any:
        if module == "swarm_mav.record.writer" and name == "_nd":
            module = "swarm_mav.record.child"
        return super().find_class(module, name)


def _loads(data: bytes) -> Any:
    return _Unpickler(io.BytesIO(data)).load()


def write_capture(cap: dict[str, Any], compression: str, path: Path, *, per_vehicle_max: int = 32,
                  painter_on: bool = True, prof: cProfile.Profile | None = None) -> tuple[float, int]:
    """CPU seconds of writing the capture as the child does; and the number of items."""
    from swarm_mav.live.painter import LivePainter, PainterSetup
    from swarm_mav.mission import parse_mission_text
    from swarm_mav.record.mcap_sink import P_FLUSH, McapSink, software_versions
    from swarm_mav.scenario import build_scenario

    text = cap["mission_text"]
    painter = LivePainter(PainterSetup.from_scenario(build_scenario(parse_mission_text(text)))) if painter_on else None
    mission = {"t_ns": 0, "mission_yaml": text, "source": "run", "versions": software_versions(), "extra": {}}
    sink = McapSink(path, mission, compression=compression, chunk_size=1 << 20, flush_interval_s=1.0,
                    per_vehicle_max=per_vehicle_max, poses_rate_hz=10.0, painter=painter)
    sink.defer_statuses()
    items = 0
    c0 = None  # the clock starts at the first tick: the formation phase's items only
    for data in cap["batches"]:
        batch = _loads(data)
        if c0 is None and any(item[0] == "tick" for item in batch):
            c0 = time.process_time()
            if prof is not None:
                prof.enable()
        for item in batch:
            items += 1
            if item[0] == P_FLUSH:
                sink.writer.flush()
            else:
                sink.handle(item)
        sink.end_batch()  # (as the writer process does after each batch)
    sink.finish({})
    if prof is not None:
        prof.disable()
    return time.process_time() - (c0 or 0.0), items


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("items", nargs="?", type=Path)
    ap.add_argument("--capture", type=Path, default=None, help="fly the mission and write its items here")
    ap.add_argument("--mission", type=Path, default=REPO / "missions" / "paper_flocking.yaml")
    ap.add_argument("--duration", type=float, default=None, help="the mission's duration_s, cut to this")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compression", default=None, help="default: as run chooses (zstd; lz4 above 255 vehicles)")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--per-vehicle-max", type=int, default=32, help="as FlightRecorder's (0: column form always)")
    ap.add_argument("--no-painter", action="store_true", help="without the live view's channels")
    a = ap.parse_args()
    if a.capture is not None:
        capture(a.mission, a.capture, a.duration)
        return 0
    if a.items is None:
        ap.error("give a capture file, or --capture OUT")
    with open(a.items, "rb") as f:
        cap = pickle.load(f)
    from swarm_mav.coordinator.run import record_compression
    from swarm_mav.mission import parse_mission_text

    compression = a.compression or record_compression(parse_mission_text(cap["mission_text"]))
    ticks = cap["ticks"]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "w.mcap"
        cpus = []
        for _ in range(a.repeats):
            cpu, items = write_capture(cap, compression, path, per_vehicle_max=a.per_vehicle_max,
                                      painter_on=not a.no_painter)
            cpus.append(cpu)
        size = path.stat().st_size
        if a.profile:
            prof = cProfile.Profile()
            write_capture(cap, compression, path, per_vehicle_max=a.per_vehicle_max,
                          painter_on=not a.no_painter, prof=prof)
            pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    per = sorted(1e3 * c / ticks for c in cpus)
    print(f"{a.items.name}: {items} items, {ticks} ticks, {compression}: writer CPU per tick "
          f"{', '.join(f'{x:.3f}' for x in per)} ms (min {per[0]:.3f}); file {size / 1e6:.2f} MB; "
          f"load {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
