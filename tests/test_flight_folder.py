"""SampleFolder.fold (swarm_mav/flight.py): a step of every vehicle once and in order (the lockstep
poll, folded through views) leaves the folder exactly as the same rows in any other order do (the
general gathers), over flights with stale samples, reboots, NaN positions and repeats."""

import numpy as np
import pytest

from swarm_mav.flight import REBOOT_JUMP_MS, SampleFolder


def _state(f: SampleFolder) -> list[bytes]:
    return [a.tobytes() for a in (f.last_ms, f.t_s, f.p, f.fresh, f.rebooted)]


@pytest.mark.parametrize("seed", range(2))
def test_an_in_order_step_folds_as_the_same_rows_shuffled(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 6
    boot0 = rng.integers(5000, 6000, n)
    start = boot0 + rng.integers(0, 50, n)
    p0 = rng.normal(0, 3, (n, 3))
    ordered, shuffled = SampleFolder(boot0, start, p0), SampleFolder(boot0, start, p0)
    tb = start.copy()
    for k in range(200):
        tb = tb + 20 - rng.choice([0, 0, 0, 25], n)  # now and then a sample older than the last
        if k == 90:
            tb[2] = ordered.last_ms[2] - REBOOT_JUMP_MS - 100  # vehicle 2 rebooted: its clock went back
        p = rng.normal(0, 3, (n, 3))
        if k % 37 == 5:
            p[rng.integers(n), rng.integers(3)] = np.nan  # a corrupt sample is no sample
        idx = np.arange(n)
        a = ordered.fold(idx, tb, p)
        perm = rng.permutation(n)
        if k % 3 == 0:
            perm = np.concatenate([perm, perm[:2]])  # two vehicles twice: the general path's dedupe
        b = shuffled.fold(idx[perm], tb[perm], p[perm])
        assert a.tolist() == b.tolist()
        assert _state(ordered) == _state(shuffled), f"step {k}"
        if k % 4 == 0:
            for f in (ordered, shuffled):
                f.take()
    assert ordered.rebooted[2] and not ordered.rebooted[[0, 1, 3, 4, 5]].any()
