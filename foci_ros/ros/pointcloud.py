"""``sensor_msgs/PointCloud2`` <-> numpy: the LiDAR scans in, the map cloud out.

``sensor_msgs_py`` is not on PyPI, so the decoding is done here with a numpy structured dtype
built from ``msg.fields`` (any offsets, float32/float64 x/y/z, ``point_step`` padding,
``row_step`` row padding, big-endian data, organised clouds). Points are ``(N, 3)`` float64
metres in the message's frame. Invalid input raises
:class:`foci_ros.ros.conversions.ConversionError`.
"""

from __future__ import annotations

import array
from typing import Any, Optional

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from .conversions import ConversionError, StampLike, make_header

__all__ = ['pointcloud2_to_xyz', 'xyz_to_pointcloud2', 'decimate_indices', 'make_map_cloud']

_XYZ_FORMATS = {PointField.FLOAT32: 'f4', PointField.FLOAT64: 'f8'}
_DATATYPE_NAMES = {
    PointField.INT8: 'INT8', PointField.UINT8: 'UINT8', PointField.INT16: 'INT16',
    PointField.UINT16: 'UINT16', PointField.INT32: 'INT32', PointField.UINT32: 'UINT32',
    PointField.FLOAT32: 'FLOAT32', PointField.FLOAT64: 'FLOAT64',
}


def _as_uint8(data: Any) -> np.ndarray:
    """Zero-copy uint8 view of ``msg.data`` (array.array('B') from rclpy, bytes, memoryview)."""
    try:
        return np.frombuffer(memoryview(data).cast('B'), dtype=np.uint8)
    except TypeError:
        pass
    try:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConversionError(f'PointCloud2 data is not a byte sequence: {exc}') from None


def pointcloud2_to_xyz(msg: PointCloud2) -> np.ndarray:
    """``sensor_msgs/PointCloud2`` -> ``(N, 3)`` float64 xyz in ``msg.header.frame_id``.

    Layout rules (those of REP/sensor_msgs): point ``(r, c)`` starts at byte
    ``r * row_step + c * point_step``; fields ``x``, ``y``, ``z`` are FLOAT32 or FLOAT64 with
    ``count == 1`` at any offset inside ``point_step``; all other fields are ignored; byte order
    follows ``is_bigendian``; rows may carry padding (``row_step > width * point_step``) and the
    last row's padding may be missing from ``data``. Points with any non-finite coordinate are
    dropped (so ``N <= height * width``); order is row-major.

    An empty cloud (``height * width == 0``) returns an empty ``(0, 3)`` array without looking at
    the fields: "no points" is a valid sensor reading, not an error.

    Raises :class:`ConversionError` for a missing or duplicated x/y/z field, an unsupported
    x/y/z datatype, ``count != 1``, ``point_step`` smaller than a field's extent,
    ``row_step < width * point_step``, or ``data`` too short for ``height`` rows.
    """
    height, width = int(msg.height), int(msg.width)
    if height * width == 0:
        return np.empty((0, 3), dtype=np.float64)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    names = [f.name for f in msg.fields]
    order = '>' if msg.is_bigendian else '<'
    formats, offsets = [], []
    for axis in ('x', 'y', 'z'):
        found = [f for f in msg.fields if f.name == axis]
        if not found:
            raise ConversionError(f"PointCloud2 has no '{axis}' field (fields: {names})")
        if len(found) > 1:
            raise ConversionError(f"PointCloud2 has {len(found)} fields named '{axis}'")
        field = found[0]
        datatype = int(field.datatype)
        if datatype not in _XYZ_FORMATS:
            kind = _DATATYPE_NAMES.get(datatype, 'unknown')
            raise ConversionError(
                f"PointCloud2 field '{axis}' has unsupported datatype {datatype} ({kind}); "
                'x/y/z must be FLOAT32 (7) or FLOAT64 (8)')
        if int(field.count) != 1:
            raise ConversionError(
                f"PointCloud2 field '{axis}' has count {field.count}; x/y/z need count 1")
        size = 4 if datatype == PointField.FLOAT32 else 8
        offset = int(field.offset)
        if offset + size > point_step:
            raise ConversionError(
                f'PointCloud2 point_step {point_step} is smaller than the extent of field '
                f"'{axis}' (offset {offset} + {size} bytes = {offset + size})")
        formats.append(order + _XYZ_FORMATS[datatype])
        offsets.append(offset)
    if row_step < width * point_step:
        raise ConversionError(
            f'PointCloud2 row_step {row_step} is smaller than width * point_step '
            f'({width} * {point_step} = {width * point_step})')
    data = _as_uint8(msg.data)
    needed = (height - 1) * row_step + width * point_step
    if data.size < needed:
        raise ConversionError(
            f'PointCloud2 data has {data.size} bytes; {height} row(s) of row_step {row_step} '
            f'with width * point_step = {width * point_step} need at least {needed} '
            f'(height * row_step = {height * row_step})')
    dtype = np.dtype({'names': ['x', 'y', 'z'], 'formats': formats, 'offsets': offsets,
                      'itemsize': point_step})
    points = np.ndarray(shape=(height, width), dtype=dtype, buffer=data, offset=0,
                        strides=(row_step, point_step))
    xyz = np.empty((height, width, 3), dtype=np.float64)
    with np.errstate(invalid='ignore', over='ignore'):  # signalling NaNs in random bytes
        xyz[..., 0] = points['x']
        xyz[..., 1] = points['y']
        xyz[..., 2] = points['z']
    xyz = xyz.reshape(-1, 3)
    return xyz[np.isfinite(xyz).all(axis=1)]


