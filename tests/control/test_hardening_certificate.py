"""The certificate never raises on huge or non-finite gains: it reports them (issue 9, item 1).

Before: k, gamma or c = 1e308, or a control rate of 1e-9 Hz, ended in numpy's
``LinAlgError: Array must not contain infs or NaNs``; xi1 = 1e308 said "need xi1 > 0 and xi2 > 0".
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from swarm_mav.control.certificate import certify, observer_poles, with_sampled_check
from swarm_mav.control.controller import ControlLaw
from swarm_mav.control.formation import ConstantFormation
from swarm_mav.control.graph import Graph
from swarm_mav.control.observers import luenberger_discrete_gains
from swarm_mav.control.reference import ZeroReference

RING = Graph.directed_ring(6)


def _law(k: float = 5.0, gamma: float = 5.0, c: float = 2.0) -> ControlLaw:
    return ControlLaw(RING, np.full(6, k), np.full(6, gamma), c, ConstantFormation(np.zeros((6, 2))),
                      ZeroReference(2))


def _sampled(k: float = 5.0, gamma: float = 5.0, c: float = 2.0, xi: tuple[float, float] = (6.0, 5.0),
             rate_hz: float = 50.0):
    cert = certify(RING, k, gamma, c, xi1=xi[0], xi2=xi[1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning either: those print lines on stderr
        g1, g2 = luenberger_discrete_gains(np.full(6, xi[0]), np.full(6, xi[1]), 1.0 / rate_hz)
        return with_sampled_check(cert, _law(k, gamma, c), 1.0 / rate_hz, g1, g2)


@pytest.mark.parametrize("gain", ["k", "gamma", "c"])
def test_huge_gain_is_a_problem_not_a_crash(gain: str) -> None:
    cert = _sampled(**{gain: 1e308})
    assert not cert.ok
    assert any("sampled loop" in p for p in cert.problems), cert.problems


def test_tiny_control_rate_is_a_problem_not_a_crash() -> None:
    cert = _sampled(rate_hz=1e-9)
    assert not cert.ok and any("sampled loop" in p for p in cert.problems), cert.problems


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
def test_non_finite_gains_are_named(bad: float) -> None:
    cert = certify(RING, [5.0, 5.0, bad, 5.0, 5.0, 5.0], 5.0, 2.0)
    assert not cert.ok
    assert any("k" in p and "finite" in p for p in cert.problems), cert.problems
    cert = certify(RING, 5.0, 5.0, 2.0, xi1=bad, xi2=5.0)
    assert not cert.ok and any("xi1" in p and "finite" in p for p in cert.problems), cert.problems


def test_huge_observer_gain_says_what_is_wrong_truthfully() -> None:
    cert = certify(RING, 5.0, 5.0, 2.0, xi1=1e308, xi2=5.0)
    assert not any("need xi1 > 0 and xi2 > 0" in p for p in cert.problems), cert.problems
    # both gains are > 0; the slow pole -xi2/xi1 = -5e-308 is what fails the margin
    assert any("slowest pole is -5e-308" in p for p in cert.problems), cert.problems
    assert not cert.hurwitz and math.isfinite(cert.decay_rate)
    # roots of s^2 + xi1 s + xi2: -xi1 and -xi2 / xi1, computed without overflow or cancellation
    poles = observer_poles(np.array([1e308, 6.0, 1.0]), np.array([5.0, 5.0, 1.0]))
    assert np.all(np.isfinite(poles))
    np.testing.assert_allclose(poles[:, 0].real, [-1e308, -5.0, -0.5], rtol=1e-12)
    np.testing.assert_allclose(poles[:, 1].real, [-5e-308, -1.0, -0.5], rtol=1e-12)
    np.testing.assert_allclose(sorted(poles[2].imag), [-math.sqrt(3) / 2, math.sqrt(3) / 2], rtol=1e-12)


def test_negative_observer_gain_message_gives_the_values() -> None:
    cert = certify(RING, 5.0, 5.0, 2.0, xi1=-1.0, xi2=5.0)
    assert not cert.ok
    assert any("xi1 > 0 and xi2 > 0" in p and "-1" in p for p in cert.problems), cert.problems
