"""`sitl-mock`: mock PX4 / ArduPilot vehicles speaking MAVLink 2 on loopback.

Contracts other code relies on
==============================

1. **Vehicles.** ``--mission M.yaml`` (read with ``swarm_mav.mission.load_mission``) gives the count,
   the autopilot flavour, the sysids and, for vehicle i, its HOME = mission origin + its initial
   (north, east) offset (flat earth). Without a mission: ``--vehicles N`` homes on a 5 m grid around
   ``--home LAT,LON,ALT`` (default CMAC -35.363261,149.165230,584). Vehicle i boots disarmed on the
   ground at home; LOCAL_POSITION_NED starts at (0, 0, 0) in its own frame (EKF origin = home), and
   GLOBAL_POSITION_INT / HOME_POSITION / GPS_GLOBAL_ORIGIN give the geodetic truth.
2. **Endpoints.** PX4 (``--autopilot px4``): vehicle i sends UDP to 127.0.0.1:(base + i − 1), base
   ``--base-port`` (default 14540), from its own socket, and answers whatever address last sent it a
   valid frame. ``--gcs-port P``: every vehicle sends to the one port P (as PX4 instances >= 10 all
   send to 14549), still each from its own socket. ArduPilot (``--autopilot ardupilot``): vehicle i
   is a TCP server on base + 10 (i − 1) (default base 5760); ``--out udp:127.0.0.1:P`` adds UDP output
   to P + i − 1 (with ``--gcs-port P``: all to P). Then stdout gets one line per vehicle::

       vehicle 1 sysid 1 connect udpin:127.0.0.1:14540 mavsdk udpin://127.0.0.1:14540
       vehicle 1 sysid 1 connect tcp:127.0.0.1:5760 mavsdk tcpout://127.0.0.1:5760 [out udpin:127.0.0.1:14550]

   (``connect`` is a pymavlink connection string, ``mavsdk`` a MAVSDK one), then ``READY`` once every
   socket is bound, flushed. Free ports for tests: ``sitl_mock.ports.free_udp_ports(n)`` /
   ``free_tcp_ports(n, stride=10)``. It runs until SIGINT / SIGTERM, then prints a one-line report
   (signing rejections, garbage bytes, late steps) on stderr and exits 0.
3. **In process.** ``with sitl_mock.MockFleet(MockConfig(...)) as fleet:`` runs the same server in a
   background thread; ``fleet.endpoints``, ``fleet.true_positions("local" | "mission")``,
   ``fleet.true_velocities()``, ``fleet.true_accelerations()``, ``fleet.sim_time_s()``.
4. **Lockstep** (``--lockstep``). Physics step dt = 1 / ``--rate-hz`` (default 50 Hz). At step k the
   mock sends every stream due at sim time t_k = k·dt (LOCAL_POSITION_NED every step by default,
   HEARTBEAT every 1 s of sim time, ...; every vehicle also heartbeats at step 0). A stream of
   interval I steps is due when k % I == 0, for every vehicle at once (in real time the phases are
   staggered by vehicle index instead, to spread a large fleet's work; behind ``--router`` the vehicles
   come in ten phase groups). It then waits until, for every live (not killed) vehicle, it has
   received from the ground station at least one
   SET_POSITION_TARGET_LOCAL_NED, or one TIMESYNC request (tc1 = 0), since that vehicle's step-k
   telemetry -- that is "step done" -- or until ``--lockstep-timeout-s`` (default 0.5 s wall)
   passes; then it applies the setpoints and advances one step. A ground station therefore sends
   TIMESYNC as its tick whenever it sends no setpoint (e.g. during take-off), and sends one tick per
   vehicle per step: a second one can arrive after the step it answered and then counts for the
   next. Behind ``--router`` a TIMESYNC (it has no target) reaches every vehicle, so one per step is
   every vehicle's tick. Commands, parameters and mode changes are handled as they arrive (their ACKs go out at once,
   stamped t_k); send them before the step's tick, or they race the next step. Sim time never
   depends on wall time, so two runs with the same inputs produce byte-identical telemetry.
   ``--speedup K`` instead runs K× wall time (default 1: real time).
5. **Sensing.** ``--no-velocity`` publishes NaN vx/vy/vz in LOCAL_POSITION_NED (position-only
   sensing; swarm-mav's own runs pass it). ``--position-noise S`` adds N(0, S²) to its x, y, z, seeded
   by ``--seed``. ``--vehicle-model px4|arducopter|FILE`` (or the mission's ``vehicles.model``)
   replaces the ideal double integrator by a calibrated autopilot (`sitl_mock.vehicle_model`): its
   velocity loop, acceleration path, limits, its own velocity-estimate error (the true vehicle
   drifts) and the reported position's error (``--truth-out`` keeps the truth); its telemetry
   latency and jitter apply in real time when no ``--latency-ms`` / ``--jitter-ms`` is given.
6. **Faults.** ``--loss P`` (each datagram, both directions), ``--latency-ms L`` (one way), ``--jitter-ms
   J`` (+U(0, J)), ``--duplicate P``, ``--reorder P``, ``--kill VEHICLE@T`` (silent from sim time T;
   repeatable), ``--reboot VEHICLE@T`` (silent 1 s, then boots again at home: time_boot_ms restarts,
   disarmed), ``--jump VEHICLE@T:N,E[,D]`` (its LOCAL_POSITION_NED steps and stays shifted, as after an
   EKF origin reset; the vehicle does not move). ``--prearm-s S`` (default 2, sim time) refuses arming
   after boot with the autopilot's text (PX4 "Arming denied: Resolve system health failures first",
   result TEMPORARILY_REJECTED; ArduPilot "Arm: Need Position Estimate", result FAILED); in the
   ArduPilot flavour a DO_SET_MODE to GUIDED during that time is ACKed ACCEPTED and the heartbeat
   keeps the old mode.
   ``--reject-offboard``: PX4 refuses OFFBOARD with TEMPORARILY_REJECTED (PX4's mode-denied result);
   ArduPilot refuses GUIDED with FAILED.
7. **Parameters** (PARAM_REQUEST_LIST / READ / SET, and ``--param NAME=VALUE``): PX4 COM_OBL_RC_ACT,
   COM_OF_LOSS_T, NAV_RCL_ACT, MIS_TAKEOFF_ALT, COM_DISARM_LAND, COM_DISARM_PRFLT, MAV_SYS_ID (INT32
   encoded bytewise, as PX4 does); ArduPilot GUID_TIMEOUT, MAV_SYSID (alias SYSID_THISMAV),
   DISARM_DELAY, WPNAV_SPEED_UP, LAND_SPEED (C-cast floats).
8. **Signing** (``--signing-key FILE``: 64 hex digits, or 32 raw bytes, or else a passphrase hashed
   with SHA-256 as MAVProxy's ``signing setup`` does). Every frame but RADIO_STATUS must be MAVLink 2
   signed with the key (and a fresh timestamp); the rest are rejected, counted, reported in a
   STATUSTEXT (at most every 5 s) and on exit. The mock signs what it sends.
"""

