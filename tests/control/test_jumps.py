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


def test_jumped_matches_its_rule_around_the_smallest_jump() -> None:
    """The rule written out (mask, finite, at least max(JUMP_MIN_M, JUMP_SPEED_MPS dt), sudden), row
    by row, for innovations just under, at and over JUMP_MIN_M, NaN and Inf included: jumped's
    few-call answer for a tick without any large innovation is the rule's."""
    from swarm_mav.control.jumps import JUMP_MIN_M, JUMP_SPEED_MPS, JUMP_SUDDEN, innovations

    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(400):
        n = 4
        p = rng.normal(0, 1, (n, 3))
        v = rng.normal(0, 1, (n, 3))
        u = rng.normal(0, 1, (n, 3))
        dt = rng.choice([0.0, 0.02, 0.2], n)
        mask = rng.random(n) < 0.8
        step = rng.choice([0.0, JUMP_MIN_M - 1e-9, JUMP_MIN_M, JUMP_MIN_M + 1e-9, 20.0], n)
        z = p + dt[:, None] * v + 0.5 * dt[:, None] ** 2 * u
        z[:, 0] += step
        if rng.random() < 0.1:
            z[rng.integers(n), 1] = rng.choice([np.nan, np.inf])
        prev = rng.choice([np.inf, 0.1, 0.0], n)
        innov = innovations(p, v, z, np.where(mask, dt, 0.0), u)
        want = [bool(mask[i] and np.isfinite(innov[i])
                     and innov[i] >= max(JUMP_MIN_M, JUMP_SPEED_MPS * (max(dt[i], 0.0) if mask[i] else 0.0))
                     and innov[i] >= JUMP_SUDDEN * prev[i]) for i in range(n)]
        got = jumped(p, v, z, dt, u, mask, prev, innovation=innov)
        assert got.tolist() == want
        assert jumped(p, v, z, dt, u, mask, prev).tolist() == want
        hits += sum(want)
    assert hits > 50  # jumps were there to find (at and above JUMP_MIN_M)
