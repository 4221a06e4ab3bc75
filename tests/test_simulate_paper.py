"""docs/theory.md §7: the paper's experiments reproduced by `simulate` on the shipped missions."""

import math
from pathlib import Path

import numpy as np
import pytest

from swarm_mav.mission import load_mission
from swarm_mav.report.metrics import settling_time
from swarm_mav.scenario import build_scenario
from swarm_mav.simulate import simulate_continuous, simulate_sampled

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _scenario(name):
    path = MISSIONS / f"{name}.yaml"
    if not path.exists():
        pytest.skip(f"shipped mission {path} is absent")
    return build_scenario(load_mission(path))


@pytest.fixture(scope="module")
def formation():
    s = _scenario("paper_formation")
    r = simulate_continuous(s)
    return s, r, r.metrics(s.certificate.decay_rate)


@pytest.fixture(scope="module")
def flocking():
    s = _scenario("paper_flocking")
    r = simulate_continuous(s)
    return s, r, r.metrics(s.certificate.decay_rate)


def _at(m, key, t):
    return np.asarray(m[key])[int(round(t / 0.1))]


def test_formation_errors(formation):
    _, _, m = formation
    assert np.allclose(np.diff(m["t"]), 0.1)
    for t, ref in ((0.0, 6.895), (2.0, 1.178), (5.0, 5.03e-2), (10.0, 4.41e-4), (20.0, 1.61e-8)):
        assert _at(m, "formation_error", t) == pytest.approx(ref, rel=0.01), t


def test_formation_settling(formation):
    _, _, m = formation
    assert m["settling_time_s"]["0.01"] == pytest.approx(6.81, abs=0.05)
    assert m["settling_time_s"]["0.001"] == pytest.approx(8.94, abs=0.05)


def test_fig3_velocity_estimate_peaks(formation):
    s, _, m = formation
    axes = np.asarray(m["velocity_estimate_error_axes"])  # (T, 2): ||e_vx||, ||e_vy|| over vehicles
    t = np.asarray(m["t"])
    assert t[axes[:, 0].argmax()] == pytest.approx(math.log(5) / 4, abs=0.05)
    assert t[axes[:, 1].argmax()] == pytest.approx(0.40, abs=0.05)
    assert axes[:, 0].max() == pytest.approx(3.57, rel=0.01)
    assert axes[:, 1].max() == pytest.approx(3.19, rel=0.01)
    # independently: the observer error from p~(0) = p(0), v~(0) = 0 with poles -1, -5 is
    # v~(t) = -(5/4)(e^-t - e^-5t) p(0), whatever the controller does
    tp = math.log(5) / 4
    peak = 1.25 * (math.exp(-tp) - math.exp(-5 * tp)) * np.linalg.norm(s.p0, axis=0)
    np.testing.assert_allclose(axes.max(axis=0), peak, rtol=2e-3)


def test_decay_rate(formation):
    s, _, m = formation
    assert m["decay_rate"] == pytest.approx(1.00, abs=0.01)
    assert m["certificate_decay_rate"] == pytest.approx(-1.0, abs=1e-9)


def test_final_positions_are_the_centred_line(formation):
    s, r, m = formation
    final = np.asarray(m["final_positions"])
    np.testing.assert_allclose(final - r.delta[-1], 0.0, atol=1e-6)
    np.testing.assert_allclose(final.mean(axis=0), 0.0, atol=1e-6)
    line = s.law.formation.delta(1e6)  # delta(inf) = delta0 + delta1
    np.testing.assert_allclose(np.sort(line[:, 0]), [-4, -2.4, -0.8, 0.8, 2.4, 4], atol=1e-12)


def test_integration_error_is_below_1e_9():
    s = _scenario("paper_formation")
    a = simulate_continuous(s)
    b = simulate_continuous(s, rtol=1e-12, atol=1e-14)
    assert np.abs(a.p - b.p).max() < 1e-9


def test_flocking_reference_estimate(flocking):
    _, _, m = flocking
    e = np.asarray(m["reference_estimate_error"])
    t = np.asarray(m["t"])
    assert e[0] == pytest.approx(0.600, rel=0.01)
    assert _at(m, "reference_estimate_error", 2.0) == pytest.approx(6.6e-3, rel=0.02)
    for t_peak in (10.4, 30.4):
        window = (t > t_peak - 3) & (t < t_peak + 3)
        assert e[window].max() == pytest.approx(0.114, rel=0.01)
        assert t[window][e[window].argmax()] == pytest.approx(t_peak, abs=0.1)
    assert settling_time(t, e, 1e-3) == pytest.approx(33.9, abs=0.1)


def test_flocking_formation_and_centroid(flocking):
    s, _, m = flocking
    fe = np.asarray(m["formation_error"])
    t = np.asarray(m["t"])
    for t_bump in (10.7, 30.7):
        window = (t > t_bump - 2) & (t < t_bump + 2)
        assert fe[window].max() == pytest.approx(0.034, rel=0.03)
    assert m["settling_time_s"]["0.01"] == pytest.approx(32.4, abs=0.1)
    np.testing.assert_allclose(m["final_centroid"], [31.76, 8.00], atol=0.005)
    np.testing.assert_allclose(s.law.reference.displacement(60.0), [32.0, 8.0], atol=1e-6)


def test_sampled_tick_tracks_the_continuous_loop(formation):
    """The discrete 50 Hz tick (what run --lockstep flies) against the continuous loop."""
    s, cont, mc = formation
    samp = simulate_sampled(s)
    ms = samp.metrics()
    fe = np.asarray(ms["formation_error"])
    t = np.asarray(ms["t"])
    assert fe[t >= 10.0].max() < 1e-3
    assert np.abs(fe - np.asarray(mc["formation_error"]))[t >= 10.0].max() < 2e-4
    assert np.linalg.norm(samp.p - cont.p, axis=-1).max() < 0.15  # the O(dt) zero-order-hold gap


def test_kalman_flocking_converges():
    s = _scenario("paper_flocking_kalman")
    r = simulate_sampled(s)
    m = r.metrics()
    assert np.asarray(m["formation_error"])[-1] < 1e-3
    assert np.asarray(m["reference_estimate_error"])[-1] < 1e-3
    # exact velocity estimates from the start, so the group keeps its initial centroid offset
    np.testing.assert_allclose(np.asarray(m["final_centroid"]) - s.p0.mean(axis=0), [31.76, 8.0], atol=0.1)
    noisy = simulate_sampled(s, noise_seed=1).metrics()
    assert np.asarray(noisy["formation_error"])[-100:].max() < 0.05  # noise 0.02 m: stays near formation


@pytest.mark.parametrize("name", ["sphere8_3d", "swarm24_circulant"])
def test_other_shipped_missions_settle(name):
    s = _scenario(name)
    m = simulate_sampled(s).metrics()
    assert np.asarray(m["formation_error"])[-1] < 0.01