from __future__ import annotations

import argparse
import hashlib
import signal
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sitl_mock.config import MockConfig
    from sitl_mock.vehicle_model import VehicleModel

from swarm_mav.errorline import OneLineParser
from swarm_mav.errorline import port_number as port

__all__ = ["main", "build_parser", "config_from_args"]


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="sitl-mock", description="Mock PX4 / ArduPilot vehicles speaking MAVLink 2 "
                                "on loopback (simulated double integrators, or calibrated autopilot models). "
                                "Prints one 'vehicle ... connect ...' line per vehicle, then READY; "
                                "stops on Ctrl-C / SIGTERM.")
    p.add_argument("--vehicles", type=int, default=None, help="number of vehicles (default 1, or the mission's)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None, help="flavour (default px4)")
    p.add_argument("--mission", default=None, help="mission YAML: vehicles, homes, sysids, autopilot")
    p.add_argument("--network", type=int, default=None, metavar="J",
                   help="with a --mission whose vehicles fly on several MAVLink networks "
                        "(vehicles.networks): serve network J (0-based) only, its vehicles, homes and sysids")
    p.add_argument("--home", default=None, help="LAT,LON,ALT of the grid centre (default CMAC)")
    p.add_argument("--base-port", type=port, default=None, help="PX4 14540 (UDP) / ArduPilot 5760 (TCP)")
    p.add_argument("--gcs-port", type=port, default=None, help="every vehicle sends UDP to this one port")
    p.add_argument("--router", action="store_true",
                   help="every vehicle behind one UDP socket sending to --gcs-port, as a MAVLink router "
                        "serves a network: frames packed into datagrams of at most 1472 bytes, each frame "
                        "received routed by its target_system (ArduPilot: no TCP ports then)")
    p.add_argument("--max-datagram", type=int, default=None, metavar="BYTES",
                   help="with --router: the longest datagram of packed frames (default 1472, an Ethernet MTU's "
                        "UDP payload; on loopback up to 65507: a step of the whole network in one datagram)")
    p.add_argument("--read-at-steps", action="store_true",
                   help="real time: wake only at each step's time and read what arrived then (setpoints take "
                        "effect at the same step; commands are answered up to a step later): one wake-up a step, "
                        "not one per datagram, beside a ground station on the same CPUs")
    p.add_argument("--out", default=None, help="ArduPilot: also send UDP, udp:127.0.0.1:P (vehicle i to P+i-1)")
    p.add_argument("--bind", default="127.0.0.1", help="address the mock binds (default 127.0.0.1)")
    p.add_argument("--rate-hz", type=float, default=50.0, help="physics and LOCAL_POSITION_NED rate (default 50)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--speedup", type=float, default=1.0, help="run K x wall time (default 1)")
    clock.add_argument("--lockstep", action="store_true", help="advance a step when the GCS has sent its tick")
    p.add_argument("--lockstep-timeout-s", type=float, default=0.5, metavar="S",
                   help="lockstep: advance anyway after S wall seconds without the GCS's tick (default 0.5)")
    p.add_argument("--no-velocity", action="store_true", help="NaN velocity in LOCAL_POSITION_NED")
    p.add_argument("--position-noise", type=float, default=0.0, metavar="S", help="position noise std (m)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the noise and fault draws (default 0): same seed, same run")
    p.add_argument("--loss", type=float, default=0.0, metavar="P",
                   help="probability that a datagram is lost, both directions (default 0)")
    p.add_argument("--latency-ms", type=float, default=0.0, metavar="L",
                   help="one-way delay of every datagram, ms (default 0)")
    p.add_argument("--jitter-ms", type=float, default=0.0, metavar="J",
                   help="extra random delay U(0, J) ms on top of --latency-ms (default 0)")
    p.add_argument("--duplicate", type=float, default=0.0, metavar="P",
                   help="probability that a datagram is delivered twice (default 0)")
    p.add_argument("--reorder", type=float, default=0.0, metavar="P",
                   help="probability that a datagram is held back behind the next one (default 0)")
    p.add_argument("--kill", action="append", default=[], metavar="VEHICLE@T",
                   help="vehicle number VEHICLE (1-based) goes silent for good at sim time T s; repeatable")
    p.add_argument("--reboot", action="append", default=[], metavar="VEHICLE@T",
                   help="vehicle VEHICLE is silent for 1 s from sim time T s, then boots again disarmed at "
                        "home (time_boot_ms restarts); repeatable")
    p.add_argument("--jump", action="append", default=[], metavar="VEHICLE@T:N,E[,D]",
                   help="at sim time T s, vehicle VEHICLE's estimated position (LOCAL_POSITION_NED) steps by "
                        "N,E[,D] m and stays shifted, as an EKF origin reset or a recovered GPS glitch does; "
                        "the vehicle itself does not move; repeatable")
    p.add_argument("--prearm-s", type=float, default=2.0, metavar="S",
                   help="arming is refused for S sim seconds after boot, with the autopilot's own text, as a "
                        "real EKF settling does (default 2; 0 arms at once)")
    p.add_argument("--origin-s", type=float, default=0.0, metavar="S",
                   help="no EKF origin for S sim seconds after boot: HOME_POSITION and GPS_GLOBAL_ORIGIN are "
                        "withheld, then the vehicle says 'EKF3 IMU0 origin set', as real ArduCopter SITL does "
                        "20-45 s after start (default 0)")
    p.add_argument("--reject-offboard", "--reject-guided", action="store_true", dest="reject_offboard",
                   help="PX4: refuse OFFBOARD; ArduPilot: refuse GUIDED")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set an autopilot parameter at boot (e.g. COM_OBL_RC_ACT=5, GUID_TIMEOUT=3); repeatable")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex digits, 32 raw bytes, or a passphrase): unsigned frames "
                        "are rejected and the mock signs what it sends")
    p.add_argument("--epoch-unix-s", type=float, default=None, help="SYSTEM_TIME epoch (default now; 0 in lockstep)")
    p.add_argument("--max-speed", type=float, default=None, metavar="M_S", help="speed limit of the ideal vehicle, m/s")
    p.add_argument("--max-accel", type=float, default=None, metavar="M_S2",
                   help="horizontal acceleration limit of the ideal vehicle, m/s^2")
    p.add_argument("--max-tilt-deg", type=float, default=None, metavar="DEG",
                   help="tilt limit of the ideal vehicle, which caps its horizontal acceleration")
    p.add_argument("--accel-lag-s", type=float, default=None, metavar="S",
                   help="time constant of a first-order lag between commanded and achieved acceleration, s")
    p.add_argument("--vehicle-model", default=None, metavar="ideal|px4|arducopter|FILE",
                   help="the autopilot's setpoint response and estimate errors (default ideal: double "
                        "integrators; or the mission's vehicles.model); FILE is a model YAML")
    p.add_argument("--truth-out", metavar="FILE.npz", default=None,
                   help="at exit, write the true state of every step: t_ms, time_boot_ms (T, N), "
                        "position_mission and velocity (T, N, 3), for scoring a ground station")
    p.add_argument("--reuse-sysids", action="store_true",
                   help="allow more than 255 vehicles, repeating sysids (k mod 255 + 1): only for load tests "
                        "whose ground station tells vehicles apart by source address")
    p.add_argument("--debug", action="store_true", help="print the traceback of an internal error")
    return p


