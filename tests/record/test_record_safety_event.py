"""The `safety` event's JSON is made by the recorder's writer from the rows the control path takes,
and must read back exactly as the formula of the event (sysid, nominal, filtered, kinds, counts,
braked, closest pair), written out here independently; the live view's active pairs are each pair
once, lower index first, in lexicographic order."""

from __future__ import annotations

import json
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from swarm_mav.control.filter_stage import SafetyOutput
from swarm_mav.control.safety_filter import FilterResult
from swarm_mav.record import schema as S
from swarm_mav.record.reader import open_record
from swarm_mav.record.safety_events import SAFETY_EVENT, safety_event_rows, safety_event_text
from swarm_mav.record.ticks import active_pairs
from swarm_mav.record.writer import FlightRecorder

MISSION = "version: 1\nname: safety-event\nduration_s: 1.0\n"


def _output(rng: np.random.Generator, n: int, sep: float) -> SafetyOutput:
    active = rng.random(n) < 0.4
    result = FilterResult(command=rng.normal(size=(n, 3)), active=active, braked=active & (rng.random(n) < 0.3),
                          n_active=rng.integers(0, 5, n), kinds=rng.integers(0, 64, n).astype(np.uint8),
                          pairs=np.zeros((0, 2), dtype=np.int64), min_separation_m=sep)
    return SafetyOutput(acceleration=np.zeros((n, 3)), velocity=np.zeros((n, 3)),
                        nominal=rng.normal(size=(n, 3)), result=result)


def _by_hand(tick: int, t_s: float, sysids: np.ndarray, out: SafetyOutput) -> dict[str, Any]:
    r = out.result
    hit = [i for i in range(len(sysids)) if r.active[i]]
    return {"tick": tick, "t_s": t_s, "sysids": [int(sysids[i]) for i in hit],
            "nominal": [[float(np.round(x, 6)) for x in out.nominal[i]] for i in hit],  # (numpy's rounding)
            "filtered": [[float(np.round(x, 6)) for x in r.command[i]] for i in hit],
            "kinds": [int(r.kinds[i]) for i in hit], "n_active": [int(r.n_active[i]) for i in hit],
            "braked": [bool(r.braked[i]) for i in hit],
            "min_separation_m": None if not np.isfinite(r.min_separation_m) else r.min_separation_m}


@pytest.mark.parametrize("mode", ["thread", "process"])
def test_safety_event_written_by_the_writer_reads_as_its_formula(tmp_path: Any, mode: str) -> None:
    rng = np.random.default_rng(7)
    n = 300
    sysids = np.arange(1, n + 1) * 2
    outs = [_output(rng, n, sep) for sep in (0.8, np.inf, 1.25)]
    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION, mode=mode) as rec:
        for k, out in enumerate(outs):
            rows = safety_event_rows(k, 0.02 * k, sysids, out)
            assert rows is not None
            rec.event(SAFETY_EVENT, rows, t_ns=1_000 + k)
            out.result.command[:] = np.nan  # the filter reuses its arrays: the rows are the tick's own copy
    with open_record(path) as r:
        texts = [e["text"] for e in r.topic(S.EVENTS_TOPIC) if e["kind"] == SAFETY_EVENT]
    assert len(texts) == len(outs)
    rng = np.random.default_rng(7)
    for k, text in enumerate(texts):
        expected = _by_hand(k, 0.02 * k, sysids, _output(rng, n, (0.8, np.inf, 1.25)[k]))
        assert json.loads(text) == expected
        assert len(expected["sysids"]) > 50


def test_no_event_when_the_filter_changed_nothing() -> None:
    out = _output(np.random.default_rng(1), 10, 2.0)
    out.result.active[:] = False
    assert safety_event_rows(3, 0.06, np.arange(1, 11), out) is None
    assert safety_event_text(3, 0.06, np.arange(1, 11), out) is None
    assert safety_event_text(3, 0.06, np.arange(1, 11), None) is None


def test_active_pairs_once_each_lower_first_in_order() -> None:
    rng = np.random.default_rng(3)
    n = 1000
    pairs = rng.integers(0, n, size=(5000, 2))
    pairs = np.concatenate([pairs, pairs[:, ::-1], pairs[:700]])  # both orders and repeats, as the filter gives
    sysids = np.arange(n) * 3 + 1
    tick = SimpleNamespace(command=SimpleNamespace(safety=SimpleNamespace(result=SimpleNamespace(pairs=pairs))))
    got = active_pairs(tick, sysids)  # type: ignore[arg-type]
    expected = sorted({(min(int(a), int(b)), max(int(a), int(b))) for a, b in pairs})
    assert got is not None and got.tolist() == [[int(sysids[a]), int(sysids[b])] for a, b in expected]
    empty = SimpleNamespace(command=SimpleNamespace(safety=SimpleNamespace(result=SimpleNamespace(pairs=pairs[:0]))))
    assert active_pairs(empty, sysids) is None  # type: ignore[arg-type]


def test_an_event_whose_text_is_a_plain_attribute_is_written_as_its_string(tmp_path: Any) -> None:
    """Only an EventText (a text() method) is formatted by the writer; anything else is str()-ed here."""
    note = SimpleNamespace(text="a plain attribute")
    path = tmp_path / "run.mcap"
    with FlightRecorder(path, MISSION, mode="process") as rec:
        rec.event("note", note, t_ns=5)  # type: ignore[arg-type]
        rec.event("note", "plain", t_ns=6)
    with open_record(path) as r:
        texts = [e["text"] for e in r.topic(S.EVENTS_TOPIC) if e["kind"] == "note"]
    assert texts == [str(note), "plain"]
