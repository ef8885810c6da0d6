"""Tests of foci_ros.ros.conversions (no ROS context needed: messages only)."""

import array
import math
import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField
from visualization_msgs.msg import Marker, MarkerArray

from foci_ros.ros import conversions as conv
from foci_ros.ros.conversions import ConversionError

F32, F64 = PointField.FLOAT32, PointField.FLOAT64


def wire_round_trip(msg):
    """Serialise and deserialise: proves every field holds a publishable value."""
    return deserialize_message(serialize_message(msg), type(msg))


# --------------------------------------------------------------------------------------------
# Hand-built PointCloud2 (independent of the module's builder)
# --------------------------------------------------------------------------------------------

def cloud_msg(fields, point_step, records, *, height=1, width=None, row_step=None,
              row_padding=b'', big_endian=False, data=None):
    """PointCloud2 from ``fields`` [(name, offset, datatype, count)] and raw point records.

    ``records`` is a (height * width) array of a structured dtype with itemsize point_step;
    rows get ``row_padding`` bytes appended.
    """
    msg = PointCloud2()
    msg.header.frame_id = 'lidar'
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields]
    msg.point_step = point_step
    msg.is_bigendian = big_endian
    msg.height = height
    if width is None:
        width = len(records) // height
    msg.width = width
    msg.row_step = width * point_step + len(row_padding) if row_step is None else row_step
    if data is None:
        raw = np.frombuffer(records.tobytes(), dtype=np.uint8).reshape(height, -1)
        data = b''.join(row.tobytes() + row_padding for row in raw)
    msg.data = array.array('B', data)
    return msg


def random_records(rng, dtype, n):
    """n records of ``dtype`` whose every byte (padding included) starts out random."""
    raw = rng.integers(0, 256, size=n * dtype.itemsize, dtype=np.uint8)
    return np.frombuffer(raw.tobytes(), dtype=dtype).copy()


def xyz_of(records):
    return np.stack([records['x'], records['y'], records['z']], axis=1).astype(np.float64)


@pytest.mark.parametrize('fmt,datatype', [('f4', F32), ('f8', F64)])
@pytest.mark.parametrize('big_endian', [False, True])
def test_xyz_at_non_default_offsets_with_extra_fields_and_padding(fmt, datatype, big_endian):
    rng = np.random.default_rng(1)
    order = '>' if big_endian else '<'
    size = np.dtype(fmt).itemsize
    # ring, z, intensity, x, y, then 5 bytes of padding: nothing at the default offsets.
    offsets = {'ring': 0, 'z': 2, 'intensity': 2 + size, 'x': 6 + size, 'y': 6 + 2 * size}
    point_step = 6 + 3 * size + 5
    dtype = np.dtype({
        'names': ['ring', 'z', 'intensity', 'x', 'y'],
        'formats': [order + 'u2', order + fmt, order + 'f4', order + fmt, order + fmt],
        'offsets': [offsets[k] for k in ['ring', 'z', 'intensity', 'x', 'y']],
        'itemsize': point_step,
    })
    records = random_records(rng, dtype, 50)
    values = rng.uniform(-50, 50, size=(50, 3))
    records['x'], records['y'], records['z'] = values.T
    records['intensity'] = rng.uniform(0, 1, 50)
    records['ring'] = np.arange(50) % 16
    fields = [('ring', offsets['ring'], PointField.UINT16, 1), ('z', offsets['z'], datatype, 1),
              ('intensity', offsets['intensity'], F32, 1), ('x', offsets['x'], datatype, 1),
              ('y', offsets['y'], datatype, 1)]
    msg = cloud_msg(fields, point_step, records, big_endian=big_endian)
    out = conv.pointcloud2_to_xyz(msg)
    assert out.dtype == np.float64 and out.shape == (50, 3)
    np.testing.assert_array_equal(out, xyz_of(records))
    if fmt == 'f8':
        np.testing.assert_array_equal(out, values)


