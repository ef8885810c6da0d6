"""Tests of foci_ros.ros.conversions (no ROS context needed: messages only): stamps, rotations,
poses, paths, odometry, transforms."""

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from hypothesis import given
from hypothesis import strategies as st
from nav_msgs.msg import Odometry, Path

from conftest import wire_round_trip
from foci_ros.ros import conversions as conv
from foci_ros.ros.conversions import ConversionError


# --------------------------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------------------------

def wrap(angle):
    return math.atan2(math.sin(angle), math.cos(angle))


@given(st.floats(-20.0, 20.0), st.floats(1e-3, 1e3))
def test_yaw_quaternion_round_trip(yaw, scale):
    q = conv.yaw_to_quaternion(yaw)
    assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-12)
    back = conv.quaternion_to_yaw(*(scale * v for v in q))
    assert abs(wrap(back - yaw)) < 1e-9


def test_quaternion_to_yaw_of_tilted_quaternion():
    # yaw 0.7 composed with a roll: yaw is still recovered (ZYX convention)
    cy, sy = math.cos(0.35), math.sin(0.35)
    cr, sr = math.cos(0.2), math.sin(0.2)
    q = (cy * sr, sy * sr, sy * cr, cy * cr)  # q_yaw * q_roll
    assert math.isclose(conv.quaternion_to_yaw(*q), 0.7, abs_tol=1e-12)


@pytest.mark.parametrize('q', [(0, 0, 0, 0), (0, 0, 1e-9, 0), (math.nan, 0, 0, 1),
                               (0, 0, math.inf, 1)])
def test_quaternion_to_yaw_rejects_degenerate(q):
    with pytest.raises(ValueError):
        conv.quaternion_to_yaw(*q)
    with pytest.raises(ValueError):
        conv.yaw_to_quaternion(math.nan)


def random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    return np.stack([conv.quaternion_to_rotation_matrix(*v) for v in q])


def test_rotation_matrix_quaternion_round_trip():
    rng = np.random.default_rng(5)
    rots = random_rotations(rng, 200)
    # add exact 180-degree rotations about awkward axes
    for axis in [(1, -1, 0), (1, 0, 0), (0, 1, -1), (1, 1, 1)]:
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        rots = np.concatenate([rots, (2 * np.outer(a, a) - np.eye(3))[None]])
    quats = conv.rotation_matrix_to_quaternion(rots)
    assert quats.shape == (len(rots), 4) and np.all(quats[:, 3] >= 0)
    back = np.stack([conv.quaternion_to_rotation_matrix(*q) for q in quats])
    np.testing.assert_allclose(back, rots, atol=1e-12)


def test_rotation_matrix_reflection_is_fixed():
    rng = np.random.default_rng(6)
    r = random_rotations(rng, 1)[0]
    reflected = r * np.array([1.0, 1.0, -1.0])  # last column flipped, det = -1
    q = conv.rotation_matrix_to_quaternion(reflected)
    np.testing.assert_allclose(conv.quaternion_to_rotation_matrix(*q), r, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Poses and paths
# --------------------------------------------------------------------------------------------

def pose_msg(position, orientation, cls=PoseStamped):
    msg = cls()
    pose = msg.pose if cls is PoseStamped else msg.pose.pose
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    o = pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in orientation)
    return msg


@pytest.mark.parametrize('cls,fn', [(PoseStamped, conv.pose_stamped_to_array),
                                    (PoseWithCovarianceStamped, conv.pose_with_cov_to_array)])
def test_pose_to_array(cls, fn):
    q = np.array(conv.yaw_to_quaternion(1.2))
    out = fn(pose_msg((1, 2, 3), 3.0 * q, cls))  # non-unit quaternion is normalised
    assert out.shape == (4,)
    np.testing.assert_allclose(out, [1, 2, 3, 1.2], atol=1e-12)
    for position, orientation, match in [
            ((math.nan, 0, 0), q, 'position has non-finite'),
            ((0, math.inf, 0), q, 'position has non-finite'),
            ((0, 0, 0), (0, 0, 0, 0), 'too close to zero'),
            ((0, 0, 0), (0, 0, math.nan, 1), 'non-finite'),
            ((0, 0, 0), (1e-8, 0, 0, 1e-8), 'too close to zero')]:
        with pytest.raises(ConversionError, match=match):
            fn(pose_msg(position, orientation, cls))


