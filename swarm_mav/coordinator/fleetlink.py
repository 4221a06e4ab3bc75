"""The link a flight opens, and the embedded mock behind it: one MAVLink network or several.

A mission on several networks (`vehicles.networks`) opens one pymavlink link per network behind a
`NetworkLink`, keyed (network, sysid); the embedded mock is then one `sitl-mock --network J`
process per network, each sending to its own network's port, as a real swarm has one radio
network or router per group. A single-network mission opens exactly what it always did.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from swarm_mav.errors import PreflightError
from swarm_mav.link import Link, open_link
from swarm_mav.link.base import FrameTap
from swarm_mav.link.networks import NetworkLink
from swarm_mav.link.packing import LOOPBACK_DATAGRAM
from swarm_mav.mission import Mission

__all__ = ["MOCK_TRUTH", "mock_arg_lists", "open_fleet_link", "truth_files"]

MOCK_TRUTH = "mock_truth.npz"  # the embedded mock's true state, for scoring the run


def open_fleet_link(mission: Mission, backend: str, connect: bool, signing_key: bytes | None,
                    on_frame: FrameTap | None, free_udp_base: Callable[[int], int]) -> tuple[Link, list[str]]:
    """(link, extra mock arguments). Not yet opened. free_udp_base(n): n consecutive free ports."""
    nets = mission.vehicles.networks
    kw: dict[str, Any] = {"signing_key": signing_key}
    if backend == "mavsdk":  # MAVSDK picks its setpoint path before the first setpoint
        kw["setpoint_mode"] = mission.setpoint.mode
    if len(nets) > 1:
        if backend != "pymavlink":
            raise PreflightError(f"{mission.path or mission.name}: a mission on {len(nets)} MAVLink networks "
                                 f"flies with --link pymavlink, not {backend}")
        if connect:
            missing = [j for j, n in enumerate(nets) if not n.connection]
            if missing:
                raise PreflightError(f"{mission.path}: --connect needs a connection for every network; "
                                     f"vehicles.networks[{missing[0]}] has none")
            conns = [str(n.connection) for n in nets]
        else:
            conns = ["udpin:127.0.0.1:0"] * len(nets)  # each network's mock sends to its own port
            kw["max_datagram_bytes"] = LOOPBACK_DATAGRAM  # (its mock packs the same: run._mock_args)
        link = NetworkLink([open_link("pymavlink", [c], **kw) for c in conns])
        link.on_frame = on_frame
        return cast(Link, link), []  # a Link (its counters are a read-only sum)
    mock_ports: list[str] = []
    if connect:
        conns_one = list(mission.vehicles.connections or ())
        if not conns_one and nets and nets[0].connection:
            conns_one = [str(nets[0].connection)]
        if not conns_one:
            raise PreflightError(f"{mission.path}: --connect needs vehicles.connections in the mission")
    elif backend == "mavsdk":
        # MAVSDK fans out every message to every remote on a port: one port per vehicle, PX4 style.
        base = free_udp_base(mission.n_vehicles)
        conns_one = [f"udpin:127.0.0.1:{base + i}" for i in range(mission.n_vehicles)]
        mock_ports = ["--base-port", str(base)]
    else:
        conns_one = ["udpin:127.0.0.1:0"]  # every mock vehicle sends here; the OS picks the port
        if backend == "pymavlink":
            kw["max_datagram_bytes"] = LOOPBACK_DATAGRAM  # the embedded mock on loopback (run._mock_args)
    return open_link(backend, conns_one, on_frame=on_frame, **kw), mock_ports


def _port(link: Link) -> int:
    return int(link.local_addresses()[0].rsplit(":", 1)[1])


def truth_files(mission: Mission, out_dir: Path | None) -> list[Path]:
    """Where each embedded mock process writes its true state (one per network)."""
    if out_dir is None:
        return []
    n = max(1, len(mission.vehicles.networks))
    if n == 1:
        return [Path(out_dir) / MOCK_TRUTH]
    return [Path(out_dir) / f"mock_truth_network{j}.npz" for j in range(n)]


def mock_arg_lists(link: Link, mock_ports: list[str], args_for: Callable[[int | None, int | None], list[str]]
                   ) -> list[list[str]]:
    """The arguments of each mock process, once the link is open. args_for(gcs_port, network)."""
    if isinstance(link, NetworkLink):
        return [args_for(_port(sub), j) for j, sub in enumerate(link.networks)]
    if mock_ports:
        return [args_for(None, None) + mock_ports]
    return [args_for(_port(link), None)]
