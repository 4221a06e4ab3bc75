"""`swarm-mav identify` on a real ArduCopter record: the fitted model, written as a file, reproduces
the record's overshoot into the separation hold; bad input is one clear line."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_mock.vehicle_model import load_model

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "sitl"


def _identify(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm_mav.cli", "identify", *args], capture_output=True,
                          text=True, timeout=900, check=False)


@pytest.mark.slow
@pytest.mark.timeout(900)  # a few least-squares fits; minutes on a loaded machine
@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data/sitl (real SITL records) is not here")
def test_identify_recovers_the_arducopter_acceleration_path(tmp_path):
    out = tmp_path / "fitted.yaml"
    r = _identify(str(DATA / "arducopter_triangle_acceleration.mcap"), "-o", str(out), "--window-s", "2")
    assert r.returncode == 0, r.stderr
    assert "setpoint path: direct" in r.stdout and "(95%)" in r.stdout
    model = load_model(str(out))
    assert 0.9 < model.accel_gain < 1.2 and model.max_jerk_mps3 == 5.0
    rec = re.search(r"record .* (\d+\.\d+) s", r.stdout)
    sim = re.search(r"model .* (\d+\.\d+) s", r.stdout)
    assert rec and sim, r.stdout
    assert abs(float(sim.group(1)) - float(rec.group(1))) <= 0.3 * float(rec.group(1))


def test_identify_refuses_what_is_not_a_record(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_text("not a record")
    r = _identify(str(bad))
    assert r.returncode == 1
    assert r.stderr.startswith("swarm-mav identify: error:") and len(r.stderr.strip().splitlines()) == 1
