"""Conversions the planner node uses for goals, empty plans, the map cloud and durations."""
import math

import numpy as np
import pytest

from foci_ros.ros import conversions as conv
from foci_ros.ros import pointcloud as pc


def test_stamp_key_pads_nanoseconds():
    from builtin_interfaces.msg import Time
    assert conv.stamp_key(Time(sec=12, nanosec=5)) == "12.000000005"
    assert conv.stamp_key(1.5) == "1.500000000"


def test_goal_to_array_frames_and_reasons():
    msg = conv.make_pose_stamped(1.0, 2.0, 0.0, 0.7, "map", 0.0)
    np.testing.assert_allclose(conv.goal_to_array(msg, "map"), [1.0, 2.0, 0.0, 0.7], atol=1e-12)
    msg.header.frame_id = ""  # empty frame = the global frame
    assert conv.goal_to_array(msg, "map")[3] == pytest.approx(0.7)
    msg.header.frame_id = "odom"
    with pytest.raises(conv.ConversionError, match="start in frame 'odom'.*'map'"):
        conv.goal_to_array(msg, "map", "start")
    msg.header.frame_id = "map"
    msg.pose.position.z = math.nan
    with pytest.raises(conv.ConversionError, match="goal: .*non-finite"):
        conv.goal_to_array(msg, "map")
    msg.pose.position.z = 0.0
    msg.pose.orientation.w = msg.pose.orientation.z = 0.0
    with pytest.raises(conv.ConversionError, match="quaternion"):
        conv.goal_to_array(msg, "map")


def test_goal_to_matrix_frame_reasons_and_planarity():
    from scipy.spatial.transform import Rotation
    msg = conv.make_pose_stamped(1.0, 2.0, 0.3, 0.7, "odom", 0.0)
    frame, T = conv.goal_to_matrix(msg)
    assert frame == "odom"  # the caller resolves it
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 0.3])
    np.testing.assert_allclose(T[:3, :3], Rotation.from_euler("z", 0.7).as_matrix(), atol=1e-12)
    for roll, pitch, ok in ((0.09, 0.0, True), (0.0, -0.09, True), (0.11, 0.0, False), (0.0, 0.11, False),
                            (0.0, math.pi / 2, False), (math.pi, 0.0, False)):
        q = Rotation.from_euler("ZYX", [1.0, pitch, roll]).as_quat()
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        if ok:
            _, T = conv.goal_to_matrix(msg)
            assert math.atan2(T[1, 0], T[0, 0]) == pytest.approx(1.0)
        else:
            with pytest.raises(conv.ConversionError, match="goal orientation is not planar"):
                conv.goal_to_matrix(msg)
    msg.pose.orientation.w, msg.pose.orientation.x = 1.0, 0.0
    msg.pose.orientation.y = msg.pose.orientation.z = 0.0
    msg.pose.position.x = math.inf
    with pytest.raises(conv.ConversionError, match="start: .*non-finite"):
        conv.goal_to_matrix(msg, "start")
    msg.pose.position.x = 0.0
    msg.pose.orientation.w = 0.0
    with pytest.raises(conv.ConversionError, match="quaternion"):
        conv.goal_to_matrix(msg)


def test_empty_path_is_stamped_in_the_frame():
    p = conv.make_empty_path("map", 3.25)
    assert not p.poses and p.header.frame_id == "map"
    assert (p.header.stamp.sec, p.header.stamp.nanosec) == (3, 250_000_000)


@pytest.mark.parametrize("n,m", [(0, 5), (10, 0), (10, 10), (10, 20), (1000, 7), (24134, 5000)])
def test_decimate_indices(n, m):
    idx = pc.decimate_indices(n, m)
    want = n if m <= 0 or m >= n else m
    assert len(idx) == want and len(np.unique(idx)) == want
    assert np.all(np.diff(idx) > 0) and (n == 0 or (idx[0] == 0 and idx[-1] < n))


def test_map_cloud_round_trip_and_errors():
    rng = np.random.default_rng(0)
    means = rng.normal(size=(50, 3))
    means[7] = np.nan  # dropped
    op = rng.uniform(size=50)
    msg = pc.make_map_cloud(means, op, "map", 1.0, max_points=20)
    assert msg.width == 20 and msg.height == 1 and msg.row_step == 16 * 20 and msg.is_dense
    keep = np.isfinite(means).all(axis=1)
    idx = pc.decimate_indices(int(keep.sum()), 20)
    xyz = pc.pointcloud2_to_xyz(msg)  # the node's own reader decodes it
    np.testing.assert_allclose(xyz, means[keep][idx], atol=1e-6)
    data = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(-1, 4)
    np.testing.assert_allclose(data[:, 3], op[keep][idx], atol=1e-7)
    with pytest.raises(conv.ConversionError):
        pc.make_map_cloud(means[:, :2], op, "map", 0.0)
    with pytest.raises(conv.ConversionError):
        pc.make_map_cloud(means, op[:3], "map", 0.0)


def test_seconds_to_duration():
    d = conv.seconds_to_duration(2.000000001)
    assert (d.sec, d.nanosec) == (2, 1)
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(conv.ConversionError):
            conv.seconds_to_duration(bad)
