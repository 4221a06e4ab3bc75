"""The top-level handler: an unexpected exception is one line naming the command and a file to report.

Before (issue 9), any bug in any command ended in a bare Python traceback.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from swarm_mav.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "paper_formation.yaml"

# a command whose main() has a bug: the handler must still give one line and exit 1
_BUGGY = ("import sys, swarm_mav.commands.check as c\n"
          "def broken(args):\n    return {}['no such key']\n"
          "c.main = broken\n"
          "from swarm_mav.cli import main\nsys.exit(main(sys.argv[1:]))\n")


def _buggy(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _BUGGY, *argv], capture_output=True, text=True, timeout=120)


def test_internal_error_is_one_line_with_a_report_file() -> None:
    r = _buggy("check", str(MISSION))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    line = lines[0]
    assert line.startswith("swarm-mav check: internal error: KeyError: 'no such key'"), line
    assert "please report it" in line and "--debug" in line
    crash = Path(line.split("attach ", 1)[1].split(" (the traceback)")[0])
    try:
        text = crash.read_text()
        assert "Traceback" in text and "broken" in text and "check" in text.splitlines()[0]
    finally:
        crash.unlink()


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_prints_the_traceback(where: str) -> None:
    argv = ["--debug", "check", str(MISSION)] if where == "before" else ["check", str(MISSION), "--debug"]
    r = _buggy(*argv)
    assert r.returncode == 1
    assert "Traceback (most recent call last)" in r.stderr and "KeyError" in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("swarm-mav check: internal error:")
    Path(last.split("attach ", 1)[1].split(" (the traceback)")[0]).unlink()


def test_in_process_handler(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
                            tmp_path: Path) -> None:
    import swarm_mav.commands.check as check

    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    monkeypatch.setattr(check, "main", lambda args: 1 / 0)
    assert cli_main(["check", str(MISSION)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ZeroDivisionError" in err
    assert len(list(tmp_path.glob("swarm-mav-crash-*.txt"))) == 1


@pytest.mark.parametrize("argv", [["check"], ["nonsense"], ["check", "a.yaml", "--frobnicate"],
                                  ["run", "m.yaml", "--speedup", "fast"]])
def test_usage_errors_are_one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc_info:
        cli_main(argv)
    assert exc_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err and "--help" in err, err
