"""delta(t) and v_d(t): values, C2 derivatives (checked by finite differences), shapes."""

import math

import numpy as np
import pytest

from swarm_mav.control.formation import ConstantFormation, PiecewiseFormation, TanhFormation, shape_offsets
from swarm_mav.control.reference import ConstantReference, PiecewiseReference, TanhPulseReference, ZeroReference

D0 = np.array([[-1.2, 1.4], [-2, -1.4], [-3.6, 0], [3.6, 0], [2, -1.4], [1.2, 1.4]])
D1 = np.array([[0.4, -1.4], [-0.4, 1.4], [-0.4, 0], [0.4, 0], [0.4, 1.4], [-0.4, -1.4]])


def _fd(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


FORMATIONS = [
    TanhFormation(D0, D1, 0.25, 6.0),
    PiecewiseFormation(np.stack([shape_offsets("polygon", 6, 2, radius_m=3.0),
                                 shape_offsets("line", 6, 2, spacing_m=1.5),
                                 shape_offsets("v", 6, 2, spacing_m=1.0)]), np.array([0.0, 5.0, 12.0]), 4.0),
]


@pytest.mark.parametrize("form", FORMATIONS)
@pytest.mark.parametrize("t", [0.3, 6.1, 7.9, 13.0, 15.5])
def test_formation_derivatives(form, t):
    np.testing.assert_allclose(form.delta_dot(t), _fd(form.delta, t), atol=1e-6)
    np.testing.assert_allclose(form.delta_ddot(t), _fd(form.delta_dot, t), atol=1e-6)


def test_paper_tanh_ends_are_hexagon_and_line():
    f = TanhFormation(D0, D1, 0.25, 6.0)
    hexagon = D0 - D1  # tanh -> -1 as t -> -inf
    np.testing.assert_allclose(np.linalg.norm(hexagon, axis=1), 3.2, atol=0.03)
    line = D0 + D1
    np.testing.assert_allclose(sorted(line[:, 0]), [-4, -2.4, -0.8, 0.8, 2.4, 4])
    np.testing.assert_allclose(f.delta(1e3), line)


def test_piecewise_holds_and_is_c2_at_blend_edges():
    f = FORMATIONS[1]
    np.testing.assert_allclose(f.delta(4.99), f.shapes[0], atol=1e-12)
    np.testing.assert_allclose(f.delta(9.0), f.shapes[1], atol=1e-12)
    np.testing.assert_allclose(f.delta(100.0), f.shapes[2], atol=1e-12)
    for edge in (5.0, 9.0):
        assert np.abs(f.delta_ddot(edge)).max() < 1e-12
    assert ConstantFormation(D0).delta_ddot(3.0).max() == 0.0


@pytest.mark.parametrize("kind, params, dim", [
    ("polygon", {"radius_m": 2.0, "rotation_deg": 15.0}, 2),
    ("line", {"spacing_m": 1.6}, 2),
    ("grid", {"spacing_m": 2.0, "columns": 3}, 2),
    ("v", {"spacing_m": 1.0, "angle_deg": 60.0}, 2),
    ("polygon", {"radius_m": 2.0, "z_step_m": 1.0}, 3),
    ("sphere", {"radius_m": 4.0}, 3),
])
def test_shapes_centred_and_distinct(kind, params, dim):
    pts = shape_offsets(kind, 7, dim, **params)
    assert pts.shape == (7, dim)
    np.testing.assert_allclose(pts.mean(axis=0), 0.0, atol=1e-12)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(7)
    assert d.min() > 0.1


def test_shape_geometry():
    poly = shape_offsets("polygon", 6, 2, radius_m=3.2)
    np.testing.assert_allclose(np.linalg.norm(poly, axis=1), 3.2)
    line = shape_offsets("line", 6, 2, spacing_m=1.6)  # heading 90: along east
    np.testing.assert_allclose(line[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.diff(line[:, 1]), 1.6)
    sph = shape_offsets("sphere", 8, 3, radius_m=4.0)
    np.testing.assert_allclose(np.linalg.norm(sph + np.mean(np.zeros(3)), axis=1).mean(), 4.0, rtol=0.1)
    with pytest.raises(ValueError, match="dimension 3"):
        shape_offsets("sphere", 8, 2, radius_m=4.0)
    with pytest.raises(ValueError, match="does not take"):
        shape_offsets("line", 8, 2, spacing_m=1.0, radius_m=4.0)


def test_paper_reference_pulse():
    r = TanhPulseReference(np.array([0.6, 0.0]), np.array([-0.1, 0.2]), 10.0, 30.0, 1.0)
    P = math.tanh(20 - 10) - math.tanh(20 - 30)
    np.testing.assert_allclose(r.v_d(20.0), [0.6 - 0.1 * P, 0.2 * P])
    for t in (9.5, 10.0, 29.0):
        np.testing.assert_allclose(r.v_d_dot(t), _fd(r.v_d, t), atol=1e-7)
    # displacement is the integral of v_d: compare with a fine trapezoid
    ts = np.linspace(0, 60, 60001)
    vs = np.array([r.v_d(t) for t in ts])
    np.testing.assert_allclose(r.displacement(60.0), np.trapezoid(vs, ts, axis=0), atol=1e-6)
    np.testing.assert_allclose(r.displacement(60.0), [32.0, 8.0], atol=1e-6)


def test_piecewise_and_constant_references():
    r = PiecewiseReference(np.array([[0.5, 0.0], [0.0, 0.5]]), np.array([0.0, 20.0]), 2.0)
    np.testing.assert_allclose(r.v_d(10.0), [0.5, 0.0])
    np.testing.assert_allclose(r.v_d(30.0), [0.0, 0.5])
    np.testing.assert_allclose(r.v_d_dot(21.0), _fd(r.v_d, 21.0), atol=1e-7)
    ts = np.linspace(0, 30, 30001)
    vs = np.array([r.v_d(t) for t in ts])
    np.testing.assert_allclose(r.displacement(30.0), np.trapezoid(vs, ts, axis=0), atol=1e-6)
    np.testing.assert_allclose(ConstantReference(np.array([1.0, 2.0])).displacement(2.0), [2.0, 4.0])
    assert ZeroReference(3).v_d(1.0).shape == (3,)
