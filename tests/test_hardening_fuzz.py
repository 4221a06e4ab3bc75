"""Fuzz every command: random and mutated missions, command lines and log files (issue 9).

Each run must either succeed (exit 0) or fail with exactly ONE line on stderr and exit status 1 or
2: never a traceback, never an "internal error" (the top-level handler's report of a bug), never a
hang. Most cases call the CLI's main() in process with captured output (the same code path as the
console script, without an interpreter start per example); a few run real subprocesses under a
timeout. Under pytest every warning is an error, so a numpy RuntimeWarning that would print stray
lines on a user's terminal fails here as an internal error.

Bounded: the example counts below keep the whole file to about a minute on a loaded 2-core machine.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import io
import os
import random
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_mav.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "missions").glob("*.yaml"))
BAD = sorted((ROOT / "tests" / "data" / "bad_missions").glob("*.yaml"))
REAL_TLOG = ROOT / ".." / "shared" / "data" / "arducopter_real_flight.tlog"
SMALL = ROOT / "missions" / "paper_formation.yaml"

# CI: a fixed, bounded set of examples. SWARM_MAV_FUZZ=K explores K times as many, freshly random.
_SCALE = int(os.environ.get("SWARM_MAV_FUZZ", "0") or 0)
FUZZ = settings(max_examples=60 * max(1, _SCALE), deadline=None, derandomize=not _SCALE, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _examples(n: int) -> int:
    return n * max(1, _SCALE)


def run_main(main: Any, argv: list[str]) -> tuple[int, str, str]:
    """main(argv) in process: (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 1
    return int(code), out.getvalue(), err.getvalue()


def assert_clean(code: int, err: str, argv: list[str]) -> None:
    where = f"argv {argv}:\n{err}"
    assert "Traceback" not in err, where
    assert "internal error" not in err, where
    if code == 0:
        return
    assert code in (1, 2), f"exit {code}, {where}"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"{len(lines)} lines on stderr, {where}"


# ---------------------------------------------------------------- missions

WEIRD_VALUES = st.sampled_from([
    0, -1, 1, 2, 3, 255, 256, 100000, 10**12, 0.0, -0.5, 1e-9, 1e-300, 1e6, 1e300, 1e308,
    float("inf"), float("-inf"), float("nan"), True, None, "", "x", "1e308", "../../escaped",
    [], [1], [[1, 2]], [[0.0, 0.0]] * 3, {}, {"a": 1},
])


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list) and len(node) <= 12:
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


def _mutate(data: Any, rnd: random.Random, value: Any, how: str) -> Any:
    data = copy.deepcopy(data)
    paths = _paths(data)
    if not paths:
        return value
    path = rnd.choice(paths)
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    last = path[-1]
    if how == "delete" and isinstance(parent, dict):
        del parent[last]
    elif how == "unknown" and isinstance(parent, dict):
        parent["unknown_" + str(last)] = value
    else:
        parent[last] = value
    return data


@st.composite
def mutated_mission_text(draw: st.DrawFn, shipped_only: bool = False) -> str:
    source = draw(st.sampled_from(SHIPPED if shipped_only else SHIPPED + BAD))
    text = source.read_text()
    kind = draw(st.sampled_from(["value", "value", "value", "delete", "unknown", "truncate", "duplicate"]))
    rnd = random.Random(draw(st.integers(0, 2**32 - 1)))
    if kind == "truncate":
        return text[:rnd.randrange(len(text) + 1)]
    if kind == "duplicate":
        lines = text.splitlines(keepends=True)
        i = rnd.randrange(len(lines))
        return "".join(lines[:i + 1] + [lines[i]] + lines[i + 1:])
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    mutated = _mutate(data, rnd, draw(WEIRD_VALUES), kind)
    for _ in range(draw(st.integers(0, 2))):  # sometimes several at once
        mutated = _mutate(mutated, rnd, draw(WEIRD_VALUES), "value")
    return yaml.safe_dump(mutated, sort_keys=False)


