"""The sampled 50 Hz tick against the law with only u held (issue 9, "Fidelity of the sampled tick").

The reference is computed independently of the tick's discretisation: each 20 ms, u is evaluated
from the continuous state and held; over the interval the plant, the Luenberger observer (18), phi
(8b) and vd_hat (24) are integrated by scipy's solve_ivp. The sampled tick (`simulate_sampled`,
the `FlightCore` that `run --lockstep` flies) must stay within 5% of it. With phi integrated by
exponential Euler it was 8% low at 5 s and 15% low at 10 s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from swarm_mav.control.controller import ControllerState, control_outputs
from swarm_mav.control.observers import luenberger_rhs
from swarm_mav.mission import load_mission
from swarm_mav.report.metrics import formation_error, settling_time
from swarm_mav.scenario import Scenario, build_scenario
from swarm_mav.simulate import simulate_sampled

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def held_u_reference(s: Scenario, t_end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, p, vd_hat) every control period: u held, everything else continuous."""
    law = s.law
    N, n = s.n_vehicles, s.dimension
    blk = N * n
    h = 1.0 / s.mission.control_rate_hz
    st0 = s.initial_controller_state()
    y = np.concatenate([a.ravel() for a in (s.p0, s.v0, s.p_hat0, s.v_hat0, st0.phi, st0.vd_hat)])

    def unpack(y: np.ndarray) -> list[np.ndarray]:
        return [y[i * blk:(i + 1) * blk].reshape(N, n) for i in range(6)]

    ts, ps, vds = [0.0], [s.p0.copy()], [st0.vd_hat.copy()]
    for k in range(round(t_end / h)):
        p, _, _, v_hat, phi, vd_hat = unpack(y)
        u = control_outputs(ControllerState(phi, vd_hat), k * h, p, v_hat, law).u

        def rhs(t: float, y: np.ndarray, u: np.ndarray = u) -> np.ndarray:
            p, v, p_hat, v_hat, phi, vd_hat = unpack(y)
            out = control_outputs(ControllerState(phi, vd_hat), t, p, v_hat, law)
            dp_hat, dv_hat = luenberger_rhs(p_hat, v_hat, p, u, s.xi1, s.xi2)
            return np.concatenate([v.ravel(), u.ravel(), dp_hat.ravel(), dv_hat.ravel(),
                                   out.phi_dot.ravel(), out.vd_hat_dot.ravel()])

        y = solve_ivp(rhs, (k * h, (k + 1) * h), y, method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1]
        parts = unpack(y)
        ts.append((k + 1) * h)
        ps.append(parts[0].copy())
        vds.append(parts[5].copy())
    return np.array(ts), np.array(ps), np.array(vds)


def _scenario(name: str) -> Scenario:
    path = MISSIONS / f"{name}.yaml"
    if not path.exists():
        pytest.skip(f"shipped mission {path} is absent")
    return build_scenario(load_mission(path))


def _formation_error(s: Scenario, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return formation_error(p, np.array([s.law.formation.delta(tk) for tk in t]))


def test_paper_formation_tick_is_within_5_percent_of_the_held_u_law() -> None:
    s = _scenario("paper_formation")
    assert s.observer == "luenberger" and s.mission.control_rate_hz == 50.0
    t_ref, p_ref, _ = held_u_reference(s, 10.0)
    e_ref = _formation_error(s, t_ref, p_ref)
    samp = simulate_sampled(s, sample_dt=0.02)
    e = _formation_error(s, samp.t, samp.p)
    for t in (2.0, 5.0, 10.0):
        i = round(t * 50)
        assert samp.t[i] == pytest.approx(t_ref[i]) == pytest.approx(t)
        assert e[i] == pytest.approx(e_ref[i], rel=0.05), t
    assert settling_time(samp.t, e, 0.01) == pytest.approx(settling_time(t_ref, e_ref, 0.01), abs=0.02)


def test_paper_flocking_tick_follows_the_held_u_law_through_the_first_v_d_change() -> None:
    """Partial information: vd_hat (24) by the same scheme, through v_d's change at 10 s."""
    s = _scenario("paper_flocking")
    assert s.law.pins is not None
    t_ref, p_ref, vd_ref = held_u_reference(s, 14.0)
    e_ref = _formation_error(s, t_ref, p_ref)
    samp = simulate_sampled(s, sample_dt=0.02)
    e = _formation_error(s, samp.t, samp.p)[: t_ref.size]
    # |v_d| = 0.6 m/s. The first step has no history and holds g (0.01 off in the first 0.1 s);
    # from 0.5 s the gap is < 3.3e-4 (exponential Euler throughout: 0.037 and 0.032)
    gap = np.abs(samp.vd_hat[: t_ref.size] - vd_ref).max(axis=(1, 2))
    assert gap.max() < 0.015
    assert gap[t_ref >= 0.5].max() < 1e-3
    for t in (2.0, 5.0, 10.7, 14.0):  # 10.7 s: the formation error's bump as v_d changes
        i = round(t * 50)
        assert e[i] == pytest.approx(e_ref[i], rel=0.05), t
