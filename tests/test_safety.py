"""Safety primitives against independent brute-force computations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from swarm_mav.safety import close_pairs, geofence, min_separation, saturate_norm

finite = st.floats(-1e3, 1e3, allow_nan=False)


@given(arrays(np.float64, (7, 3), elements=st.floats(-1e6, 1e6) | st.just(np.nan) | st.just(np.inf)),
       st.floats(0.01, 100.0))
def test_saturation_is_bounded_finite_and_keeps_direction(v: np.ndarray, limit: float) -> None:
    out, flagged = saturate_norm(v, limit)
    assert np.isfinite(out).all()
    assert (np.linalg.norm(out, axis=1) <= limit).all()
    ok = np.isfinite(v).all(axis=1) & (np.linalg.norm(np.where(np.isfinite(v), v, 0.0), axis=1) > 0)
    for i in np.flatnonzero(ok):
        cos = out[i] @ v[i] / (np.linalg.norm(out[i]) * np.linalg.norm(v[i]))
        assert cos == pytest.approx(1.0, abs=1e-9)
        if not flagged[i]:
            np.testing.assert_array_equal(out[i], v[i])


def test_saturation_rejects_bad_limit() -> None:
    with pytest.raises(ValueError, match="positive finite"):
        saturate_norm(np.zeros((2, 3)), float("nan"))


@settings(max_examples=50)
@given(arrays(np.float64, (12, 3), elements=finite), st.floats(0.1, 500.0))
def test_close_pairs_match_brute_force(p: np.ndarray, r: float) -> None:
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    expected = {(i, j) for i in range(12) for j in range(i + 1, 12) if d[i, j] <= r}
    assert {tuple(x) for x in close_pairs(p, r)} == expected
    assert min_separation(p) == pytest.approx(d[~np.eye(12, dtype=bool)].min())


def test_geofence_cylinder() -> None:
    p = np.array([[3.0, 4.0, -2.0], [30.0, 40.0, -2.0], [0.0, 0.0, -60.0], [np.nan, 0.0, 0.0]])
    fence = geofence(p, radius_m=10.0, max_altitude_m=50.0)
    np.testing.assert_array_equal(fence.outside, [False, True, True, True])
    assert fence.distance_m[0] == 5.0 and fence.altitude_m[2] == 60.0
