"""The disturbance observer (swarm_mav.control.disturbance): the batched [p, v, d] bank against
filterpy's own KalmanFilter, and a constant bias rejected by the tick (the law's integral action)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm_mav.control.disturbance import (
    disturbance_init,
    disturbance_steady_state,
    disturbance_step,
    equivalent_gains,
    error_eigenvalues,
)
from swarm_mav.errors import MissionError
from swarm_mav.flight import FlightCore, SampleFolder
from swarm_mav.mission import parse_mission
from swarm_mav.scenario import build_scenario

ROOT = Path(__file__).resolve().parents[2]


def _filterpy_reference(z, t, mask, u, b, q_var, r_var, qd_var, p0, sp, sv):
    """One filterpy KalmanFilter per vehicle and axis; Q built from filterpy's own white-noise
    helpers: the white-acceleration block plus d's continuous random walk with its input scaled by b."""
    from filterpy.common import Q_continuous_white_noise, Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter

    T, N, n = z.shape
    out = np.zeros((T, N, n, 3))
    for i in range(N):
        for a in range(n):
            kf = KalmanFilter(dim_x=3, dim_z=1, dim_u=1)
            kf.x = np.array([[p0[i, a]], [0.0], [0.0]])
            kf.P = np.diag([sp**2, sv**2, 0.25])
            kf.H = np.array([[1.0, 0.0, 0.0]])
            kf.R = np.array([[r_var]])
            t_last = 0.0
            for k in range(T):
                if mask[k, i]:
                    dt = t[k, i] - t_last
                    bb = b[i, a]
                    F = np.array([[1.0, dt, 0.5 * dt * dt * bb], [0.0, 1.0, dt * bb], [0.0, 0.0, 1.0]])
                    Bm = np.array([[0.5 * dt * dt], [dt], [0.0]])
                    Sc = np.diag([bb, bb, 1.0])
                    Q = np.zeros((3, 3))
                    Q[:2, :2] = Q_discrete_white_noise(2, dt, q_var)
                    Q += Sc @ Q_continuous_white_noise(3, dt, qd_var) @ Sc
                    kf.predict(u=np.array([[u[k, i, a]]]), B=Bm, F=F, Q=Q)
                    kf.update(np.array([[z[k, i, a]]]))
                    t_last = t[k, i]
                out[k, i, a] = kf.x[:, 0]
    return out


def test_batched_bank_equals_filterpy_per_vehicle_and_axis():
    rng = np.random.default_rng(3)
    T, N, n = 40, 4, 3
    mask = rng.random((T, N)) < 0.7
    t = np.cumsum(np.where(mask, rng.uniform(0.01, 0.06, (T, N)), 0.0), axis=0)
    z = rng.normal(size=(T, N, n))
    u = rng.normal(size=(T, N, n))
    b = rng.uniform(0.5, 4.0, (N, n))
    p0 = rng.normal(size=(N, n))
    q_var, r_var, qd_var = 0.7, 0.01, 0.3
    st = disturbance_init(p0, np.zeros((N, n)), 1.0, 1.0)
    got = np.zeros((T, N, n, 3))
    for k in range(T):
        st = disturbance_step(st, z[k], t[k], mask[k], u[k], b, q_var, r_var, qd_var)
        got[k] = np.stack([st.p, st.v, st.d], axis=-1)
    want = _filterpy_reference(z, t, mask, u, b, q_var, r_var, qd_var, p0, 1.0, 1.0)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)


def test_equivalent_continuous_gains_have_the_filters_poles():
    dt, b = 0.04, 3.0
    K, _ = disturbance_steady_state(dt, b, 1.0, 0.05, 0.5)
    x1, x2, x3 = equivalent_gains(K, dt, b)
    A = np.array([[-x1, 1.0, 0.0], [-x2, 0.0, b], [-x3, 0.0, 0.0]])  # error of the continuous observer
    s = np.sort_complex(np.linalg.eigvals(A))
    want = np.sort_complex(np.log(error_eigenvalues(K, dt, b).astype(complex)) / dt)
    np.testing.assert_allclose(s, want, rtol=1e-8)
    assert np.all(np.abs(error_eigenvalues(K, dt, b)) < 1.0)


def _doc(mode: str, disturbance: bool) -> dict:
    doc = yaml.safe_load((ROOT / "missions" / "arducopter_triangle_velocity.yaml").read_text())
    doc["vehicles"].pop("connections")
    doc["vehicles"].pop("model")
    doc["setpoint"]["mode"] = mode
    doc["observer"]["disturbance"] = disturbance
    doc["observer"]["disturbance_walk_std"] = 0.5
    doc["reference"] = {"type": "constant", "velocity": [0.0, 0.0]}
    doc["safety"]["filter"] = "off"
    doc["duration_s"] = 30.0
    return doc


def _fly_with_bias(mode: str, disturbance: bool, bias: np.ndarray) -> tuple[float, np.ndarray]:
    """A double integrator flown by the tick with a constant disturbance: an input acceleration
    bias (acceleration mode) or a velocity-tracking bias of a velocity loop kv = 2.5 (velocity mode,
    not the law's gamma = 3: the observer's model of the loop need not be exact)."""
    sc = build_scenario(parse_mission(_doc(mode, disturbance)), check=False)
    N, dt, kv = sc.n_vehicles, 0.04, 2.5
    p = np.zeros((N, 3))
    p[:, :2], p[:, 2] = sc.p0, -10.0
    v = np.zeros((N, 3))
    core = FlightCore(sc, z_ref_m=-10.0)
    folder = SampleFolder(np.zeros(N, np.int64), np.zeros(N, np.int64), p)
    for k in range(int(30.0 / dt)):
        if k:
            folder.fold(np.arange(N), np.full(N, 40 * k), p)
        cmd = core.tick(folder.t_s.max(), folder.take())
        if mode == "acceleration":
            a = cmd.acceleration + bias
        else:
            a = cmd.acceleration + kv * (cmd.velocity + bias - v)
        p, v = p + dt * v + 0.5 * dt * dt * a, v + dt * a
    e = p[:, :2] - sc.law.formation.delta(30.0)
    err = float(np.max(np.linalg.norm(e[:, None] - e[None], axis=2)))
    d_hat = np.zeros((N, 3)) if core.estimate.d is None else core.estimate.d
    return err, d_hat


@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_a_constant_bias_is_estimated_and_cancelled(mode):
    bias = np.zeros((3, 3))
    bias[:, :2] = [[0.3, -0.2], [-0.25, 0.1], [0.0, 0.3]]
    err_off, _ = _fly_with_bias(mode, False, bias)
    err_on, d_hat = _fly_with_bias(mode, True, bias)
    assert err_off > 0.05, err_off  # the law alone has no integral action: a steady error
    assert err_on < 1e-3, err_on
    np.testing.assert_allclose(d_hat[:, :2], bias[:, :2], atol=2e-3)


def test_disturbance_needs_the_kalman_observer():
    doc = _doc("velocity", True)
    doc["observer"]["type"] = "luenberger"
    with pytest.raises(MissionError, match="observer.disturbance"):
        parse_mission(doc)
