"""LinkHealth's few-call paths (every vehicle sampled; nobody near the timeout) against the rule
written out in full: the same vehicles lost at the same checks, over random flights with silent
vehicles, never-heard ones, ties at exactly the timeout and a link that goes quiet."""

import numpy as np
import pytest

from swarm_mav.coordinator.health import LinkHealth


class _Reference:
    """The rule of the module docstring, element by element (no shortcuts)."""

    def __init__(self, n: int, timeout_s: float) -> None:
        self.t = [float("nan")] * n
        self.lost = [False] * n
        self.wall = -float("inf")
        self.timeout_s = timeout_s

    def saw(self, mask, t_s, wall_s) -> None:
        for i, m in enumerate(mask):
            if m:
                self.t[i] = float(np.fmax(self.t[i], t_s[i]))
        if any(mask):
            self.wall = wall_s

    def check(self, wall_s) -> list[bool]:
        heard = [x for x in self.t if not np.isnan(x)]
        fleet = max(heard) if heard else float("nan")
        stale = [(fleet - x) > self.timeout_s or (np.isnan(x) and fleet > self.timeout_s) for x in self.t]
        if wall_s - self.wall > self.timeout_s and np.isfinite(self.wall):
            stale = [True] * len(self.t)
        newly = [s and not lo for s, lo in zip(stale, self.lost)]
        self.lost = [s or lo for s, lo in zip(stale, self.lost)]
        return newly


@pytest.mark.parametrize("seed", range(8))
def test_health_finds_the_same_losses_as_the_rule_written_out(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, timeout = 6, 0.5
    h, ref = LinkHealth(n, timeout), _Reference(n, timeout)
    quiet = rng.integers(0, n)  # one vehicle goes silent at some point, one never reports until late
    late = (quiet + 1) % n
    wall = 0.0
    losses = 0
    for k in range(300):
        t = 0.02 * k
        mask = np.ones(n, dtype=bool) if rng.random() < 0.7 else rng.random(n) < 0.8
        if k > 120:
            mask[quiet] = False
        if k < 40:
            mask[late] = False
        if 200 <= k < 240:
            mask[:] = False  # the whole link quiet: only the wall clock can tell
        t_s = np.full(n, t) - rng.integers(0, 3, n) * 0.02
        if k == 60:
            t_s[:] = 0.02 * 60
            t_s[late] = t_s[0] - timeout  # exactly the timeout behind: not lost (the rule is '>')
        wall += 0.02 if rng.random() < 0.9 else 0.3
        h.saw(mask, t_s, wall)
        ref.saw(mask.tolist(), t_s.tolist(), wall)
        got = h.check(wall)
        want = ref.check(wall)
        assert got.tolist() == want, f"tick {k}"
        assert h.lost.tolist() == ref.lost
        losses += sum(want)
    assert losses >= 2  # the flight did lose vehicles (the silent one, then the rest with the link)


def test_a_vehicle_at_exactly_the_timeout_is_kept_and_one_beyond_is_lost() -> None:
    h = LinkHealth(3, 1.0)
    h.saw(np.ones(3, dtype=bool), np.array([5.0, 4.0, 5.0]), 0.0)
    assert not h.check(0.0).any()
    h.saw(np.array([True, False, True]), np.array([5.0 + 2**-40, 0.0, 5.0]), 0.0)
    assert h.check(0.0).tolist() == [False, True, False]


def test_a_health_of_no_vehicles_loses_nobody() -> None:
    h = LinkHealth(0, 1.0)
    h.saw(np.zeros(0, dtype=bool), np.zeros(0), 0.0)
    assert h.check(5.0).shape == (0,)
