"""The control loop's few-call geofence check (`fence_clear`) against `safety.geofence`: whenever it
says clear, geofence finds no vehicle outside and none within the warning fraction of the edge, for
any positions (NaN, Inf, exactly on a bound) and any limits; and it does say clear on a usual tick."""

import numpy as np
import pytest

from swarm_mav.coordinator.loop import FENCE_WARN_FRACTION
from swarm_mav.safety import fence_clear, geofence


def _general_clear(p, radius_m, altitude_m) -> bool:
    """What the loop's general path finds: nobody outside, nobody near the edge."""
    f = geofence(p, radius_m, altitude_m)
    near = (f.distance_m > FENCE_WARN_FRACTION * radius_m) | (f.altitude_m > FENCE_WARN_FRACTION * altitude_m)
    return not f.any and not near.any()


def _bounds(radius_m, altitude_m):
    return (min(FENCE_WARN_FRACTION * radius_m, radius_m), min(FENCE_WARN_FRACTION * altitude_m, altitude_m))


@pytest.mark.parametrize("seed", range(3))
def test_fence_clear_agrees_with_geofence(seed: int) -> None:
    rng = np.random.default_rng(seed)
    specials = [np.nan, np.inf, -np.inf, 0.0, -0.0]
    agree_clear = 0
    for _ in range(1500):
        radius, ceiling = rng.choice([50.0, 10.0, 1.0, 0.0, -5.0]), rng.choice([30.0, 5.0, 0.0, -1.0])
        p = rng.normal(0, rng.choice([0.5, 3.0, 20.0]), (rng.integers(0, 8), 3))
        if len(p) and rng.random() < 0.3:
            p[rng.integers(len(p)), rng.integers(3)] = rng.choice(specials)
        if len(p) and rng.random() < 0.2:  # exactly on the warning bound, horizontally or vertically
            i = rng.integers(len(p))
            if rng.random() < 0.5:
                p[i, :2] = (FENCE_WARN_FRACTION * radius, 0.0)
            else:
                p[i, 2] = -FENCE_WARN_FRACTION * ceiling
        clear = fence_clear(p, *_bounds(radius, ceiling))
        general = _general_clear(p, radius, ceiling)
        if clear:
            assert general, (p, radius, ceiling)
            agree_clear += 1
        elif len(p) and np.isfinite(p).all() and radius > 0 and ceiling > 0:
            assert not general  # for valid limits and finite positions it is exact, not just safe
    assert agree_clear > 200  # the fast path is the one taken on ordinary positions


def test_fence_clear_is_false_for_a_vehicle_on_the_far_side_of_any_limit() -> None:
    p = np.zeros((3, 3))
    b = _bounds(10.0, 5.0)
    assert fence_clear(p, *b)
    for bad in ((9.5, 0.0, 0.0), (0.0, 0.0, -4.6), (np.nan, 0.0, 0.0), (0.0, 0.0, np.inf), (0.0, -np.inf, 0.0)):
        q = p.copy()
        q[1] = bad
        assert not fence_clear(q, *b), bad


def test_a_run_warns_near_the_ceiling_and_holds_at_the_fence(fly, mission_file) -> None:
    """The loop with the few-call check in front: a ceiling just above the flight altitude warns once
    per vehicle; a flock drifting out of a small radius holds the fleet with the geofence's fault."""
    near = mission_file("paper_formation", {"duration_s": 1.0, "safety.max_altitude_m": 5.5})
    summary, progress, _ = fly(near, lockstep=True, record=False)
    assert summary.reason == "completed", summary.text()
    warned = [line for line in progress.lines if "of the geofence; it holds the fleet if it crosses" in line]
    assert len(warned) == 6, progress.lines
    out = mission_file("paper_flocking", {"duration_s": 20.0, "safety.geofence_radius_m": 8.0})
    summary, progress, _ = fly(out, lockstep=True, record=False)
    assert summary.reason == "fault", summary.text()
    assert "geofence breached by vehicle" in (summary.fault or "") and "radius 8 m" in (summary.fault or "")
