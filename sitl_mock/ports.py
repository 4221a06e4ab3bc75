"""Free loopback ports for tests and demos (``swarm_mav.link.ports``, the one port finder)."""

from __future__ import annotations

from swarm_mav.link.ports import free_port_block, free_tcp_ports, free_udp_ports

__all__ = ["free_udp_ports", "free_tcp_ports", "free_port_block"]
