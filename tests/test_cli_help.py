"""Every option of `swarm-mav` (each command) and of `sitl-mock` explains itself, and the top-level
description says what the tool does (issue 9: it said "argument parsing and error reporting only",
and --seed, --kill, --reboot, --param, --latency-ms, ... had no help)."""

from __future__ import annotations

import argparse

import pytest

from sitl_mock.cli import build_parser as mock_parser
from swarm_mav.cli import build_parser


def _undocumented(parser: argparse.ArgumentParser) -> list[str]:
    return [a.option_strings[0] if a.option_strings else a.dest for a in parser._actions
            if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))
            and a.help is not argparse.SUPPRESS and not (a.help or "").strip()]


def test_swarm_mav_description_is_for_users() -> None:
    parser, _ = build_parser()
    text = parser.format_help()
    assert "argument parsing" not in text
    assert "formation" in text and "MAVLink" in text


def test_every_sitl_mock_option_has_help() -> None:
    assert _undocumented(mock_parser()) == []


@pytest.mark.parametrize("command", ["check", "simulate", "run", "replay", "report", "import"])
def test_every_swarm_mav_option_has_help(command: str) -> None:
    parser, _ = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert _undocumented(sub.choices[command]) == []
