"""Row i of the law, computed by vehicle i's agent from its own sample and its in-neighbours'
messages, equals row i of the central FlightCore bit for bit (same inputs), with and without a
vehicle dropped by the certificate rule."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm_mav.agent.row import NeighbourState, RowCore
from swarm_mav.control.delay import extrapolate_neighbour
from swarm_mav.errors import MissionError, SwarmMavError
from swarm_mav.flight import FlightCore, Samples
from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
FIELDS = ("acceleration", "velocity", "u", "theta", "theta_dot", "phi", "vd_hat", "p_hat", "v_hat")


def _ungoverned(name: str):
    """The shipped mission without the reference governor and the safety filter (both act on the
    whole fleet's state, so neither is for agents)."""
    m = load_mission(MISSIONS / f"{name}.yaml")
    safety = replace(m.safety, filter=replace(m.safety.filter, type="off"))
    return build_scenario(replace(m, setpoint=replace(m.setpoint, anti_windup="none"), safety=safety))


def test_the_fleet_wide_governor_is_refused_by_an_agent() -> None:
    sc = build_scenario(load_mission(MISSIONS / "paper_flocking.yaml"))  # anti_windup: governor (default)
    with pytest.raises(MissionError, match="anti_windup: none"):
        RowCore(sc, 0, z_ref_m=-5.0)


def test_the_fleet_wide_safety_filter_is_refused_by_an_agent() -> None:
    m = load_mission(MISSIONS / "sphere8_3d.yaml")  # safety.filter: cbf (default)
    sc = build_scenario(replace(m, setpoint=replace(m.setpoint, anti_windup="none")))
    with pytest.raises(MissionError, match="safety.filter: off"):
        RowCore(sc, 0, z_ref_m=-5.0)


def _fly_both(name: str, ticks: int, drop_at: int | None = None, drop: int = 0):
    """Close the loop on double integrators with the central core, and run every vehicle's
    RowCore on the same samples. Yields (k, central command, [row commands])."""
    sc = _ungoverned(name)
    N, n, dt = sc.n_vehicles, sc.dimension, sc.dt_s
    rng = np.random.default_rng(7)
    z_ref = -5.0 - np.arange(N) * 0.1
    central = FlightCore(sc, z_ref_m=z_ref)
    rows = [RowCore(sc, i, z_ref_m=z_ref[i]) for i in range(N)]
    p = np.zeros((N, 3))
    p[:, :n] = sc.p0
    p[:, 2] = z_ref + 0.3
    v = np.zeros((N, 3))
    for k in range(ticks):
        t = k * dt
        if drop_at is not None and k == drop_at:
            lost = np.zeros(N, dtype=bool)
            lost[drop] = True
            outcomes = []
            for core in [central] + [r for r in rows if r.index != drop]:
                try:
                    core.drop(lost)
                    outcomes.append("kept")
                except SwarmMavError as exc:
                    outcomes.append(str(exc))
            assert len(set(outcomes)) == 1, outcomes  # every agent decides as the centre does
            if outcomes[0] != "kept":
                return
            rows = [r for r in rows if r.index != drop]
        meas = p + rng.normal(0.0, 0.01, p.shape)
        cmd = central.tick(t, Samples(np.ones(N, dtype=bool), np.full(N, t), meas))
        published = {}
        for r in rows:  # every agent integrates and publishes before any evaluates tick k
            phi, vd = r.advance_to(t)
            published[r.index] = NeighbourState(t, meas[r.index].copy(), phi, vd)
        row_cmds = [r.command(t, meas[r.index], True, published) for r in rows]
        yield k, cmd, rows, row_cmds
        a = cmd.acceleration
        p = p + dt * v + 0.5 * dt * dt * a
        v = v + dt * a


@pytest.mark.parametrize("name", ["paper_flocking", "paper_flocking_kalman", "paper_formation",
                                  "sphere8_3d", "swarm24_circulant"])
def test_every_row_equals_the_central_core_bit_for_bit(name: str) -> None:
    seen = 0
    for _, cmd, rows, row_cmds in _fly_both(name, 120):
        for r, rc in zip(rows, row_cmds):
            i = r.index
            assert rc.active[i] and rc.active.sum() == 1
            for f in FIELDS:
                got, want = getattr(rc, f)[i], getattr(cmd, f)[i]
                assert np.array_equal(got, want), (name, f, i, got, want)
            assert rc.saturated[i] == cmd.saturated[i]
        seen += 1
    assert seen == 120


def test_rows_still_equal_after_a_vehicle_is_dropped() -> None:
    # the 24-vehicle circulant graph keeps a spanning tree without vehicle 5: dropped, not held
    last = None
    for k, cmd, rows, row_cmds in _fly_both("swarm24_circulant", 80, drop_at=40, drop=5):
        for r, rc in zip(rows, row_cmds):
            for f in FIELDS:
                assert np.array_equal(getattr(rc, f)[r.index], getattr(cmd, f)[r.index])
        last = (k, cmd, rows)
    assert last is not None and last[0] == 79
    assert not last[1].active[5] and len(last[2]) == 23
    assert all(5 not in r.in_neighbours() for r in last[2])


def test_a_drop_that_fails_the_certificate_is_refused_by_every_agent_alike() -> None:
    # partial information (law 28) needs a strongly connected graph: the paper's directed ring
    # without a vehicle fails it, every agent says so (asserted inside _fly_both), the fleet holds
    ticks = list(_fly_both("paper_flocking", 30, drop_at=10, drop=2))
    assert len(ticks) == 10
    kept = list(_fly_both("paper_formation", 30, drop_at=10, drop=2))  # full information: a path will do
    assert len(kept) == 30 and not kept[-1][1].active[2]


def test_extrapolation_is_exact_for_a_converged_formation_and_zero_at_zero_age() -> None:
    sc = build_scenario(load_mission(MISSIONS / "paper_formation.yaml"))
    law = sc.law
    j, t_j, t = 3, 4.0, 4.1
    # a converged neighbour sits at delta_j(t) + the reference displacement (+ a constant)
    at = lambda s: np.r_[law.formation.delta(s)[j] + law.reference.displacement(s) + 1.5, -5.0]
    p_j = at(t_j)
    np.testing.assert_allclose(extrapolate_neighbour(law, j, p_j, np.zeros(2), t_j, t), at(t), atol=1e-12)
    assert extrapolate_neighbour(law, j, p_j, np.zeros(2), t_j, t_j) is p_j
