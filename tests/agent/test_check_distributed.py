"""`swarm-mav check --distributed --delay-ms D`, run as a real subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "swarm_mav.cli", *args], check=False, capture_output=True,
                          text=True, cwd=ROOT, timeout=120)


def test_paper_flocking_is_certified_with_100_ms_old_neighbour_data() -> None:
    r = cli("check", "missions/paper_flocking.yaml", "--distributed", "--delay-ms", "100")
    assert r.returncode == 0, r.stderr
    assert "distributed: neighbour data 100 ms old (5 ticks at 50 Hz): spectral radius 0.98" in r.stdout


def test_stiff_coupling_passes_centrally_and_fails_with_delay(tmp_path: Path) -> None:
    text = (ROOT / "missions" / "paper_formation.yaml").read_text()
    lines = [ln if not ln.startswith("controller:") else "controller: {k: 3.0, gamma: 20.0, c: 60.0}"
             for ln in text.splitlines()]
    stiff = tmp_path / "stiff.yaml"
    stiff.write_text("\n".join(lines) + "\n")
    assert cli("check", str(stiff)).returncode == 0
    assert cli("check", str(stiff), "--distributed", "--delay-ms", "0").returncode == 0
    r = cli("check", str(stiff), "--distributed", "--delay-ms", "40")
    assert r.returncode == 1
    assert "UNSTABLE" in r.stdout
    assert "decentralised flight is unstable with neighbour data 40 ms old" in r.stderr


def test_delay_without_distributed_is_a_clear_error() -> None:
    r = cli("check", "missions/paper_flocking.yaml", "--delay-ms", "50")
    assert r.returncode == 1 and "--delay-ms needs --distributed" in r.stderr and r.stdout == ""
