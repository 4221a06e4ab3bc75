"""Link-layer cost, as ratios against baselines measured in the same run.

1. Per vehicle-tick cost of ``PymavlinkLink.poll(0)`` (receive + decode N LOCAL_POSITION_NED) plus
   ``send_setpoints`` (encode + send N SET_POSITION_TARGET_LOCAL_NED), against raw Python UDP
   ``recvfrom`` + ``sendto`` of the same datagrams, at N = 6, 100, 1000; then the same with a
   PX4-like telemetry mix on top ("mix": per vehicle-tick also 0.2 ATTITUDE and 0.2
   GLOBAL_POSITION_INT, as at 10 Hz against 50 Hz positions, and 0.02 SYS_STATUS; ATTITUDE and
   SYS_STATUS have no handler, so the link only checks and counts them).
2. The batched codec against pymavlink's per-message encode / decode, plain and signed, and the
   vectorised CRC against the per-frame (fastcrc) CRC.

Run: python benchmarks/bench_link.py [--ticks 200]
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import argparse
import hashlib
import socket
import statistics
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.link import SetpointBatch, codec, wait_heartbeats
from swarm_mav.link.pymavlink import PymavlinkLink


def _lpn_frames(n: int, t_ms: int) -> list[bytes]:
    out = []
    for s in range(1, n + 1):
        mav = mavlink2.MAVLink(None, srcSystem=(s - 1) % 255 + 1, srcComponent=1)
        mav.seq = t_ms & 0xFF
        out.append(mavlink2.MAVLink_local_position_ned_message(t_ms, 0.1 * s, -0.2 * s, -5.0, 0.3, 0.1, 0.0).pack(mav))
    return out


def _drain(sock: socket.socket) -> int:
    n = 0
    while True:
        try:
            sock.recvfrom(65535)
            n += 1
        except BlockingIOError:
            return n


def _mix_frames(n: int, t_ms: int, k: int) -> list[bytes]:
    """Tick k's cold telemetry: ATTITUDE and GLOBAL_POSITION_INT from a fifth of the vehicles
    (staggered, so each vehicle sends each at 10 Hz), SYS_STATUS from a fiftieth."""
    out = []
    for s in range(1, n + 1):
        mav = mavlink2.MAVLink(None, srcSystem=(s - 1) % 255 + 1, srcComponent=1)
        if (s + k) % 5 == 0:
            out.append(mavlink2.MAVLink_attitude_message(t_ms, 0.01, -0.02, 1.5, 0.0, 0.0, 0.1).pack(mav))
            out.append(mavlink2.MAVLink_global_position_int_message(t_ms, 473977420 + s, 85455940, 500000, 10000,
                                                                    0, 0, 0, 9000).pack(mav))
        if (s + k) % 50 == 0:
            out.append(mavlink2.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 100, 80, 0, 0, 0, 0, 0, 0).pack(mav))
    return out


def bench_tick(n: int, ticks: int, mix: bool = False) -> tuple[float, float]:
    """(link us per vehicle-tick, raw UDP us per vehicle-tick), medians over ticks."""
    n_ids = min(n, 255)  # sysids are one byte: beyond 255 vehicles the ids repeat (one link per 255)
    link = PymavlinkLink(["udpin:127.0.0.1:0"], socket_buffer_bytes=16 << 20).open()
    port = int(link.local_addresses()[0].rsplit(":", 1)[1])
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 << 20)
    veh.bind(("127.0.0.1", 0))
    veh.setblocking(False)
    for s in range(1, n_ids + 1):
        mav = mavlink2.MAVLink(None, srcSystem=s, srcComponent=1)
        veh.sendto(mavlink2.MAVLink_heartbeat_message(2, 12, 0x1D, 0x03040000, 3, 3).pack(mav), ("127.0.0.1", port))
    wait_heartbeats(link, list(range(1, n_ids + 1)), 5.0)
    frames = _lpn_frames(n, 1000)
    cold = [_mix_frames(n, 1000, k) for k in range(10)] if mix else [[]]
    sysid = np.array([(i % 255) + 1 for i in range(n)])
    rng = np.random.default_rng(0)
    link_t, raw_t = [], []
    # raw baseline sockets: the same datagrams, the same direction pattern
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 << 20)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    rx_addr = rx.getsockname()
    sp_frames = codec.encode_setpoints(SetpointBatch.make(sysid, 0x0C3F, acceleration=np.ones((n, 3))),
                                       seq0=0, src_system=255, src_component=190).frames()
    veh_addr = veh.getsockname()
    _drain(veh)
    for k in range(ticks):
        tick_frames = frames + cold[k % len(cold)]
        for f in tick_frames:
            veh.sendto(f, ("127.0.0.1", port))
        acc = rng.normal(0, 1, (n, 3))
        t0 = time.perf_counter()
        r = link.poll(0)
        link.send_setpoints(SetpointBatch.make(sysid, 0x0C3F, acceleration=acc))
        t1 = time.perf_counter()
        if len(r.positions) != n:
            raise SystemExit(f"N={n}: poll returned {len(r.positions)} positions, expected {n}")
        link_t.append((t1 - t0) / n)
        _drain(veh)
        # raw: the vehicle datagrams into rx, then recvfrom each and sendto each setpoint
        for f in tick_frames:
            veh.sendto(f, rx_addr)
        t0 = time.perf_counter()
        recvfrom, sendto = rx.recvfrom, rx.sendto
        got = 0
        while True:
            try:
                recvfrom(65535)
                got += 1
            except BlockingIOError:
                break
        for f in sp_frames:
            sendto(f, veh_addr)
        t1 = time.perf_counter()
        raw_t.append((t1 - t0) / n)
        _drain(veh)
    link.close()
    veh.close()
    rx.close()
    return statistics.median(link_t) * 1e6, statistics.median(raw_t) * 1e6


def _timeit(fn, reps: int) -> float:
    best = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best.append(time.perf_counter() - t0)
    return statistics.median(best)


def bench_codec(n: int, reps: int = 15) -> dict[str, float]:
    rng = np.random.default_rng(1)
    b = SetpointBatch.make(rng.integers(1, 256, n), 0x0C3F, acceleration=rng.normal(0, 1, (n, 3)),
                           time_boot_ms=rng.integers(0, 2**31, n))
    key = hashlib.sha256(b"bench").digest()
    msgs = [mavlink2.MAVLink_set_position_target_local_ned_message(int(b.time_boot_ms[i]), int(b.sysid[i]), 1, 1,
                                                                   0x0C3F, 0, 0, 0, 0, 0, 0,
                                                                   *map(float, b.acceleration[i]), 0, 0)
            for i in range(n)]
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    smav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    smav.signing.secret_key, smav.signing.sign_outgoing = key, True
    signer = codec.Signer(key)
    frames = _lpn_frames(n, 5)
    rxm = mavlink2.MAVLink(None)
    out = {
        "enc_pymavlink": _timeit(lambda: [m.pack(mav) for m in msgs], reps),
        "enc_batched": _timeit(lambda: codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190), reps),
        "enc_batched_scalar_crc": _timeit(lambda: codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190,
                                                                          crc="scalar"), reps),
        "enc_batched_rows": _timeit(lambda: codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190,
                                                                    crc="rows"), reps),
        "enc_batched_vector_crc": _timeit(lambda: codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190,
                                                                          crc="vector"), reps),
        "enc_pymavlink_signed": _timeit(lambda: [m.pack(smav) for m in msgs], reps),
        "enc_batched_signed": _timeit(lambda: codec.encode_setpoints(b, seq0=0, src_system=255, src_component=190,
                                                                      signer=signer), reps),
        "dec_pymavlink": _timeit(lambda: [rxm.decode(bytearray(f)) for f in frames], reps),
        "dec_batched": _timeit(lambda: codec.decode_local_position_ned(frames), reps),
        "dec_batched_vector_crc": _timeit(lambda: codec.decode_local_position_ned(frames, crc="vector"), reps),
    }
    return {k: v / n * 1e6 for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=200)
    args = ap.parse_args()
    print("poll + send_setpoints per vehicle-tick (median), vs raw UDP recvfrom + sendto of the same datagrams")
    print(f"{'N':>6} {'link us':>9} {'raw us':>8} {'ratio':>6} {'link core % at 50 Hz':>21}")
    for mix in (False, True):
        for n in (6, 100, 1000):
            ticks = args.ticks if n < 1000 else max(20, args.ticks // 4)
            lk, raw = bench_tick(n, ticks, mix)
            print(f"{n:>6} {lk:>9.2f} {raw:>8.2f} {lk / raw:>6.2f} {lk * n * 50 / 1e4:>20.1f}%"
                  + ("  mix" if mix else ""))
    print()
    print("codec per message (us, median), batched vs pymavlink")
    for n in (6, 16, 40, 100, 250, 1000):
        r = bench_codec(n)
        print(f"N={n:>4}: encode {r['enc_batched']:.2f} vs {r['enc_pymavlink']:.2f}"
              f" (x{r['enc_pymavlink'] / r['enc_batched']:.1f});"
              f" signed {r['enc_batched_signed']:.2f} vs {r['enc_pymavlink_signed']:.2f}"
              f" (x{r['enc_pymavlink_signed'] / r['enc_batched_signed']:.1f});"
              f" decode {r['dec_batched']:.2f} vs {r['dec_pymavlink']:.2f}"
              f" (x{r['dec_pymavlink'] / r['dec_batched']:.1f});"
              f" enc rows/numpy+scalar CRC/numpy+vector CRC {r['enc_batched_rows']:.2f}"
              f"/{r['enc_batched_scalar_crc']:.2f}"
              f"/{r['enc_batched_vector_crc']:.2f}"
              f"; dec scan/vector CRC {r['dec_batched']:.2f}/{r['dec_batched_vector_crc']:.2f}")


if __name__ == "__main__":
    main()
