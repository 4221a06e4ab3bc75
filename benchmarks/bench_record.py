"""Flight-record overhead and read speed, as ratios against a baseline measured in the same run.

    python benchmarks/bench_record.py [--ticks 500]

For N = 100 and 1,000 vehicles (2-D, 50 Hz ticks, flat out, not paced):
- baseline: a control-loop stand-in per tick (batched Kalman step + the law's array arithmetic);
- producer: the same loop plus the recorder calls (telemetry_batch + tick with every array), the
  cost the control thread pays; `close()` is excluded (the writer drains at its own pace);
- each in both recorder modes: "thread" (writer thread in this process) and "process" (writer in a
  forked child fed over a socket; its JSON/MCAP work runs on another core, off this GIL). A
  blocking process-mode producer waits for the child, so its producer cost is measured in a
  separate run with drop_when_full=True (prod drops = what that run dropped: flat out, unpaced);
- end to end: the same, including the writer thread draining everything (drop_when_full=False),
  i.e. whether the recorder keeps up with real time on this machine: realtime_x = recorded flight
  seconds per wall second (>= 1 keeps up; below 1 a live run would drop and count).
Then the reader: records per second for rows("setpoint") and for telemetry_in_arrival_order().

Replay (`swarm-mav replay`): a sampled-simulate record of a shipped mission (6 and 24 vehicles) is
replayed; records per second (telemetry + setpoint + estimate + controller rows consumed) for
load (read + decode + group), check (fresh FlightCore + bit-for-bit compare) and the replay's
own record, against the baseline of a plain pass over every MCAP message of the same file.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm_mav.control.observers import KalmanBank  # noqa: E402
from swarm_mav.record.reader import open_record  # noqa: E402
from swarm_mav.record.writer import FlightRecorder, SetpointBatch  # noqa: E402

RATE_HZ = 50.0


def _loop(n: int, ticks: int, rec: FlightRecorder | None) -> tuple[float, float]:
    """Run the stand-in loop; return (total seconds, seconds spent inside recorder calls)."""
    rng = np.random.default_rng(0)
    sysids = np.arange(1, n + 1)
    p = rng.normal(size=(n, 2)) * 10
    bank = KalmanBank(p, np.zeros((n, 2)), accel_noise_std_mps2=0.5, position_noise_std_m=0.05)
    phi = np.zeros((n, 2))
    mask = np.ones(n, dtype=bool)
    u = np.zeros((n, 2))
    zeros3 = np.zeros((n, 3))
    in_rec = 0.0
    t0 = time.perf_counter()
    for k in range(ticks):
        t_s = (k + 1) / RATE_HZ
        z = p + 0.01 * k
        bank.step(z, np.full(n, t_s), mask, u)
        p_hat, v_hat = bank.p_hat, bank.v_hat
        phi_dot = -5.0 * phi + 2.0 * (np.roll(p_hat, 1, axis=0) - p_hat - phi)
        phi = phi + phi_dot / RATE_HZ
        theta = -5.0 * phi
        theta_dot = -5.0 * phi_dot
        u = np.clip(theta_dot - 5.0 * (v_hat - theta), -4, 4)
        if rec is not None:
            r0 = time.perf_counter()
            t_ns = int(t_s * 1e9)
            pos3 = np.column_stack([z, np.full(n, -5.0)])
            rec.telemetry_batch(t_ns, sysids, time_boot_ms=int(t_s * 1e3), position_vehicle=pos3,
                                position_mission=z, tick=k)
            acc = np.column_stack([u, np.zeros(n)])
            rec.tick(t_ns, k, sysids, p_hat=p_hat, v_hat=v_hat, phi=phi, theta=theta, theta_dot=theta_dot,
                     u=u, setpoint=SetpointBatch.make(sysids, 0x0C3F, velocity=zeros3, acceleration=acc,
                                                                  time_boot_ms=int(t_s * 1e3)), position=z)
            in_rec += time.perf_counter() - r0
    return time.perf_counter() - t0, in_rec


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=500)
    ap.add_argument("--no-replay", action="store_true", help="skip the replay benchmark")
    ap.add_argument("--replay-duration", type=float, default=20.0, metavar="S", help="flight seconds replayed")
    args = ap.parse_args()
    T = args.ticks
    print(f"{T} ticks at {RATE_HZ:g} Hz = {T / RATE_HZ:g} s of flight per run, 2-D")
    print(f"{'N':>5} {'layout':>11} {'mode':>7} {'base us/vt':>10} {'prod us/vt':>10} {'prod ratio':>10} "
          f"{'prod drops':>10} {'e2e us/vt':>9} {'e2e ratio':>9} {'realtime_x':>10} {'dropped':>7} {'MB':>6}")
    with tempfile.TemporaryDirectory() as d:
        for n, layout, mode in ((6, "per-vehicle", "thread"), (6, "per-vehicle", "process"),
                                (100, "swarm", "thread"), (100, "swarm", "process"),
                                (100, "per-vehicle", "thread"), (100, "per-vehicle", "process"),
                                (1000, "swarm", "thread"), (1000, "swarm", "process")):
            base, _ = _loop(n, T, None)
            per_vehicle_max = 10_000 if layout == "per-vehicle" else 32
            path = Path(d) / f"r{n}{layout}{mode}.mcap"
            rec = FlightRecorder(path, "name: bench\n", drop_when_full=False, per_vehicle_max=per_vehicle_max,
                                 mode=mode)
            w0 = time.perf_counter()
            total, in_rec = _loop(n, T, rec)
            stats = rec.close()
            e2e = time.perf_counter() - w0
            prod_drops = 0
            if mode == "process":
                prec = FlightRecorder(Path(d) / "prod.mcap", "name: bench\n", per_vehicle_max=per_vehicle_max,
                                      mode=mode)
                _, in_rec = _loop(n, T, prec)
                prod_drops = prec.close().dropped
            vt = n * T
            print(f"{n:>5} {layout:>11} {mode:>7} {base / vt * 1e6:>10.2f} {(base + in_rec) / vt * 1e6:>10.2f} "
                  f"{(base + in_rec) / base:>10.2f} {prod_drops:>10} {e2e / vt * 1e6:>9.2f} {e2e / base:>9.2f} "
                  f"{(T / RATE_HZ) / e2e:>10.1f} {stats.dropped:>7} {stats.bytes / 1e6:>6.1f}")
            with open_record(path) as r:
                r0 = time.perf_counter()
                n_sp = sum(1 for _ in r.rows("setpoint"))
                r1 = time.perf_counter()
                n_tel = len(r.telemetry_in_arrival_order())
                r2 = time.perf_counter()
                n_msg = sum(1 for _ in r.messages())
                r3 = time.perf_counter()
            print(f"{'':>5} reader: rows(setpoint) {n_sp / (r1 - r0):,.0f} rows/s; telemetry in arrival order "
                  f"{n_tel / (r2 - r1):,.0f} rows/s; all MCAP messages {n_msg / (r3 - r2):,.0f} msg/s")
    if not args.no_replay:
        bench_replay(args.replay_duration)
    return 0


class ReplayTimes(NamedTuple):
    """One record through `swarm-mav replay`'s three stages, against a plain pass over its messages."""

    messages: int  # MCAP messages in the record
    read_s: float  # the baseline: one pass over every message
    rows: int  # telemetry, setpoint, estimate and controller rows replay consumes
    load_s: float
    check_s: float
    write_s: float
    identical: bool