def test_mixed_float_widths():
    dtype = np.dtype({'names': ['x', 'y', 'z'], 'formats': ['<f8', '<f4', '<f8'],
                      'offsets': [0, 8, 12], 'itemsize': 20})
    records = random_records(np.random.default_rng(2), dtype, 10)
    records['x'], records['y'], records['z'] = np.arange(30.0).reshape(3, 10) + 0.25
    msg = cloud_msg([('x', 0, F64, 1), ('y', 8, F32, 1), ('z', 12, F64, 1)], 20, records)
    np.testing.assert_array_equal(conv.pointcloud2_to_xyz(msg), xyz_of(records))


@pytest.mark.parametrize('truncate_last_row_padding', [False, True])
def test_organised_cloud_with_row_padding(truncate_last_row_padding):
    rng = np.random.default_rng(3)
    height, width, point_step = 3, 4, 16
    dtype = np.dtype({'names': ['x', 'y', 'z'], 'formats': ['<f4'] * 3,
                      'offsets': [0, 4, 8], 'itemsize': point_step})
    records = random_records(rng, dtype, height * width)
    records['x'], records['y'], records['z'] = rng.normal(size=(3, height * width))
    padding = bytes(rng.integers(0, 256, 7, dtype=np.uint8))
    msg = cloud_msg([('x', 0, F32, 1), ('y', 4, F32, 1), ('z', 8, F32, 1)], point_step,
                    records, height=height, row_padding=padding)
    assert msg.row_step == width * point_step + 7
    if truncate_last_row_padding:
        msg.data = msg.data[:-7]  # some drivers omit the padding after the last row
    out = conv.pointcloud2_to_xyz(msg)
    np.testing.assert_array_equal(out, xyz_of(records))  # row-major order


def test_non_finite_points_dropped():
    dtype = np.dtype({'names': ['x', 'y', 'z'], 'formats': ['<f4'] * 3,
                      'offsets': [0, 4, 8], 'itemsize': 12})
    values = np.array([[1, 2, 3], [np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf],
                       [4, 5, 6], [np.nan, np.nan, np.nan]])
    records = np.zeros(len(values), dtype)
    records['x'], records['y'], records['z'] = values.T
    msg = cloud_msg([('x', 0, F32, 1), ('y', 4, F32, 1), ('z', 8, F32, 1)], 12, records)
    out = conv.pointcloud2_to_xyz(msg)
    np.testing.assert_array_equal(out, [[1, 2, 3], [4, 5, 6]])
    assert np.isfinite(out).all()


def test_empty_cloud_is_empty_array():
    out = conv.pointcloud2_to_xyz(PointCloud2())  # no fields, no points
    assert out.shape == (0, 3) and out.dtype == np.float64
    msg = conv.xyz_to_pointcloud2(np.zeros((0, 3)), 'lidar', Time())
    assert conv.pointcloud2_to_xyz(msg).shape == (0, 3)


XYZ_F32 = [('x', 0, F32, 1), ('y', 4, F32, 1), ('z', 8, F32, 1)]


def _valid_cloud(fields=XYZ_F32, point_step=12, n=4, **kw):
    dtype = np.dtype({'names': ['x', 'y', 'z'], 'formats': ['<f4'] * 3,
                      'offsets': [0, 4, 8], 'itemsize': 12})
    records = np.zeros(n, dtype)
    msg = cloud_msg(fields, 12, records)
    msg.point_step = point_step
    for key, value in kw.items():
        setattr(msg, key, value)
    return msg


