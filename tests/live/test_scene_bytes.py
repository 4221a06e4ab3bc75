"""scene_bytes writes the bytes foxglove-sdk writes for the same scene (scene_update(...).encode()),
for every shape of scene the painter makes: zeros and -0.0 (left out), NaN and Inf (0 in ENU),
vehicles out of the formation, trails of every length, pairs or none, no fence, network keys,
sizes whose lengths need two- and three-byte varints."""

from __future__ import annotations

import numpy as np
import pytest
from test_live_scene import _state

from swarm_mav.live.scene import ned_to_enu, scene_update
from swarm_mav.live.scene_bytes import _padded, scene_bytes


def _same(s) -> bytes:
    want = scene_update(s).encode()
    got = scene_bytes(s)
    assert got == want
    return got


@pytest.mark.parametrize("N", [1, 2, 6, 31])
def test_random_scenes_are_foxglove_sdk_s_bytes(N: int) -> None:
    rng = np.random.default_rng(N)
    for _ in range(3):
        trails = [rng.normal(size=(int(rng.integers(0, 21)), 3)) * 30 for _ in range(N)]
        _same(_state(N, p=rng.normal(size=(N, 3)) * 50, v=rng.normal(size=(N, 3)), slot=rng.normal(size=(N, 3)),
                     trails=trails, active=rng.random(N) < 0.7, t_ns=int(rng.integers(0, 10**12)),
                     active_pairs=rng.integers(0, N, size=(int(rng.integers(0, 4)), 2)),
                     yaw=rng.uniform(-np.pi, np.pi, N)))


def test_zeros_minus_zero_nan_and_inf_are_written_as_foxglove_sdk_writes_them() -> None:
    p = np.array([[0.0, -0.0, 0.0], [np.nan, 1.0, np.inf], [-0.0, 0.0, -2.0]])
    v = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.0, -1.0, 0.0]])  # heading 0, NaN, -pi/2
    trails = [np.zeros((3, 3)), np.array([[np.nan, 0.0, 1.0], [-0.0, 2.0, 0.0]]), np.zeros((1, 3))]
    got = _same(_state(3, p=p, v=v, slot=np.zeros((3, 3)), trails=trails, t_ns=0, edges=np.empty((0, 2), int),
                       active=np.array([True, False, True])))
    assert got != _same(_state(3, p=p, v=v, slot=np.zeros((3, 3)), trails=trails, t_ns=1, fence=None))
    _same(_state(3, p=p, v=v, slot=np.zeros((3, 3)), trails=trails, arrow_length_m=0.0, fence=None))


def test_network_keys_and_many_vehicles_long_lengths() -> None:
    rng = np.random.default_rng(11)
    N = 600  # the graph's line list is > 16 KiB: a three-byte varint length
    keys = np.arange(N) + 3 * 256 + 1
    trails = [rng.normal(size=(20, 3)) for _ in range(N)]  # each trail's line > 128 bytes: two-byte lengths
    edges = np.stack([np.arange(N), (np.arange(N) + 7) % N], axis=1)
    got = _same(_state(N, sysids=keys, p=rng.normal(size=(N, 3)), v=rng.normal(size=(N, 3)),
                       slot=rng.normal(size=(N, 3)), active=np.ones(N, bool), trails=trails, edges=edges))
    assert len(got) > 1 << 16


def test_trails_given_as_a_ring_are_the_trails_of_the_state() -> None:
    """The painter hands its ring ((N, L, 3) ENU and which points are shown) instead of s.trails;
    a kept layout is reused while the timestamp's length, the shown points and the zeros stay."""
    rng = np.random.default_rng(2)
    s = _state(5, trails=[rng.normal(size=(k, 3)) for k in (0, 1, 2, 7, 20)])
    pts, present = _padded(s.trails)
    assert present.sum(axis=1).tolist() == [0, 1, 2, 7, 20]
    for t_ns in (0, 5, 1_000_000_000, 1_500_000_123, 2_500_000_000):  # timestamps of 0 to 11 bytes
        moved = _state(5, trails=[t + 1.0 for t in s.trails], t_ns=t_ns, p=s.p + t_ns / 1e9)
        assert scene_bytes(moved, trails=(ned_to_enu(pts + 1.0), present)) == scene_update(moved).encode()
    grey = _state(5, trails=s.trails, active=np.zeros(5, bool))
    assert scene_bytes(grey, trails=(ned_to_enu(pts), present)) == scene_update(grey).encode()
    assert scene_bytes(grey) != scene_bytes(s)


def test_a_painter_of_100_writes_the_scene_its_objects_encode() -> None:
    """on_tick writes scene_bytes' bytes: those of the scene built as objects from scratch, with the
    kept ring and layouts, while vehicles leave and the ring wraps."""
    from swarm_mav.control.formation import ConstantFormation
    from swarm_mav.control.reference import ConstantReference
    from swarm_mav.live.painter import LivePainter, PainterSetup

    N = 100
    rng = np.random.default_rng(4)
    setup = PainterSetup(np.arange(N) + 257, ConstantFormation(rng.normal(size=(N, 2))),
                         ConstantReference(np.array([1.0, 0.0])), False,
                         np.stack([np.arange(N), (np.arange(N) + 1) % N], axis=1), (80.0, 30.0))
    pt = LivePainter(setup, scene_rate_hz=50.0, trail_s=1.0, trail_hz=4.0)  # a scene a tick, a ring of 4
    scenes = 0
    for k in range(40):
        t_ns = 20_000_000 * k
        rows = np.arange(N) if k < 20 else np.arange(1, N)  # the first vehicle leaves: grey
        p = rng.normal(size=(N, 3)) * 10
        msgs = {topic: data for topic, _, data in pt.on_tick(t_ns, 0.02 * k, k, setup.sysids[rows], p[rows],
                                                             v_hat=rng.normal(size=(len(rows), 3)))}
        active = np.isin(np.arange(N), rows)
        assert msgs["/swarm/scene"] == pt.scene(t_ns, 0.02 * k, active).encode()
        scenes += 1
    assert scenes == 40 and pt._trail_count == 4
