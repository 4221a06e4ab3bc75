"""The producer's packed items (record.items): the writer gets back, as views of one float and
one int block (or, placed, each field's own copy), exactly the per-field copies the producer used
to make (values bit for bit, shapes, dtypes), and the blocks are copies of what the loop handed over."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from swarm_mav.record.items import pack_telemetry, pack_tick, unpack_telemetry, unpack_tick


def _copy(x, n):  # what FlightRecorder.tick made of each (N, ...) field
    return None if x is None else np.array(x, dtype=float).reshape(n, -1)


def _col(x, n, dtype):  # ... and of each per-vehicle scalar column
    return np.array(np.broadcast_to(np.asarray(x, dtype=dtype), (n,)), copy=True)


def _same(a, b) -> None:
    if a is None or b is None:
        assert a is None and b is None
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()  # bit for bit (NaN, -0.0)


@pytest.mark.parametrize("place", [None, np.array], ids=["block", "placed"])
def test_a_tick_unpacks_to_the_per_field_copies(place) -> None:
    """(place: each field copied on its own, as process mode does into its shared ring)"""
    rng = np.random.default_rng(2)
    n = 4
    f = {"p_hat": rng.normal(size=(n, 2)), "v_hat": rng.normal(size=(n, 2)), "covariance": rng.normal(size=(n, 4, 4)),
         "phi": rng.normal(size=(n, 2)), "theta": rng.normal(size=(n, 2)), "theta_dot": rng.normal(size=(n, 2)),
         "u": rng.normal(size=(n, 2)), "vd_hat": None, "position": rng.normal(size=(n, 3))}
    f["p_hat"][1, 0], f["u"][2, 1], f["position"][0, 2] = np.nan, -0.0, np.inf
    sp = SimpleNamespace(time_boot_ms=np.arange(n) + 5000, type_mask=0x0C3F, coordinate_frame=1,
                         position=np.zeros((n, 3)), velocity=rng.normal(size=(n, 3)),
                         acceleration=rng.normal(size=(n, 3)), yaw=0.25, yaw_rate=rng.normal(size=n))
    sysids = np.array([3, 6, 9, 12])
    pairs = np.array([[3, 6]])
    item = pack_tick(7, 2, sysids, list(f.values()), sp, 0.04, pairs, place)
    for x in f.values():  # the loop may reuse its arrays after the call
        if x is not None:
            x[...] = 99.0
    sp.velocity[...] = 99.0
    t_ns, tick, sys_a, *rest = unpack_tick(item)
    assert (t_ns, tick, sys_a.tolist()) == (7, 2, [3, 6, 9, 12])
    p_hat, v_hat, cov, phi, theta, theta_dot, u, vd_hat, spu, position, t_s, ap = rest
    rng = np.random.default_rng(2)  # the same draws again: the values before the loop changed them
    ref = {"p_hat": rng.normal(size=(n, 2)), "v_hat": rng.normal(size=(n, 2)), "covariance": rng.normal(size=(n, 4, 4)),
           "phi": rng.normal(size=(n, 2)), "theta": rng.normal(size=(n, 2)), "theta_dot": rng.normal(size=(n, 2)),
           "u": rng.normal(size=(n, 2)), "vd_hat": None, "position": rng.normal(size=(n, 3))}
    ref["p_hat"][1, 0], ref["u"][2, 1], ref["position"][0, 2] = np.nan, -0.0, np.inf
    velocity, acceleration, yaw_rate = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=n)
    for got, key in zip((p_hat, v_hat, cov, phi, theta, theta_dot, u, vd_hat, position), ref):
        _same(got, _copy(ref[key], n))
    tb, tm, cf, pos, vel, acc, yaw, yr = spu
    _same(tb, _col(np.arange(n) + 5000, n, np.int64))
    _same(tm, _col(0x0C3F, n, np.int64))
    _same(cf, _col(1, n, np.int64))
    _same(pos, _copy(np.zeros((n, 3)), n))
    _same(vel, _copy(velocity, n))
    _same(acc, _copy(acceleration, n))
    _same(yaw, _col(0.25, n, float))
    _same(yr, _col(yaw_rate, n, float))
    assert t_s == 0.04 and ap is pairs


@pytest.mark.parametrize("place", [None, np.array], ids=["block", "placed"])
def test_a_tick_without_setpoints_or_estimates(place) -> None:
    item = pack_tick(0, 0, np.array([1, 2]), [None] * 8 + [np.ones((2, 3))], None, None, None, place)
    out = unpack_tick(item)
    assert out[3:11] == (None,) * 8 and out[11] is None
    _same(out[12], np.ones((2, 3)))


def test_a_telemetry_batch_unpacks_to_the_per_field_copies() -> None:
    sysids = np.array([2, 1, 2])
    pv, pm = np.arange(9.0).reshape(3, 3), np.full((3, 2), -0.0)
    for t_ns, rx in ((40, None), (np.array([10, 30, 20]), np.array([7, 8, 9]))):
        item = pack_telemetry(t_ns, sysids, 5000, pv, pm, rx, 4)
        t_a, s_a, tb, pv_u, pm_u, rx_u, tick = unpack_telemetry(item)
        _same(t_a, _col(t_ns, 3, np.int64))
        _same(s_a, sysids.astype(np.int64))
        _same(tb, _col(5000, 3, np.int64))
        _same(pv_u, pv)
        _same(pm_u, pm)
        _same(rx_u, None if rx is None else _col(rx, 3, np.int64))
        assert tick == 4
