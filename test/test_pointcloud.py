"""Tests of foci_ros.ros.pointcloud: PointCloud2 layouts byte for byte (no ROS context needed)."""

import array
import math
import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import PointCloud2, PointField

from conftest import wire_round_trip
from foci_ros.ros import pointcloud as pc
from foci_ros.ros.conversions import ConversionError

F32, F64 = PointField.FLOAT32, PointField.FLOAT64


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
    out = pc.pointcloud2_to_xyz(msg)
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
    np.testing.assert_array_equal(pc.pointcloud2_to_xyz(msg), xyz_of(records))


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
    out = pc.pointcloud2_to_xyz(msg)
    np.testing.assert_array_equal(out, xyz_of(records))  # row-major order


def test_non_finite_points_dropped():
    dtype = np.dtype({'names': ['x', 'y', 'z'], 'formats': ['<f4'] * 3,
                      'offsets': [0, 4, 8], 'itemsize': 12})
    values = np.array([[1, 2, 3], [np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf],
                       [4, 5, 6], [np.nan, np.nan, np.nan]])
    records = np.zeros(len(values), dtype)
    records['x'], records['y'], records['z'] = values.T
    msg = cloud_msg([('x', 0, F32, 1), ('y', 4, F32, 1), ('z', 8, F32, 1)], 12, records)
    out = pc.pointcloud2_to_xyz(msg)
    np.testing.assert_array_equal(out, [[1, 2, 3], [4, 5, 6]])
    assert np.isfinite(out).all()


def test_empty_cloud_is_empty_array():
    out = pc.pointcloud2_to_xyz(PointCloud2())  # no fields, no points
    assert out.shape == (0, 3) and out.dtype == np.float64
    msg = pc.xyz_to_pointcloud2(np.zeros((0, 3)), 'lidar', Time())
    assert pc.pointcloud2_to_xyz(msg).shape == (0, 3)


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
        pc.pointcloud2_to_xyz(msg)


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
    msg = pc.xyz_to_pointcloud2(pts, 'lidar', Time(sec=3), dtype=dtype,
                                  big_endian=big_endian, extra_fields=extra_fields, **layout)
    assert msg.is_bigendian == big_endian and not msg.is_dense
    assert msg.height * msg.width == 20
    assert msg.row_step == msg.width * msg.point_step + layout.get('row_padding', 0)
    names = [f.name for f in msg.fields]
    assert names == (['intensity', 'x', 'y', 'z', 'ring'] if extra_fields else ['x', 'y', 'z'])
    if extra_fields:
        assert msg.fields[1].offset == 4 and msg.fields[4].datatype == PointField.UINT16
    msg = wire_round_trip(msg)
    np.testing.assert_array_equal(pc.pointcloud2_to_xyz(msg), np.delete(pts, 3, axis=0))


def test_builder_bytes_match_numpy_layout():
    pts = np.array([[1.0, 2.0, 3.0], [-4.5, 5.25, 1e3]])
    msg = pc.xyz_to_pointcloud2(pts, 'lidar', Time(), big_endian=True, point_step_padding=2)
    expected = b''.join(struct.pack('>fff', *p) + b'\0\0' for p in pts)
    assert bytes(msg.data) == expected
    assert msg.point_step == 14 and msg.row_step == 28


def test_builder_rejects_bad_input():
    with pytest.raises(ConversionError, match='shape'):
        pc.xyz_to_pointcloud2(np.zeros((4, 2)), 'f', Time())
    with pytest.raises(ConversionError, match='float32 or float64'):
        pc.xyz_to_pointcloud2(np.zeros((4, 3)), 'f', Time(), dtype=np.int32)
    with pytest.raises(ConversionError, match='does not divide'):
        pc.xyz_to_pointcloud2(np.zeros((4, 3)), 'f', Time(), organised_width=3)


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
        out = pc.pointcloud2_to_xyz(msg)
    except ConversionError as exc:
        assert not valid, f'well-formed cloud rejected: {exc}'
        assert str(exc)
        return
    assert out.dtype == np.float64 and out.ndim == 2 and out.shape[1] == 3
    assert out.shape[0] <= msg.height * msg.width
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out, reference_xyz(msg))
