"""Coordinator CPU per vehicle-tick at N = 6, 100, 1000, paced at 50 Hz, against raw UDP in the same run.

    python benchmarks/bench_coordinator.py [--sizes 6,100,1000] [--seconds 4]
        [--source gen|mock]

Goal (issue 4): 1,000 vehicles at 50 Hz at <= 50% of one core with no late ticks.

The tick path measured is the coordinator's real one (as in coordinator/loop.py), at 50 Hz of wall
time, against live traffic on loopback:

  link.poll(0) (receive + batched LOCAL_POSITION_NED decode + cold messages)
  -> MissionFrame.to_mission -> SampleFolder.fold / take -> FlightCore.tick (Kalman bank, law (28),
  saturation) -> SetpointBatch.make -> link.send_setpoints (check + batched encode + sendto)

plus, in its own column, the per-tick watch that ControlLoop also runs (geofence, close_pairs,
formation_error for the progress line). CPU is this process's time.process_time() over the
measured window (the traffic source is another process); "core %" is CPU / wall.

MAVLink system ids are one byte: one MAVLink network holds at most 255 vehicles, and our link
keys vehicles by sysid (its 256-entry route table; PositionBatch carries no source address). So
N > 250 uses ceil(N / 250) links, each one PymavlinkLink on its own UDP port with sysids 1..250,
all feeding one SampleFolder / FlightCore of N vehicles. (sitl-mock with --vehicles 1000 and one
--gcs-port cycles sysids k % 255 + 1 from per-vehicle sockets; one link cannot tell vehicle 1 from
vehicle 256 there: the second HEARTBEAT just moves sysid 1's reply address.)

Traffic source (--source):
- gen (default): a child process (this script, --generate) that for each group sends a HEARTBEAT
  per vehicle at 1 Hz and one LOCAL_POSITION_NED datagram per vehicle at 50 Hz (encoded per tick
  with sitl_mock's batched encoder, time_boot_ms advancing), and drains and counts our setpoints;
- mock: one `python -m sitl_mock --vehicles n --gcs-port P --prearm-s 0 --no-velocity` per group
  (its full telemetry set: also ATTITUDE, GLOBAL_POSITION_INT, SYS_STATUS ...).

Baseline, same run, same traffic: after the coordinator window the links are closed and plain
sockets bound to the same ports recvfrom every datagram and sendto one pre-encoded 65-byte
SET_POSITION_TARGET_LOCAL_NED per vehicle each tick, paced the same way. Ratios are
coordinator / raw.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import argparse
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

RATE_HZ = 50.0
PERIOD_S = 1.0 / RATE_HZ
GROUP = 250  # vehicles per link (sysids 1..250)
GOAL_CORE = 0.50


# ------------------------------------------------------------------ traffic generator (child)

def generate(ports: list[int], sizes: list[int], seconds: float) -> int:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from sitl_mock.codec import BatchEncoder

    socks = []
    for _ in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    lpn = BatchEncoder(mavlink.MAVLink_local_position_ned_message)
    hb = BatchEncoder(mavlink.MAVLink_heartbeat_message)
    recs, hbs, sysids, seqs = [], [], [], []
    for g, n in enumerate(sizes):
        sysids.append(np.arange(1, n + 1, dtype=np.uint8))
        seqs.append(np.zeros(n, dtype=np.uint8))
        r = lpn.empty(n)
        k = np.arange(n)
        cols = max(1, int(math.ceil(math.sqrt(n))))
        r["x"] = 4.0 * (k // cols) + 0.01 * g
        r["y"] = 4.0 * (k % cols)
        r["z"] = -10.0
        r["vx"] = r["vy"] = r["vz"] = np.nan  # like --no-velocity: positions only
        recs.append(r)
        h = hb.empty(n)
        h["type"], h["autopilot"], h["base_mode"] = 2, 12, 0x1D | 0x80  # quadrotor, PX4, armed
        h["custom_mode"], h["system_status"], h["mavlink_version"] = 6 << 16, 4, 3  # OFFBOARD
        hbs.append(h)
    dests = [("127.0.0.1", p) for p in ports]
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    sent = received = late = 0
    t0 = time.monotonic()
    k = 0
    print("READY", flush=True)
    while True:
        due = t0 + k * PERIOD_S
        now = time.monotonic()
        if now < due:
            time.sleep(due - now)
        elif now - due > PERIOD_S:
            late += 1
        if now - t0 > seconds or stop:
            break
        for g, s in enumerate(socks):
            if k % int(RATE_HZ) == 0:
                for f in hb.encode(hbs[g], sysids[g], 1, seqs[g]):
                    s.sendto(f, dests[g])
                seqs[g] += 1
            recs[g]["time_boot_ms"] = 20 * k + 1000
            recs[g]["x"] += 0.001
            for f in lpn.encode(recs[g], sysids[g], 1, seqs[g]):
                try:
                    s.sendto(f, dests[g])
                    sent += 1
                except (BlockingIOError, ConnectionRefusedError):
                    pass
            seqs[g] += 1
            while True:
                try:
                    s.recvfrom(65535)
                    received += 1
                except (BlockingIOError, ConnectionRefusedError):
                    break
        k += 1
    print(f"sent {sent} received {received} late {late}", flush=True)
    return 0


# ------------------------------------------------------------------ the coordinator side

def make_core(n: int):
    """A FlightCore for n vehicles: swarm24_circulant's mission, scaled to an n-vehicle grid."""
    import yaml

    from swarm_mav.flight import FlightCore
    from swarm_mav.mission import parse_mission
    from swarm_mav.scenario import build_scenario

    data = yaml.safe_load((REPO / "missions" / "swarm24_circulant.yaml").read_text())
    cols = max(1, int(math.ceil(math.sqrt(n))))
    data["vehicles"]["count"] = n
    data["vehicles"]["initial_positions"] = [[4.0 * (i // cols), 4.0 * (i % cols)] for i in range(n)]
    data["formation"]["shapes"] = [{"at_s": 0.0, "shape": {"kind": "polygon", "radius_m": max(14.0, 0.8 * n)}},
                                   {"at_s": 25.0, "shape": {"kind": "grid", "spacing_m": 5.0, "columns": cols}}]
    data["reference"]["pins"] = list(range(1, n + 1, 6))
    data["safety"]["geofence_radius_m"] = 10_000.0
    data["graph"]["offsets"] = [1, 2, 5] if n > 5 else [1]
    if n > GROUP:  # the mission must say which network each vehicle is on (the maths does not care)
        data["vehicles"]["networks"] = [{"connection": f"udpin:127.0.0.1:{15550 + 10 * g}", "sysids": f"1-{m}"}
                                        for g, m in enumerate(_groups(n))]
    mission = parse_mission(data, path=f"<bench N={n}>")
    sc = build_scenario(mission, check=False)
    return mission, sc, FlightCore(sc, z_ref_m=-10.0)


def _groups(n: int) -> list[int]:
    k = max(1, math.ceil(n / GROUP))
    base, extra = divmod(n, k)
    return [base + (1 if g < extra else 0) for g in range(k)]


def _start_source(kind: str, ports: list[int], sizes: list[int], seconds: float) -> list[subprocess.Popen]:
    procs = []
    if kind == "gen":
        procs.append(subprocess.Popen([sys.executable, __file__, "--generate", ",".join(map(str, ports)),
                                       "--gen-sizes", ",".join(map(str, sizes)), "--seconds", str(seconds)],
                                      stdout=subprocess.PIPE, text=True))
    else:
        for p, n in zip(ports, sizes):
            procs.append(subprocess.Popen([sys.executable, "-m", "sitl_mock", "--vehicles", str(n), "--gcs-port",
                                           str(p), "--prearm-s", "0", "--no-velocity"],
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True))
    for pr in procs:
        for line in pr.stdout:  # type: ignore[union-attr]
            if line.strip() == "READY":
                break
    return procs


def _stop_source(procs: list[subprocess.Popen], kind: str) -> str:
    out = ""
    for pr in procs:
        if kind == "mock":
            pr.terminate()
        try:
            o, _ = pr.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            pr.kill()
            o, _ = pr.communicate()
        out += (o or "").strip().splitlines()[-1] if o and o.strip() else ""
    return out


class Paced:
    """50 Hz of wall time; a tick is late when it starts more than one period after its slot
    (the definition coordinator/loop.py counts)."""

    def __init__(self) -> None:
        self.next = time.monotonic()
        self.late = 0

    def wait(self) -> None:
        now = time.monotonic()
        if now < self.next:
            time.sleep(self.next - now)
        elif now - self.next > PERIOD_S:
            self.late += 1
        self.next += PERIOD_S
        if self.next < time.monotonic() - PERIOD_S:  # far behind: do not burst (as loop.py)
            self.next = time.monotonic()


def coordinator_window(n: int, links: list, sizes: list[int], warm_s: float, seconds: float) -> dict[str, float]:
    from swarm_mav.flight import SampleFolder
    from swarm_mav.link import SetpointBatch, wait_heartbeats
    from swarm_mav.link.events import PositionBatch
    from swarm_mav.link.frames import Geodetic, MissionFrame
    from swarm_mav.link.masks import MAV_FRAME_LOCAL_NED
    from swarm_mav.report.metrics import formation_error
    from swarm_mav.safety import close_pairs, geofence

    mission, sc, core = make_core(n)
    origin = Geodetic(mission.vehicles.origin.lat_deg, mission.vehicles.origin.lon_deg, mission.vehicles.origin.alt_m)
    frames, sysids, index_of, first = [], [], [], []
    off = 0
    for lk, m in zip(links, sizes):
        wait_heartbeats(lk, list(range(1, m + 1)), 20.0)
        fr = MissionFrame(origin)
        for s in range(1, m + 1):
            fr.set_vehicle_origin(s, origin)
        frames.append(fr)
        sysids.append(np.arange(1, m + 1, dtype=np.int64))
        tab = np.full(256, -1, dtype=np.int64)
        tab[1:m + 1] = off + np.arange(m)
        index_of.append(tab)
        first.append(off)
        off += m
    type_mask = np.full(n, 0x0C3F, dtype=np.int64)  # PX4 acceleration
    # starting samples: wait until every vehicle has reported a position
    p0 = np.full((n, 3), np.nan)
    tb0 = np.zeros(n, dtype=np.int64)
    deadline = time.monotonic() + 10.0
    while np.isnan(p0[:, 0]).any() and time.monotonic() < deadline:
        for g, lk in enumerate(links):
            pb = lk.poll(0.01).positions
            if len(pb):
                i = index_of[g][pb.sysid]
                p0[i] = frames[g].to_mission(pb.sysid, pb.xyz)
                tb0[i] = pb.time_boot_ms
    if np.isnan(p0[:, 0]).any():
        raise SystemExit(f"N={n}: no position from {int(np.isnan(p0[:, 0]).sum())} vehicles")
    folder = SampleFolder(np.full(n, int(tb0.max())), tb0, p0)
    delta_fn = sc.law.formation.delta
    t_cpu = {"poll": 0.0, "fold": 0.0, "tick": 0.0, "send": 0.0, "watch": 0.0}
    ticks = 0
    samples_in = 0
    pace = Paced()
    t_prev = -1.0
    measuring = False
    end_warm = time.monotonic() + warm_s
    end = end_warm + seconds
    cpu0 = wall0 = 0.0
    late0 = 0
    pc = time.perf_counter
    while True:
        pace.wait()
        now = time.monotonic()
        if not measuring and now >= end_warm:
            measuring, cpu0, wall0, late0, ticks, samples_in = True, time.process_time(), now, pace.late, 0, 0
            for k in t_cpu:
                t_cpu[k] = 0.0
        if now >= end:
            break
        a = pc()
        batches, idx_parts, p_parts = [], [], []
        for g, lk in enumerate(links):
            pb = lk.poll(0).positions
            if len(pb):
                batches.append(pb)
                idx_parts.append(index_of[g][pb.sysid])
                p_parts.append(frames[g].to_mission(pb.sysid, pb.xyz))
        b = pc()
        if batches:
            pos = PositionBatch.concat(batches) if len(batches) > 1 else batches[0]
            idx = np.concatenate(idx_parts)
            folder.fold(idx[idx >= 0], pos.time_boot_ms[idx >= 0], np.concatenate(p_parts)[idx >= 0])
            samples_in += len(idx)
        t_s = float(folder.t_s.max())
        if t_s <= t_prev:
            t_s = t_prev + 1e-3  # nothing new this tick: the loop would re-send; keep the maths going
        samples = folder.take()
        c = pc()
        cmd = core.tick(t_s, samples)
        t_prev = t_s
        d = pc()
        for g, lk in enumerate(links):
            sl = slice(first[g], first[g] + sizes[g])
            lk.send_setpoints(SetpointBatch.make(sysids[g], type_mask[sl], velocity=cmd.velocity[sl],
                                                 acceleration=cmd.acceleration[sl],
                                                 coordinate_frame=MAV_FRAME_LOCAL_NED,
                                                 time_boot_ms=int(round(t_s * 1000))))
        e = pc()
        p = folder.p
        geofence(p, mission.safety.geofence_radius_m, mission.safety.max_altitude_m)
        close_pairs(p, mission.safety.min_separation_m)
        formation_error(p[:, :2][None], delta_fn(t_s)[None])
        f = pc()
        if measuring:
            ticks += 1
            t_cpu["poll"] += b - a
            t_cpu["fold"] += c - b
            t_cpu["tick"] += d - c
            t_cpu["send"] += e - d
            t_cpu["watch"] += f - e
    wall = time.monotonic() - wall0
    cpu = time.process_time() - cpu0
    counters = [lk.counters for lk in links]
    for lk in links:
        lk.close()
    vt = n * ticks
    path_s = sum(v for k, v in t_cpu.items() if k != "watch")
    return {"ticks": ticks, "wall": wall, "cpu": cpu, "core": cpu / wall, "late": pace.late - late0,
            "cpu_us_vt": cpu / vt * 1e6, "path_us_vt": path_s / vt * 1e6,
            "watch_us_vt": t_cpu["watch"] / vt * 1e6,
            **{f"{k}_us_vt": v / vt * 1e6 for k, v in t_cpu.items()},
            "samples_per_vt": samples_in / vt,
            "frames_out": sum(c.frames_out for c in counters), "send_errors": sum(c.send_errors for c in counters)}


def raw_window(n: int, ports: list[int], sizes: list[int], warm_s: float, seconds: float,
               rcvbuf: int) -> dict[str, float]:
    """The same datagrams, plain sockets on the same ports: recvfrom all, sendto one setpoint each."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    socks = []
    for p in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        s.bind(("127.0.0.1", p))
        s.setblocking(False)
        socks.append(s)
    mav = mavlink.MAVLink(None, 255, 190)
    sp = mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x0C3F, 0, 0, 0, 0, 0, 0, 1.0, 0.0, 0.0,
                                                               0, 0).pack(mav)
    peers: list[tuple | None] = [None] * len(ports)
    pace = Paced()
    measuring = False
    end_warm = time.monotonic() + warm_s
    end = end_warm + seconds
    ticks = got = 0
    cpu0 = wall0 = 0.0
    late0 = 0
    while True:
        pace.wait()
        now = time.monotonic()
        if not measuring and now >= end_warm:
            measuring, cpu0, wall0, late0, ticks, got = True, time.process_time(), now, pace.late, 0, 0
        if now >= end:
            break
        for g, s in enumerate(socks):
            recvfrom, sendto = s.recvfrom, s.sendto
            while True:
                try:
                    _, peers[g] = recvfrom(65535)
                    got += 1
                except BlockingIOError:
                    break
            if peers[g] is not None:
                for _ in range(sizes[g]):
                    sendto(sp, peers[g])
        ticks += measuring
    wall = time.monotonic() - wall0
    cpu = time.process_time() - cpu0
    for s in socks:
        s.close()
    return {"ticks": ticks, "cpu": cpu, "core": cpu / wall, "late": pace.late - late0,
            "cpu_us_vt": cpu / (n * ticks) * 1e6, "samples_per_vt": got / (n * ticks)}


def run_size(n: int, source: str, warm_s: float, seconds: float,
             profile: Path | None = None) -> tuple[dict, dict, str]:
    from swarm_mav.link.pymavlink import PymavlinkLink

    sizes = _groups(n)
    rcvbuf = 8 << 20
    # Bind first (port 0), then start the source: a source's own sockets can never take our ports.
    links = [PymavlinkLink(["udpin:127.0.0.1:0"], socket_buffer_bytes=rcvbuf).open() for _ in sizes]
    ports = [int(lk.local_addresses()[0].rsplit(":", 1)[1]) for lk in links]
    total_s = 2 * (warm_s + seconds) + 25.0  # both windows, discovery and start-up
    procs = []
    try:
        procs = _start_source(source, ports, sizes, total_s)
        if profile is not None:
            import cProfile

            prof = cProfile.Profile()
            coord = prof.runcall(coordinator_window, n, links, sizes, warm_s, seconds)
            prof.dump_stats(str(profile.with_name(f"{profile.stem}_N{n}{profile.suffix}")))
        else:
            coord = coordinator_window(n, links, sizes, warm_s, seconds)
        raw = raw_window(n, ports, sizes, warm_s, seconds, rcvbuf)  # rebinds the ports just closed
    finally:
        for lk in links:
            lk.close()
        if source == "gen":
            for pr in procs:
                pr.terminate()
        tail = _stop_source(procs, "mock" if source == "mock" else "gen")
    return coord, raw, tail


def core_path(n: int, ticks: int, repeats: int) -> float:
    """CPU us per vehicle-tick of the tick path without sockets or pacing (the load-robust part of
    the tick cost): one sample per vehicle folded, FlightCore.tick, the setpoints built and encoded.
    The best of `repeats` windows of `ticks` ticks."""
    from swarm_mav.flight import SampleFolder
    from swarm_mav.link import SetpointBatch, codec

    best = float("inf")
    for _ in range(repeats):
        _, sc, core = make_core(n)
        p = np.zeros((n, 3))
        p[:, :2] = sc.p0
        p[:, 2] = -10.0
        folder = SampleFolder(np.zeros(n, np.int64), np.zeros(n, np.int64), p)
        sysid = np.arange(1, n + 1) % 250 + 1
        idx = np.arange(n)
        c0 = time.process_time()
        for k in range(1, ticks + 1):
            folder.fold(idx, np.full(n, 20 * k), p)
            cmd = core.tick(k / RATE_HZ, folder.take())
            sp = SetpointBatch.make(sysid, 0x0C3F, acceleration=cmd.acceleration, velocity=cmd.velocity,
                                    time_boot_ms=20 * k)
            codec.encode_setpoints(sp, seq0=k & 0xFF, src_system=255, src_component=190)
            p = p + 0.02 * cmd.velocity
        best = min(best, (time.process_time() - c0) / ticks / n * 1e6)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="6,100,1000")
    ap.add_argument("--seconds", type=float, default=4.0, help="measured window per size and side")
    ap.add_argument("--warmup", type=float, default=1.0)
    ap.add_argument("--source", choices=("gen", "mock"), default="gen")
    ap.add_argument("--profile", type=Path, default=None,
                    help="cProfile the coordinator window into FILE_N<size>.prof (inflates the figures)")
    ap.add_argument("--generate", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--gen-sizes", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--core-only", action="store_true",
                    help="only the tick path without sockets or pacing (fold, tick, encode): CPU us/vt, best of 3")
    args = ap.parse_args()
    if args.core_only:
        for n in (int(x) for x in args.sizes.split(",")):
            print(f"core N={n}: {core_path(n, max(50, 20_000 // n), 3):.3f} us/vt")
        return 0
    if args.generate:
        return generate([int(p) for p in args.generate.split(",")], [int(x) for x in args.gen_sizes.split(",")],
                        args.seconds)
    print(f"coordinator tick path at {RATE_HZ:g} Hz of wall time, traffic from {args.source!r} on loopback; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; windows {args.seconds:g} s")
    print(f"{'N':>5} {'links':>5} {'CPU us/vt':>9} {'raw us/vt':>9} {'ratio':>6} {'core %':>7} {'raw %':>6} "
          f"{'late':>5} {'raw late':>8} {'path us/vt':>10} {'poll':>6} {'fold':>6} {'tick':>6} {'send':>6} "
          f"{'watch':>6} {'samples/vt':>10}  goal")
    for n in (int(x) for x in args.sizes.split(",")):
        c, r, tail = run_size(n, args.source, args.warmup, args.seconds, args.profile)
        goal = ""
        if n >= 1000:
            ok = c["core"] <= GOAL_CORE and c["late"] == 0
            goal = f"{'met' if ok else 'NOT met'} (<= {GOAL_CORE:.0%} core, 0 late)"
        print(f"{n:>5} {len(_groups(n)):>5} {c['cpu_us_vt']:>9.2f} {r['cpu_us_vt']:>9.2f} "
              f"{c['cpu_us_vt'] / r['cpu_us_vt']:>6.2f} {c['core'] * 100:>6.1f}% {r['core'] * 100:>5.1f}% "
              f"{c['late']:>5} {r['late']:>8} {c['path_us_vt']:>10.2f} {c['poll_us_vt']:>6.2f} {c['fold_us_vt']:>6.2f} "
              f"{c['tick_us_vt']:>6.2f} {c['send_us_vt']:>6.2f} {c['watch_us_vt']:>6.2f} "
              f"{c['samples_per_vt']:>10.2f}  {goal}")
        if args.source == "gen" and tail:
            print(f"{'':>5} generator: {tail}; setpoint send errors {c['send_errors']}")
    print("CPU us/vt: process CPU per vehicle-tick over the window (whole process); path: wall us/vt of "
          "poll+fold+tick+send; watch: geofence+close_pairs+formation_error (ControlLoop runs these every tick "
          "but they are not in 'path'); core %: CPU / wall; samples/vt: LOCAL_POSITION_NED per vehicle-tick "
          "received (1.0 = all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
