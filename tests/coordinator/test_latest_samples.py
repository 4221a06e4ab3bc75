"""The station's newest sample per vehicle (coordinator/latest.py): polls queued and folded later
give what folding each poll at once gives, reboot rule and stale samples included."""

import numpy as np

from swarm_mav.coordinator.latest import LatestSamples
from swarm_mav.flight import REBOOT_JUMP_MS
from swarm_mav.link.events import PositionBatch


def _batch(sysids, tb, x):
    n = len(sysids)
    xyz = np.column_stack([np.asarray(x, float), np.zeros(n), -np.ones(n)])
    return PositionBatch(np.asarray(sysids, np.int64), np.asarray(tb, np.int64), xyz, np.asarray(tb, float) / 1e3)


def test_queued_polls_fold_in_order_as_each_poll_at_once() -> None:
    polls = [_batch([1, 2], [100, 100], [1.0, 2.0]),
             _batch([1, 2], [120, 90], [1.1, 2.1]),  # vehicle 2 goes back a little: a stale sample, kept out
             _batch([1, 1], [140, 130], [1.2, 1.3]),  # two in one poll: its newest by the station's rule
             _batch([2], [100 + REBOOT_JUMP_MS + 500], [2.2]),
             _batch([2], [10], [2.3])]  # back by more than REBOOT_JUMP_MS: a reboot, taken
    at_once, queued = LatestSamples(), LatestSamples()
    for p in polls:
        at_once.update(p)
        at_once.settle()
        queued.update(p)
    assert sorted(queued) == [1, 2]  # (a read folds what is queued)
    for key in (1, 2):
        a, b = at_once[key], queued[key]
        assert (a.time_boot_ms, a.t_recv_s) == (b.time_boot_ms, b.t_recv_s)
        np.testing.assert_array_equal(a.xyz, b.xyz)
    assert queued[2].time_boot_ms == 10 and queued[1].time_boot_ms == 140
    late = LatestSamples()
    late.update(polls[0])
    assert 3 not in late and late.altitude_m(1) == 1.0 and len(late) == 2


def test_a_poll_with_one_stale_sample_takes_only_the_newer_ones() -> None:
    latest = LatestSamples()
    latest.update(_batch([1, 2, 3], [100, 100, 100], [1.0, 2.0, 3.0]))
    latest.update(_batch([1, 2, 3], [120, 90, 100], [1.1, 2.1, 3.1]))  # 2 stale, 3 the same time (taken)
    assert [latest[k].time_boot_ms for k in (1, 2, 3)] == [120, 100, 100]
    assert [float(latest[k].xyz[0]) for k in (1, 2, 3)] == [1.1, 2.0, 3.1]
    assert latest[2].t_recv_s == 0.1
