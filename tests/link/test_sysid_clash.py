"""BootClocks: two vehicles behind one system id, from their time_boot_ms and positions alone.
(The end-to-end check over the mock is in tests/coordinator/test_run_sysid_clash.py.)"""

from __future__ import annotations

import numpy as np

from swarm_mav.link.sysid_clash import BootClocks


def _stream(t0_ms: int, n: int, xyz: tuple[float, float, float] = (0.0, 0.0, -10.0), step_ms: int = 20):
    tb = t0_ms + step_ms * np.arange(n)
    return tb, np.tile(np.array(xyz), (n, 1)) + 0.001 * np.arange(n)[:, None]


def _interleave(*streams):
    tb = np.stack([s[0] for s in streams], axis=1).ravel()
    xyz = np.stack([s[1] for s in streams], axis=1).reshape(-1, 3)
    return tb, xyz


def test_two_clocks_far_apart_are_a_clash() -> None:
    tb, xyz = _interleave(_stream(52_000, 50), _stream(118_000, 50, (5.0, 0, -10)))
    w = BootClocks()
    w.add(np.full(tb.size, 3), tb, xyz)
    (sid, why), = w.clashes().items()
    # each clock's newest time: 52 s + 49 x 20 ms, 118 s + 49 x 20 ms
    assert sid == 3 and why == ("two boot clocks interleave: one at 53.0 s since boot (50 samples), "
                                "one at 119.0 s (50 samples)")


def test_two_clocks_a_third_of_a_second_apart_are_a_clash() -> None:
    tb, xyz = _interleave(_stream(50_000, 50), _stream(50_300, 50))
    w = BootClocks()
    w.add(np.full(tb.size, 1), tb, xyz)
    assert 1 in w.clashes()


def test_the_same_timestamps_with_two_positions_are_a_clash() -> None:
    tb, xyz = _interleave(_stream(10_000, 20), _stream(10_000, 20, (3.0, 0.0, -10.0)))
    w = BootClocks()
    w.add(np.full(tb.size, 2), tb, xyz)
    assert "timestamps arrived twice with two different positions" in w.clashes()[2]


def test_one_vehicle_rebooting_reordered_and_duplicated_is_not_a_clash() -> None:
    tb, xyz = _stream(60_000, 200)
    rng = np.random.default_rng(0)
    order = np.arange(tb.size)
    for k in rng.choice(tb.size - 1, 20, replace=False):  # held back behind the next datagram
        order[k], order[k + 1] = order[k + 1], order[k]
    tb, xyz = tb[order], xyz[order]
    dup = rng.choice(tb.size, 15, replace=False)  # delivered twice: same timestamp, same position
    tb, xyz = np.insert(tb, dup, tb[dup]), np.insert(xyz, dup, xyz[dup], axis=0)
    boot2, xyz2 = _stream(400, 100)  # rebooted: the clock starts again and the old one is never heard
    w = BootClocks()
    w.add(np.full(tb.size, 1), tb, xyz)
    w.add(np.full(boot2.size, 1), boot2, xyz2)
    assert w.clashes() == {}


def test_other_system_ids_do_not_mix() -> None:
    tb_a, xyz_a = _stream(52_000, 50)
    tb_b, xyz_b = _stream(118_000, 50)
    w = BootClocks()
    w.add(np.array([1, 2] * 50), np.stack([tb_a, tb_b], 1).ravel(), np.stack([xyz_a, xyz_b], 1).reshape(-1, 3))
    assert w.clashes() == {}
