"""The reference governor's pieces: a profile within its bounds, and an engagement that starts from
where the vehicles are, keeps the centroid and ϑ, and ends on the target shape."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_mav.control.antiwindup import (
    ACCEL_FRACTION,
    JERK_FRACTION,
    SPEED_FRACTION,
    GovernedFormation,
    Limits,
    Profile,
    engage,
)
from swarm_mav.control.controller import ControllerState
from swarm_mav.control.formation import ConstantFormation, PiecewiseFormation


@pytest.mark.parametrize("d, v, a, j", [(6.2, 3.8, 1.8, 3.0), (16.2, 3.8, 1.8, 3.0), (0.5, 3.8, 1.8, 0.0),
                                        (30.0, 2.0, 4.0, 10.0)])
def test_profile_stays_within_speed_acceleration_and_jerk(d, v, a, j):
    prof = Profile(d, v, a, j)
    T = prof.duration_s
    tau = np.linspace(0.0, T, 4001)
    s = np.array([prof.at(x) for x in tau])
    assert s[0, 0] == 0.0 and s[-1, 0] == 1.0
    assert np.all(np.diff(s[:, 0]) >= -1e-12)  # monotone: no vehicle turns back
    assert np.max(s[:, 1]) * d <= v * (1 + 1e-6)
    assert np.max(np.abs(s[:, 2])) * d <= a * (1 + 1e-6)
    # the derivatives are those of σ (independent: finite differences of the table)
    h = tau[1] - tau[0]
    assert np.allclose(np.gradient(s[:, 0], h)[5:-5], s[5:-5, 1], atol=2e-3 * v / d + 1e-3)
    if j > 0:
        jerk = np.diff(s[:, 2]) / h * d
        assert np.max(np.abs(jerk)) <= j * 1.02
    # and it is not slower than it must be: the time-optimal bound plus the jerk ramp
    assert max(d / v + v / a, 2 * np.sqrt(d / a)) + (2 * a / j if j > 0 else 0.0) + 1e-3 >= T


def test_engage_starts_where_the_vehicles_are_and_keeps_theta():
    target = np.array([[-2.5, -4.33], [5.0, 0.0], [-2.5, 4.33]])
    base = ConstantFormation(target)
    p = np.array([[0.0, 0.0], [0.0, 10.0], [0.0, 20.0]])
    theta = np.array([[0.3, -0.1], [0.0, 0.2], [1.0, 0.0]])
    vd = np.zeros((3, 2))
    k = np.full(3, 2.0)
    gov, st = engage(0.0, p, theta, vd, k, base, Limits(4.0, 3.0, 5.0), ControllerState.zeros(3, 2))
    assert isinstance(gov, GovernedFormation)
    start = gov.delta(0.0)
    assert np.allclose(start - start.mean(axis=0), p - p.mean(axis=0))  # the vehicles' own shape
    assert np.allclose(start.mean(axis=0), target.mean(axis=0))  # the formation's centroid target
    assert np.allclose(gov.delta(gov.profile.duration_s + 1.0), target)
    assert np.allclose(vd + gov.delta_dot(0.0) - k[:, None] * st.phi, theta)  # ϑ continuous
    d = np.max(np.linalg.norm(target - start, axis=1))
    assert gov.profile.d == pytest.approx(d)
    assert gov.profile.v == pytest.approx(SPEED_FRACTION * 4.0)
    assert gov.profile.a == pytest.approx(ACCEL_FRACTION * 3.0)
    assert gov.profile.j == pytest.approx(JERK_FRACTION * 5.0)


def test_engage_in_a_blend_aims_at_the_end_of_the_blend():
    shapes = np.array([[[0.0, 0.0], [5.0, 0.0]], [[0.0, 0.0], [25.0, 0.0]]])
    base = PiecewiseFormation(shapes, np.array([0.0, 5.0]), 1.0)
    p = base.delta(5.2)
    gov, _ = engage(5.2, p, np.zeros((2, 2)), np.zeros((2, 2)), np.ones(2), base, Limits(4.0, 3.0),
                    ControllerState.zeros(2, 2))
    assert np.allclose(gov.target, shapes[1])
    assert gov.end_s >= 6.0 and gov.end_s >= 5.2 + gov.profile.duration_s
