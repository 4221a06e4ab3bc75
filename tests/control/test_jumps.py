"""Position jumps and the observer reset (control/jumps.py): a 546 m estimator reset in 0.24 s, as
in a real quadplane log, is a jump; a fast real manoeuvre is not."""

from __future__ import annotations

import numpy as np

from swarm_mav.control.jumps import jumped, reset_positions


def test_a_546_m_step_is_a_jump_and_a_fast_flight_is_not() -> None:
    p = np.array([[0.0, 0.0, -10.0], [0.0, 0.0, -10.0], [0.0, 0.0, -10.0]])
    v = np.array([[20.0, 0.0, 0.0], [20.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    dt = np.array([0.24, 0.24, 0.24])
    z = np.array([[546.0 + 4.8, 0.0, -10.0],  # the quadplane's reset, on top of 20 m/s flight
                  [4.8 + 1.0, 0.0, -10.0],  # 20 m/s as predicted, 1 m off: a real manoeuvre
                  [0.0, 11.0, -10.0]])  # 11 m in 0.24 s from rest: 46 m/s, below the limit
    mask = np.array([True, True, True])
    assert jumped(p, v, z, dt, np.zeros_like(p), mask).tolist() == [True, False, False]
    assert not jumped(p, v, z, dt, np.zeros_like(p), np.array([False, True, True]))[0]


def test_the_reset_takes_the_position_and_keeps_the_velocity() -> None:
    p = np.zeros((2, 2))
    P = np.tile(np.array([[0.04, 0.01], [0.01, 0.5]]), (2, 2, 1, 1))
    z = np.array([[546.0, 0.0], [0.1, 0.0]])
    p2, P2 = reset_positions(p, P, z, np.array([True, False]), 0.01)
    assert p2.tolist() == [[546.0, 0.0], [0.0, 0.0]]
    assert P2 is not None
    assert np.array_equal(P2[0, :, 0, 0], [0.01, 0.01]) and np.array_equal(P2[0, :, 0, 1], [0.0, 0.0])
    assert np.array_equal(P2[0, :, 1, 1], [0.5, 0.5]) and np.array_equal(P2[1], P[1])
    assert p[0, 0] == 0.0  # inputs untouched
