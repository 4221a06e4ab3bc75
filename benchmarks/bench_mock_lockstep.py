"""sitl-mock's own CPU per lockstep step, as the coordinator's lockstep run drives it (N = 6 by default).

For each fleet size N the benchmark starts ``sitl-mock --lockstep --vehicles N --gcs-port P
--no-velocity --prearm-s 0`` (the flags `swarm-mav run --lockstep` passes, PX4 layout), and a minimal
ground station on P written with plain sockets and pre-packed frames (no parsing beyond the message
id), so that the mock, not the client, is what is measured:

- set GLOBAL_POSITION_INT to 5 Hz and EXTENDED_SYS_STATE to 2 Hz (as `swarm_mav.coordinator.phases`
  does), arm, NAV_TAKEOFF, tick with TIMESYNC until every vehicle is above 2 m, then OFFBOARD;
- then, for ``--steps`` steps, answer each step's LOCAL_POSITION_NED of every vehicle with one
  velocity SET_POSITION_TARGET_LOCAL_NED (the "step done" of the lockstep protocol, sitl_mock.cli).

It reports over the measured steps: the mock's CPU per step (from /proc, user + system), the wall
time per step of the whole ping-pong, and the ratio against a baseline measured in the same run: a
plain Python child with N UDP sockets that answers the same ping-pong without MAVLink or physics (the
floor two Python processes impose). With ``--profile FILE`` the mock runs under cProfile.

With ``--router`` the mock runs as `swarm-mav run` starts it (``--router``: every vehicle behind one
socket, a step's telemetry packed into datagrams of at most 1,472 bytes), and the ground station sends
each step's setpoints packed the same way (one datagram for up to 22 vehicles).

``--max-datagram B`` (with ``--router``): the mock's datagrams of at most B bytes, as `swarm-mav run`
asks of its embedded mock on loopback (65000: a step's positions in one datagram); the setpoints are
then packed the same way. ``--baseline-tree DIR`` (a checkout of another commit) runs the same mock
from DIR too, alternating with this tree for ``--rounds`` rounds, and prints the CPU ratio.

Usage: ``python benchmarks/bench_mock_lockstep.py [--sizes 6,100] [--steps 2000] [--router] [--profile FILE]
[--max-datagram B] [--baseline-tree DIR --rounds R]``
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.ports import free_udp_ports
from swarm_mav.link.packing import pack_datagrams

m = mavlink
LPN_ID = m.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # 32
ACK_ID = m.MAVLINK_MSG_ID_COMMAND_ACK  # 77


def _cpu_s(pid: int) -> float:
    return sum(_cpu_split_s(pid))


def _cpu_split_s(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of a process."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tck, int(fields[12]) / tck


def _msgids(data: bytes) -> list[tuple[int, int]]:
    """[(sysid, msgid)] of the MAVLink 2 frames in one datagram."""
    out = []
    i, size = 0, len(data)
    while i + 12 <= size and data[i] == 0xFD:
        out.append((data[i + 5], data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)))
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    return out


class Gcs:
    def __init__(self, n: int, router: bool = False, max_datagram: int | None = None) -> None:
        self.n, self.router, self.max_datagram = n, router, max_datagram
        self.port = free_udp_ports(1)[0]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", self.port))
        self.sock.settimeout(10.0)
        self.mav = m.MAVLink(None, 255, 190)
        self.addr: dict[int, tuple[str, int]] = {}
        self.lpn_seen = 0

    def pack(self, msg: object) -> bytes:
        out = msg.pack(self.mav)  # type: ignore[attr-defined]
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return out

    def recv(self) -> list[tuple[int, int]]:
        data, addr = self.sock.recvfrom(65535)
        ids = _msgids(data)
        for sysid, _ in ids:  # (behind a router, every vehicle's frames come from one address)
            self.addr.setdefault(sysid, addr)
        return ids

    def wait_step(self) -> None:
        """Receive until every vehicle's LOCAL_POSITION_NED of the current step has arrived."""
        got = 0
        while got < self.n:
            for _, msgid in self.recv():
                got += msgid == LPN_ID

    def send_all(self, frames: dict[int, bytes]) -> None:
        if self.router:  # one address: frames back to back, whole frames, <= MAX_DATAGRAM a datagram
            addr = next(iter(self.addr.values()))
            packed = pack_datagrams(list(frames.values()), *([self.max_datagram] if self.max_datagram else []))
            for datagram in packed[0]:
                self.sock.sendto(datagram, addr)
            return
        for sysid, frame in frames.items():
            self.sock.sendto(frame, self.addr[sysid])

    def command_all(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send_all({s: self.pack(m.MAVLink_command_long_message(s, 1, command, 0, *p)) for s in self.addr})


def _sysids(n: int) -> list[int]:
    return [k % 255 + 1 for k in range(n)]


def run_mock(n: int, steps: int, profile: str | None, router: bool = False, max_datagram: int | None = None,
             tree: str | None = None) -> dict[str, float]:
    gcs = Gcs(n, router, max_datagram)
    cmd = [sys.executable, "-m", "sitl_mock", "--lockstep", "--vehicles", str(n), "--gcs-port", str(gcs.port),
           "--reuse-sysids", "--no-velocity", "--prearm-s", "0", "--lockstep-timeout-s", "5"]
    if router:
        cmd.append("--router")
        if max_datagram:
            cmd += ["--max-datagram", str(max_datagram)]
    if profile:
        cmd[1:3] = ["-m", "cProfile", "-o", profile, "-m", "sitl_mock"]
    env = dict(os.environ)
    if tree is not None:  # (first on the path, and the working directory: `python -m` puts it first)
        env["PYTHONPATH"] = tree + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tree)
    try:
        for line in proc.stdout:  # type: ignore[union-attr]
            if line.strip() == "READY":
                break
        while len(gcs.addr) < min(n, 255):  # every vehicle heartbeats at step 0
            gcs.recv()
        tick = {s: gcs.pack(m.MAVLink_timesync_message(0, 1)) for s in gcs.addr}
        if router:  # one TIMESYNC reaches every vehicle behind the socket (as the link sends it)
            tick = dict([next(iter(tick.items()))])
        gcs.command_all(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000)
        gcs.command_all(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 500_000)
        gcs.command_all(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.command_all(m.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7)
        for _ in range(int(12 * 50)):  # take-off: ~7 s of sim time to 2 m (PX4 flavour), ticked
            gcs.wait_step()
            gcs.send_all(tick)
        setpoint = {s: gcs.pack(m.MAVLink_set_position_target_local_ned_message(
            0, s, 1, m.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 0.5, -0.2, 0.0, 0, 0, 0, 0, 0)) for s in gcs.addr}
        for _ in range(10):
            gcs.wait_step()
            gcs.send_all(setpoint)
        gcs.command_all(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
        for _ in range(20):
            gcs.wait_step()
            gcs.send_all(setpoint)
        t0, (u0, s0) = time.perf_counter(), _cpu_split_s(proc.pid)
        for _ in range(steps):
            gcs.wait_step()
            gcs.send_all(setpoint)
        wall = time.perf_counter() - t0
        u1, s1 = _cpu_split_s(proc.pid)
        return {"n": n, "cpu_us": (u1 - u0 + s1 - s0) / steps * 1e6, "sys_us": (s1 - s0) / steps * 1e6,
                "wall_us": wall / steps * 1e6}
    finally:
        proc.terminate()
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        gcs.sock.close()


_ECHO = textwrap.dedent("""
    import socket, sys, selectors
    n, port = int(sys.argv[1]), int(sys.argv[2])
    socks = []
    sel = selectors.DefaultSelector()
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); s.setblocking(False)
        socks.append(s); sel.register(s, selectors.EVENT_READ)
    payload = bytes(40)
    print("READY", flush=True)
    while True:
        for s in socks:
            s.sendto(payload, ("127.0.0.1", port))
        got = 0
        while got < n:
            for key, _ in sel.select():
                while True:
                    try:
                        data = key.fileobj.recv(2048)
                    except BlockingIOError:
                        break
                    if data == b"stop":
                        sys.exit(0)
                    got += 1
""")


def pingpong(n: int, steps: int) -> dict[str, float]:
    """A plain Python child with n sockets, the same step protocol, no MAVLink: the floor."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(10.0)
    proc = subprocess.Popen([sys.executable, "-c", _ECHO, str(n), str(sock.getsockname()[1])],
                            stdout=subprocess.PIPE, text=True)
    try:
        proc.stdout.readline()  # type: ignore[union-attr]
        addrs: set[tuple[str, int]] = set()
        payload = bytes(53)

        def one_step() -> None:
            got = 0
            while got < n:
                _, addr = sock.recvfrom(2048)
                addrs.add(addr)
                got += 1
            for a in addrs:
                sock.sendto(payload, a)

        for _ in range(200):
            one_step()
        t0, c0 = time.perf_counter(), _cpu_s(proc.pid)
        for _ in range(steps):
            one_step()
        wall, cpu = time.perf_counter() - t0, _cpu_s(proc.pid) - c0
        for a in addrs:
            sock.sendto(b"stop", a)
        return {"cpu_us": cpu / steps * 1e6, "wall_us": wall / steps * 1e6}
    finally:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        sock.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="6,100")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--profile", default=None, metavar="FILE", help="cProfile the mock of the first size into FILE")
    ap.add_argument("--router", action="store_true", help="the mock behind one socket (sitl-mock --router), "
                    "setpoints packed, as `swarm-mav run` flies it")
    ap.add_argument("--max-datagram", type=int, default=None, help="with --router: datagrams of at most B bytes")
    ap.add_argument("--baseline-tree", default=None, metavar="DIR", help="A/B: the same mock from DIR, alternating")
    ap.add_argument("--rounds", type=int, default=3, help="with --baseline-tree: rounds of (this tree, baseline)")
    args = ap.parse_args()
    if args.baseline_tree:
        against_baseline(args)
        return
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; {args.steps} measured steps")
    print(f"{'N':>5} {'mock CPU us/step':>17} {'of it sys':>10} {'wall us/step':>13} {'x real time':>12} "
          f"{'echo CPU us':>12} "
          f"{'echo wall us':>13} {'mock/echo CPU':>14}")
    for k, n in enumerate(int(x) for x in args.sizes.split(",")):
        base = pingpong(n, args.steps)
        r = run_mock(n, args.steps, args.profile if k == 0 else None, args.router, args.max_datagram)
        print(f"{n:>5} {r['cpu_us']:>17.0f} {r['sys_us']:>10.0f} {r['wall_us']:>13.0f} {20_000 / r['wall_us']:>11.1f}x "
              f"{base['cpu_us']:>12.0f} {base['wall_us']:>13.0f} {r['cpu_us'] / base['cpu_us']:>13.1f}x")


def against_baseline(args: argparse.Namespace) -> None:
    """This tree's mock and the baseline tree's, alternating (the order reversed every other round),
    the same sizes and flags: CPU per step of each and their ratio, per round."""
    base = str(Path(args.baseline_tree).resolve())
    for n in (int(x) for x in args.sizes.split(",")):
        ratios = []
        for r in range(args.rounds):
            got = {}
            for name in (("this", "base") if r % 2 == 0 else ("base", "this")):
                got[name] = run_mock(n, args.steps, None, args.router, args.max_datagram,
                                     base if name == "base" else None)
            ratios.append(got["this"]["cpu_us"] / got["base"]["cpu_us"])
            print(f"N {n} round {r + 1}: this {got['this']['cpu_us']:.0f} us/step, base {got['base']['cpu_us']:.0f} "
                  f"us/step: x{ratios[-1]:.3f}  (load {os.getloadavg()[0]:.2f})", flush=True)
        print(f"N {n}: this / base CPU per step, median of {len(ratios)}: x{sorted(ratios)[len(ratios) // 2]:.3f}")


if __name__ == "__main__":
    main()
