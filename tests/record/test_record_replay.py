"""`swarm-mav replay`: run / sampled simulate -> run.mcap -> replay bit for bit; SIGKILLed runs;
the open-loop what-if; refusals; `--serve` against a pymavlink ground station."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm_mav.errors import RecordError
from swarm_mav.record.reader import open_record
from swarm_mav.record.writer import FlightRecorder
from swarm_mav.replay import check_record, load_replay

REPO = Path(__file__).resolve().parents[2]
MISSIONS = REPO / "missions"


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).with_name("swarm-mav")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "swarm_mav.cli"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO)


def _mission(name: str) -> Path:
    path = MISSIONS / f"{name}.yaml"
    if not path.exists():
        pytest.skip(f"shipped mission {path} is absent")
    return path


def _setpoints(path: Path) -> dict[tuple[int, int], dict]:
    """(tick, sysid) -> the setpoint row, read with the plain reader (not replay's own loader)."""
    with open_record(path) as rec:
        return {(int(r["tick"]), int(r["sysid"])): r for r in rec.rows("setpoint")}


@pytest.fixture(scope="module")
def run_record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lockstep mock run of the paper formation (about 6 s)."""
    out = tmp_path_factory.mktemp("run")
    r = _cli("run", str(_mission("paper_formation")), "--lockstep", "--out", str(out), "--mock-arg=--prearm-s=0")
    assert r.returncode == 0, r.stderr[-2000:]
    return out / "run.mcap"


# ---------------------------------------------------------------------------- bit for bit

def test_run_replays_bit_for_bit(run_record: Path, tmp_path: Path) -> None:
    r = _cli("replay", str(run_record), "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    recorded = _setpoints(run_record)
    ticks = len({k for k, _ in recorded})
    assert ticks > 900  # the 20 s mission at 50 Hz
    assert f"{ticks} ticks, {len(recorded)} setpoints: identical" in r.stdout
    # independently of replay's comparison: the replay's own record has the same setpoint rows
    replayed = _setpoints(tmp_path / "run.mcap")
    assert replayed.keys() == recorded.keys()
    for key, row in recorded.items():
        for f in ("time_boot_ms", "type_mask", "velocity", "acceleration"):
            assert replayed[key][f] == row[f], (key, f)
    with open_record(tmp_path / "run.mcap") as rec:
        assert rec.source == "replay" and rec.complete
        with open_record(run_record) as orig:
            want = {t for t in orig.topics if t.startswith("/vehicle/") or t in ("/events", "/mission", "/swarm/poses")}
            assert want <= set(rec.topics)


def test_replay_names_the_first_mismatch(run_record: Path) -> None:
    inp = load_replay(run_record)
    scen = _scenario(inp.mission_text)
    tick = inp.ticks[17]
    row = 2
    acc = tick.setpoint["acceleration"]
    acc[row, 1] = np.nextafter(acc[row, 1], np.inf)  # one ulp
    chk = check_record(inp, scen, keep=False)
    assert not chk.identical and chk.mismatched_setpoints == 1
    m = chk.first_mismatch
    assert (m.tick, m.sysid, m.field) == (17, int(tick.active[row]), "acceleration")
    assert m.recorded[1] == acc[row, 1] and m.replayed[1] != acc[row, 1]
    assert "MISMATCH" in chk.verdict() and "tick 17" in chk.verdict()


def _scenario(text: str):
    from swarm_mav.mission import parse_mission
    from swarm_mav.scenario import build_scenario

    return build_scenario(parse_mission(yaml.safe_load(text), text=text), check=False)


@pytest.mark.parametrize("name,extra", [("paper_formation", ("--noise-seed", "4")), ("sphere8_3d", ())],
                         ids=["luenberger-noise-2d", "kalman-velocity-3d"])
def test_sampled_simulate_replays_bit_for_bit(tmp_path: Path, name: str, extra: tuple[str, ...]) -> None:
    sim = tmp_path / "sim"
    r = _cli("simulate", str(_mission(name)), "--loop", "sampled", "--out", str(sim), "--no-figures", "--quiet", *extra)
    assert r.returncode == 0, r.stderr
    r = _cli("replay", str(sim / "run.mcap"), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stdout + r.stderr
    recorded = _setpoints(sim / "run.mcap")
    assert len(recorded) > 1000 and " setpoints: identical" in r.stdout
    replayed = _setpoints(tmp_path / "rep" / "run.mcap")
    assert all(replayed[k]["acceleration"] == v["acceleration"] and replayed[k]["velocity"] == v["velocity"]
               for k, v in recorded.items())


def test_continuous_simulate_record_is_refused(tmp_path: Path) -> None:
    r = _cli("simulate", str(_mission("paper_formation")), "--out", str(tmp_path), "--no-figures", "--quiet")
    assert r.returncode == 0 and (tmp_path / "run.mcap").exists(), r.stderr
    r = _cli("replay", str(tmp_path / "run.mcap"))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "continuous-loop simulate record" in r.stderr and "--loop sampled" in r.stderr


def test_import_and_prestart_records_are_refused(tmp_path: Path) -> None:
    for source, words in (("import", "imported autopilot log"), ("run", "before formation control started")):
        path = tmp_path / f"{source}.mcap"
        with FlightRecorder(path, "", source=source, drop_when_full=False) as rec:
            rec.telemetry(1, 0, time_boot_ms=0, position_vehicle=[0, 0, 0], position_mission=[0, 0, 0])
        with pytest.raises(RecordError, match=words):
            load_replay(path)
        r = _cli("replay", str(path))
        assert r.returncode == 1 and words in r.stderr and "Traceback" not in r.stderr


def test_dropped_records_are_refused(tmp_path: Path, run_record: Path) -> None:
    inp = load_replay(run_record)
    path = tmp_path / "dropped.mcap"
    rec = FlightRecorder(path, inp.mission_text, source="run", queue_size=2)
    rec.event("control_start", inp.start.to_json(), t_ns=0)
    for k in range(2000):  # far faster than the writer: the queue overflows and counts
        rec.telemetry(1, k, time_boot_ms=k, position_vehicle=[0, 0, 0], position_mission=[0, 0, 0], tick=0)
    stats = rec.close()
    assert stats.dropped > 0
    with pytest.raises(RecordError, match=rf"dropped {stats.dropped} records.*--allow-dropped"):
        load_replay(path)


# ---------------------------------------------------------------------------- what-if

def test_whatif_writes_its_comparison(run_record: Path, tmp_path: Path) -> None:
    data = yaml.safe_load(_mission("paper_formation").read_text())
    data["controller"] = {"k": 3.0, "gamma": 4.0, "c": 2.0}
    data["setpoint"]["max_accel_mps2"] = 20.0
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(data))
    out = tmp_path / "whatif"
    r = _cli("replay", str(run_record), "--mission", str(other), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    m = json.loads((out / "metrics.json").read_text())
    acc = m["acceleration_setpoint_mps2"]
    assert m["open_loop"] and m["ticks"] == len({k for k, _ in _setpoints(run_record)})
    assert acc["recorded_peak"] > 20.0  # the paper mission commands up to ~66 m/s^2 ...
    assert acc["replayed_peak"] <= 20.0 + 1e-9  # ... the what-if's limit holds
    assert acc["rms_difference"] > 0 and m["velocity_estimate_mps"]["rms_difference"] > 0
    for f in m["figures"]:
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "setpoints_acceleration.png" in m["figures"] and "estimates_velocity.png" in m["figures"]
    with open_record(out / "run.mcap") as rec:
        assert rec.source == "replay" and "gamma: 4.0" in rec.mission_text

    # the recorded mission as the what-if reproduces the record: every difference is exactly 0
    same = tmp_path / "same"
    r = _cli("replay", str(run_record), "--mission", str(_mission("paper_formation")), "--out", str(same),
             "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((same / "metrics.json").read_text())
    assert m["acceleration_setpoint_mps2"]["max_difference"] == 0.0
    assert m["velocity_estimate_mps"]["max_difference"] == 0.0


# ---------------------------------------------------------------------------- SIGKILL mid-mission

def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigkilled_run_replays_what_is_there(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    script = Path(sys.executable).with_name("swarm-mav")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "swarm_mav.cli"]
    proc = subprocess.Popen([*command, "run", str(_mission("paper_flocking_kalman")), "--lockstep", "--out", str(out),
                             "--mock-arg=--prearm-s=0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO)
    mocks: list[int] = []
    try:
        deadline = time.monotonic() + 90
        ticks = 0
        while time.monotonic() < deadline and proc.poll() is None:
            mocks = mocks or _children(proc.pid)
            if (out / "run.mcap").exists():
                try:
                    with open_record(out / "run.mcap") as rec:
                        ticks = rec.topics.get("/vehicle/1/setpoint", 0)
                except RecordError:
                    ticks = 0  # no complete chunk yet
            if ticks >= 150:  # 3 s of formation control are on disk
                break
            time.sleep(0.1)
        assert proc.poll() is None and ticks >= 150, "the run ended or stalled before it could be killed"
        proc.kill()  # SIGKILL
        proc.wait(10)
        # the mock (PR_SET_PDEATHSIG) must go too
        gone = time.monotonic() + 10
        while any(_alive(m) for m in mocks) and time.monotonic() < gone:
            time.sleep(0.05)
        orphans = [m for m in mocks if _alive(m)]
        assert mocks and not orphans, f"sitl_mock left running after SIGKILL: {orphans}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for m in mocks:
            if _alive(m):
                os.kill(m, signal.SIGKILL)

    with open_record(out / "run.mcap") as rec:
        assert not rec.complete and any("incomplete" in w for w in rec.warnings)
        on_disk = rec.topics["/vehicle/1/setpoint"]
    r = _cli("replay", str(out / "run.mcap"), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "warning" in r.stderr and "incomplete" in r.stderr
    n = int(r.stdout.split("replay: ")[1].split(" ticks")[0])
    assert on_disk - 1 <= n <= on_disk and ": identical" in r.stdout


# ---------------------------------------------------------------------------- --serve

def _free_ports(n: int) -> list[int]:
    import socket

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class _Listener:
    """A pymavlink ground station on one UDP port, collecting everything in a thread."""

    def __init__(self, port: int) -> None:
        import socket

        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.msgs: list = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() != "BAD_DATA":
                self.msgs.append(m)

    def close(self) -> list:
        self.stop.set()
        self.thread.join(2)
        self.conn.close()
        return self.msgs

    def of(self, kind: str, sysid: int | None = None) -> list:
        return [m for m in self.msgs if m.get_type() == kind and (sysid is None or m.get_srcSystem() == sysid)]


def test_serve_emits_the_recorded_positions(run_record: Path) -> None:
    from pymavlink import mavutil

    from swarm_mav.replay.serve import serve_record

    base, gcs = _free_ports(2)
    with open_record(run_record) as rec:
        rows = rec.telemetry_in_arrival_order()
        sysids = rec.sysids
    v1 = _Listener(base)  # vehicle 1's PX4-style port
    ground = _Listener(gcs)  # the ground-station port every vehicle sends to
    try:
        stats = serve_record(run_record, speedup=20.0, base_port=base, gcs_port=gcs)
        deadline = time.monotonic() + 5
        while len(ground.of("LOCAL_POSITION_NED")) < len(rows) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        v1.close()
        ground.close()
    assert stats.stopped == "end of record" and stats.positions == len(rows) and stats.send_errors == 0
    for s in sysids:
        want = [(r["time_boot_ms"], *np.float32(r["position_vehicle"]).tolist()) for r in rows if r["sysid"] == s]
        got = [(m.time_boot_ms, m.x, m.y, m.z) for m in ground.of("LOCAL_POSITION_NED", s)]
        assert got == want, f"sysid {s}"
    first = sysids[0]
    assert {m.get_srcSystem() for m in v1.msgs} == {first}  # only vehicle 1 sends to base + 0
    assert len(v1.of("LOCAL_POSITION_NED")) == sum(r["sysid"] == first for r in rows)
    modes = {mavutil.mode_string_v10(m) for m in ground.of("HEARTBEAT", first)}
    assert "OFFBOARD" in modes and all(m.autopilot == 12 for m in ground.of("HEARTBEAT"))
    # GLOBAL_POSITION_INT: within a metre of the recorded origin + position (1e-5 deg ~ 1.1 m)
    origin = ground.of("GPS_GLOBAL_ORIGIN", first)[0]
    g = ground.of("GLOBAL_POSITION_INT", first)[-1]
    assert abs(g.lat - origin.latitude) < 200 and abs(g.lon - origin.longitude) < 300
    assert g.relative_alt == pytest.approx(5000, abs=200)  # hovering 5 m up


def test_serve_stops_cleanly_on_sigterm(run_record: Path) -> None:
    base, gcs = _free_ports(2)
    ground = _Listener(gcs)
    script = Path(sys.executable).with_name("swarm-mav")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "swarm_mav.cli"]
    proc = subprocess.Popen([*command, "replay", str(run_record), "--serve", "--base-port", str(base),
                             "--gcs-port", str(gcs)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while len(ground.of("LOCAL_POSITION_NED")) < 50 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ground.of("LOCAL_POSITION_NED"), "nothing served"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        ground.close()
    assert proc.returncode == 0, err
    assert "stopped: signal" in out and "Traceback" not in err
