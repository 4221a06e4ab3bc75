"""The coordinator's link work per tick at swarm1000's shape, by CPU time, against a base tree.

4 MAVLink networks x 250 vehicles over loopback (a ``NetworkLink`` of 4 ``PymavlinkLink``, as
``swarm-mav run`` opens for swarm1000), each network's vehicles behind one socket of ours that
sends, per tick, the step's 250 LOCAL_POSITION_NED frames packed in one datagram (as ``sitl-mock
--router`` does) and takes the 250 setpoints. Per tick: ``poll(0)`` (receive + decode), then
``send_setpoints`` of a 1,000-vehicle batch as ``flight.setpoint_batch`` builds it. CPU time by
``time.thread_time`` around each call; a frame tap on, as the run's recorder has.

The base tree (a checkout of the base commit, e.g. ``git worktree add /tmp/base-perf 5a099f4``) and
this tree run alternately, one child process per round, the same ticks, and the parent prints
the ratios (this / base) of the per-round medians. Every child also hashes the datagrams its
vehicles received (every byte of every setpoint datagram) and the positions it decoded: the
parent asserts both trees give the same digests, i.e. the same bytes on the wire.

--staggered: each network's datagram is sent and polled on its own, as in real time, where the four
mocks' steps arrive apart (without it the four are in before one poll, as a lockstep step's are).

Run: python benchmarks/bench_link_tick.py --base /tmp/base-perf [--rounds 6 --ticks 300] [--staggered]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
NETWORKS, PER_NETWORK = 4, 250


def _child(ticks: int, staggered: bool) -> dict:
    os.environ.setdefault("MAVLINK20", "1")
    import numpy as np
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    import swarm_mav
    from swarm_mav.link import SetpointBatch, wait_heartbeats
    from swarm_mav.link.networks import NetworkLink
    from swarm_mav.link.packing import LOOPBACK_DATAGRAM
    from swarm_mav.link.pymavlink import PymavlinkLink

    subs = [PymavlinkLink(["udpin:127.0.0.1:0"], max_datagram_bytes=LOOPBACK_DATAGRAM) for _ in range(NETWORKS)]
    link = NetworkLink(subs).open()
    tapped: list[tuple[str, int, bytes]] = []  # the run's recorder taps every frame in and out (RunRecorder.on_frame)
    link.on_frame = lambda direction, key, data, t: tapped.append((direction, key, data))
    vehicles = []
    for sub in subs:
        port = int(sub.local_addresses()[0].rsplit(":", 1)[1])
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        hb = b"".join(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 0x03040000, 3, 3).pack(
            mavlink2.MAVLink(None, srcSystem=k, srcComponent=1)) for k in range(1, PER_NETWORK + 1))
        s.sendto(hb, ("127.0.0.1", port))
        vehicles.append((s, ("127.0.0.1", port)))
    keys = [j * 256 + k for j in range(NETWORKS) for k in range(1, PER_NETWORK + 1)]
    wait_heartbeats(link, keys, 5.0)
    for s, _ in vehicles:  # the first heartbeat of the link
        _drain(s)
    mavs = [[mavlink2.MAVLink(None, srcSystem=k, srcComponent=1) for k in range(1, PER_NETWORK + 1)]
            for _ in range(NETWORKS)]
    rng = np.random.default_rng(7)
    n = len(keys)
    sid = np.array(keys, dtype=np.int64)
    wire, seen = hashlib.sha256(), hashlib.sha256()
    send_s: list[float] = []
    poll_s: list[float] = []
    for k in range(ticks):
        t_ms = 20 * k
        got, cpu = 0, 0.0
        for j, ((s, addr), ms) in enumerate(zip(vehicles, mavs)):
            pv = rng.normal(0.0, 30.0, (PER_NETWORK, 6)).astype(np.float32).tolist()  # (whole payloads)
            s.sendto(b"".join(mavlink2.MAVLink_local_position_ned_message(t_ms, *p).pack(m)
                              for m, p in zip(ms, pv)), addr)
            want = (j + 1) * PER_NETWORK if staggered else (NETWORKS * PER_NETWORK if j == NETWORKS - 1 else 0)
            while got < want:  # (on a busy machine a step may take two polls)
                t0 = time.thread_time()
                r = link.poll(0.05)
                cpu += time.thread_time() - t0
                got += len(r.positions)
                pos = r.positions
                seen.update(np.ascontiguousarray(pos.sysid).tobytes() + np.ascontiguousarray(pos.xyz).tobytes())
        poll_s.append(cpu)
        batch = SetpointBatch(sid.copy(), np.full(n, t_ms, dtype=np.int64), np.full(n, 1, dtype=np.int64),
                              np.full(n, 0x0DC7, dtype=np.int64), np.zeros((n, 3)), rng.normal(0, 2, (n, 3)),
                              rng.normal(0, 1, (n, 3)), np.zeros(n), np.zeros(n))
        t0 = time.thread_time()
        sent = link.send_setpoints(batch)
        send_s.append(time.thread_time() - t0)
        assert sent == n, sent
        for s, _ in vehicles:
            for d in _drain(s):
                wire.update(d)
        for direction, key, data in tapped:
            wire.update(f"{direction}{key}".encode() + data)
        tapped.clear()
    link.close()
    return {"tree": str(Path(swarm_mav.__file__).parent.parent), "send_us": 1e6 * statistics.median(send_s),
            "poll_us": 1e6 * statistics.median(poll_s), "wire": wire.hexdigest(), "positions": seen.hexdigest()}


def _drain(s: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(s.recv(1 << 16))
        except BlockingIOError:
            return out


def _run(tree: str, ticks: int, staggered: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=tree)
    out = subprocess.run([sys.executable, __file__, "--child", "--ticks", str(ticks)]
                         + (["--staggered"] if staggered else []), env=env, check=True,
                         capture_output=True, text=True, cwd="/")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(r["tree"]).resolve() == Path(tree).resolve(), (r["tree"], tree)
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=False, default="/tmp/base-perf", help="the base tree's checkout")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--ticks", type=int, default=300)
    ap.add_argument("--staggered", action="store_true",
                    help="each network's step polled on its own (as in real time, where the steps arrive apart)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(_child(a.ticks, a.staggered)))
        return
    trees = {"base": a.base, "this": str(HERE)}
    res: dict[str, list[dict]] = {"base": [], "this": []}
    for i in range(a.rounds):
        for name in (("base", "this") if i % 2 == 0 else ("this", "base")):
            res[name].append(_run(trees[name], a.ticks, a.staggered))
    for key in ("wire", "positions"):
        digests = {r[key] for rs in res.values() for r in rs}
        assert len(digests) == 1, f"{key} differ between the trees: {digests}"
    print(f"{NETWORKS} networks x {PER_NETWORK} vehicles{', steps polled apart' if a.staggered else ''}, "
          f"{a.rounds} rounds x {a.ticks} ticks; CPU us per tick "
          f"(median of ticks, median of rounds); same wire bytes and positions in every run")
    for what in ("send_us", "poll_us"):
        b = statistics.median(r[what] for r in res["base"])
        t = statistics.median(r[what] for r in res["this"])
        ratios = [x[what] / y[what] for x, y in zip(res["this"], res["base"])]
        print(f"  {what[:-3]:5s} base {b:7.1f}  this {t:7.1f}  ratio {t / b:.3f} "
              f"(per round {min(ratios):.3f}..{max(ratios):.3f})")


if __name__ == "__main__":
    main()
