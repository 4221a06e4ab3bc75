"""Decentralised flight: agents against the central coordinator, measured in the same run.

    python benchmarks/bench_agents.py [--mission missions/flocking12.yaml] [--duration S] [--skip-flights]

1. Flights, all real time on the built-in mock (the same mission, shortened to --duration):
   - central: `run_mission` in this process; CPU of its formation loop (ControlLoop.run) per tick,
     and per vehicle-tick;
   - agents: `run --agents` (one process per vehicle + a loopback Zenoh router); each agent's CPU
     of its formation loop per tick (its whole process: pumping, Zenoh, the law, recording), and
     the age of the neighbour data it used;
   - agents with faults: 20% of received neighbour states dropped and 100 ms added delay.
   Printed: final formation error of each, the ratio agents / central (goal <= 2), and agent CPU
   per tick against the central's per-vehicle cost.
2. Publish-to-receive latency over Zenoh on loopback at N = 12 and 24: N processes, each one
   agent's `Bus` with the mission graph's subscriptions (circulant 1, 2, 4 / 1, 2, 5), publishing
   its 76-byte state at 50 Hz for --latency-s; the state's time field carries the sender's
   CLOCK_MONOTONIC (system-wide on Linux), so receive - send is the one-way latency. Baseline:
   a loopback UDP round trip / 2 of the same 76 bytes, measured here.
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
print = functools.partial(print, flush=True)  # progress of a long benchmark
sys.path.insert(0, str(ROOT))


def _shortened(mission: Path, duration: float, rate_hz: float | None, tmp: Path) -> Path:
    text = mission.read_text()
    lines = [f"duration_s: {duration:g}" if ln.startswith("duration_s:") else ln for ln in text.splitlines()]
    if rate_hz is not None:
        lines = [f"control_rate_hz: {rate_hz:g}" if ln.startswith("control_rate_hz:") else ln for ln in lines]
    out = tmp / mission.name
    out.write_text("\n".join(lines) + "\n")
    return out


def central(path: Path, out: Path, speedup: float | None) -> dict:
    from swarm_mav.coordinator import loop as loop_mod
    from swarm_mav.coordinator.progress import Progress
    from swarm_mav.coordinator.run import RunOptions, run_mission
    from swarm_mav.mission import load_mission

    spent: dict[str, float] = {}
    original = loop_mod.ControlLoop.run

    def timed(self):  # the formation loop only, as the agents measure theirs
        c0 = time.process_time()
        try:
            return original(self)
        finally:
            spent["cpu_s"] = time.process_time() - c0

    loop_mod.ControlLoop.run = timed  # type: ignore[method-assign]
    try:
        with open("/dev/null", "w") as quiet:
            opts = RunOptions(out_dir=out, figures=False, speedup=speedup)
            s = run_mission(load_mission(path), opts, Progress(quiet))
    finally:
        loop_mod.ControlLoop.run = original  # type: ignore[method-assign]
    n = load_mission(path).n_vehicles
    return {"error_m": s.final_formation_error_m, "ticks": s.ticks, "late": s.late_ticks,
            "cpu_per_tick_us": 1e6 * spent["cpu_s"] / max(s.ticks, 1),
            "cpu_per_vehicle_tick_us": 1e6 * spent["cpu_s"] / max(s.ticks, 1) / n, "reason": s.reason}


def agents(path: Path, out: Path, extra: tuple[str, ...], speedup: float | None) -> dict:
    from swarm_mav.agent.launch import LaunchOptions, launch_agents
    from swarm_mav.coordinator.progress import Progress
    from swarm_mav.mission import load_mission

    with open("/dev/null", "w") as quiet:
        mock = ("--speedup", f"{speedup:g}") if speedup else ()
        opts = LaunchOptions(out_dir=out, agent_args=extra, mock_args=mock)
        s = launch_agents(load_mission(path), opts, Progress(quiet))
    rows = [json.loads(p.read_text()) for p in sorted(out.glob("agent-*/agent.json"))]
    cpu = [r["cpu_s"] / r["ticks"] for r in rows if r.get("ticks")]
    return {"error_m": s.final_formation_error_m, "exit": s.exit_code,
            "reasons": sorted({r["reason"] for r in rows}), "lost": sorted({x for r in rows for x in r["lost"]}),
            "cpu_per_tick_us": 1e6 * float(np.mean(cpu)) if cpu else float("nan"),
            "age_median_ms": 1e3 * float(np.median([r["age_median_s"] for r in rows
                                                    if r.get("age_median_s") is not None])),
            "age_max_ms": 1e3 * float(max(r["age_max_s"] for r in rows if r.get("age_max_s") is not None))}


# ------------------------------------------------------------------------- latency

def _latency_agent(i: int, n: int, offsets: list[int], port: int, seconds: float, q: mp.Queue) -> None:
    from swarm_mav.agent.bus import Bus, mission_key, zenoh_config
    from swarm_mav.agent.message import StateMessage

    key = mission_key("bench")
    listen = [((i - o) % n) + 1 for o in offsets]
    bus = Bus(zenoh_config([f"tcp/127.0.0.1:{port}"]), key, i + 1, listen)
    lat: list[float] = []
    period, seq = 0.02, 0
    p, z = np.zeros(3), np.zeros(2)
    next_t = time.monotonic() + 1.0  # a second for the routes
    end = next_t + seconds
    warm = next_t + 0.5
    c0 = None
    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_t:
            bus.publish_state(StateMessage(i + 1, seq, time.monotonic(), p, z, z))
            seq += 1
            next_t += period
        for e in bus.events(max(0.0, min(next_t - time.monotonic(), 0.02))):
            if e.kind == "state" and time.monotonic() > warm:
                lat.append(time.monotonic() - e.payload.t_s)
        if c0 is None and time.monotonic() > warm:
            c0 = time.process_time()
    cpu = time.process_time() - (c0 or time.process_time())
    bus.close()
    q.put((lat, cpu, seq))


def latency(n: int, offsets: list[int], seconds: float) -> dict:
    from sitl_mock.ports import free_tcp_ports
    from swarm_mav.agent.bus import open_router

    port = int(free_tcp_ports(1)[0])
    router = open_router(port)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_latency_agent, args=(i, n, offsets, port, seconds, q)) for i in range(n)]
    for p in procs:
        p.start()
    res = [q.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(30)
    router.close()
    lat = np.array([x for r in res for x in r[0]])
    sent = sum(r[2] for r in res)
    return {"n": n, "samples": int(lat.size), "median_ms": 1e3 * float(np.median(lat)),
            "p99_ms": 1e3 * float(np.percentile(lat, 99)), "max_ms": 1e3 * float(lat.max()),
            "cpu_pct_per_agent": 100 * float(np.mean([r[1] for r in res])) / (seconds - 0.5),
            "expected": sent * len(offsets)}


def udp_half_rtt_ms(rounds: int = 2000) -> float:
    a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    data = bytes(76)
    t = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        a.sendto(data, b.getsockname())
        m, addr = b.recvfrom(256)
        b.sendto(m, addr)
        a.recvfrom(256)
        t.append((time.perf_counter() - t0) / 2)
    a.close()
    b.close()
    return 1e3 * statistics.median(t)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(ROOT / "missions" / "flocking12.yaml"))
    ap.add_argument("--duration", type=float, default=30.0, help="mission seconds flown by each flight")
    ap.add_argument("--rate-hz", type=float, default=None,
                    help="fly the mission at this control (and telemetry) rate instead of its own")
    ap.add_argument("--speedup", type=float, default=None,
                    help="run the mock K times real time (K < 1 on a loaded machine); the added delay is scaled "
                         "so that it stays 100 ms of mission time")
    ap.add_argument("--max-age-ms", type=float, default=None, help="the agents' neighbour freshness bound")
    ap.add_argument("--flights", default="central,agents,fault", help="which flights (comma separated)")
    ap.add_argument("--latency-s", type=float, default=5.0)
    ap.add_argument("--skip-flights", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        if not args.skip_flights:
            path = _shortened(Path(args.mission), args.duration, args.rate_hz, tmp)
            fl = args.flights.split(",")
            c = central(path, tmp / "central", args.speedup) if "central" in fl else {"error_m": None,
                                                                                    "cpu_per_vehicle_tick_us": None}
            k = args.speedup or 1.0
            if c["error_m"] is not None:
                print(f"central      : final formation error {c['error_m']:.4f} m, {c['ticks']} ticks "
                      f"({c['late']} late), formation loop CPU {c['cpu_per_tick_us']:.0f} us/tick = "
                      f"{c['cpu_per_vehicle_tick_us']:.0f} us per vehicle-tick")
            age = (f"--max-age-ms={args.max_age_ms:g}",) if args.max_age_ms else ()
            for name, extra in (("agents", age), ("fault", age + ("--drop=0.2", f"--delay-ms={100 / k:g}"))):
                if name not in fl:
                    continue
                a = agents(path, tmp / name, extra, args.speedup)
                ratio = a["error_m"] / c["error_m"] if a["error_m"] and c["error_m"] else float("nan")
                per = c["cpu_per_vehicle_tick_us"]
                vs = f" (x{a['cpu_per_tick_us'] / per:.1f} of central per vehicle-tick)" if per else ""
                print(f"{name:<13}: final formation error {a['error_m']} m (x{ratio:.2f} of central), "
                      f"end {a['reasons']}, lost {a['lost']}, agent CPU {a['cpu_per_tick_us']:.0f} us/tick{vs}, "
                      f"neighbour data age median {a['age_median_ms']:.0f} ms, max {a['age_max_ms']:.0f} ms")
        base = udp_half_rtt_ms()
        print(f"baseline     : loopback UDP one-way (half round trip) {base * 1000:.0f} us")
        for n, offs in ((12, [1, 2, 4]), (24, [1, 2, 5])):
            r = latency(n, offs, args.latency_s)
            print(f"zenoh N={n:<3}: publish->receive median {r['median_ms']:.2f} ms "
                  f"(x{r['median_ms'] / base:.0f} of UDP), "
                  f"p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.1f} ms over {r['samples']} samples; "
                  f"{r['cpu_pct_per_agent']:.1f}% of a core per agent at 50 Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
