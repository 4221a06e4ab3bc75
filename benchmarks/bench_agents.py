"""Decentralised flight: an agent's cost per tick against the central coordinator's per vehicle.

    python benchmarks/bench_agents.py [--ticks K] [--latency-s S] [--flights central,agents,fault]

1. The law, in this process, at N = 12 (missions/flocking12.yaml) and N = 24
   (missions/swarm24_circulant.yaml made decentralisable: no governor, no fleet-wide filter):
   - central: `FlightCore.tick` for the whole fleet, per tick and per vehicle-tick;
   - agent: vehicle 1's `RowCore` (advance, its in-neighbours' states, row i of the same core),
     plus encoding its state message, per tick.
   Printed: agent / central-per-vehicle (the price of computing one row on the full-fleet core).
2. Zenoh on loopback at N = 12 and 24: N processes, each one agent's `Bus` with its graph's
   subscriptions (circulant 1, 2, 4 / 1, 2, 5), publishing its 76-byte state at 25 Hz. The state's
   time field carries the sender's CLOCK_MONOTONIC (system-wide on Linux), so receive - send is
   the one-way latency; each process's CPU per published state is the agent's Zenoh cost per
   tick. Baseline: half a loopback UDP round trip of the same 76 bytes, measured here.
3. --flights (minutes each, real time on the built-in mock): the central `run` and `run --agents`
   of flocking12 (optionally with 20% of neighbour states dropped and 100 ms added): final
   formation error, agent process CPU per tick (everything: pumping, Zenoh, the law, recording)
   against the central formation loop's CPU per vehicle-tick, measured in the same run.
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import re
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



# ------------------------------------------------------------------------- the law

def _decentralisable(path: Path, tmp: Path) -> Path:
    """The mission with the fleet-wide governor and safety filter off (what the agents refuse)."""
    text = path.read_text()
    text = re.sub(r"(setpoint: \{[^}]*?)(, anti_windup: \w+)?\}", r"\1, anti_windup: none}", text, count=1)
    text = re.sub(r"(safety: \{[^}]*?)(, filter: \w+)?\}", r"\1, filter: off}", text, count=1)
    out = tmp / f"decentral-{path.name}"
    out.write_text(text)
    return out


def law_cost(path: Path, ticks: int) -> dict:
    from swarm_mav.agent.message import StateMessage, encode
    from swarm_mav.agent.row import NeighbourState, RowCore
    from swarm_mav.flight import FlightCore, Samples
    from swarm_mav.mission import load_mission
    from swarm_mav.scenario import build_scenario

    sc = build_scenario(load_mission(path))
    N, dt = sc.n_vehicles, sc.dt_s
    p0 = np.zeros((N, 3))
    p0[:, : sc.dimension] = sc.p0
    core = FlightCore(sc, z_ref_m=np.zeros(N))
    row = RowCore(sc, 0, z_ref_m=0.0)
    nbrs = row.in_neighbours()
    mask = np.ones(N, dtype=bool)

    def central(k: int) -> None:
        core.tick(k * dt, Samples(mask, np.full(N, k * dt), p0))

    def agent(k: int) -> None:
        t = k * dt
        phi, vd = row.advance_to(t)
        encode(StateMessage(1, k, t, p0[0], phi, vd))
        heard = {int(j): NeighbourState(t - dt, p0[j], phi, vd) for j in nbrs}  # one tick old
        row.command(t, p0[0], True, heard)

    out = {"n": N}
    for name, fn in (("central", central), ("agent", agent)):
        for k in range(20):  # warm up
            fn(k)
        c0 = time.process_time()
        for k in range(20, 20 + ticks):
            fn(k)
        out[name] = 1e6 * (time.process_time() - c0) / ticks
    out["central_per_vehicle"] = out["central"] / N
    return out


# ------------------------------------------------------------------------- latency

def _latency_agent(i: int, n: int, offsets: list[int], port: int, seconds: float, q: mp.Queue) -> None:
    from swarm_mav.agent.bus import Bus, mission_key, zenoh_config
    from swarm_mav.agent.message import StateMessage

    key = mission_key("bench")
    listen = [((i - o) % n) + 1 for o in offsets]
    bus = Bus(zenoh_config([f"tcp/127.0.0.1:{port}"]), key, i + 1, listen)
    lat: list[float] = []
    period, seq = 0.04, 0  # 25 Hz, flocking12's control rate
    p, z = np.zeros(3), np.zeros(2)
    next_t = time.monotonic() + 1.0  # a second for the routes
    end = next_t + seconds
    warm = next_t + 0.5
    c0, seq0 = None, 0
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
            c0, seq0 = time.process_time(), seq
    cpu = time.process_time() - (c0 or time.process_time())
    bus.close()
    q.put((lat, cpu, seq - seq0))  # states published after the warm-up, as the latencies are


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
            "cpu_per_state_us": 1e6 * sum(r[1] for r in res) / max(1, sent),
            "delivered": float(lat.size) / max(1, sent * len(offsets)), "expected": sent * len(offsets)}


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


def _flights(args: argparse.Namespace, tmp: Path) -> None:
    path = _shortened(Path(args.mission), args.duration, None, tmp)
    fl = args.flights.split(",")
    c = central(path, tmp / "central", None) if "central" in fl else {"error_m": None, "cpu_per_vehicle_tick_us": None}
    if c["error_m"] is not None:
        print(f"flight central: final formation error {c['error_m']:.4f} m, {c['ticks']} ticks ({c['late']} late), "
              f"formation loop CPU {c['cpu_per_tick_us']:.0f} us/tick = {c['cpu_per_vehicle_tick_us']:.0f} us "
              "per vehicle-tick")
    for name, extra in (("agents", ()), ("fault", ("--drop=0.2", "--delay-ms=100"))):
        if name not in fl:
            continue
        a = agents(path, tmp / name, extra, None)
        ratio = a["error_m"] / c["error_m"] if a["error_m"] and c["error_m"] else float("nan")
        per = c["cpu_per_vehicle_tick_us"]
        vs = f" = x{a['cpu_per_tick_us'] / per:.1f} the central per vehicle-tick" if per else ""
        print(f"flight {name:<7}: final formation error {a['error_m']} m (x{ratio:.2f} of central), end "
              f"{a['reasons']}, lost {a['lost']}, agent CPU {a['cpu_per_tick_us']:.0f} us/tick{vs}; "
              f"neighbour data age median {a['age_median_ms']:.0f} ms, max {a['age_max_ms']:.0f} ms")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1000, help="ticks timed per law measurement")
    ap.add_argument("--latency-s", type=float, default=5.0, help="seconds of publishing per latency run")
    ap.add_argument("--flights", default="", help="also fly in real time: central,agents,fault (minutes each)")
    ap.add_argument("--mission", default=str(ROOT / "missions" / "flocking12.yaml"), help="the flights' mission")
    ap.add_argument("--duration", type=float, default=40.0, help="mission seconds of each flight")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        for name in ("flocking12", "swarm24_circulant"):
            r = law_cost(_decentralisable(ROOT / "missions" / f"{name}.yaml", tmp), args.ticks)
            print(f"law N={r['n']:<3}: central tick {r['central']:.0f} us = {r['central_per_vehicle']:.0f} us per "
                  f"vehicle; agent tick (row on the full-fleet core + its message) {r['agent']:.0f} us = "
                  f"x{r['agent'] / r['central_per_vehicle']:.1f} the central per vehicle, "
                  f"x{r['agent'] / r['central']:.2f} the central tick")
        base = udp_half_rtt_ms()
        print(f"baseline     : loopback UDP one-way (half round trip) {base * 1000:.0f} us")
        for n, offs in ((12, [1, 2, 4]), (24, [1, 2, 5])):
            r = latency(n, offs, args.latency_s)
            print(f"zenoh N={n:<3}: publish->receive median {r['median_ms']:.2f} ms (x{r['median_ms'] / base:.0f} of "
                  f"UDP), p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.1f} ms over {r['samples']} samples "
                  f"({100 * r['delivered']:.1f}% delivered); Zenoh CPU {r['cpu_per_state_us']:.0f} us per agent-tick "
                  f"({r['cpu_pct_per_agent']:.1f}% of a core per agent at 25 Hz)")
        if args.flights:
            _flights(args, tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
