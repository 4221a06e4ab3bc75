"""The --live command-line options, shared by run, replay and the per-vehicle agent.

Kept free of foxglove-sdk imports, so that parsing a command line never loads the SDK.
"""

from __future__ import annotations

import argparse

__all__ = ["DEFAULT_LIVE_ADDRESS", "add_live_arguments"]

DEFAULT_LIVE_ADDRESS = "127.0.0.1:8765"


def add_live_arguments(parser: argparse.ArgumentParser, *, offline: bool = False) -> None:
    """--live [HOST:PORT] and --live-wait S; offline sources (replay) also get --rate K."""
    group = parser.add_argument_group("live view: serve the record's channels to Foxglove while they are written")
    group.add_argument("--live", nargs="?", const=DEFAULT_LIVE_ADDRESS, default=None, metavar="HOST:PORT",
                       help=f"serve over the Foxglove WebSocket protocol (default {DEFAULT_LIVE_ADDRESS}; "
                            "port 0: the OS picks one, printed at start)")
    group.add_argument("--live-wait", type=float, default=0.0, metavar="S",
                       help="with --live: wait up to S seconds for a viewer to subscribe before starting")
    if offline:
        group.add_argument("--rate", type=float, default=1.0, metavar="K",
                           help="with --live: publish at K x the recorded speed (default 1)")
