"""Spline basis against scipy, MINVO bases and hulls, the constrained fit."""
import numpy as np
import pytest
from scipy.interpolate import BSpline
from scipy.spatial import Delaunay

from foci_ros import spline


@pytest.mark.parametrize("n_control", [4, 7, 12])
@pytest.mark.parametrize("derivative", [0, 1, 2, 3])
def test_basis_equals_scipy_bspline(n_control, derivative):
    rng = np.random.default_rng(n_control)
    q = rng.normal(size=(n_control, 4))
    knots = np.arange(-3, n_control + 1, dtype=float)  # the paper's knots {-3, ..., H}
    ref = BSpline(knots, q, 3)
    s = np.linspace(0.0, n_control - 3, 101)
    expected = ref.derivative(derivative)(s) if derivative else ref(s)
    np.testing.assert_allclose(spline.evaluate(q, s, derivative), expected, atol=1e-12)


def test_paper_basis_matrix_rows():
    # x(s'=0) = (q1 + 4 q2 + q3) / 6, the paper's first row
    np.testing.assert_allclose(spline.BSPLINE_BASIS[0], [1 / 6, 4 / 6, 1 / 6, 0])
    phi = spline.basis_matrix(6, np.array([0.0, 3.0]))
    np.testing.assert_allclose(phi[0, :3], [1 / 6, 4 / 6, 1 / 6])
    np.testing.assert_allclose(phi[1, 3:], [1 / 6, 4 / 6, 1 / 6])


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_minvo_basis_partition_of_unity_and_nonnegative(degree):
    a = spline.MINVO[degree]
    t = np.linspace(0.0, 1.0, 1001)
    powers = np.stack([t ** p for p in range(degree, -1, -1)])
    lam = a @ powers
    np.testing.assert_allclose(lam.sum(axis=0), 1.0, atol=1e-9)
    expected_cols = np.zeros(degree + 1)
    expected_cols[-1] = 1.0
    np.testing.assert_allclose(a.sum(axis=0), expected_cols, atol=1e-9)
    assert lam.min() > -1e-9


def test_velocity_hull_contains_sampled_velocity():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(9, 4)) * 2.0
    verts = spline.segment_hull_vertices(q, 1)  # (6, 3, 4)
    for seg in range(6):
        tri = Delaunay(verts[seg, :, :2])  # xy velocity: a triangle
        s = seg + np.linspace(0.0, 1.0, 200)[:-1]
        v = spline.evaluate(q, s, 1)
        assert np.all(tri.find_simplex(v[:, :2], tol=1e-9) >= 0)
        # the 1D yaw rate lies between its vertex extremes
        assert v[:, 3].min() >= verts[seg, :, 3].min() - 1e-9
        assert v[:, 3].max() <= verts[seg, :, 3].max() + 1e-9
        # so bounding the vertex norms bounds the speed
        assert np.linalg.norm(v[:, :2], axis=1).max() <= np.linalg.norm(verts[seg, :, :2], axis=1).max() + 1e-9


def test_acceleration_hull_is_the_segment_endpoints():
    rng = np.random.default_rng(4)
    q = rng.normal(size=(8, 4))
    verts = spline.segment_hull_vertices(q, 2)  # (5, 2, 4)
    for seg in range(5):
        a0 = spline.evaluate(q, np.array([seg + 1e-12]), 2)[0]
        a1 = spline.evaluate(q, np.array([seg + 1 - 1e-12]), 2)[0]
        np.testing.assert_allclose(sorted(map(tuple, verts[seg])), sorted([tuple(a0), tuple(a1)]), atol=1e-8)


def test_minvo_is_tighter_than_bspline_control_polygon():
    # the paper's reason for MINVO: a smaller hull than the B-spline velocity control points
    rng = np.random.default_rng(5)
    q = rng.normal(size=(8, 2))
    v_minvo = spline.segment_hull_vertices(np.c_[q, q], 1)[:, :, :2]
    dq = np.diff(q, axis=0)
    for seg in range(5):
        bs_max = np.linalg.norm(dq[seg:seg + 3], axis=1).max()
        assert np.linalg.norm(v_minvo[seg], axis=1).max() <= bs_max + 1e-9


def test_jerk_matrix_matches_third_derivative():
    rng = np.random.default_rng(6)
    q = rng.normal(size=(10, 4))
    j = spline.jerk_matrix(10) @ q
    s = np.arange(7) + 0.5
    np.testing.assert_allclose(spline.evaluate(q, s, 3), j, atol=1e-12)


def test_fit_control_points_hits_start_and_end_and_follows_line():
    line = np.linspace([0, 0, 0.5, 0], [5, 2, 0.5, 1], 30)
    q = spline.fit_control_points(line, 10, start=line[0], end=line[-1])
    ends = spline.evaluate(q, np.array([0.0, 7.0]))
    np.testing.assert_allclose(ends, line[[0, -1]], atol=1e-9)
    mid = spline.evaluate(q, np.linspace(0, 7, 50))
    # every sample lies on the line (distance from it < 1 mm)
    d = line[-1, :2] - line[0, :2]
    normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    assert np.abs((mid[:, :2] - line[0, :2]) @ normal).max() < 1e-3


def test_bad_arguments_raise():
    with pytest.raises(ValueError):
        spline.basis_matrix(3, np.array([0.0]))
    with pytest.raises(ValueError):
        spline.basis_matrix(6, np.array([3.5]))
    with pytest.raises(ValueError):
        spline.sample_progress(6, 1)


def test_fit_with_start_derivative_and_end_rest():
    pts = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.0], [3.0, 1.0]])
    d0 = np.array([0.4, -0.2])
    q = spline.fit_control_points(pts, 10, start=pts[0], end=pts[-1], start_derivative=d0, end_rest=True)
    end = np.array([7.0])
    np.testing.assert_allclose(spline.evaluate(q, np.array([0.0]), 1)[0], d0, atol=1e-9)
    np.testing.assert_allclose(spline.evaluate(q, end, 0)[0], pts[-1], atol=1e-9)
    np.testing.assert_allclose(spline.evaluate(q, end, 1)[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(spline.evaluate(q, end, 2)[0], 0.0, atol=1e-9)
    # at rest at the end means the last three control points coincide
    np.testing.assert_allclose(q[-3:], np.broadcast_to(q[-1], (3, 2)), atol=1e-9)
    free = spline.fit_control_points(pts, 10, start=pts[0], end=pts[-1])
    assert np.abs(spline.evaluate(free, end, 1)[0]).max() > 0.1  # the constraint did something