@pytest.mark.parametrize('msg,match', [
    (_valid_cloud(fields=XYZ_F32[:2]), "no 'z' field"),
    (_valid_cloud(fields=XYZ_F32[1:]), "no 'x' field"),
    (_valid_cloud(fields=XYZ_F32 + [('y', 4, F32, 1)]), "2 fields named 'y'"),
    (_valid_cloud(fields=[('x', 0, PointField.INT32, 1)] + XYZ_F32[1:]),
     r"'x' has unsupported datatype 5 \(INT32\)"),
    (_valid_cloud(fields=XYZ_F32[:2] + [('z', 8, 0, 1)]),
     r"'z' has unsupported datatype 0 \(unknown\)"),
    (_valid_cloud(fields=[('x', 0, F32, 3)] + XYZ_F32[1:]), "'x' has count 3"),
    (_valid_cloud(fields=[('x', 0, F32, 0)] + XYZ_F32[1:]), "'x' has count 0"),
    (_valid_cloud(point_step=10, row_step=40),
     r"point_step 10 is smaller than the extent of field 'z' \(offset 8 \+ 4 bytes = 12\)"),
    (_valid_cloud(fields=XYZ_F32[:2] + [('z', 8, F64, 1)]),
     "point_step 12 is smaller than the extent of field 'z'"),
    (_valid_cloud(row_step=47), r'row_step 47 is smaller than width \* point_step'),
    (_valid_cloud(width=5, row_step=60), 'data has 48 bytes.*need at least 60'),
    (_valid_cloud(height=2, width=2, row_step=30), 'data has 48 bytes.*need at least 54'),
    (_valid_cloud(data=array.array('B')), 'data has 0 bytes'),
])
def test_malformed_clouds_raise(msg, match):
    with pytest.raises(ConversionError, match=match):
        conv.pointcloud2_to_xyz(msg)


@pytest.mark.parametrize('dtype', [np.float32, np.float64])
@pytest.mark.parametrize('big_endian', [False, True])
@pytest.mark.parametrize('extra_fields', [False, True])
@pytest.mark.parametrize('layout', [
    dict(), dict(point_step_padding=3), dict(organised_width=5, row_padding=6),
    dict(organised_width=20)])
def test_builder_round_trip(dtype, big_endian, extra_fields, layout):
    rng = np.random.default_rng(4)
    pts = rng.uniform(-10, 10, size=(20, 3)).astype(dtype).astype(np.float64)
    pts[3] = [np.nan, 1.0, 2.0]
    msg = conv.xyz_to_pointcloud2(pts, 'lidar', Time(sec=3), dtype=dtype,
                                  big_endian=big_endian, extra_fields=extra_fields, **layout)
    assert msg.is_bigendian == big_endian and not msg.is_dense
    assert msg.height * msg.width == 20
    assert msg.row_step == msg.width * msg.point_step + layout.get('row_padding', 0)
    names = [f.name for f in msg.fields]
    assert names == (['intensity', 'x', 'y', 'z', 'ring'] if extra_fields else ['x', 'y', 'z'])
    if extra_fields:
        assert msg.fields[1].offset == 4 and msg.fields[4].datatype == PointField.UINT16
    msg = wire_round_trip(msg)
    np.testing.assert_array_equal(conv.pointcloud2_to_xyz(msg), np.delete(pts, 3, axis=0))


def test_builder_bytes_match_numpy_layout():
    pts = np.array([[1.0, 2.0, 3.0], [-4.5, 5.25, 1e3]])
    msg = conv.xyz_to_pointcloud2(pts, 'lidar', Time(), big_endian=True, point_step_padding=2)
    expected = b''.join(struct.pack('>fff', *p) + b'\0\0' for p in pts)
    assert bytes(msg.data) == expected
    assert msg.point_step == 14 and msg.row_step == 28


def test_builder_rejects_bad_input():
    with pytest.raises(ConversionError, match='shape'):
        conv.xyz_to_pointcloud2(np.zeros((4, 2)), 'f', Time())
    with pytest.raises(ConversionError, match='float32 or float64'):
        conv.xyz_to_pointcloud2(np.zeros((4, 3)), 'f', Time(), dtype=np.int32)
    with pytest.raises(ConversionError, match='does not divide'):
        conv.xyz_to_pointcloud2(np.zeros((4, 3)), 'f', Time(), organised_width=3)


def reference_xyz(msg):
    """Slow, obviously-correct decoder (struct.unpack_from per point) for valid clouds."""
    by_name = {f.name: f for f in msg.fields}
    endian = '>' if msg.is_bigendian else '<'
    data = bytes(msg.data)
    rows = []
    for r in range(msg.height):
        for c in range(msg.width):
            base = r * msg.row_step + c * msg.point_step
            p = [struct.unpack_from(endian + ('f' if by_name[a].datatype == F32 else 'd'),
                                    data, base + by_name[a].offset)[0] for a in 'xyz']
            if all(math.isfinite(v) for v in p):
                rows.append(p)
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