def read_signing_key(path: str) -> bytes:
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise ValueError(f"--signing-key: cannot read {path}: {exc.strerror}") from None
    text = raw.strip()
    try:
        if len(text) == 64:
            return bytes.fromhex(text.decode())
    except (ValueError, UnicodeDecodeError):
        pass
    if len(raw) == 32:
        return raw
    if not text:
        raise ValueError(f"--signing-key: {path} is empty")
    return hashlib.sha256(text).digest()


def config_from_args(args: argparse.Namespace) -> MockConfig:
    from dataclasses import replace

    from sitl_mock.config import CMAC_HOME, MockConfig
    from sitl_mock.dynamics import DynamicsParams
    from sitl_mock.faults import parse_jump, parse_vehicle_at

    kw: dict = {}
    if args.mission:
        from swarm_mav.mission import load_mission

        mission = load_mission(args.mission)
        veh = mission.vehicles
        if args.vehicles is not None and args.vehicles != veh.count and args.network is None:
            raise ValueError(f"--vehicles {args.vehicles} contradicts the mission's vehicles.count {veh.count}")
        rows = _network_rows(veh, args.network)
        pos = [tuple(float(x) for x in veh.initial_positions[i][:2]) + (0.0,) for i in rows]
        kw["model"] = getattr(veh, "model", None)
        kw.update(vehicles=len(rows), autopilot=args.autopilot or veh.autopilot, initial_positions=tuple(pos),
                  home=(veh.origin.lat_deg, veh.origin.lon_deg, veh.origin.alt_m),
                  sysids=tuple(veh.sysids[i] for i in rows))
    elif args.network is not None:
        raise ValueError("--network selects one network of a --mission with vehicles.networks; give --mission")
    else:
        kw.update(vehicles=args.vehicles if args.vehicles is not None else 1, autopilot=args.autopilot or "px4")
        if args.home:
            try:
                lat, lon, alt = (float(x) for x in args.home.split(","))
            except ValueError:
                raise ValueError(f"--home: expected LAT,LON,ALT, got {args.home!r}") from None
            kw["home"] = (lat, lon, alt)
        else:
            kw["home"] = CMAC_HOME
    if args.out:
        parts = args.out.split(":")
        if len(parts) != 3 or parts[0] != "udp" or not parts[2].isdigit() or not 1 <= int(parts[2]) <= 65535:
            raise ValueError(f"--out: expected udp:HOST:PORT with a port in 1..65535, got {args.out!r}")
        if kw["autopilot"] != "ardupilot":
            raise ValueError("--out is for the ArduPilot flavour; PX4 vehicles already send UDP (see --gcs-port)")
        kw["udp_out_port"] = int(parts[2])
        kw["gcs_host"] = parts[1]
    params = []
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params.append((name.strip(), float(value)))
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise ValueError(f"--param: expected NAME=VALUE with a number, got {item!r}")
    dyn = DynamicsParams()
    for arg, field in (("max_speed", "max_speed_mps"), ("max_accel", "max_accel_mps2"),
                       ("max_tilt_deg", "max_tilt_deg"), ("accel_lag_s", "accel_lag_s")):
        value = getattr(args, arg)
        if value is not None:
            if not value >= 0:
                raise ValueError(f"--{arg.replace('_', '-')} must be >= 0, got {value}")
            dyn = replace(dyn, **{field: value})
    model = _vehicle_model(args, kw.pop("model", None))
    if not args.lockstep and args.latency_ms == 0 and args.jitter_ms == 0:
        args.latency_ms, args.jitter_ms = model.telemetry_latency_ms, model.telemetry_jitter_ms
    if args.max_datagram is not None:
        kw["max_datagram"] = args.max_datagram
    cfg = MockConfig(
        vehicle_model=model, base_port=args.base_port, gcs_port=args.gcs_port, bind_host=args.bind,
        rate_hz=args.rate_hz,
        speedup=args.speedup, lockstep=args.lockstep, lockstep_timeout_s=args.lockstep_timeout_s,
        no_velocity=args.no_velocity, position_noise_m=args.position_noise, seed=args.seed, loss=args.loss,
        latency_ms=args.latency_ms, jitter_ms=args.jitter_ms, duplicate=args.duplicate, reorder=args.reorder,
        kill=tuple(parse_vehicle_at(k) for k in args.kill), reboot=tuple(parse_vehicle_at(k) for k in args.reboot),
        jump=tuple(parse_jump(k) for k in args.jump),
        prearm_s=args.prearm_s, origin_s=args.origin_s, reject_offboard=args.reject_offboard, params=tuple(params),
        signing_key=read_signing_key(args.signing_key) if args.signing_key else None,
        epoch_unix_s=args.epoch_unix_s, dynamics=dyn, truth_path=args.truth_out,
        reuse_sysids=args.reuse_sysids, router=args.router, read_at_steps=args.read_at_steps, **kw)
    cfg.validate()
    return cfg