def time_replay(path: Path, scen: Any, out: Path) -> ReplayTimes:
    """Time load, check (bit for bit) and the replay's own record (written to out) of `path`."""
    from swarm_mav.replay import check_record, load_replay, write_replay_record

    with open_record(path) as r:
        r0 = time.perf_counter()
        n_msg = sum(1 for _ in r.messages())
        read_s = time.perf_counter() - r0
    t0 = time.perf_counter()
    inp = load_replay(path)
    t1 = time.perf_counter()
    chk = check_record(inp, scen)
    t2 = time.perf_counter()
    write_replay_record(out, inp, chk.replayed)
    t3 = time.perf_counter()
    rows = len(inp.telemetry) + 3 * inp.n_setpoints
    return ReplayTimes(n_msg, read_s, rows, t1 - t0, t2 - t1, t3 - t2, bool(chk.identical))


def bench_replay(duration_s: float) -> None:
    import yaml

    from swarm_mav.mission import parse_mission
    from swarm_mav.record.sim import SampledRecorder
    from swarm_mav.scenario import build_scenario
    from swarm_mav.simulate import simulate_sampled

    print(f"\nreplay of a sampled-simulate record, {duration_s:g} s of flight at 50 Hz")
    print(f"{'mission':>18} {'N':>3} {'records':>8} {'read msg/s':>11} {'load rec/s':>11} {'check rec/s':>11} "
          f"{'write rec/s':>11} {'total rec/s':>11} {'vs read':>8} {'realtime_x':>10} {'verdict':>9}")
    root = Path(__file__).resolve().parents[1] / "missions"
    with tempfile.TemporaryDirectory() as d:
        for name in ("paper_formation", "swarm24_circulant"):
            data = yaml.safe_load((root / f"{name}.yaml").read_text())
            data["duration_s"] = duration_s
            text = yaml.safe_dump(data)
            mission = parse_mission(data, text=text)
            scen = build_scenario(mission)
            path = Path(d) / f"{name}.mcap"
            with FlightRecorder(path, text, source="simulate", drop_when_full=False, extra={"loop": "sampled"}) as rec:
                simulate_sampled(scen, on_tick=SampledRecorder(rec, mission))
            r = time_replay(path, scen, Path(d) / f"{name}-replay.mcap")
            total = r.load_s + r.check_s + r.write_s
            print(f"{name:>18} {scen.n_vehicles:>3} {r.rows:>8} {r.messages / r.read_s:>11,.0f} "
                  f"{r.rows / r.load_s:>11,.0f} {r.rows / r.check_s:>11,.0f} {r.rows / r.write_s:>11,.0f} "
                  f"{r.rows / total:>11,.0f} {(r.rows / total) / (r.messages / r.read_s):>8.2f} "
                  f"{duration_s / total:>10.1f} {'identical' if r.identical else 'MISMATCH':>9}")


if __name__ == "__main__":
    sys.exit(main())
