"""Per-vehicle rows written through McapSink's kept row layouts (`_fleet_rows`): every message on
its vehicle's topic, fields and times as given, whatever the row order and however often the
kept layouts are cleared; the record's counts and log span as written one message at a time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from swarm_mav.record import mcap_sink
from swarm_mav.record.reader import open_record
from swarm_mav.record.writer import FlightRecorder

MISSION = "version: 1\nname: rows\nduration_s: 1.0\n"


@pytest.mark.parametrize("kept", [2, 256])
def test_rows_land_on_their_vehicles_topics_in_any_order(tmp_path: Path, kept: int,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mcap_sink, "_FLEETS_KEPT", kept)
    orders = [[1, 2, 3], [3, 1, 2], [2, 2, 3], [1, 2, 3], [3], [2, 1], [1, 2, 3]]
    path = tmp_path / "rows.mcap"
    sent = []
    with FlightRecorder(path, MISSION, mode="thread", per_vehicle_max=32, start_t_ns=100_500_000) as rec:
        for k, order in enumerate(orders * 3):
            # log times not in order, batch by batch (the first and last seen in layouts kept already) or in one
            t = 1_000_000 * (100 - k if k < 10 else 100 + k) + np.array([1, 2, 0])[:len(order)]
            tb = 1000 * k + np.arange(len(order))
            rec.telemetry_batch(t, order, time_boot_ms=tb, position_vehicle=np.full((len(order), 3), float(k)),
                                position_mission=np.zeros((len(order), 3)), tick=k)
            rec.tick(int(t.min()), k, order, p_hat=np.full((len(order), 3), k + 0.5), v_hat=np.zeros((len(order), 3)))
            sent += [(s, int(ti), int(b), k) for s, ti, b in zip(order, t, tb)]
    got = []
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if ch.topic.endswith("/telemetry") or ch.topic.endswith("/estimate"):
                row = orjson.loads(m.data)
                assert ch.topic == f"/vehicle/{row['sysid']}/{ch.topic.rsplit('/', 1)[1]}"
                assert m.log_time == row["t_ns"]
                if ch.topic.endswith("/telemetry"):
                    assert row["position_vehicle"] == [float(row["tick"])] * 3
                    got.append((row["sysid"], row["t_ns"], row["time_boot_ms"], row["tick"]))
                else:
                    assert row["p_hat"] == [row["tick"] + 0.5] * 3
    assert got == sent
    stats = rec.stats
    assert stats is not None and stats.by_kind["telemetry"] == len(sent)
    assert stats.by_kind["estimate"] == len(sent)
    assert stats.log_start_ns == min(t for _, t, _, _ in sent)
    assert stats.log_end_ns == max(t for _, t, _, _ in sent)
    with open_record(path) as r:
        assert [row["seq"] for row in r.telemetry_in_arrival_order()] == list(range(len(sent)))