def xyz_to_pointcloud2(points: Any, frame_id: str, stamp: StampLike, *,
                       dtype: Any = np.float32, big_endian: bool = False,
                       extra_fields: bool = False, point_step_padding: int = 0,
                       organised_width: Optional[int] = None,
                       row_padding: int = 0) -> PointCloud2:
    """Build a ``PointCloud2`` from ``(N, 3)`` xyz (used by tests and the demo).

    * ``dtype``: float32 (FLOAT32) or float64 (FLOAT64) for x/y/z.
    * ``extra_fields``: add ``intensity`` (FLOAT32, the point's range, at offset 0, so x/y/z
      start at offset 4) and ``ring`` (UINT16, ``index % 16``, after z), like a LiDAR driver.
    * ``point_step_padding``: unused bytes appended to every point.
    * ``organised_width``: ``height = N / organised_width`` rows (``N`` must divide); default
      is an unorganised cloud (``height = 1``).
    * ``row_padding``: unused bytes appended to every row (``row_step = width * point_step +
      row_padding``).
    * ``big_endian``: big-endian data with ``is_bigendian = True``.

    Padding bytes are zero. Non-finite points are written as given (``is_dense`` is False then).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConversionError(f'points must have shape (N, 3), got {pts.shape}')
    np_dtype = np.dtype(dtype)
    if np_dtype == np.float32:
        datatype, size = PointField.FLOAT32, 4
    elif np_dtype == np.float64:
        datatype, size = PointField.FLOAT64, 8
    else:
        raise ConversionError(f'dtype must be float32 or float64, got {np_dtype}')
    if point_step_padding < 0 or row_padding < 0:
        raise ConversionError('padding must be non-negative')
    order = '>' if big_endian else '<'
    n = pts.shape[0]

    layout = []  # (name, datatype, numpy format, offset)
    offset = 0
    if extra_fields:
        layout.append(('intensity', PointField.FLOAT32, 'f4', offset))
        offset += 4
    for axis in ('x', 'y', 'z'):
        layout.append((axis, datatype, _XYZ_FORMATS[datatype], offset))
        offset += size
    if extra_fields:
        layout.append(('ring', PointField.UINT16, 'u2', offset))
        offset += 2
    point_step = offset + int(point_step_padding)

    if organised_width is None:
        height, width = 1, n
    else:
        width = int(organised_width)
        if width <= 0 or n % width != 0:
            raise ConversionError(f'organised_width {organised_width} does not divide N = {n}')
        height = n // width
    row_step = width * point_step + int(row_padding)

    struct = np.zeros(n, dtype=np.dtype({
        'names': [name for name, _, _, _ in layout],
        'formats': [order + fmt for _, _, fmt, _ in layout],
        'offsets': [off for _, _, _, off in layout],
        'itemsize': point_step,
    }))
    struct['x'], struct['y'], struct['z'] = pts[:, 0], pts[:, 1], pts[:, 2]
    if extra_fields:
        with np.errstate(invalid='ignore', over='ignore'):
            struct['intensity'] = np.linalg.norm(pts, axis=1)
        struct['ring'] = np.arange(n) % 16
    raw = np.zeros((height, row_step), dtype=np.uint8)
    raw[:, :width * point_step] = struct.view(np.uint8).reshape(height, width * point_step)

    msg = PointCloud2()
    msg.header = make_header(frame_id, stamp)
    msg.height, msg.width = int(height), int(width)
    msg.fields = [PointField(name=name, offset=int(off), datatype=int(dt), count=1)
                  for name, dt, _, off in layout]
    msg.is_bigendian = bool(big_endian)
    msg.point_step = int(point_step)
    msg.row_step = int(row_step)
    msg.data = array.array('B', raw.tobytes())
    msg.is_dense = bool(np.isfinite(pts).all())
    return msg


def decimate_indices(n: int, max_points: int) -> np.ndarray:
    """Indices of at most ``max_points`` of ``n`` items, evenly strided (deterministic).

    ``max_points <= 0`` or ``>= n`` keeps all ``n``. Returns ``(M,)`` int64, increasing.
    """
    if n < 0:
        raise ConversionError(f'n must be >= 0, got {n}')
    if max_points <= 0 or max_points >= n:
        return np.arange(n, dtype=np.int64)
    return np.unique(np.floor(np.arange(max_points) * (n / max_points)).astype(np.int64))


def make_map_cloud(means: Any, opacities: Any, frame_id: str, stamp: StampLike, *,
                   max_points: int = 0) -> PointCloud2:
    """``PointCloud2`` of Gaussian means with their opacity, for RViz (``map_cloud``).

    ``means``: ``(N, 3)`` metres in ``frame_id``; ``opacities``: ``(N,)`` in [0, 1]. Fields
    ``x, y, z, opacity`` (FLOAT32, little-endian, 16-byte points, unorganised). At most
    ``max_points`` points (evenly strided by :func:`decimate_indices`; 0 = all). Non-finite
    means are dropped (``is_dense`` is then True for what is sent).
    """
    m = np.asarray(means, dtype=np.float64)
    o = np.asarray(opacities, dtype=np.float64).reshape(-1)
    if m.ndim != 2 or m.shape[1] != 3:
        raise ConversionError(f'means must have shape (N, 3), got {m.shape}')
    if o.shape[0] != m.shape[0]:
        raise ConversionError(f'{o.shape[0]} opacities for {m.shape[0]} means')
    keep = np.isfinite(m).all(axis=1) & np.isfinite(o)
    m, o = m[keep], o[keep]
    idx = decimate_indices(len(m), max_points)
    data = np.empty(len(idx), dtype=np.dtype({'names': ['x', 'y', 'z', 'opacity'],
                                              'formats': ['<f4'] * 4,
                                              'offsets': [0, 4, 8, 12], 'itemsize': 16}))
    data['x'], data['y'], data['z'] = m[idx, 0], m[idx, 1], m[idx, 2]
    data['opacity'] = o[idx]
    msg = PointCloud2()
    msg.header = make_header(frame_id, stamp)
    msg.height = 1
    msg.width = int(len(idx))
    msg.fields = [PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, name in enumerate(('x', 'y', 'z', 'opacity'))]
    msg.is_bigendian = False
    msg.point_step = 16
    msg.row_step = 16 * int(len(idx))
    msg.data = data.tobytes()
    msg.is_dense = True
    return msg