@st.composite
def random_clouds(draw):
    """(msg, valid): half are well-formed clouds (random layout), half anything at all."""
    valid = draw(st.booleans())
    height = draw(st.integers(1 if valid else 0, 4))
    width = draw(st.integers(1 if valid else 0, 6))
    fields, extent = [], 0
    for name in ['x', 'y', 'z']:
        if valid:
            datatype, count = draw(st.sampled_from([F32, F64])), 1
        else:
            datatype = draw(st.one_of(st.sampled_from([F32, F64]), st.integers(0, 10)))
            count = draw(st.one_of(st.just(1), st.integers(0, 3)))
        offset = draw(st.integers(0, 40))
        extent = max(extent, offset + (4 if datatype == F32 else 8))
        copies = 1 if valid else draw(st.sampled_from([1, 1, 1, 0, 2]))
        fields += [PointField(name=name, offset=offset, datatype=datatype, count=count)] * copies
    for name in draw(st.lists(st.sampled_from(['intensity', 'ring', 't', '']), max_size=3)):
        fields.append(PointField(name=name, offset=draw(st.integers(0, 60)),
                                 datatype=draw(st.integers(0, 10)),
                                 count=draw(st.integers(0, 4))))
    fields = draw(st.permutations(fields))
    if valid:
        point_step = extent + draw(st.integers(0, 8))
        row_step = width * point_step + draw(st.integers(0, 16))
        needed = (height - 1) * row_step + width * point_step
        size = draw(st.integers(needed, height * row_step + 8))
    else:
        point_step = draw(st.integers(0, 48))
        row_step = max(0, width * point_step + draw(st.integers(-8, 16)))
        size = max(0, height * row_step + draw(st.integers(-20, 20)))
    msg = PointCloud2()
    msg.fields = list(fields)
    msg.height, msg.width = height, width
    msg.point_step, msg.row_step = point_step, row_step
    msg.data = array.array('B', draw(st.binary(min_size=size, max_size=size)))
    msg.is_bigendian = draw(st.booleans())
    return msg, valid


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_clouds())
@pytest.mark.slow
def test_random_clouds_only_raise_conversion_error(msg_and_valid):
    msg, valid = msg_and_valid
    try:
        out = conv.pointcloud2_to_xyz(msg)
    except ConversionError as exc:
        assert not valid, f'well-formed cloud rejected: {exc}'
        assert str(exc)
        return
    assert out.dtype == np.float64 and out.ndim == 2 and out.shape[1] == 3
    assert out.shape[0] <= msg.height * msg.width
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out, reference_xyz(msg))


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


# --------------------------------------------------------------------------------------------
# Markers and diagnostics
# --------------------------------------------------------------------------------------------

def test_marker_array():
    rng = np.random.default_rng(7)
    means = rng.normal(size=(3, 3))
    rots = random_rotations(rng, 3)
    sigmas = rng.uniform(0.01, 0.5, size=(3, 3))
    path = rng.normal(size=(6, 3))
    arr = conv.make_marker_array('map', Time(sec=5), gaussian_means=means,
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
        conv.make_marker_array('map', Time(), gaussian_means=means)


def test_diagnostic_array():
    arr = conv.make_diagnostic_array('foci_planner', 1, 'slow solve',
                                     {'solve_time_s': 0.123456789012, 'ok': True, 'n': 3},
                                     Time(sec=9))
    arr = wire_round_trip(arr)
    assert isinstance(arr, DiagnosticArray) and arr.header.stamp.sec == 9
    (status,) = arr.status
    assert status.level == DiagnosticStatus.WARN and status.name == 'foci_planner'
    assert status.message == 'slow solve'
    assert [(kv.key, kv.value) for kv in status.values] == [
        ('solve_time_s', '0.123456789'), ('ok', 'true'), ('n', '3')]
    assert conv.make_diagnostic_array('x', DiagnosticStatus.ERROR, '', {}, Time()) \
        .status[0].level == DiagnosticStatus.ERROR
    with pytest.raises(ConversionError, match='level'):
        conv.make_diagnostic_array('x', 7, '', {}, Time())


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
