"""The live view's channels in the record, and the record's messages live: FlightRecorder with a
painter (and a LiveServer) writes scene / status / vehicles / log; every Foxglove-schema message
validates against foxglove-sdk's own schema; a WebSocket client receives the record's bytes."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from fox_schemas import decode_protobuf, to_dict, validate_record
from mcap.reader import make_reader
from ws_client import FoxgloveClient

from swarm_mav.control.formation import TanhFormation
from swarm_mav.control.reference import ConstantReference
from swarm_mav.live.painter import LivePainter, PainterSetup
from swarm_mav.live.server import LiveServer
from swarm_mav.record import schema as S
from swarm_mav.record.reader import open_record
from swarm_mav.record.writer import FlightRecorder

MISSION = "version: 1\nname: live-test\n"
SYSIDS = np.array([2, 4, 6, 8])
DELTA0 = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0], [3.0, 3.0]])


def _painter() -> LivePainter:
    setup = PainterSetup(SYSIDS, TanhFormation(DELTA0, DELTA0 * 1.5, 0.5, 1.0),
                         ConstantReference(np.array([0.5, 0.0])), True,
                         np.array([[0, 1], [1, 2], [2, 3], [3, 0]]), (40.0, 15.0))
    return LivePainter(setup, scene_rate_hz=5.0)


def _fly(rec: FlightRecorder, ticks: int = 60, t0_ns: int = 1_000_000_000) -> list[np.ndarray]:
    """Ticks at 50 Hz of log time from t0_ns; mission time 0 at the first. Returns positions."""
    rng = np.random.default_rng(5)
    p = np.column_stack([rng.normal(size=(4, 2)) * 4, np.full(4, -5.0)])
    rec.event("mode", "sysid 4: POSCTL -> OFFBOARD", sysid=4, t_ns=t0_ns - 100_000_000)
    out = []
    for k in range(ticks):
        t_ns = t0_ns + k * 20_000_000
        p = p + np.column_stack([rng.normal(size=(4, 2)) * 0.05, np.zeros(4)])
        rec.telemetry_batch(t_ns, SYSIDS, time_boot_ms=5000 + 20 * k, position_vehicle=p, position_mission=p, tick=k)
        rec.tick(t_ns, k, SYSIDS, p_hat=p, v_hat=np.ones((4, 3)), phi=np.zeros((4, 2)), theta=np.zeros((4, 2)),
                 theta_dot=np.zeros((4, 2)), u=np.zeros((4, 2)), vd_hat=np.full((4, 2), 0.25), position=p,
                 t_s=k * 0.02, active_pairs=np.array([[2, 4]]) if k == 30 else None)
        out.append(p.copy())
    rec.event("link_lost", "no position from sysid 8 for 1.0 s", sysid=8, t_ns=t0_ns + 1_500_000_000)
    return out


@pytest.mark.parametrize("mode", ["thread", "process"])
def test_record_carries_the_live_channels_and_they_validate(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION, painter=_painter(), mode=mode) as rec:
        positions = _fly(rec)
    checked = validate_record(path)
    assert checked["foxglove.SceneUpdate"] == 6  # 1.2 s of log time at 5 Hz
    assert checked["foxglove.Log"] == 3  # the two events and the recorder's own count
    assert checked["swarm_mav.SwarmStatus"] == 60 and checked["swarm_mav.SwarmVehicles"] == 6
    assert checked["foxglove.PosesInFrame"] > 0
    with open_record(path) as r:
        status = r.topic(S.STATUS_TOPIC)
        scenes = list(r.messages([S.SCENE_TOPIC]))
        table = r.topic(S.VEHICLES_TOPIC)
    for k, (msg, p) in enumerate(zip(status, positions, strict=True)):
        delta = TanhFormation(DELTA0, DELTA0 * 1.5, 0.5, 1.0).delta(k * 0.02)
        e = p[:, :2] - delta
        brute = max(np.linalg.norm(a - b) for a, b in itertools.combinations(e, 2))
        assert msg["formation_error_m"] == pytest.approx(brute)
        assert msg["reference_estimate_error_mps"] == pytest.approx(np.hypot(0.5 - 0.25, 0.25))
        assert msg["closest_approach_m"] == pytest.approx(
            min(np.linalg.norm(a - b) for a, b in itertools.combinations(p, 2)))
    assert table[-1]["vehicles"][1]["mode"] == "OFFBOARD"
    last = to_dict(decode_protobuf("foxglove.SceneUpdate", scenes[-1].data))
    assert isinstance(scenes[-1].data, bytes) and scenes[-1].log_time_ns == 1_000_000_000 + 50 * 20_000_000
    arrow = next(e for e in last["entities"] if e["id"] == "vehicle/6")["arrows"][0]["pose"]["position"]
    assert [arrow["x"], arrow["y"], arrow["z"]] == pytest.approx([positions[50][2, 1], positions[50][2, 0], 5.0])
    pair_scene = to_dict(decode_protobuf("foxglove.SceneUpdate", scenes[3].data))  # the scene of tick 30
    assert any(e["id"] == "safety/active" and e.get("lines") for e in pair_scene["entities"])
    no_pair = to_dict(decode_protobuf("foxglove.SceneUpdate", scenes[4].data))
    assert not any(e["id"] == "safety/active" and e.get("lines") for e in no_pair["entities"])


def test_without_a_painter_the_record_is_as_before(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION) as rec:
        _fly(rec, ticks=5)
    with open_record(path) as r:
        assert not {S.SCENE_TOPIC, S.STATUS_TOPIC, S.VEHICLES_TOPIC, S.LOG_TOPIC} & set(r.topics)


def test_live_client_receives_the_records_bytes(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    topics = [S.SCENE_TOPIC, S.STATUS_TOPIC, S.EVENTS_TOPIC, S.LOG_TOPIC, "/vehicle/2/estimate"]
    with LiveServer("127.0.0.1:0") as live:
        rec = FlightRecorder(path, MISSION, painter=_painter(), live=live)
        rec.event("phase", "waiting for the viewer", t_ns=0)  # advertises /events and /log
        _fly(rec, ticks=1)
        client = FoxgloveClient(live.url, topics).start()
        assert client.subscribed.wait(30) and client.error is None, client.error
        _fly(rec, ticks=60, t0_ns=3_000_000_000)
        stats = rec.close()
        assert client.wait_until(lambda got: any(m.topic == S.EVENTS_TOPIC and b"recorder dropped" in m.data
                                                 for m in got), 60)
    client.join(30)
    assert stats.dropped == 0 and live.dropped == 0
    raw: dict[tuple[str, int], list[bytes]] = {}
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=topics):
            raw.setdefault((ch.topic, msg.log_time), []).append(msg.data)
    got = client.received
    assert {m.topic for m in got} == set(topics)
    assert all(m.data in raw[(m.topic, m.log_time)] for m in got)  # the same bytes at the same log time
    scenes = [m.log_time for m in got if m.topic == S.SCENE_TOPIC]
    assert scenes[-6:] == [3_000_000_000 + k * 200_000_000 for k in range(6)]  # every scene of the flight


def test_a_record_played_to_the_live_view_is_the_record(tmp_path: Path) -> None:
    from swarm_mav.errors import RecordError
    from swarm_mav.live.playback import advertise_record, publish_record

    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION, painter=_painter()) as rec:
        _fly(rec)
    topics = [S.SCENE_TOPIC, S.STATUS_TOPIC, S.LOG_TOPIC, S.MISSION_TOPIC]
    with LiveServer("127.0.0.1:0") as live:
        assert advertise_record(path, live) >= len(topics)  # before play, so the viewer can subscribe
        client = FoxgloveClient(live.url, topics).start()
        assert client.subscribed.wait(30) and live.wait_for_subscriber(30)
        n = publish_record(path, live)
        with open(path, "rb") as f:
            expected = {(ch.topic, m.log_time): m.data for _, ch, m in make_reader(f).iter_messages(topics=topics)}
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        assert client.wait_until(lambda got: len(got) >= len(expected), 60)
    client.join(30)
    assert n == sum(summary.statistics.channel_message_counts.values())
    assert {(m.topic, m.log_time): m.data for m in client.received} == expected
    assert client.channels[S.SCENE_TOPIC]["encoding"] == "protobuf"
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with LiveServer("127.0.0.1:0") as live, pytest.raises(RecordError, match="broken.mcap"):
        publish_record(broken, live)


def test_the_scene_figure_is_drawn_from_the_scene_messages_alone(tmp_path: Path) -> None:
    """tests/live/scene_figure.py (the picture in docs/images): it reads only /swarm/scene, decoded
    with the SDK's schema; its first and last frames are the record's first and last scenes."""
    import scene_figure

    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION, painter=_painter()) as rec:
        positions = _fly(rec)
    scenes = scene_figure.render(path, tmp_path / "scene.png")
    assert (tmp_path / "scene.png").stat().st_size > 10_000
    assert [t for t, _ in scenes] == [1_000_000_000 + k * 200_000_000 for k in range(6)]
    for (_, update), p in ((scenes[0], positions[0]), (scenes[-1], positions[50])):
        arrows = {e["id"]: e["arrows"][0]["pose"]["position"] for e in update["entities"] if e.get("arrows")}
        for i, sid in enumerate(SYSIDS.tolist()):
            a = arrows[f"vehicle/{sid}"]
            assert [a.get("x", 0.0), a.get("y", 0.0)] == pytest.approx([p[i, 1], p[i, 0]])  # east, north
