"""What recording costs the control loop's thread at 1,000 vehicles, as `run` records in real time,
against a baseline tree in the same run (interleaved rounds).

    python benchmarks/bench_record_producer.py [--baseline-tree DIR] [--pumps 12] [--ticks 300] [--rounds 3]

A stand-in for the formation phase of swarm1000 (4 networks of 250), paced at 50 Hz: per tick
`--pumps` pumps (real time: about a dozen a tick; lockstep: one or two), each the samples of its
share of the fleet (a PositionBatch) and the packed datagrams they came in (about 28 frames of
LOCAL_POSITION_NED each, tapped one datagram at a time as `Inbound.handle` does); then the tick's
setpoints go out (their datagrams tapped as `send_setpoints` does) and the tick is recorded
(`RunRecorder.tick`: the deferred pumps, then `record_tick`). The recorder is `run`'s: process mode,
drop_when_full. Printed per round and tree: the loop thread's CPU inside the RunRecorder calls
(time.thread_time) per tick, the writer child's CPU per tick (/proc, during the flight), and at the
end the ratio of this tree to the baseline's (lower is better). The safety filter is left out (no
`safety` events). The taps' call sites inside the link (networks' `_keyed_tap`) are not counted.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

RATE_HZ = 50.0
N, NETWORKS, FRAMES_PER_DATAGRAM, FRAME = 1000, 4, 28, 52  # LOCAL_POSITION_NED, MAVLink 2, unsigned


def _tick(k: int, n: int, np: Any, rng: Any) -> Any:
    """A Tick as record_tick reads it: the whole fleet active, no safety filter result."""
    from swarm_mav.link.events import SetpointBatch

    def a(w: int) -> Any:
        return rng.normal(size=(n, w))
    cmd = SimpleNamespace(active=np.ones(n, dtype=bool), p_hat=a(3), v_hat=a(3), phi=a(2), theta=a(2),
                          theta_dot=a(2), u=a(2), vd_hat=a(2), safety=None)
    sp = SetpointBatch.make(np.arange(1, n + 1), 0xDF8, position=a(3), velocity=a(3), acceleration=a(3),
                            time_boot_ms=1000 + 20 * k)
    return SimpleNamespace(k=k, t_s=k / RATE_HZ, command=cmd, setpoints=sp, samples=SimpleNamespace(p=a(3)))


def measure(pumps: int, ticks: int) -> dict[str, float]:
    """One flight of `ticks` ticks through this tree's RunRecorder; CPU ms per tick."""
    import numpy as np

    from swarm_mav.coordinator.recording import RunRecorder
    from swarm_mav.link.events import PositionBatch
    from swarm_mav.record.writer import FlightRecorder

    rng = np.random.default_rng(1)
    keys = np.array([net * 256 + s for net in range(NETWORKS) for s in range(1, N // NETWORKS + 1)], dtype=np.int64)
    offsets = rng.normal(size=(keys.max() + 1, 3))
    share = np.array_split(np.arange(N), pumps)
    datagram = bytes(rng.integers(0, 256, FRAME * FRAMES_PER_DATAGRAM, dtype=np.uint8))
    out = bytes(rng.integers(0, 256, 1400, dtype=np.uint8))
    tick_arrays = [_tick(k, N, np, rng) for k in range(8)]
    with tempfile.TemporaryDirectory() as d:
        rec = FlightRecorder(Path(d) / "run.mcap", "version: 1\nname: bench\n", mode="process",
                             drop_when_full=True, compression="lz4")
        run_rec = RunRecorder(rec, keys.tolist())
        run_rec.frame = SimpleNamespace(to_mission=lambda s, xyz: xyz + offsets[s])
        run_rec.on_positions(PositionBatch(keys, np.full(N, 1000), np.zeros((N, 3)), np.zeros(N)))  # all joined
        run_rec.control_start(boot0_ms=np.full(N, 900), start_ms=np.full(N, 1000), p0=np.zeros((N, 3)),
                              z_ref_m=np.full(N, -10.0), offsets=np.zeros((N, 3)), clock_source="bench",
                              flavours=["px4"] * N)
        run_rec.defer(True)
        pid = rec.child_pid
        assert pid is not None
        w0, spent, t_next = _proc_cpu(pid), 0.0, time.monotonic()
        for k in range(ticks):
            t_next += 1.0 / RATE_HZ
            for rows in share:
                b = PositionBatch(keys[rows], np.full(len(rows), 1000 + 20 * (k + 1)), rng.normal(size=(len(rows), 3)),
                                  np.full(len(rows), time.monotonic()))
                c0 = time.thread_time()
                for i in range(0, len(rows), FRAMES_PER_DATAGRAM):
                    run_rec.on_frame("in", int(keys[rows[i]]), datagram, 0.0)
                run_rec.on_positions(b)
                run_rec.flush_raw()
                spent += time.thread_time() - c0
            c0 = time.thread_time()
            for i in range(0, N, 26):  # the setpoints, packed (~1,400-byte datagrams) under their first vehicle
                run_rec.on_frame("out", int(keys[i]), out, 0.0)
            run_rec.tick(tick_arrays[k % len(tick_arrays)])
            spent += time.thread_time() - c0
            time.sleep(max(0.0, t_next - time.monotonic()))
        writer = _proc_cpu(pid) - w0
        backlog = rec.backlog_bytes
        run_rec.defer(False)
        stats = rec.close()
    return {"producer_ms": 1e3 * spent / ticks, "writer_ms": 1e3 * writer / ticks, "dropped": stats.dropped,
            "backlog_mb": backlog / 1e6}


def _proc_cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _run(tree: Path, pumps: int, ticks: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import bench_record_producer as b; "
            f"print(json.dumps(b.measure({pumps}, {ticks})))")
    res = subprocess.run([sys.executable, "-c", code], env=env, cwd=tree, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline-tree", type=Path, help="a checkout of the commit to compare against")
    ap.add_argument("--pumps", type=int, default=12)
    ap.add_argument("--ticks", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    here = Path(__file__).resolve().parents[1]
    trees = {"this": here} | ({"base": a.baseline_tree.resolve()} if a.baseline_tree else {})
    got: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    for r in range(a.rounds):
        for name in list(trees)[::(-1 if r % 2 else 1)]:
            res = _run(trees[name], a.pumps, a.ticks)
            got[name].append(res)
            print(f"round {r + 1} {name}: producer {res['producer_ms']:.3f} ms/tick, writer {res['writer_ms']:.2f} "
                  f"ms/tick, dropped {res['dropped']}, spool at the end {res['backlog_mb']:.1f} MB "
                  f"(load {os.getloadavg()[0]:.2f})", flush=True)
    for key in ("producer_ms", "writer_ms"):
        med = {name: sorted(x[key] for x in runs)[len(runs) // 2] for name, runs in got.items()}
        ratio = f"; this/base {med['this'] / med['base']:.2f}" if "base" in med else ""
        print(f"{key} median: " + ", ".join(f"{name} {v:.3f}" for name, v in med.items()) + ratio)
    return 0


if __name__ == "__main__":
    sys.exit(main())
