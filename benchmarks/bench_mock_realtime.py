"""How many vehicles one sitl-mock process simulates at 50 Hz in real time (target: 1,000).

For each fleet size N the benchmark starts ``sitl-mock --vehicles N --gcs-port P`` (PX4 layout: every
vehicle sends to one ground-station socket from its own socket), receives everything on that one
socket and, with ``--setpoints`` (default on), answers every LOCAL_POSITION_NED with a
SET_POSITION_TARGET_LOCAL_NED to that vehicle, as a coordinator would. It reports, over a window
after warm-up:

- sim/wall: sim time advanced (from time_boot_ms) per wall second; 1.00 is real time;
- LPN rate: LOCAL_POSITION_NED received / (N x 50 Hz);
- mock CPU: the mock process's CPU time / wall time (from /proc), 1.0 = one full core;
- the baseline in the same run: pymavlink's per-message LOCAL_POSITION_NED encode vs the mock's
  numpy-batched encoder, and the fleet size a per-message encode + sendto loop could serve at 50 Hz
  on one core.

Usage: ``python benchmarks/bench_mock_realtime.py [--sizes 250,500,1000] [--seconds 6] [--no-setpoints]
[--profile FILE]`` (``--profile``: the mock of the last size runs under cProfile; its CPU is then inflated)
"""

from __future__ import annotations

import argparse
import os
import socket
import struct
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.codec import BatchEncoder
from sitl_mock.ports import free_udp_ports

RATE_HZ = 50.0


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_fleet(n: int, seconds: float, setpoints: bool, profile: str | None = None) -> dict[str, float]:
    port = free_udp_ports(1)[0]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.5)
    cmd = [sys.executable, "-m", "sitl_mock", "--vehicles", str(n), "--gcs-port", str(port), "--prearm-s", "0",
           "--reuse-sysids", "--no-velocity"]
    if profile:
        cmd[1:3] = ["-m", "cProfile", "-o", profile, "-m", "sitl_mock"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if line.strip() == "READY":
                break
        mav = mavlink.MAVLink(None, 255, 190)
        sp = {s: mavlink.MAVLink_set_position_target_local_ned_message(
            0, s, 1, 1, 0x0C3F, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0).pack(mav) for s in range(1, 256)}
        warmup_end = time.monotonic() + 1.5
        t_start = t_end = None
        lpn = 0
        sim_ms0 = sim_ms1 = 0
        cpu0 = cpu1 = 0.0
        while True:
            now = time.monotonic()
            if t_start is None and now >= warmup_end:
                t_start, cpu0, lpn, sim_ms0 = now, _cpu_s(proc.pid), 0, sim_ms1
            if t_start is not None and now - t_start >= seconds:
                t_end, cpu1 = now, _cpu_s(proc.pid)
                break
            try:
                data, addr = sock.recvfrom(65535)
            except TimeoutError:
                continue
            i = 0
            size = len(data)
            while i + 12 <= size and data[i] == 0xFD:
                plen = data[i + 1]
                if data[i + 7] == 32 and data[i + 8] == 0:  # LOCAL_POSITION_NED
                    lpn += 1
                    if data[i + 5] == 1 and plen >= 4:
                        sim_ms1 = max(sim_ms1, struct.unpack_from("<I", data, i + 10)[0])
                    if setpoints:
                        sock.sendto(sp[data[i + 5]], addr)
                i += 12 + plen + (13 if data[i + 2] & 1 else 0)
        wall = t_end - t_start
        return {"n": n, "sim_per_wall": (sim_ms1 - sim_ms0) / 1000 / wall, "lpn_ratio": lpn / (n * RATE_HZ * wall),
                "cpu": (cpu1 - cpu0) / wall}
    finally:
        proc.terminate()
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        sock.close()


def encode_baseline(n: int = 1000, repeats: int = 5) -> dict[str, float]:
    cls = mavlink.MAVLink_local_position_ned_message
    enc = BatchEncoder(cls)
    rec = enc.empty(n)
    rec["x"] = np.random.default_rng(0).normal(size=n)
    rec["vx"] = np.nan
    sysids = (np.arange(n) % 255 + 1).astype(np.uint8)
    seqs = np.zeros(n, dtype=np.uint8)
    mav = mavlink.MAVLink(None, 1, 1)
    best_py = best_np = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for j in range(n):
            mav.srcSystem = int(sysids[j])
            cls(0, float(rec["x"][j]), 0.0, 0.0, float("nan"), float("nan"), float("nan")).pack(mav)
        best_py = min(best_py, time.perf_counter() - t)
        t = time.perf_counter()
        enc.encode(rec, sysids, 1, seqs)
        best_np = min(best_np, time.perf_counter() - t)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    payload = bytes(40)
    t = time.perf_counter()
    for _ in range(n):
        tx.sendto(payload, rx.getsockname())
    send_s = (time.perf_counter() - t) / n
    tx.close()
    rx.close()
    return {"pymavlink_us": best_py / n * 1e6, "batched_us": best_np / n * 1e6, "sendto_us": send_s * 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="250,500,1000")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--no-setpoints", action="store_true")
    ap.add_argument("--profile", default=None, metavar="FILE", help="cProfile the mock of the last size into FILE")
    args = ap.parse_args()
    base = encode_baseline()
    ratio = base["pymavlink_us"] / base["batched_us"]
    per_msg_fleet = 1e6 / (RATE_HZ * (base["pymavlink_us"] + base["sendto_us"]))
    print(f"baseline: pymavlink encode {base['pymavlink_us']:.2f} us/msg, batched {base['batched_us']:.2f} us/msg "
          f"(x{ratio:.1f}); sendto {base['sendto_us']:.2f} us; per-message encode+send alone caps one core at "
          f"~{per_msg_fleet:.0f} vehicles x 50 Hz, before any receive")
    print(f"{'N':>6} {'sim/wall':>9} {'LPN rate':>9} {'mock CPU':>9}  setpoints={'off' if args.no_setpoints else 'on'}")
    best = 0
    sizes = [int(x) for x in args.sizes.split(",")]
    for k, n in enumerate(sizes):
        r = run_fleet(n, args.seconds, not args.no_setpoints, args.profile if k == len(sizes) - 1 else None)
        ok = r["sim_per_wall"] >= 0.98 and r["lpn_ratio"] >= 0.95
        best = max(best, n) if ok else best
        verdict = "real time" if ok else "BEHIND"
        print(f"{n:>6} {r['sim_per_wall']:>9.3f} {r['lpn_ratio']:>9.3f} {r['cpu']:>9.2f}  {verdict}")
    print(f"largest fleet in real time at 50 Hz: {best} vehicles (target 1000: {best / 1000:.2f} of target)")


if __name__ == "__main__":
    main()