def _network_rows(veh: Any, network: int | None) -> list[int]:
    """The mission's vehicle rows this mock serves: all on one network, or network J's."""
    nets = getattr(veh, "networks", ()) or ()
    n_nets = max(1, len(nets))
    if network is None:
        if n_nets > 1:
            raise ValueError(f"the mission's {veh.count} vehicles fly on {n_nets} MAVLink networks (each its own "
                             f"sysids 1..255): start one sitl-mock per network with --network 0..{n_nets - 1}, "
                             f"each on its own ports (swarm-mav run does this itself)")
        return list(range(veh.count))
    if not 0 <= network < n_nets:
        raise ValueError(f"--network {network}: the mission has {n_nets} network(s), 0..{n_nets - 1}")
    per_vehicle = getattr(veh, "network", None) or (0,) * veh.count
    return [i for i, j in enumerate(per_vehicle) if j == network]


def _vehicle_model(args: argparse.Namespace, mission_model: str | None) -> VehicleModel:
    """--vehicle-model, else the mission's vehicles.model, else ideal."""
    from sitl_mock.vehicle_model import load_model

    return load_model(args.vehicle_model or mission_model or "ideal")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _serve(args)
    except Exception as exc:  # a bug: one line and a file to report, never a bare traceback
        from swarm_mav.errorline import report_crash

        return report_crash("sitl-mock", None, exc, debug=args.debug, argv=None if argv is None else list(argv))


def _serve(args: argparse.Namespace) -> int:
    try:
        from swarm_mav.errors import SwarmMavError
    except ImportError:  # pragma: no cover - sitl_mock ships with swarm_mav
        SwarmMavError = ValueError  # type: ignore[misc,assignment]  # noqa: N806
    try:
        cfg = config_from_args(args)
        from sitl_mock.server import MockServer

        server = MockServer(cfg)
    except (ValueError, OSError, SwarmMavError) as exc:
        print(f"sitl-mock: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2

    def on_signal(signum: int, frame: object) -> None:
        server.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    server.on_warning = lambda text: print(text, file=sys.stderr, flush=True)

    def ready() -> None:
        for e in server.endpoints:
            print(e.line())
        print("READY", flush=True)

    try:
        server.run(ready=ready)
    finally:
        print(server.report(), file=sys.stderr, flush=True)
        server.write_truth()
        server.close()
    return 0
