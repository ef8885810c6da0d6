"""Tests of foci_ros.ros.markers: Gaussians as ellipsoid markers, paths as line strips."""

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from scipy.spatial.transform import Rotation
from visualization_msgs.msg import Marker, MarkerArray

from conftest import wire_round_trip
from foci_ros.ros import conversions as conv
from foci_ros.ros import markers
from foci_ros.ros.conversions import ConversionError


def test_marker_array():
    rng = np.random.default_rng(7)
    means = rng.normal(size=(3, 3))
    rots = Rotation.random(3, random_state=rng).as_matrix()
    sigmas = rng.uniform(0.01, 0.5, size=(3, 3))
    path = rng.normal(size=(6, 3))
    arr = markers.make_marker_array('map', Time(sec=5), gaussian_means=means,
                                 gaussian_rotations=rots, gaussian_sigmas=sigmas,
                                 path_xyz=path, path_color=(1, 0, 0, 1))
    arr = wire_round_trip(arr)
    assert isinstance(arr, MarkerArray) and len(arr.markers) == 1 + 3 + 1
    assert arr.markers[0].action == Marker.DELETEALL
    for i, m in enumerate(arr.markers[1:4]):
        assert m.type == Marker.SPHERE and m.action == Marker.ADD
        assert m.ns == 'gaussians' and m.id == i and m.header.frame_id == 'map'
        np.testing.assert_allclose([m.pose.position.x, m.pose.position.y, m.pose.position.z],
                                   means[i])
        np.testing.assert_allclose([m.scale.x, m.scale.y, m.scale.z], 4.0 * sigmas[i])
        o = m.pose.orientation
        np.testing.assert_allclose(conv.quaternion_to_rotation_matrix(o.x, o.y, o.z, o.w),
                                   rots[i], atol=1e-12)
    line = arr.markers[-1]
    assert line.type == Marker.LINE_STRIP and line.ns == 'path'
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in line.points], path)
    assert (line.color.r, line.color.g, line.color.a) == (1.0, 0.0, 1.0)
    with pytest.raises(ConversionError, match='go together'):
        markers.make_marker_array('map', Time(), gaussian_means=means)
