"""A vehicle is identified by (network, sysid): one integer key for both.

A MAVLink system id is one byte (1..255, 0 is broadcast), so a swarm of more than 255 vehicles
flies on several MAVLink networks (one UDP port or one router each, as Skybrush wires one network
per ~250 drones), and the same sysid may fly on two networks. Everything past the link (fleet
state, station, health watch, recorder, replay, report) keys vehicles by

    key = network * NETWORK_STRIDE + sysid

Network 0's keys are its sysids, so a single-network mission, its records and its reports are
exactly what they were before networks existed.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MAX_SYSID",
    "NETWORK_STRIDE",
    "describe_vehicle",
    "describe_vehicles",
    "join_keys",
    "split_keys",
    "summarize_vehicles",
    "network_of",
    "sysid_of",
    "vehicle_key",
]

NETWORK_STRIDE = 256
MAX_SYSID = 255
MAX_NETWORKS = 16  # 4,080 vehicles; vehicle-indexed tables have KEY_SPACE entries
KEY_SPACE = MAX_NETWORKS * NETWORK_STRIDE


def is_key(key: int) -> bool:
    """A valid vehicle key: a network below MAX_NETWORKS and a sysid 1..255."""
    net, sid = divmod(int(key), NETWORK_STRIDE)
    return 0 <= net < MAX_NETWORKS and 1 <= sid <= MAX_SYSID


def vehicle_key(network: int, sysid: int) -> int:
    """The key of (network, sysid); network >= 0, sysid 1..255."""
    return int(network) * NETWORK_STRIDE + int(sysid)


def network_of(key: int | np.ndarray) -> int | np.ndarray:
    return key // NETWORK_STRIDE


def sysid_of(key: int | np.ndarray) -> int | np.ndarray:
    return key % NETWORK_STRIDE


def describe_vehicle(key: int) -> str:
    """'sysid 5' on network 0, 'net 2 sysid 5' elsewhere (what an operator reads: never the raw key)."""
    net, sid = divmod(int(key), NETWORK_STRIDE)
    return f"sysid {sid}" if net == 0 else f"net {net} sysid {sid}"


def describe_vehicles(keys: list[int], list_max: int = 12) -> str:
    """'sysid [1, 2]' on network 0 alone (as before networks), 'net 1 sysid 1, net 1 sysid 2' for a
    few, and ranges per network beyond list_max: 'sysid 1-250, net 1 sysid 1-250 (500 vehicles)'."""
    keys = [int(k) for k in keys]
    if len(keys) > list_max:
        return f"{_ranges(keys)} ({len(keys)} vehicles)"
    if all(k < NETWORK_STRIDE for k in keys):
        return f"sysid {keys}"
    return ", ".join(describe_vehicle(k) for k in keys)


def summarize_vehicles(keys: list[int], list_max: int = 20) -> str:
    """A short fleet listing: '[1, 2, 3]' for a few vehicles of network 0 (as before networks),
    else '300: sysid 1-150, net 1 sysid 1-150' (ranges per network)."""
    keys = sorted(int(k) for k in keys)
    if len(keys) <= list_max and all(k < NETWORK_STRIDE for k in keys):
        return str(keys)
    return f"{len(keys)}: {_ranges(keys)}"


def _ranges(keys: list[int]) -> str:
    """'sysid 1-150, sysid 152, net 1 sysid 1-150': consecutive sysids of one network as a range."""
    parts: list[str] = []
    start = prev = None
    for k in sorted(set(keys)) + [-2]:  # the sentinel closes the last range
        if prev is not None and k == prev + 1 and k // NETWORK_STRIDE == prev // NETWORK_STRIDE:
            prev = k
            continue
        if start is not None and prev is not None:
            name = describe_vehicle(start)
            parts.append(name if prev == start else f"{name}-{prev % NETWORK_STRIDE}")
        start = prev = k
    return ", ".join(parts)


def split_keys(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(network, sysid) arrays of an array of keys (what a record stores, field by field)."""
    k = np.asarray(keys, dtype=np.int64)
    return k // NETWORK_STRIDE, k % NETWORK_STRIDE


def join_keys(network: np.ndarray | list[int] | None, sysid: np.ndarray | list[int]) -> np.ndarray:
    """Keys from a record's network and sysid columns; no network column (a record written
    before networks) means the sysid column holds the keys."""
    s = np.asarray(sysid, dtype=np.int64)
    return s if network is None else np.asarray(network, dtype=np.int64) * NETWORK_STRIDE + s