def _write(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.write_text(text, encoding="utf-8")
    return path


@FUZZ
@given(text=mutated_mission_text())
def test_fuzz_check(text: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        argv = ["check", str(_write(Path(d), "m.yaml", text))]
        code, _, err = run_main(cli_main, argv)
    assert_clean(code, err, argv + [text])


@settings(FUZZ, max_examples=_examples(25))
@given(text=mutated_mission_text(shipped_only=True), loop=st.sampled_from(["auto", "sampled"]))
def test_fuzz_simulate(text: str, loop: str) -> None:
    try:  # keep each simulation short: the fuzz is after crashes, not after long flights
        data = yaml.safe_load(text)
        if isinstance(data, dict) and isinstance(data.get("duration_s"), (int, float)):
            data["duration_s"] = min(abs(data["duration_s"]), 2.0) or 1.0
            text = yaml.safe_dump(data, sort_keys=False)
    except yaml.YAMLError:
        pass
    with tempfile.TemporaryDirectory() as d:
        argv = ["simulate", str(_write(Path(d), "m.yaml", text)), "--out", str(Path(d) / "o"),
                "--loop", loop, "--no-figures", "--quiet"]
        code, _, err = run_main(cli_main, argv)
    assert_clean(code, err, argv + [text])


# ---------------------------------------------------------------- command lines

TOKENS = st.sampled_from([
    "--out", "--dt", "--loop", "--speedup", "--lockstep", "--connect", "--dry-run", "--link", "--mock-arg",
    "--connect-timeout", "--signing-key", "--mission", "--allow-dropped", "--format", "-o", "--force",
    "--settle-s", "--settle-tol-m", "--noise-seed", "--accel-noise", "--position-noise", "--no-figures",
    "--debug", "--help-me", "-5", "0", "nan", "inf", "1e308", "abc", "", "--", "-", "sampled", "mavsdk",
    "tlog", "/nonexistent/x.yaml", "/dev/null", "/",
])


@FUZZ
@given(command=st.sampled_from(["check", "simulate", "replay", "report", "import", "run", "bogus"]),
       tokens=st.lists(TOKENS, max_size=6), with_mission=st.booleans())
def test_fuzz_command_lines(command: str, tokens: list[str], with_mission: bool) -> None:
    if command == "run":  # stop before starting any vehicle: a bad --connect-timeout ends it first
        tokens = [t for t in tokens if t not in ("--connect", "--lockstep", "--dry-run")] + ["--connect-timeout", "-1"]
    argv = [command] + ([str(SMALL)] if with_mission else []) + tokens
    with tempfile.TemporaryDirectory() as d:
        if command in ("simulate", "report"):
            argv += ["--out", str(Path(d) / "o")]
        code, _, err = run_main(cli_main, argv)
    assert_clean(code, err, argv)


MOCK_TOKENS = st.one_of(
    st.sampled_from(["--vehicles", "--base-port", "--gcs-port", "--autopilot", "--out", "--rate-hz", "--speedup",
                     "--lockstep", "--loss", "--latency-ms", "--kill", "--reboot", "--param", "--home", "--prearm-s",
                     "--signing-key", "--mission", "--max-speed", "--vehicle-model", "--lockstep-timeout-s",
                     "--position-noise", "--reuse-sysids"]),
    st.sampled_from(["px4", "ardupilot", "udp:127.0.0.1:70000", "udp:x", "1@2", "9@-1", "A=1", "=", "1,2",
                     "1,2,3", "nan", "inf", "-1", "0", "1", "3", "255", "256", "5000", "65534", "65535", "70000",
                     "x", ""]),
    st.integers(-10, 70000).map(str),
)


@FUZZ
@given(tokens=st.lists(MOCK_TOKENS, max_size=8))
def test_fuzz_sitl_mock_arguments(tokens: list[str]) -> None:
    """Argument parsing and configuration only: a fuzzed mock never binds a port."""
    from sitl_mock.cli import build_parser, config_from_args

    def parse_only(argv: list[str]) -> int:
        args = build_parser().parse_args(argv)
        try:
            config_from_args(args)
        except (ValueError, OSError) as exc:  # what sitl_mock.cli.main turns into its one error line
            print(f"sitl-mock: error: {exc}", file=sys.stderr)
            return 2
        return 0

    code, _, err = run_main(parse_only, tokens)
    assert_clean(code, err, tokens)


# ---------------------------------------------------------------- log files


@pytest.fixture(scope="module")
def record_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    out = tmp_path_factory.mktemp("rec")
    mission = _write(out, "m.yaml", SMALL.read_text().replace("duration_s: 20.0", "duration_s: 2.0"))
    code, _, err = run_main(cli_main, ["simulate", str(mission), "--out", str(out / "o"), "--loop", "sampled",
                                       "--no-figures", "--quiet"])
    assert code == 0, err
    return (out / "o" / "run.mcap").read_bytes()


def _damage(data: bytes, rnd: random.Random, kind: str) -> bytes:
    if not data:
        return data
    if kind == "truncate":
        return data[:rnd.randrange(len(data))]
    if kind == "flip":
        b = bytearray(data)
        for _ in range(rnd.randint(1, 20)):
            b[rnd.randrange(len(b))] ^= 1 << rnd.randrange(8)
        return bytes(b)
    if kind == "splice":
        i, j = sorted(rnd.randrange(len(data)) for _ in range(2))
        return data[:i] + data[j:]
    if kind == "garbage":
        return bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 4000)))
    return data


