"""Command-level refusals that used to lose data or crash (issue 9).

- `import flight.tlog -o flight.tlog` overwrote the log with MCAP; `import` on a directory said "no
  such file".
- `run M --out EXISTING_FILE` ended in FileExistsError; `--connect-timeout -5` was accepted.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm_mav.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "paper_formation.yaml"
REAL_TLOG = ROOT / ".." / "shared" / "data" / "arducopter_real_flight.tlog"


def _fails_with(argv: list[str], capsys: pytest.CaptureFixture[str], *words: str) -> str:
    assert cli_main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


@pytest.fixture
def log(tmp_path: Path) -> Path:
    """A small tlog-named file: the path checks run before any parsing."""
    path = tmp_path / "flight.tlog"
    path.write_bytes(REAL_TLOG.read_bytes()[:20_000] if REAL_TLOG.is_file() else b"\xfd" * 1000)
    return path


def test_import_refuses_to_write_over_its_input(log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = log.read_bytes()
    _fails_with(["import", str(log), "-o", str(log)], capsys, "the input log itself")
    link = log.parent / "alias.mcap"
    link.symlink_to(log)
    _fails_with(["import", str(log), "-o", str(link)], capsys, "the input log itself")
    _fails_with(["import", str(log), "-o", str(log.parent / "." / log.name), "--force"], capsys, "input log")
    assert log.read_bytes() == before


def test_import_never_overwrites_another_flight_log(log: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other.bin"
    other.write_bytes(b"\xa3\x95\x80" * 100)
    _fails_with(["import", str(log), "-o", str(other), "--force"], capsys, "not a flight record", "refusing")
    assert other.read_bytes() == b"\xa3\x95\x80" * 100


def test_import_replaces_a_record_only_with_force(log: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "old.mcap"
    out.write_bytes(b"\x89MCAP0\r\n" + b"old record")
    _fails_with(["import", str(log), "-o", str(out)], capsys, "already exists", "--force")
    assert out.read_bytes().endswith(b"old record")


def test_import_on_a_directory_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fails_with(["import", str(tmp_path), "-o", str(tmp_path / "o.mcap")], capsys, "is a directory")
    _fails_with(["import", str(tmp_path / "nothing.tlog")], capsys, "no such file")


def test_run_out_existing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    existing = tmp_path / "run.mcap"
    existing.write_bytes(b"keep me")
    _fails_with(["run", str(MISSION), "--lockstep", "--out", str(existing)], capsys, "not a directory")
    assert existing.read_bytes() == b"keep me"


@pytest.mark.parametrize("value", ["-5", "0", "nan", "inf"])
def test_run_connect_timeout_must_be_positive(value: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    _fails_with(["run", str(MISSION), "--connect-timeout", value, "--out", str(tmp_path / "o")], capsys,
                "--connect-timeout must be")


def test_simulate_refuses_a_duration_whose_results_do_not_fit(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    # duration_s 1e300 passed check and then ended in "ValueError: Maximum allowed size exceeded"
    text = MISSION.read_text()
    (tmp_path / "long.yaml").write_text(text.replace("duration_s: 20.0", "duration_s: 80000.0"))
    _fails_with(["simulate", str(tmp_path / "long.yaml"), "--out", str(tmp_path / "o"), "--dt", "0.0001"], capsys,
                "614 GB of results", "raise --dt to at least 0.0307 s")


@pytest.mark.parametrize("dt", ["nan", "inf", "0", "-1"])
def test_simulate_dt_must_be_a_positive_number(dt: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fails_with(["simulate", str(MISSION), "--out", str(tmp_path / "o"), "--dt", dt], capsys, "--dt must be")


@pytest.mark.parametrize("kind", ["missing", "empty", "directory"])
def test_signing_key_errors_print_the_path(kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = {"missing": tmp_path / "none.key", "empty": tmp_path / "empty.key", "directory": tmp_path}[kind]
    if kind == "empty":
        key.write_bytes(b"")
    err = _fails_with(["run", str(MISSION), "--lockstep", "--signing-key", str(key), "--out", str(tmp_path / "o")],
                      capsys, f"signing key file {key}")
    assert "PosixPath" not in err


@pytest.mark.parametrize("option, value", [("--base-port", "70000"), ("--gcs-port", "-3"), ("--base-port", "x")])
def test_replay_serve_ports_are_checked(option: str, value: str, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc_info:
        cli_main(["replay", str(tmp_path / "run.mcap"), "--serve", option, value])
    assert exc_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "port" in err, err
