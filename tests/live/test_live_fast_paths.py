"""The painter's shortcuts for a whole fleet in mission order (no masked copies, trail lines kept
from scene to scene, maximum.at skipped when each vehicle is in a batch once) give the messages of
the general path: the same ticks fed in another row order, and scenes built from scratch."""

from __future__ import annotations

import numpy as np
import orjson
from test_live_scene import _painter

from swarm_mav.live.scene import SceneState, heading, ned_to_enu, scene_update


def _fly(order: list[int], lose_at: int | None = None) -> list[list[tuple[str, str, bytes]]]:
    """60 ticks of three vehicles (sysids 3, 5, 9), each tick's rows in `order` (indices of the
    fleet); from tick lose_at on, the last of `order` is out of the formation."""
    pt = _painter(scene_rate_hz=10.0, trail_hz=4.0)
    rng = np.random.default_rng(3)
    sysids = np.array([3, 5, 9])
    out = []
    for k in range(60):
        t_ns = 1_000_000_000 + 20_000_000 * k
        p, v, vd = rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
        rows = order if lose_at is None or k < lose_at else order[:-1]
        pt.on_telemetry(np.full(len(rows), t_ns), sysids[rows])
        out.append(pt.on_tick(t_ns, 0.02 * k, k, sysids[rows], p[rows], v_hat=v[rows], vd_hat=vd[rows]))
    return out


def test_whole_fleet_in_order_writes_what_any_row_order_writes() -> None:
    assert _fly([0, 1, 2]) == _fly([2, 0, 1])
    assert _fly([0, 1, 2], lose_at=30) == _fly([1, 0, 2], lose_at=30)  # (slot 2 lost: grey trail)


def test_kept_trail_lines_are_the_scene_built_from_scratch() -> None:
    pt = _painter(scene_rate_hz=50.0, trail_hz=4.0)  # a scene every tick, a trail sample every 12.5
    rng = np.random.default_rng(5)
    scenes = 0
    for k in range(40):
        t_ns = 20_000_000 * k
        rows = [0, 1, 2] if k < 20 else [0, 2]  # sysid 5 leaves the formation: its trail turns grey
        p = rng.normal(size=(3, 3))
        msgs = {topic: data for topic, _, data in pt.on_tick(t_ns, 0.02 * k, k, np.array([3, 5, 9])[rows], p[rows])}
        active = np.array([True, k < 20, True])
        fresh = scene_update(SceneState(t_ns=t_ns, sysids=pt.setup.sysids, p=pt.p, v=pt.v,
                                        slot=pt.slots(0.02 * k, active), active=active, trails=pt.trails(),
                                        edges=pt.setup.edges, fence=pt.setup.fence, yaw=pt.yaw))
        assert msgs["/swarm/scene"] == fresh.encode()
        scenes += 1
    assert scenes == 40


def test_link_age_keeps_the_newest_sample_with_repeats_and_late_arrivals() -> None:
    pt = _painter()
    pt.on_telemetry(np.array([50, 90, 70]), np.array([3, 3, 3]))  # one vehicle thrice: np.maximum.at
    pt.on_telemetry(np.array([60, 40]), np.array([3, 5]))  # each once: an older sample of 3 changes nothing
    pt.on_telemetry(30, [9, 7])  # a scalar time; sysid 7 is not in the mission
    assert pt.last_sample_ns.tolist() == [90, 40, 30]
    status = orjson.loads(pt.on_tick(100, 0.0, 0, [3, 5, 9], np.zeros((3, 3)))[0][2])
    assert [r["age_s"] for r in status["link"]] == [10e-9, 60e-9, 70e-9]


def test_heading_of_finite_and_unknown_velocities() -> None:
    v = np.array([[1.0, 0.0, 0.0], [0.0, -2.0, 0.0], [-0.0, -0.0, 0.0], [np.nan, 1.0, 0.0]])
    enu = ned_to_enu(v)  # the definition: ENU yaw of the cleaned-up velocity
    assert np.array_equal(heading(v), np.arctan2(enu[:, 1], enu[:, 0]))
    assert np.array_equal(heading(v[:3]), np.arctan2(enu[:3, 1], enu[:3, 0]))  # all finite: the short path
    assert heading(v[:2]).tolist() == [np.pi / 2, np.pi]


