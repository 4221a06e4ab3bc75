"""Graph and gain suggestion (from spectra): checked against the dense A_eta and its own rules."""

import math

import numpy as np
import pytest

from swarm_mav.control.certificate import build_a_sigma, certify
from swarm_mav.control.graph import Graph
from swarm_mav.control.suggest import MAX_C_RAISE, Gains, suggest

PAPER = Gains(k=5.0, gamma=5.0, c=2.0, xi1=6.0, xi2=5.0)


def test_ring_of_100_gets_a_second_neighbour_and_meets_the_time():
    s = suggest(Graph.directed_ring(100), PAPER, initial_error_m=5.0, settle_s=20.0, dt=0.02)
    assert s.found and s.original_degree == 1 and s.degree == 2
    assert any("needs c" in n for n in s.notes)  # the ring itself would need c > 5 x 2
    assert s.predicted_settling_s is not None and s.predicted_settling_s <= 20.0
    assert s.gains.c <= MAX_C_RAISE * PAPER.c
    # independent check: eigenvalues of the whole dense A_eta of the suggested graph and gains
    g = Graph.circulant(100, s.offsets)
    N = 100
    A = build_a_sigma(g, np.full(N, s.gains.k), np.full(N, s.gains.gamma), s.gains.c, dimension=1,
                      xi1=np.full(N, s.gains.xi1), xi2=np.full(N, s.gains.xi2))
    alpha = np.max(np.linalg.eigvals(A).real)
    assert alpha == pytest.approx(s.certificate.decay_rate, abs=1e-8)
    assert math.log(5.0 / 0.01) / -alpha <= 20.0
    assert s.certificate.sampled_spectral_radius < 1.0


def test_a_fast_enough_graph_keeps_its_degree_and_gains_rise_only_as_needed():
    s = suggest(Graph.circulant(24, [1, 2, 5]), PAPER, initial_error_m=10.0, settle_s=15.0, dt=0.02)
    assert s.found and s.degree == 3 and s.gains.c == PAPER.c and s.gains.k == PAPER.k
    slow = Gains(k=0.2, gamma=5.0, c=2.0, xi1=6.0, xi2=5.0)
    s = suggest(Graph.circulant(24, [1, 2, 5]), slow, initial_error_m=10.0, settle_s=15.0, dt=0.02)
    assert s.found and s.gains.k > 0.2 and any("k = 0.2" in n for n in s.notes)
    assert s.certificate.decay_rate <= -s.required_rate


def test_partial_information_raises_mu_when_the_reference_observer_is_the_slow_block():
    N = 60
    pins = np.arange(N) % 10 == 0
    gains = Gains(k=5.0, gamma=5.0, c=2.0, mu=0.05)
    s = suggest(Graph.directed_ring(N), gains, initial_error_m=5.0, settle_s=20.0, dt=0.02, pins=pins,
                observer="none")
    assert s.found and s.gains.mu > 0.05
    cert = certify(Graph.circulant(N, s.offsets), s.gains.k, s.gains.gamma, s.gains.c, pins=pins, mu=s.gains.mu)
    assert cert.ok and cert.decay_rate <= -s.required_rate


def test_impossible_times_are_said_so_with_the_reasons():
    s = suggest(Graph.directed_ring(6), PAPER, initial_error_m=6.89, settle_s=1.0, dt=0.02, max_speed_mps=2.0)
    assert not s.found
    text = "\n".join(s.lines())
    assert "none found" in text and "50 Hz loop decays at" in text
    assert "max_speed_mps 2" in text  # 6.89 m at 2 x 2 m/s needs > 1 s
