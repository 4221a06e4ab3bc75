"""The mock's CPU per step in real time as `swarm-mav run` starts it for swarm1000: one network of 250
behind one socket (``sitl-mock --router --max-datagram 65000``), against a minimal ground station
that answers each step's positions with one datagram of 250 setpoints (velocity targets).

Per case: the steps measured (LOCAL_POSITION_NED datagrams received) and the mock process's user and
system CPU per step (from /proc, 10 ms ticks: read them over several rounds). Cases alternate, the
order reversed every other round: this tree, ``--baseline-tree DIR`` (a checkout of another commit,
first on PYTHONPATH), and this tree with each of ``--extra`` (sitl-mock arguments, e.g.
``--read-at-steps``). The vehicles stay on the ground (the setpoints are taken, not flown): the
receive, step and send paths are the ones a flight takes.

Usage: ``python benchmarks/bench_mock_router.py [--rounds 4] [--seconds 8] [--baseline-tree DIR]
[--extra=--read-at-steps]``
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from collections.abc import Sequence

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

N = 250
LPN_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _cpu_s(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of a process."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tck, int(fields[12]) / tck


def _setpoints() -> bytes:
    mav = mavlink.MAVLink(None, 255, 190)
    return b"".join(mavlink.MAVLink_set_position_target_local_ned_message(
        0, s, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 0.5, -0.2, 0, 0, 0, 0, 0, 0).pack(mav)
        for s in range(1, N + 1))


def run_mock(tree: str | None, seconds: float, extra: Sequence[str] = ()) -> tuple[int, float, float]:
    """(steps, user us a step, system us a step) of one mock over `seconds` after 1.5 s of warm-up."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.settimeout(1.0)
    cmd = [sys.executable, "-m", "sitl_mock", "--vehicles", str(N), "--gcs-port", str(sock.getsockname()[1]),
           "--router", "--max-datagram", "65000", "--no-velocity", "--prearm-s", "0", *extra]
    env = dict(os.environ)
    if tree is not None:  # (and run there: `python -m` puts the working directory first on sys.path)
        env["PYTHONPATH"] = tree + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tree)
    try:
        for line in proc.stdout:  # type: ignore[union-attr]
            if line.strip() == "READY":
                break
        sp = _setpoints()
        start = time.monotonic() + 1.5
        t0 = None
        steps = 0
        c0 = (0.0, 0.0)
        while t0 is None or time.monotonic() - t0 < seconds:
            try:
                data, addr = sock.recvfrom(65535)
            except TimeoutError:
                continue
            if t0 is None and time.monotonic() >= start:
                t0, c0, steps = time.monotonic(), _cpu_s(proc.pid), 0
            if len(data) > 12 and data[0] == 0xFD and data[7] == LPN_ID and data[8] == 0:  # a step's positions
                steps += 1
                sock.sendto(sp, addr)
        c1 = _cpu_s(proc.pid)
        return steps, (c1[0] - c0[0]) / steps * 1e6, (c1[1] - c0[1]) / steps * 1e6
    finally:
        proc.terminate()
        try:
            proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        sock.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--baseline-tree", default=None, metavar="DIR")
    ap.add_argument("--extra", action="append", default=[], metavar="ARGS",
                    help="a case of this tree with these sitl-mock arguments (space-separated); repeatable")
    args = ap.parse_args()
    cases: list[tuple[str, str | None, list[str]]] = [("this", None, [])]
    if args.baseline_tree:
        cases.insert(0, ("base", os.path.abspath(args.baseline_tree), []))
    cases += [(f"this {e}", None, e.split()) for e in args.extra]
    totals: dict[str, list[float]] = {name: [] for name, _, _ in cases}
    for r in range(args.rounds):
        for name, tree, extra in (cases if r % 2 == 0 else cases[::-1]):
            steps, user, system = run_mock(tree, args.seconds, extra)
            totals[name].append(user + system)
            print(f"round {r + 1} {name}: {steps} steps, user {user:.0f} + sys {system:.0f} = {user + system:.0f} us "
                  f"a step (load {os.getloadavg()[0]:.2f})", flush=True)
    ref = sum(totals["this"])
    for name, values in totals.items():
        print(f"{name}: {sum(values) / len(values):.0f} us a step on average, x{sum(values) / ref:.3f} of this tree's")


if __name__ == "__main__":
    main()
