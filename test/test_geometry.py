"""foci_ros.geometry against independent references: scipy's rotations, numpy's matrix inverse,
fine Euler integration, and math.remainder for angle wrapping."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from foci_ros.geometry import (integrate_twist, interpolate_pose, matrix_to_xyzyaw, nearest_rotation,
                               quat_multiply, quat_to_rotmat, rigid_inverse, rotmat_to_quat, so3_exp,
                               so3_log, twist_to_map_velocity, wrap_angle, xyzyaw_to_matrix)


# ----------------------------------------------------------------------------- angles, planar poses
def test_wrap_angle_range_and_reference():
    rng = np.random.default_rng(0)
    a = rng.uniform(-50.0, 50.0, 1000)
    w = wrap_angle(a)
    assert w.shape == a.shape and np.all(w >= -math.pi) and np.all(w < math.pi)
    # same angle: differs from the input by a whole number of turns
    turns = (a - w) / (2 * math.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    # math.remainder maps to [-pi, pi] (ties to even); away from the seam they agree
    ref = np.array([math.remainder(v, 2 * math.pi) for v in a])
    away = np.abs(np.abs(ref) - math.pi) > 1e-9
    np.testing.assert_allclose(w[away], ref[away], atol=1e-12)
    assert float(wrap_angle(math.pi)) == -math.pi        # the seam goes to -pi
    assert float(wrap_angle(3 * math.pi / 2)) == pytest.approx(-math.pi / 2)
    assert np.ndim(wrap_angle(0.5)) == 0


def test_pose_helpers_round_trip():
    p = np.array([1.0, -2.0, 0.55, 2.5])
    T = xyzyaw_to_matrix(p)
    np.testing.assert_allclose(matrix_to_xyzyaw(T), p, atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_euler("z", 2.5).as_matrix(), atol=1e-12)


# ----------------------------------------------------------------------------- SE(3)
def test_rigid_inverse_matches_matrix_inverse():
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.normal(size=3) * 5
        np.testing.assert_allclose(rigid_inverse(T), np.linalg.inv(T), atol=1e-12)
        np.testing.assert_allclose(rigid_inverse(T) @ T, np.eye(4), atol=1e-12)


def test_so3_exp_is_rodrigues_and_log_inverts_it():
    rng = np.random.default_rng(2)
    vecs = [rng.normal(size=3) * s for s in (1e-13, 1e-6, 0.3, 1.0, 2.5)]
    vecs += [np.array([0.0, 0.0, math.pi - 1e-8]), np.array([1.0, 1.0, 0.0]) / math.sqrt(2) * math.pi]
    for w in vecs:
        R = so3_exp(w)
        np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
        back = so3_log(R)
        # the same rotation (at pi the axis sign is free; within 1e-6 rad of pi the angle comes
        # from acos, which resolves it to ~1e-8 rad)
        np.testing.assert_allclose(so3_exp(back), R, atol=1e-7)
        if np.linalg.norm(w) < math.pi - 1e-3:
            np.testing.assert_allclose(back, w, atol=1e-9)
    np.testing.assert_allclose(so3_log(np.eye(3)), np.zeros(3), atol=0)


def euler_integrate(T, twist, dt, n=20000):
    """Reference: many small body-frame steps (first order)."""
    T = T.copy()
    h = dt / n
    tw = np.asarray(twist, float)
    for _ in range(n):
        w = tw[3:] * h
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        step = np.eye(4)
        step[:3, :3] = np.eye(3) + K + 0.5 * K @ K
        u, _, vt = np.linalg.svd(step[:3, :3])
        step[:3, :3] = u @ vt
        step[:3, 3] = tw[:3] * h
        T = T @ step
    return T


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_integrate_twist_straight_and_arc():
    T0 = xyzyaw_to_matrix([1.0, 2.0, 0.5, math.pi / 2])
    # straight: 0.5 m/s along the body x (= map +y at yaw 90 deg) for 0.74 s
    T = integrate_twist(T0, [0.5, 0, 0, 0, 0, 0], 0.74)
    np.testing.assert_allclose(matrix_to_xyzyaw(T), [1.0, 2.37, 0.5, math.pi / 2], atol=1e-12)
    # arc: v = 0.5 m/s, yaw rate 0.5 rad/s for 2 s -> radius 1 m, 1 rad of arc
    T = integrate_twist(np.eye(4), [0.5, 0, 0, 0, 0, 0.5], 2.0)
    np.testing.assert_allclose(matrix_to_xyzyaw(T), [math.sin(1.0), 1 - math.cos(1.0), 0, 1.0], atol=1e-12)
    # a general 3D twist against fine Euler steps; and back in time undoes it
    tw = [0.3, -0.2, 0.1, 0.2, -0.1, 0.4]
    T = integrate_twist(T0, tw, 1.5)
    np.testing.assert_allclose(T, euler_integrate(T0, tw, 1.5), atol=1e-4)
    np.testing.assert_allclose(integrate_twist(T, tw, -1.5), T0, atol=1e-12)


def test_interpolate_pose_takes_the_short_way():
    A = xyzyaw_to_matrix([0, 0, 0, 3.0])
    B = xyzyaw_to_matrix([2, 4, 0, -3.0])          # across the +-pi seam: the short way round
    np.testing.assert_allclose(interpolate_pose(A, B, 0.0), A, atol=1e-12)
    np.testing.assert_allclose(interpolate_pose(A, B, 1.0), B, atol=1e-9)
    mid = matrix_to_xyzyaw(interpolate_pose(A, B, 0.5))
    np.testing.assert_allclose(mid[:3], [1, 2, 0], atol=1e-12)
    assert abs(abs(mid[3]) - math.pi) < 1e-9


def test_twist_to_map_velocity():
    T = xyzyaw_to_matrix([0, 0, 0, math.pi / 2])
    np.testing.assert_allclose(twist_to_map_velocity(T, [1.0, 0.5, 0, 0, 0, 0.3]), [-0.5, 1.0, 0, 0.3],
                               atol=1e-12)


# ----------------------------------------------------------------------------- quaternions
def test_quaternions_match_scipy():
    """(w, x, y, z) here, (x, y, z, w) in scipy."""
    rng = np.random.default_rng(3)
    q = rng.normal(size=(500, 4))
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(quat_to_rotmat(q), ref, atol=1e-12)   # need not be unit
    back = rotmat_to_quat(ref)
    assert np.all(back[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), 1.0, atol=1e-12)
    qu = q / np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.sum(back * qu, axis=1)), 1.0, atol=1e-12)
    # near-180-degree rotations (the ill-conditioned branch)
    q180 = np.array([[0.0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1e-9, 0.6, 0.8, 0]])
    np.testing.assert_allclose(quat_to_rotmat(rotmat_to_quat(quat_to_rotmat(q180))), quat_to_rotmat(q180),
                               atol=1e-12)
    a, b = q[:10], q[10:20]
    np.testing.assert_allclose(quat_to_rotmat(quat_multiply(a, b)), quat_to_rotmat(a) @ quat_to_rotmat(b),
                               atol=1e-12)
    with pytest.raises(ValueError):
        quat_to_rotmat(np.zeros((1, 4)))
    with pytest.raises(ValueError):
        rotmat_to_quat(np.eye(4))


def test_nearest_rotation_projects_and_fixes_reflections():
    rng = np.random.default_rng(4)
    R = Rotation.random(50, random_state=rng).as_matrix()
    noisy = R + rng.normal(scale=1e-4, size=R.shape)
    P = nearest_rotation(noisy)
    np.testing.assert_allclose(np.linalg.det(P), 1.0, atol=1e-12)
    np.testing.assert_allclose(P, R, atol=1e-3)
    reflected = R * np.array([1.0, 1.0, -1.0])   # last axis flipped: det -1, same ellipsoid
    np.testing.assert_allclose(nearest_rotation(reflected), R, atol=1e-12)
