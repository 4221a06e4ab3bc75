"""FlightCore.prepare (swarm_mav/flight.py): the next tick's sample-free work done ahead (the lockstep
loop does it while the mock steps) gives the same commands and setpoints, bit for bit, as a core
that computes every tick itself: over flights with a wrong prediction, a missing vehicle, a position
jump, a dropped vehicle, a saturating command, in acceleration and velocity mode, Luenberger and
Kalman observers. The prepared work must also be used (most ticks), or the test proves nothing."""

from pathlib import Path

import numpy as np
import pytest

import swarm_mav.flight as flight
from swarm_mav.errors import SwarmMavError
from swarm_mav.flight import FlightCore, SampleFolder, Tick
from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _bits(tick: Tick) -> list[bytes]:
    c, sp = tick.command, tick.setpoints
    arrays = [c.active, c.u, c.theta, c.theta_dot, c.phi, c.vd_hat, c.p_hat, c.v_hat, c.acceleration,
              c.velocity, c.saturated, sp.sysid, sp.time_boot_ms, sp.type_mask, sp.velocity, sp.acceleration]
    return [np.asarray(a).tobytes() for a in arrays] + [np.float64(c.t_s).tobytes()]


@pytest.mark.parametrize("name", ["paper_flocking.yaml", "paper_flocking_kalman.yaml",
                                  "arducopter_triangle_velocity.yaml"])
def test_prepared_ticks_are_the_computed_ticks_bit_for_bit(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    mission = load_mission(MISSIONS / name)
    sc = build_scenario(mission)
    N, n = sc.n_vehicles, sc.dimension
    z = -mission.vehicles.altitude_m
    plain, ahead = FlightCore(sc, z_ref_m=z), FlightCore(sc, z_ref_m=z)
    calls = {"n": 0}
    control_outputs = flight.control_outputs

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        return control_outputs(*args, **kwargs)

    monkeypatch.setattr(flight, "control_outputs", counted)
    rng = np.random.default_rng(3)
    p = np.zeros((N, 3))
    p[:, :n] = sc.p0
    p[:, 2] = z
    v = np.zeros((N, 3))
    boot0 = np.full(N, 1000, dtype=np.int64)
    folders = [SampleFolder(boot0, boot0.copy(), p), SampleFolder(boot0, boot0.copy(), p)]
    last = boot0.copy()
    tb = boot0.copy()
    computed = ticks = 0
    for k in range(400):
        if k:
            step = np.full(N, 20, dtype=np.int64)
            if k % 23 == 7:
                step[rng.integers(N)] = 21  # a vehicle's step is not what the loop expected
            tb = tb + step
            rows = np.arange(N)
            if k % 31 == 11:
                rows = np.delete(rows, rng.integers(N))  # a vehicle missing this tick
            seen = p + rng.normal(0, 0.01, p.shape)
            if k == 150:
                seen[1, 0] += 12.0  # a position jump: the observer is reset
            if k == 200 and mission.setpoint.mode == "acceleration":
                seen[2, :2] += 60.0 * 0.02  # a sudden fast step: a saturated command
            for f in folders:
                f.fold(rows, tb[rows], seen[rows])
        before = calls["n"]
        a, b = plain.step(folders[0]), ahead.step(folders[1])
        computed += calls["n"] - before - 1  # the plain core's call, and the other's if it computed
        ticks += 1
        assert _bits(a) == _bits(b), f"{name}: tick {k}"
        assert plain.innovation.tobytes() == ahead.innovation.tobytes(), f"{name}: tick {k}'s innovations"
        if k == 260:
            lost = np.zeros(N, dtype=bool)
            lost[N - 1] = True
            for core in (plain, ahead):
                try:
                    core.drop(lost)
                except SwarmMavError:
                    pass
        ahead.prepare(folders[1], folders[1].last_ms - last)
        last = folders[1].last_ms.copy()
        acc = np.where(a.command.active[:, None], a.command.acceleration, 0.0)
        p = p + 0.02 * v + 0.5 * 0.0004 * acc
        v = v + 0.02 * acc
    assert 0 < computed < ticks // 3, f"{name}: the prepared work was used in {ticks - computed} of {ticks} ticks"