def test_a_vehicle_never_heard_has_no_link_age() -> None:
    pt = _painter()
    pt.on_telemetry(np.array([40, 60]), np.array([3, 5]))
    status = orjson.loads(pt.on_tick(100, 0.0, 0, [3, 5, 9], np.zeros((3, 3)))[0][2])
    assert [r["age_s"] for r in status["link"]] == [60e-9, 40e-9, None]
    pt.on_telemetry(np.array([80]), np.array([9]))  # now every vehicle is heard: every age a number
    status = orjson.loads(pt.on_tick(100, 0.0, 1, [3, 5, 9], np.zeros((3, 3)))[0][2])
    assert [r["age_s"] for r in status["link"]] == [60e-9, 40e-9, 20e-9]


def test_slots_of_the_whole_fleet_are_the_masked_mean() -> None:
    pt = _painter()
    rng = np.random.default_rng(8)
    for k in range(20):
        pt.p[:] = rng.normal(size=(3, 3)) * 10.0 ** rng.integers(-3, 4)
        t_s = 0.05 * k
        delta = pt._delta(t_s)
        live = np.ones(3, bool)
        want = pt.p.copy()
        want[:, :2] = (pt.p[live, :2] - delta[live]).mean(axis=0) + delta  # the general path's arithmetic
        assert np.array_equal(pt.slots(t_s, live), want)


def _statuses(defer: bool, batch_ends: set[int]) -> list[tuple[int, bytes]]:
    """60 ticks of three vehicles, the middle one out of the formation at ticks 20-24; statuses as
    (log time, bytes) in the order the painter hands them out (a kept one may come after a later
    tick's: each has its own log time)."""
    pt = _painter()
    pt.defer_statuses = defer
    rng = np.random.default_rng(9)
    sysids = np.array([3, 5, 9])
    out = []
    for k in range(60):
        t_ns = 1_000_000_000 + 20_000_000 * k
        rows = [0, 2] if 20 <= k < 25 else [0, 1, 2]
        heard = rows[k % 2:]  # not every vehicle heard every tick: `fresh` and the ages vary
        pt.on_telemetry(np.full(len(heard), t_ns - 5_000_000 * (k % 3)), sysids[heard])
        msgs = pt.on_tick(t_ns, 0.02 * k, k, sysids[rows], rng.normal(size=(len(rows), 3)),
                          v_hat=rng.normal(size=(len(rows), 3)),
                          vd_hat=None if k % 7 == 3 else rng.normal(size=(len(rows), 2)))  # (some ticks without)
        out += [(t_ns, data) for topic, _, data in msgs if topic == "/swarm/status"]
        if k in batch_ends:
            out += [(t, data) for t, (_, _, data) in pt.take_statuses()]
    return out + [(t, data) for t, (_, _, data) in pt.take_statuses()]


def test_statuses_computed_at_once_are_those_of_each_tick() -> None:
    """defer_statuses (the writer process): a batch's statuses computed together, bit for bit the
    messages of one tick at a time, each with its tick's log time, whatever the batches."""
    want = _statuses(False, set())
    assert len(want) == 60 and [t for t, _ in want] == sorted(t for t, _ in want)
    for ends in ({5, 6, 30}, set(range(60)), set()):
        got = _statuses(True, ends)
        assert sorted(got) == sorted(want)
    assert orjson.loads(want[22][1])["vehicles_in_formation"] == 2


def test_vehicles_table_is_the_row_by_row_table() -> None:
    """The column-wise table against the definition row by row: floats, None where not finite."""
    from swarm_mav.live.status import vehicles_table

    def finite(x: float) -> float | None:
        return float(x) if np.isfinite(x) else None

    rng = np.random.default_rng(12)
    for bad in (False, True):
        N = 40
        p, v, age = rng.normal(size=(N, 3)), rng.normal(size=(N, 3)), rng.random(N)
        if bad:
            p[3, 1], v[5, 0], age[7], p[9, 2] = np.nan, np.inf, np.nan, -np.inf
        keys = np.arange(N) + 2 * 256
        active = rng.random(N) < 0.8
        modes = {int(keys[1]): "OFFBOARD"}
        got = vehicles_table(7, keys, modes, p, v, active, age)
        # the speed is np.linalg.norm(axis=1)'s: from numpy 2.4 the norm of one row alone (a dot)
        # can differ from it in the last bit
        speed = np.linalg.norm(v, axis=1)
        want = [{"network": 2, "sysid": i, "mode": "OFFBOARD" if i == 1 else "unknown",
                 "in_formation": bool(active[i]), "link_age_s": finite(age[i]), "north_m": finite(p[i, 0]),
                 "east_m": finite(p[i, 1]), "down_m": finite(p[i, 2]), "speed_mps": finite(speed[i])}
                for i in range(N)]
        assert got == {"t_ns": 7, "vehicles": want}
        assert orjson.dumps(got) == orjson.dumps({"t_ns": 7, "vehicles": want})
