"""`vehicles.networks`: several MAVLink networks in one mission, each with its connection and sysids.

A MAVLink system id is one byte, so a mission of more than 255 vehicles names its networks::

    vehicles:
      count: 500
      networks:
        - {connection: "udpin:0.0.0.0:14550", sysids: "1-250"}
        - {connection: "udpin:0.0.0.0:14560", sysids: "1-250"}

Vehicles are assigned to networks in order: the first network's sysids are vehicles 1..n0, the
next network's the following ones, and so on. A sysid appears at most once within a network and
may appear again on another. Vehicle i's key is ``network * 256 + sysid`` (`swarm_mav.vehicle_key`);
network 0's keys are its sysids. `connection` (a pymavlink connection string) is what
`run --connect` listens on for that network; the built-in mock picks its own ports.
"""

from __future__ import annotations

from dataclasses import dataclass

from swarm_mav.errors import MissionError
from swarm_mav.vehicle_key import MAX_NETWORKS, MAX_SYSID, vehicle_key

__all__ = ["NetworkSpec", "keys_of", "network_index", "parse_networks", "parse_sysids"]


@dataclass(frozen=True)
class NetworkSpec:
    """One MAVLink network: the ground station's connection on it (None: the built-in mock's
    choice) and the system ids of its vehicles, in vehicle order."""

    connection: str | None
    sysids: tuple[int, ...]


def _kind(value: object) -> str:
    return "nothing" if value is None else f"{type(value).__name__} {value!r}"[:80]


def parse_sysids(raw: object, where: str, path: str | None) -> tuple[int, ...]:
    """A list of ids and "a-b" ranges, or one "a-b" string: ids 1..255, unique within the list."""
    items = [raw] if isinstance(raw, str) else raw
    if not isinstance(items, list) or not items:
        raise MissionError(f"expected a list of system ids (1..{MAX_SYSID}) or a range such as \"1-250\", "
                           f"got {_kind(raw)}", path=path, field=where)
    out: list[int] = []
    for i, item in enumerate(items):
        here = where if isinstance(raw, str) else f"{where}[{i}]"
        if isinstance(item, str):
            lo, sep, hi = (x.strip() for x in item.partition("-"))
            if not (sep and lo.isdigit() and hi.isdigit() and 1 <= int(lo) <= int(hi) <= MAX_SYSID):
                raise MissionError(f"expected a range of system ids within 1..{MAX_SYSID} such as \"1-250\", "
                                   f"got {item!r}", path=path, field=here)
            out.extend(range(int(lo), int(hi) + 1))
        elif isinstance(item, bool) or not isinstance(item, int) or not 1 <= item <= MAX_SYSID:
            raise MissionError(f"expected a system id 1..{MAX_SYSID}, got {_kind(item)}", path=path, field=here)
        else:
            out.append(item)
    counts: dict[int, int] = {}
    for x in out:
        counts[x] = counts.get(x, 0) + 1
    dup = sorted(x for x, c in counts.items() if c > 1)
    if dup:
        raise MissionError(f"system ids must be unique within a network; duplicated: {dup}",
                           path=path, field=where)
    return tuple(out)


def parse_networks(raw: object, count: int, where: str, path: str | None) -> tuple[NetworkSpec, ...]:
    """vehicles.networks: 1..MAX_NETWORKS networks holding vehicles.count vehicles in all."""
    if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_NETWORKS:
        raise MissionError(f"expected a list of 1 to {MAX_NETWORKS} networks, each {{connection: ..., "
                           f"sysids: ...}}, got {_kind(raw)}", path=path, field=where)
    nets: list[NetworkSpec] = []
    for j, item in enumerate(raw):
        here = f"{where}[{j}]"
        if not isinstance(item, dict):
            raise MissionError(f"expected {{connection: ..., sysids: ...}}, got {_kind(item)}", path=path, field=here)
        unknown = sorted(str(k) for k in set(item) - {"connection", "sysids"})
        if unknown:
            raise MissionError(f"unknown key {unknown[0]!r} (allowed: connection, sysids)", path=path, field=here)
        if "sysids" not in item:
            raise MissionError("missing sysids (a list or a range such as \"1-250\")", path=path, field=here)
        conn = item.get("connection")
        if conn is not None and (not isinstance(conn, str) or not conn.strip()):
            raise MissionError(f"expected a connection string such as 'udpin:127.0.0.1:14550', got {_kind(conn)}",
                               path=path, field=f"{here}.connection")
        nets.append(NetworkSpec(conn, parse_sysids(item["sysids"], f"{here}.sysids", path)))
    total = sum(len(n.sysids) for n in nets)
    if total != count:
        raise MissionError(f"the networks hold {total} vehicles, vehicles.count is {count}", path=path, field=where)
    return tuple(nets)


def network_index(networks: tuple[NetworkSpec, ...], count: int) -> tuple[int, ...]:
    """Each vehicle's network (all 0 without networks)."""
    if not networks:
        return (0,) * count
    return tuple(j for j, n in enumerate(networks) for _ in n.sysids)


def keys_of(networks: tuple[NetworkSpec, ...], sysids: tuple[int, ...]) -> tuple[int, ...]:
    """Each vehicle's key network * 256 + sysid (the sysids themselves without networks)."""
    return tuple(vehicle_key(j, s) for j, s in zip(network_index(networks, len(sysids)), sysids, strict=True))
