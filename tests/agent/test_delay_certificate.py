"""The delayed-data certificate: it is the existing sampled-loop map at zero delay, and its
verdict (spectral radius below or above 1) is what the agents' own rows do when every neighbour's
data reaches them d ticks late."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm_mav.agent.row import NeighbourState, RowCore
from swarm_mav.control.certificate import sampled_loop_matrix
from swarm_mav.control.controller import ControlLaw
from swarm_mav.control.delay import delay_certificate, delayed_loop_matrix
from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


@pytest.mark.parametrize("name", ["paper_flocking", "paper_flocking_kalman", "sphere8_3d"])
def test_zero_delay_is_the_sampled_loop(name: str) -> None:
    sc = build_scenario(load_mission(MISSIONS / f"{name}.yaml"))
    g1, g2 = sc.discrete_observer_gains()
    M = delayed_loop_matrix(sc.law, sc.dt_s, g1, g2, 0)
    assert np.array_equal(M, sampled_loop_matrix(sc.law, sc.dt_s, g1, g2))
    cert = delay_certificate(sc.law, sc.dt_s, g1, g2, 0.0)
    assert cert.spectral_radius == pytest.approx(sc.certificate.sampled_spectral_radius, abs=1e-12)


def test_delay_rounds_up_to_whole_ticks_and_bad_delays_are_refused() -> None:
    sc = build_scenario(load_mission(MISSIONS / "paper_flocking.yaml"))
    g1, g2 = sc.discrete_observer_gains()
    assert delay_certificate(sc.law, sc.dt_s, g1, g2, 21.0).delay_ticks == 2
    assert delay_certificate(sc.law, sc.dt_s, g1, g2, 40.0).delay_ticks == 2
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="delay"):
            delay_certificate(sc.law, sc.dt_s, g1, g2, bad)


def _stiff(name: str = "paper_formation"):
    """The paper's formation with a coupling strong enough that 40 ms of delay destabilises it,
    and no saturation (which would turn the linear growth into a bounded limit cycle)."""
    sc = build_scenario(load_mission(MISSIONS / f"{name}.yaml"))
    L, m = sc.law, sc.mission
    law = ControlLaw(L.graph, 3.0, 20.0, 60.0, L.formation, L.reference, L.pins, L.mu)
    free = replace(m, setpoint=replace(m.setpoint, max_accel_mps2=1e6, max_speed_mps=1e6, anti_windup="none"))
    return replace(sc, law=law, mission=free)


def _agents_with_delay(sc, delay_ticks: int, ticks: int) -> list[float]:
    """Fly every vehicle's RowCore on double integrators, each neighbour's message delay_ticks late.
    Returns the formation error (max pairwise, metres) every 100 ticks."""
    N, n, dt = sc.n_vehicles, sc.dimension, sc.dt_s
    rows = [RowCore(sc, i, z_ref_m=-5.0) for i in range(N)]
    p = np.zeros((N, 3))
    p[:, :n] = sc.p0
    p[:, 2] = -5.0
    v = np.zeros((N, 3))
    sent: list[dict[int, NeighbourState]] = []

    def error(t: float) -> float:
        e = p[:, :n] - sc.law.formation.delta(t)
        return float(np.max(np.linalg.norm(e[:, None] - e[None], axis=-1)))

    errors = []
    for k in range(ticks):
        if k % 100 == 0:
            errors.append(error(k * dt))
        t = k * dt
        now = {}
        for r in rows:
            phi, vd = r.advance_to(t)
            now[r.index] = NeighbourState(t, p[r.index].copy(), phi, vd)
        sent.append(now)
        heard = sent[max(0, k - delay_ticks)]
        a = np.zeros((N, 3))
        for r in rows:
            use = dict(heard)
            use[r.index] = now[r.index]
            a[r.index] = r.command(t, p[r.index], True, use).acceleration[r.index]
        p = p + dt * v + 0.5 * dt * dt * a
        v = v + dt * a
    return errors + [error(ticks * dt)]


def test_the_certificate_predicts_what_delayed_agents_do() -> None:
    sc = _stiff()
    g1, g2 = sc.discrete_observer_gains()
    fast, slow = (delay_certificate(sc.law, sc.dt_s, g1, g2, D) for D in (0.0, 40.0))
    assert fast.stable and not slow.stable
    e_fast = _agents_with_delay(sc, fast.delay_ticks, 300)
    assert e_fast[-1] < 1e-3 * e_fast[0]  # converges
    e_slow = _agents_with_delay(sc, slow.delay_ticks, 900)
    assert e_slow[-1] > 10 * e_slow[0]  # diverges
    # once the slowest mode dominates, the error grows by the spectral radius per tick
    growth = (e_slow[-1] / e_slow[-4]) ** (1.0 / 300)
    assert growth == pytest.approx(slow.spectral_radius, rel=2e-3)


def test_large_maps_go_to_arpack_and_agree_with_the_dense_spectrum() -> None:
    from swarm_mav.control.delay import DENSE_EIG_MAX, _largest_eigenvalues

    sc = build_scenario(load_mission(MISSIONS / "flocking12.yaml"))
    g1, g2 = sc.discrete_observer_gains()
    M = delayed_loop_matrix(sc.law, sc.dt_s, g1, g2, 10)
    assert M.shape[0] > DENSE_EIG_MAX
    dense = np.sort(np.abs(np.linalg.eigvals(M)))[::-1][:4]
    sparse = np.sort(np.abs(_largest_eigenvalues(M)))[::-1][:4]
    np.testing.assert_allclose(sparse, dense, atol=1e-9)
