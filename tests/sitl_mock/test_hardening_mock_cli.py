"""sitl-mock refuses what it cannot serve: bad ports, port overflow, > 255 sysids, ports already served.

Each case was a traceback or silent damage before (issue 9): OverflowError in sendto / bind, sysids
wrapping past 255, a second PX4-flavour mock starting on the ports of a first.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from sitl_mock.cli import main as mock_main
from sitl_mock.config import MAX_VEHICLES_PER_NETWORK, MockConfig
from sitl_mock.ports import free_udp_ports
from sitl_mock.server import MockServer


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("argv, words", [
    (["--base-port", "70000"], "outside 1..65535"),
    (["--base-port", "-1"], "outside 1..65535"),
    (["--base-port", "0"], "outside 1..65535"),
    (["--gcs-port", "99999"], "outside 1..65535"),
    (["--base-port", "x"], "expected a port number"),
    (["--vehicles", "3", "--base-port", "65534"], "beyond 65535"),
    (["--autopilot", "ardupilot", "--vehicles", "2", "--base-port", "65530"], "beyond 65535"),
    (["--autopilot", "ardupilot", "--vehicles", "3", "--out", "udp:127.0.0.1:65534"], "beyond 65535"),
    (["--autopilot", "ardupilot", "--out", "udp:127.0.0.1:99999"], "1..65535"),
    (["--vehicles", "5000"], "1..255"),
    (["--vehicles", "256", "--gcs-port", "14550"], "1..255"),
    (["--rate-hz", "nan"], "finite"),
    (["--speedup", "inf"], "finite"),
])
def test_bad_mock_arguments_are_one_line_exit_2(argv: list[str], words: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc_info:
        code = mock_main(argv)
        raise SystemExit(code)
    assert exc_info.value.code == 2
    line = _one_error_line(capsys)
    assert line.startswith("sitl-mock: error: ") and words in line, line


def test_sysid_limit_lives_in_one_place_and_names_the_way_out() -> None:
    with pytest.raises(ValueError) as exc_info:
        MockConfig(vehicles=MAX_VEHICLES_PER_NETWORK + 1).validate()
    assert "255" in str(exc_info.value) and "one sitl-mock per group" in str(exc_info.value)
    MockConfig(vehicles=MAX_VEHICLES_PER_NETWORK).validate()  # the limit itself is fine
    cfg = MockConfig(vehicles=600, gcs_port=14550, reuse_sysids=True)  # an explicit load test
    cfg.validate()
    assert cfg.resolved_sysids()[255] == 1


def test_real_subprocess_bad_port_is_one_line() -> None:
    r = subprocess.run([sys.executable, "-m", "sitl_mock", "--vehicles", "3", "--base-port", "65534"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "beyond 65535" in r.stderr, r.stderr
    assert r.stdout == ""


def test_second_px4_mock_on_the_same_ports_refuses_to_start() -> None:
    base = free_udp_ports(1)[0]
    first = MockServer(MockConfig(vehicles=2, base_port=base, prearm_s=0))
    try:
        with pytest.raises(OSError) as exc_info:
            MockServer(MockConfig(vehicles=2, base_port=base, prearm_s=0))
        msg = str(exc_info.value)
        assert f"127.0.0.1:{base}" in msg and "sysid 1" in msg, msg
        with pytest.raises(OSError, match=f"127.0.0.1:{base + 1} already has a sitl-mock vehicle with sysid 2"):
            MockServer(MockConfig(vehicles=3, base_port=base - 1, sysids=(7, 8, 2), prearm_s=0))
    finally:
        first.close()
    MockServer(MockConfig(vehicles=2, base_port=base, prearm_s=0)).close()  # free again


def test_shared_gcs_port_with_distinct_sysids_is_allowed() -> None:
    # PX4 instances >= 10 all send to 14549: sharing a port is fine while the sysids differ
    port = free_udp_ports(1)[0]
    first = MockServer(MockConfig(vehicles=2, gcs_port=port, sysids=(1, 2), prearm_s=0))
    try:
        MockServer(MockConfig(vehicles=2, gcs_port=port, sysids=(3, 4), prearm_s=0)).close()
        with pytest.raises(OSError, match="sysid 2"):
            MockServer(MockConfig(vehicles=2, gcs_port=port, sysids=(2, 5), prearm_s=0))
    finally:
        first.close()


def test_second_px4_mock_process_refuses(tmp_path) -> None:
    base = free_udp_ports(1)[0]
    first = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--vehicles", "2", "--base-port", str(base)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert first.stdout is not None
        lines = [first.stdout.readline() for _ in range(3)]
        assert lines[-1].strip() == "READY", lines
        r = subprocess.run([sys.executable, "-m", "sitl_mock", "--vehicles", "2", "--base-port", str(base)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2
        assert r.stderr.count("\n") == 1 and "already has a sitl-mock vehicle" in r.stderr, r.stderr
    finally:
        first.terminate()
        first.communicate(timeout=30)


def test_lateness_is_reported_while_it_happens() -> None:
    """At 50 Hz x 10000 no machine keeps up: a warning arrives during the run, not only at exit."""
    import threading

    server = MockServer(MockConfig(vehicles=2, gcs_port=free_udp_ports(1)[0], speedup=10000.0, prearm_s=0))
    warned = threading.Event()
    texts: list[str] = []

    def on_warning(text: str) -> None:
        texts.append(text)
        warned.set()

    server.on_warning = on_warning
    server.lateness_window_s = 0.2
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        assert warned.wait(30), "no lateness warning while the mock fell behind"
    finally:
        server.stop()
        thread.join(30)
        server.close()
    assert "steps were late" in texts[0] and "--lockstep" in texts[0] and "x 10000" in texts[0], texts[0]
