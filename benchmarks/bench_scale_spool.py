"""The control loop's CPU per tick for recording a 1,000-vehicle tick while the record's writer
process keeps up, is stopped (SIGSTOP: the producer spools, record/child.py), or catches up (the
spool draining), against the same stopped writer with no spool (spool_bytes=0: main's behaviour
before the spool, which dropped the batch), in the same run.

Run: python benchmarks/bench_scale_spool.py [--ticks 500] [--vehicles 1000]

The figure is the producer thread's CPU (time.thread_time) per tick() + telemetry_batch() call,
which is what the control loop pays; the load average is printed beside it.
"""

from __future__ import annotations

import argparse
import os
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from swarm_mav.record.writer import FlightRecorder

MISSION = "version: 1\nname: spool-bench\nduration_s: 1.0\n"
PERIOD_S = 0.02


def _tick_arrays(n: int, k: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(k)
    return {name: rng.standard_normal((n, 3)) for name in ("p_hat", "v_hat", "phi", "theta", "theta_dot", "u",
                                                            "vd_hat", "position")}


def _record_ticks(rec: FlightRecorder, n: int, first: int, count: int, paced: bool) -> float:
    """CPU seconds per tick of the producer for `count` ticks (paced at 50 Hz or back to back)."""
    sysids = np.arange(1, n + 1)
    arrays = [_tick_arrays(n, k) for k in range(8)]
    cpu = 0.0
    next_t = time.monotonic()
    for k in range(first, first + count):
        a = arrays[k % len(arrays)]
        c0 = time.thread_time()
        rec.telemetry_batch(k * 20_000_000, sysids, time_boot_ms=np.full(n, k * 20), position_vehicle=a["position"],
                            position_mission=a["position"], tick=k)
        rec.tick(k * 20_000_000, k, sysids, **a)
        cpu += time.thread_time() - c0
        if paced:
            next_t += PERIOD_S
            time.sleep(max(0.0, next_t - time.monotonic()))
    return cpu / count


def _case(tmp: Path, name: str, n: int, ticks: int, spool_bytes: int | None) -> None:
    kw = {} if spool_bytes is None else {"spool_bytes": spool_bytes}
    rec = FlightRecorder(tmp / f"{name}.mcap", MISSION, mode="process", compression="lz4", **kw)
    pid = rec.child_pid
    assert pid is not None
    keeping_up = _record_ticks(rec, n, 0, ticks, paced=True)
    os.kill(pid, signal.SIGSTOP)
    os.waitpid(pid, os.WUNTRACED)
    stopped = _record_ticks(rec, n, ticks, ticks, paced=False)
    spool = rec._child.spool_stats
    peak, dropped_stopped = spool.peak_bytes, rec.dropped
    os.kill(pid, signal.SIGCONT)
    draining = _record_ticks(rec, n, 2 * ticks, ticks, paced=True)
    left = rec._child._spool_bytes
    stats = rec.close()
    print(f"{name:18s} producer CPU per tick (ms): writer keeping up {1e3 * keeping_up:.3f}, "
          f"stopped {1e3 * stopped:.3f}, catching up {1e3 * draining:.3f}  (load {os.getloadavg()[0]:.2f})")
    print(f"{'':18s} spool peak {peak / 1e6:.1f} MB, left after catching up {left / 1e6:.1f} MB, "
          f"dropped {dropped_stopped} while stopped, {stats.dropped} in all; close {stats.close_s:.2f} s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=300, help="ticks per phase (keeping up, stopped, catching up)")
    ap.add_argument("--vehicles", type=int, default=1000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        for r in range(2):  # alternate, so that drift in the machine's load falls on both
            for name, cap in ((("no spool (main)", 0), ("spool (1 GiB)", None))[::(-1 if r else 1)]):
                _case(tmp, name, args.vehicles, args.ticks, cap)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