DAMAGE = st.sampled_from(["truncate", "flip", "splice", "garbage", "none"])


@settings(FUZZ, max_examples=_examples(15))
@given(kind=DAMAGE, seed=st.integers(0, 2**32 - 1), command=st.sampled_from(["report", "replay"]))
def test_fuzz_records(record_bytes: bytes, kind: str, seed: int, command: str) -> None:
    data = _damage(record_bytes, random.Random(seed), kind)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "run.mcap"
        path.write_bytes(data)
        argv = [command, str(path), "--out", str(Path(d) / "o"), "--no-figures"] if command == "replay" else \
            [command, str(path), "--out", str(Path(d) / "o")]
        code, _, err = run_main(cli_main, argv)
    assert_clean(code, err, argv + [kind, str(seed)])


@pytest.fixture(scope="module")
def tlog_bytes() -> bytes:
    if not REAL_TLOG.is_file():
        pytest.skip(f"real flight log absent: {REAL_TLOG}")
    return REAL_TLOG.read_bytes()[:400_000]


@settings(FUZZ, max_examples=_examples(20))
@given(kind=DAMAGE, seed=st.integers(0, 2**32 - 1), fmt=st.sampled_from(["tlog", "ulg", "bin"]))
def test_fuzz_import(tlog_bytes: bytes, kind: str, seed: int, fmt: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        _import_damaged(tlog_bytes, fmt, Path(d), kind, seed)


def _import_damaged(log: bytes, fmt: str, d: Path, kind: str, seed: int) -> int:
    """`import` of `log` damaged by (kind, seed) into d/o.mcap: a clean exit either way; its code."""
    path = d / f"flight.{fmt}"
    path.write_bytes(_damage(log, random.Random(seed), kind))
    argv = ["import", str(path), "-o", str(d / "o.mcap")]
    code, _, err = run_main(cli_main, argv)
    assert_clean(code, err, argv + [kind, str(seed)])
    return code


@functools.cache
def _valid_logs() -> dict[str, bytes]:
    """Small well-formed logs of each format (built as in tests/record), with a jump, a step back in
    time and NaN positions in them: the damage paths of the importer and the report."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent / "record"))  # as pytest puts it for the tests there
    from test_import_damage import _tlog
    from test_record_import import _bin, _ulog

    nan = float("nan")
    ulog = [(1_000_000 + 100_000 * k, 0.1 * k, 0.0, -2.0, 1.0, 0.0, 0.0) for k in range(60)]
    ulog[7] = (ulog[7][0], nan, nan, nan, nan, nan, nan)
    recs = [(10_000_000 + 40_000 * k, 2.0, 0.0, 0.0, 0.08 * k, 1.0, -5.0) for k in range(80)]
    return {"tlog": _tlog(20.0)[0], "ulg": _ulog(ulog), "bin": _bin(recs, garbage_at=20)}


@settings(FUZZ, max_examples=_examples(15))
@given(kind=DAMAGE, seed=st.integers(0, 2**32 - 1), fmt=st.sampled_from(["tlog", "ulg", "bin"]))
def test_fuzz_import_then_report(kind: str, seed: int, fmt: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        if _import_damaged(_valid_logs()[fmt], fmt, Path(d), kind, seed) == 0:
            argv = ["report", str(Path(d) / "o.mcap"), "--out", str(Path(d) / "rep")]
            code, _, err = run_main(cli_main, argv)
            assert code == 0, err  # an import that succeeded gives a record that report reads
            assert_clean(code, err, argv + [kind, str(seed)])


# ---------------------------------------------------------------- a few real processes


@pytest.mark.parametrize("argv", [
    ["check", str(BAD[0])],
    ["simulate", str(SMALL)],  # --out missing: usage error
    ["import", "/"],
    ["report", "/nonexistent.mcap", "--out", "/tmp/never"],
])
def test_real_processes_fail_in_one_line(argv: list[str]) -> None:
    r = subprocess.run([sys.executable, "-m", "swarm_mav.cli", *argv], capture_output=True, text=True, timeout=120)
    assert_clean(r.returncode, r.stderr, argv)
    assert r.returncode != 0