def test_make_path_stamps_frame_orientation():
    t = np.array([0.0, 0.25, 0.5, 1.75, 3.0])
    poses = np.column_stack([t, np.arange(5.0), 2 * np.arange(5.0), np.full(5, 0.4),
                             np.linspace(-3, 3, 5)])
    stamp = Time(sec=100, nanosec=900_000_000)
    path = wire_round_trip(conv.make_path(poses, 'map', stamp))
    assert isinstance(path, Path)
    assert path.header.frame_id == 'map' and path.header.stamp == stamp
    assert len(path.poses) == 5
    ns = [conv.time_to_ns(p.header.stamp) for p in path.poses]
    assert all(b > a for a, b in zip(ns, ns[1:]))
    np.testing.assert_array_equal(np.array(ns) - conv.time_to_ns(stamp),
                                  np.round(t * 1e9).astype(int))
    assert path.poses[1].header.stamp == Time(sec=101, nanosec=150_000_000)
    for row, ps in zip(poses, path.poses):
        assert ps.header.frame_id == 'map'
        np.testing.assert_allclose(conv.pose_stamped_to_array(ps), row[1:], atol=1e-12)


def test_make_path_rejects_bad_input():
    with pytest.raises(ConversionError, match=r'shape \(P, 5\)'):
        conv.make_path(np.zeros((3, 4)), 'map', Time())
    with pytest.raises(ConversionError, match='non-finite'):
        conv.make_path([[0, math.nan, 0, 0, 0]], 'map', Time())
    with pytest.raises(ConversionError, match='non-decreasing'):
        conv.make_path([[1, 0, 0, 0, 0], [0.5, 0, 0, 0, 0]], 'map', Time())
    assert conv.make_path(np.zeros((0, 5)), 'map', Time()).poses == []


def test_path_to_array_inverts_make_path():
    poses = np.array([[0.0, 1.0, 2.0, 0.5, 0.3], [0.25, 1.1, 2.0, 0.5, 3.0], [0.5, 1.2, 2.1, 0.5, -3.0]])
    back = conv.path_to_array(wire_round_trip(conv.make_path(poses, 'map', Time(sec=7, nanosec=5))))
    np.testing.assert_allclose(back, poses, atol=1e-9)
    assert conv.path_to_array(conv.make_empty_path('map', 0.0)).shape == (0,)


def test_time_helpers():
    assert conv.add_seconds(Time(sec=1, nanosec=999_999_999), 1e-9) == Time(sec=2, nanosec=0)
    assert conv.add_seconds(2.5, -0.5) == Time(sec=2)
    assert conv.time_to_seconds(Time(sec=3, nanosec=500_000_000)) == 3.5
    with pytest.raises(ConversionError, match='negative'):
        conv.add_seconds(Time(sec=0), -1.0)


def test_make_pose_with_cov_and_odometry():
    cov = np.diag([0.1, 0.2, 0.3, 0.01, 0.02, 0.03])
    msg = wire_round_trip(conv.make_pose_with_cov(1, 2, 3, -0.5, cov, 'map', Time(sec=7)))
    assert msg.header.frame_id == 'map' and msg.header.stamp.sec == 7
    np.testing.assert_allclose(conv.pose_with_cov_to_array(msg), [1, 2, 3, -0.5], atol=1e-12)
    np.testing.assert_array_equal(conv.pose_with_cov_covariance(msg), cov)
    with pytest.raises(ConversionError, match='shape'):
        conv.make_pose_with_cov(0, 0, 0, 0, np.eye(3), 'map', Time())
    with pytest.raises(ConversionError, match='non-finite'):
        conv.make_pose_with_cov(0, 0, 0, 0, np.full((6, 6), np.nan), 'map', Time())

    odom = conv.make_odometry(np.float32(1), 2, 3, 0.25, None, 'odom', Time(sec=1), 'base',
                              twist=[0.5, 0, 0, 0, 0, 0.1])
    odom = wire_round_trip(odom)
    assert isinstance(odom, Odometry)
    assert odom.header.frame_id == 'odom' and odom.child_frame_id == 'base'
    assert odom.pose.pose.position.x == 1.0 and odom.twist.twist.angular.z == 0.1
    assert list(odom.pose.covariance) == [0.0] * 36


def test_make_transform_round_trip():
    import math
    from foci_ros.ros.conversions import make_transform, quaternion_to_rotation_matrix
    c, s = math.cos(0.7), math.sin(0.7)
    t = np.array([[c, -s, 0, 1.5], [s, c, 0, -2.0], [0, 0, 1, 0.1], [0, 0, 0, 1]])
    msg = make_transform(t, "map", "odom", 0)
    assert msg.header.frame_id == "map" and msg.child_frame_id == "odom"
    r = msg.transform.rotation
    np.testing.assert_allclose(quaternion_to_rotation_matrix(r.x, r.y, r.z, r.w), t[:3, :3], atol=1e-12)
    assert (msg.transform.translation.x, msg.transform.translation.y) == (1.5, -2.0)
    with pytest.raises(ConversionError):
        make_transform(np.eye(3), "map", "odom", 0)
