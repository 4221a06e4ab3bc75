"""`swarm-mav run --lockstep --live` end to end: a real WebSocket client (websockets, speaking the
Foxglove protocol) subscribes to the scene and the formation error while the mock flies, and
what it received is the record the same run wrote; a second client that connects, stalls and
disconnects mid-flight changes nothing."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import orjson
import pytest
import yaml
from fox_schemas import decode_protobuf, to_dict, validate_record
from mcap.reader import make_reader
from ws_client import FoxgloveClient

from swarm_mav.record import schema as S
from swarm_mav.record.reader import open_record

REPO = Path(__file__).resolve().parents[2]
URL = re.compile(r"live view: (ws://127\.0\.0\.1:\d+)")


def _command() -> list[str]:
    script = Path(sys.executable).with_name("swarm-mav")
    return [str(script)] if script.exists() else [sys.executable, "-m", "swarm_mav.cli"]


def _mission(tmp_path: Path, duration_s: float) -> Path:
    data = yaml.safe_load((REPO / "missions" / "paper_formation.yaml").read_text())
    data["duration_s"] = duration_s
    path = tmp_path / "formation.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _start(tmp_path: Path, duration_s: float) -> tuple[subprocess.Popen[str], str, Path]:
    """A lockstep run serving on an OS-chosen port, held until a viewer subscribes."""
    out = tmp_path / "out"
    proc = subprocess.Popen([*_command(), "run", str(_mission(tmp_path, duration_s)), "--lockstep", "--out", str(out),
                             "--mock-arg=--prearm-s=0", "--no-figures", "--live", "127.0.0.1:0", "--live-wait", "120"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    assert proc.stdout is not None
    seen = []
    for line in proc.stdout:  # the URL is printed before the wait
        seen.append(line)
        m = URL.search(line)
        if m:
            return proc, m.group(1), out
    proc.stdout.close()
    proc.wait(30)
    pytest.fail("no live view URL printed:\n" + "".join(seen))


def _finish(proc: subprocess.Popen[str]) -> str:
    assert proc.stdout is not None
    text = proc.stdout.read()
    proc.stdout.close()
    assert proc.wait(300) == 0, text[-3000:]
    return text


def _recorded(path: Path, topics: list[str]) -> dict[tuple[str, int], bytes]:
    with open(path, "rb") as f:
        return {(ch.topic, m.log_time): m.data for _, ch, m in make_reader(f).iter_messages(topics=topics)}


@pytest.fixture(scope="module")
def watched_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FoxgloveClient, str]:
    """A 6 s lockstep run watched from before control starts: (out dir, the viewer, its output)."""
    tmp = tmp_path_factory.mktemp("watched")
    proc, url, out = _start(tmp, 6.0)
    client = FoxgloveClient(url, [S.SCENE_TOPIC, S.STATUS_TOPIC]).start()  # subscribing releases --live-wait
    text = _finish(proc)
    client.join(60)
    return out, client, text


def test_live_view_of_a_lockstep_run_is_its_record(watched_run: tuple[Path, FoxgloveClient, str]) -> None:
    out, client, text = watched_run
    topics = [S.SCENE_TOPIC, S.STATUS_TOPIC]
    assert client.error is None, client.error
    assert "mission paper_formation: completed" in text
    record = _recorded(out / "run.mcap", topics)
    got = {(m.topic, m.log_time): m.data for m in client.received}
    assert len(got) == len(client.received)  # one message per topic and log time
    # it subscribed before control started: every scene and status of the flight, byte for byte,
    # up to the last it received (the server's stop may cut a tail the viewer had not read yet)
    assert all(record[key] == data for key, data in got.items())
    last = max(t for _, t in got)
    assert set(got) == {key for key in record if key[1] <= last}
    assert len(got) >= 0.9 * len(record)
    status = [orjson.loads(d) for (t, _), d in sorted(got.items(), key=lambda kv: kv[0][1]) if t == S.STATUS_TOPIC]
    with open_record(out / "run.mcap") as rec:
        ticks = {r["tick"] for r in rec.rows("estimate")}
    assert [s["tick"] for s in status] == sorted(ticks)  # one status per control tick
    errors = [s["formation_error_m"] for s in status]
    assert errors[0] > 5.0 and errors[-1] < 0.05  # the paper's formation converges from ~6.9 m
    scene = to_dict(decode_protobuf("foxglove.SceneUpdate", got[max(k for k in got if k[0] == S.SCENE_TOPIC)]))
    assert {f"vehicle/{i}" for i in range(1, 7)} <= {e["id"] for e in scene["entities"]}
    counts = validate_record(out / "run.mcap")
    assert counts["foxglove.SceneUpdate"] == sum(t == S.SCENE_TOPIC for t, _ in record)


def test_a_client_that_stalls_and_disconnects_does_not_touch_the_flight(tmp_path: Path) -> None:
    """A frozen viewer subscribed to every channel (raw frames included) reads nothing and then
    disconnects mid-flight. The flight still completes every tick, the recorder drops nothing,
    and its record still replays bit for bit, while a second viewer keeps receiving."""
    proc, url, out = _start(tmp_path, 6.0)
    everything = [S.MISSION_TOPIC, S.EVENTS_TOPIC, S.POSES_TOPIC, S.SCENE_TOPIC, S.STATUS_TOPIC,
                  S.VEHICLES_TOPIC, S.LOG_TOPIC]
    stalled = FoxgloveClient(url, everything, stall=True).start()
    assert stalled.subscribed.wait(60) and stalled.error is None
    reader = FoxgloveClient(url, [S.STATUS_TOPIC]).start()
    assert reader.wait_until(lambda got: len(got) >= 50, 120)  # the flight is under way
    stalled.stop()  # it disconnects mid-flight
    text = _finish(proc)
    reader.join(60)
    assert "mission paper_formation: completed" in text and "DROPPED" not in text
    with open_record(out / "run.mcap") as rec:
        events = rec.topic(S.EVENTS_TOPIC)
        ticks = sorted({r["tick"] for r in rec.rows("setpoint")})
    assert ticks == list(range(len(ticks))) and len(ticks) == 301  # 6 s at 50 Hz, none skipped
    assert any(e["kind"] == "recorder" and e["text"] == "recorder dropped 0 records" for e in events)
    replay = subprocess.run([*_command(), "replay", str(out / "run.mcap"), "--out", str(tmp_path / "replay")],
                            check=False, capture_output=True, text=True, cwd=REPO, timeout=300)
    assert replay.returncode == 0 and "identical" in replay.stdout, replay.stdout + replay.stderr
    got = [m.log_time for m in reader.received]
    recorded = sorted(t for _, t in _recorded(out / "run.mcap", [S.STATUS_TOPIC]))
    assert got == recorded[recorded.index(got[0]):recorded.index(got[-1]) + 1]  # nothing lost in between


def test_replay_live_serves_the_replays_record(watched_run: tuple[Path, FoxgloveClient, str], tmp_path: Path) -> None:
    """`replay --out DIR --live`: the replayed flight is watched as its record is written (paced;
    --rate 50 keeps the test short), and the replay is still bit for bit."""
    out, _, _ = watched_run
    topics = [S.SCENE_TOPIC, S.STATUS_TOPIC]
    proc = subprocess.Popen([*_command(), "replay", str(out / "run.mcap"), "--out", str(tmp_path / "re"),
                             "--live", "127.0.0.1:0", "--live-wait", "120", "--rate", "50"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    assert proc.stdout is not None
    url, before = None, []
    for line in proc.stdout:
        before.append(line)
        m = URL.search(line)
        if m:
            url = m.group(1)
            break
    assert url is not None, before
    client = FoxgloveClient(url, topics).start()
    text = "".join(before) + _finish(proc)
    client.join(60)
    assert client.error is None and "identical" in text, text
    record = _recorded(tmp_path / "re" / "run.mcap", topics)
    got = {(m.topic, m.log_time): m.data for m in client.received}
    assert got and all(record[key] == data for key, data in got.items())
    assert len(got) >= 0.9 * len(record)
    # the replay's view is the run's view: the same formation error at the same log times
    status_run = _recorded(out / "run.mcap", [S.STATUS_TOPIC])
    for (topic, t), data in got.items():
        if topic == S.STATUS_TOPIC:
            assert orjson.loads(data)["formation_error_m"] == orjson.loads(status_run[(topic, t)])["formation_error_m"]
