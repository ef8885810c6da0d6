"""Translation between ROS 2 messages and numpy arrays.

This module is pure: it imports message types only (no rclpy node, no executor), so it can be
used and tested without a ROS context. Everything the planning core needs crosses the ROS
boundary here:

* poses: ``PoseStamped`` / ``PoseWithCovarianceStamped`` -> ``(4,)`` array ``[x, y, z, yaw]``
  (metres, radians, in the message's frame); and back to ``PoseWithCovarianceStamped`` and
  ``nav_msgs/Odometry``;
* trajectories: ``(P, 5)`` array ``[t, x, y, z, yaw]`` -> ``nav_msgs/Path``;
* point clouds: ``sensor_msgs/PointCloud2`` <-> ``(N, 3)`` float64 xyz. ``sensor_msgs_py`` is not
  on PyPI, so the decoding is done here with a numpy structured dtype built from ``msg.fields``
  (any offsets, float32/float64 x/y/z, ``point_step`` padding, ``row_step`` row padding,
  big-endian data, organised clouds);
* RViz output: ``visualization_msgs/MarkerArray`` for Gaussians (ellipsoids) and paths;
* health: ``diagnostic_msgs/DiagnosticArray``.

Invalid input raises :class:`ConversionError` (a ``ValueError``) with a message that says what is
wrong; nothing here raises anything else for malformed messages.

A note on message fields: with ``ROS_PYTHON_CHECK_FIELDS`` unset (the Jazzy default), rclpy
messages do not type-check assignments, and serialising an ``int`` or ``numpy.float32`` stored in
a ``float64`` field silently sends garbage (a numpy integer in an integer field raises
``SystemError`` on publish). Every builder below therefore converts to plain ``float`` / ``int``
before assigning.
"""

from __future__ import annotations

import array
import math
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseStamped,
    PoseWithCovarianceStamped,
    Quaternion,
    Vector3,
)
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ..geometry import nearest_rotation, quat_to_rotmat, rotmat_to_quat

__all__ = [
    'ConversionError',
    'time_to_ns',
    'time_to_seconds',
    'ns_to_time',
    'add_seconds',
    'yaw_to_quaternion',
    'quaternion_to_yaw',
    'quaternion_to_rotation_matrix',
    'rotation_matrix_to_quaternion',
    'pose_to_array',
    'pose_stamped_to_array',
    'pose_with_cov_to_array',
    'pose_with_cov_covariance',
    'make_pose_stamped',
    'make_pose_with_cov',
    'make_odometry',
    'make_path',
    'pointcloud2_to_xyz',
    'xyz_to_pointcloud2',
    'gaussian_markers',
    'path_marker',
    'delete_all_marker',
    'make_marker_array',
    'make_diagnostic_array',
    'stamp_key',
    'goal_to_array',
    'make_empty_path',
    'decimate_indices',
    'make_map_cloud',
    'seconds_to_duration',
]

# Quaternions with a smaller norm carry no orientation (RViz and Nav2 send unit quaternions).
_MIN_QUATERNION_NORM = 1e-6
_NS_PER_S = 1_000_000_000
_INT32_MAX = 2**31 - 1

StampLike = Union[Time, float, int, Any]  # Time msg, seconds, or anything with .to_msg()
ColorLike = Union[Sequence[float], np.ndarray]


class ConversionError(ValueError):
    """A message (or array) cannot be translated; the text says why."""


# --------------------------------------------------------------------------------------------
# Time
# --------------------------------------------------------------------------------------------

def _to_time_msg(stamp: StampLike) -> Time:
    """Accept a ``builtin_interfaces/Time``, an ``rclpy.time.Time`` or seconds (float/int)."""
    if isinstance(stamp, Time):
        return Time(sec=int(stamp.sec), nanosec=int(stamp.nanosec))
    to_msg = getattr(stamp, 'to_msg', None)
    if callable(to_msg):
        msg = to_msg()
        return Time(sec=int(msg.sec), nanosec=int(msg.nanosec))
    if isinstance(stamp, (int, float, np.integer, np.floating)) and not isinstance(stamp, bool):
        seconds = float(stamp)
        if not math.isfinite(seconds):
            raise ConversionError(f'stamp must be finite, got {seconds!r}')
        return ns_to_time(int(round(seconds * _NS_PER_S)))
    raise ConversionError(f'cannot interpret {type(stamp).__name__} as a stamp')


def time_to_ns(stamp: StampLike) -> int:
    """Nanoseconds since the epoch of a stamp."""
    t = _to_time_msg(stamp)
    return int(t.sec) * _NS_PER_S + int(t.nanosec)


def time_to_seconds(stamp: StampLike) -> float:
    """Seconds (float) of a stamp."""
    return time_to_ns(stamp) / _NS_PER_S


def ns_to_time(ns: int) -> Time:
    """``builtin_interfaces/Time`` from integer nanoseconds (must fit ROS's int32 seconds)."""
    ns = int(ns)
    if ns < 0:
        raise ConversionError(f'stamp would be negative ({ns} ns)')
    sec, nanosec = divmod(ns, _NS_PER_S)
    if sec > _INT32_MAX:
        raise ConversionError(f'stamp {sec} s does not fit builtin_interfaces/Time (int32 sec)')
    return Time(sec=int(sec), nanosec=int(nanosec))


def add_seconds(stamp: StampLike, seconds: float) -> Time:
    """``stamp + seconds`` as a new ``builtin_interfaces/Time`` (nanosecond rounding)."""
    seconds = float(seconds)
    if not math.isfinite(seconds):
        raise ConversionError(f'time offset must be finite, got {seconds!r}')
    return ns_to_time(time_to_ns(stamp) + int(round(seconds * _NS_PER_S)))


def _header(frame_id: str, stamp: StampLike) -> Header:
    return Header(stamp=_to_time_msg(stamp), frame_id=str(frame_id))


# --------------------------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------------------------

def yaw_to_quaternion(yaw: float) -> Tuple[float, float, float, float]:
    """Quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` radians about +z."""
    yaw = float(yaw)
    if not math.isfinite(yaw):
        raise ConversionError(f'yaw must be finite, got {yaw!r}')
    half = 0.5 * yaw
    return (0.0, 0.0, math.sin(half), math.cos(half))


def _unit_quaternion(x: float, y: float, z: float, w: float) -> Tuple[float, float, float, float]:
    """Normalised quaternion; ConversionError for non-finite components or a near-zero norm."""
    q = np.array([x, y, z, w], dtype=np.float64)
    if not np.isfinite(q).all():
        raise ConversionError(f'quaternion has non-finite components: {q.tolist()}')
    norm = float(np.linalg.norm(q))
    if norm < _MIN_QUATERNION_NORM:
        raise ConversionError(f'quaternion norm {norm:.3g} is too close to zero')
    x, y, z, w = (q / norm).tolist()
    return x, y, z, w


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about +z, ZYX convention) in ``(-pi, pi]`` of a quaternion.

    The quaternion need not be unit: the formula is homogeneous, so it equals the yaw of the
    normalised quaternion. Raises :class:`ConversionError` (a ``ValueError``) for non-finite
    components or a norm below 1e-6.
    """
    x, y, z, w = _unit_quaternion(x, y, z, w)
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def quaternion_to_rotation_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion (normalised first; same errors as above)."""
    x, y, z, w = _unit_quaternion(x, y, z, w)
    return quat_to_rotmat(np.array([w, x, y, z]))


def rotation_matrix_to_quaternion(matrices: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` as ``(x, y, z, w)`` with ``w >= 0`` of ``(..., 3, 3)`` rotations.

    Input is projected onto SO(3) first (:func:`foci_ros.geometry.nearest_rotation`), so slightly
    non-orthonormal matrices and reflections are accepted; the quaternion is
    :func:`foci_ros.geometry.rotmat_to_quat`'s, reordered for ROS messages.
    """
    m = np.asarray(matrices, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ConversionError(f'rotation matrices must have shape (..., 3, 3), got {m.shape}')
    if not np.isfinite(m).all():
        raise ConversionError('rotation matrices contain non-finite values')
    if m.size == 0:
        return np.zeros(m.shape[:-2] + (4,))
    return rotmat_to_quat(nearest_rotation(m))[..., [1, 2, 3, 0]]


def _quaternion_msg(x: float, y: float, z: float, w: float) -> Quaternion:
    return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


# --------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------

def pose_to_array(pose: Pose) -> np.ndarray:
    """``geometry_msgs/Pose`` -> ``(4,)`` float64 ``[x, y, z, yaw]``.

    Roll and pitch are discarded (goals and localisation poses of a legged base are planar in
    orientation). Non-unit quaternions are normalised; non-finite values or a (near) zero
    quaternion raise :class:`ConversionError`.
    """
    p, q = pose.position, pose.orientation
    try:
        values = np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConversionError(f'pose has non-numeric fields: {exc}') from None
    if not np.isfinite(values[:3]).all():
        raise ConversionError(f'pose position has non-finite values: {values[:3].tolist()}')
    try:
        yaw = quaternion_to_yaw(*values[3:])
    except ConversionError as exc:
        raise ConversionError(f'pose orientation: {exc}') from None
    return np.array([values[0], values[1], values[2], yaw])


def pose_stamped_to_array(msg: PoseStamped) -> np.ndarray:
    """``PoseStamped`` -> ``(4,)`` ``[x, y, z, yaw]`` in ``msg.header.frame_id``.

    See :func:`pose_to_array` for the rules.
    """
    return pose_to_array(msg.pose)


def pose_with_cov_to_array(msg: PoseWithCovarianceStamped) -> np.ndarray:
    """``PoseWithCovarianceStamped`` -> ``(4,)`` ``[x, y, z, yaw]`` (same rules as poses)."""
    return pose_to_array(msg.pose.pose)


def pose_with_cov_covariance(msg: PoseWithCovarianceStamped) -> np.ndarray:
    """The ``(6, 6)`` covariance (x, y, z, rot x, rot y, rot z; row-major in the message)."""
    cov = np.asarray(msg.pose.covariance, dtype=np.float64)
    if cov.size != 36:
        raise ConversionError(f'covariance must have 36 entries, got {cov.size}')
    if not np.isfinite(cov).all():
        raise ConversionError('covariance has non-finite values')
    return cov.reshape(6, 6)


def _pose_msg(x: float, y: float, z: float, yaw: float) -> Pose:
    values = np.array([x, y, z, yaw], dtype=np.float64)
    if not np.isfinite(values).all():
        raise ConversionError(f'pose must be finite, got {values.tolist()}')
    pose = Pose()
    pose.position = Point(x=float(values[0]), y=float(values[1]), z=float(values[2]))
    pose.orientation = _quaternion_msg(*yaw_to_quaternion(values[3]))
    return pose


def _covariance_list(cov: Optional[Any], what: str) -> list:
    if cov is None:
        return [0.0] * 36
    c = np.asarray(cov, dtype=np.float64)
    if c.shape not in ((6, 6), (36,)):
        raise ConversionError(f'{what} must have shape (6, 6) or (36,), got {c.shape}')
    if not np.isfinite(c).all():
        raise ConversionError(f'{what} has non-finite values')
    return [float(v) for v in c.reshape(36)]


def make_pose_stamped(x: float, y: float, z: float, yaw: float, frame_id: str,
                      stamp: StampLike) -> PoseStamped:
    """``PoseStamped`` with a yaw-only orientation."""
    return PoseStamped(header=_header(frame_id, stamp), pose=_pose_msg(x, y, z, yaw))


def make_pose_with_cov(x: float, y: float, z: float, yaw: float, cov6x6: Any, frame_id: str,
                       stamp: StampLike) -> PoseWithCovarianceStamped:
    """``PoseWithCovarianceStamped``; ``cov6x6`` is (6, 6) or (36,) over (x, y, z, rx, ry, rz)."""
    msg = PoseWithCovarianceStamped()
    msg.header = _header(frame_id, stamp)
    msg.pose.pose = _pose_msg(x, y, z, yaw)
    msg.pose.covariance = _covariance_list(cov6x6, 'cov6x6')
    return msg


def make_odometry(x: float, y: float, z: float, yaw: float, cov6x6: Any, frame_id: str,
                  stamp: StampLike, child_frame_id: str, *,
                  twist: Optional[Sequence[float]] = None,
                  twist_cov6x6: Any = None) -> Odometry:
    """``nav_msgs/Odometry``: pose of ``child_frame_id`` in ``frame_id``.

    ``cov6x6`` may be None (zeros). ``twist`` is ``(vx, vy, vz, wx, wy, wz)`` in the child frame
    (default zeros), with optional ``twist_cov6x6``.
    """
    msg = Odometry()
    msg.header = _header(frame_id, stamp)
    msg.child_frame_id = str(child_frame_id)
    msg.pose.pose = _pose_msg(x, y, z, yaw)
    msg.pose.covariance = _covariance_list(cov6x6, 'cov6x6')
    tw = np.zeros(6) if twist is None else np.asarray(twist, dtype=np.float64)
    if tw.shape != (6,) or not np.isfinite(tw).all():
        raise ConversionError(f'twist must be 6 finite values, got {np.asarray(twist).tolist()}')
    msg.twist.twist.linear = Vector3(x=float(tw[0]), y=float(tw[1]), z=float(tw[2]))
    msg.twist.twist.angular = Vector3(x=float(tw[3]), y=float(tw[4]), z=float(tw[5]))
    msg.twist.covariance = _covariance_list(twist_cov6x6, 'twist_cov6x6')
    return msg


def make_transform(matrix: Any, frame_id: str, child_frame_id: str, stamp: StampLike):
    """``geometry_msgs/TransformStamped`` from a (4, 4) homogeneous transform (parent <- child)."""
    from geometry_msgs.msg import TransformStamped
    t = np.asarray(matrix, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise ConversionError(f'transform must be a finite (4, 4) matrix, got shape {t.shape}')
    q = rotation_matrix_to_quaternion(t[None, :3, :3])[0]
    msg = TransformStamped()
    msg.header = _header(frame_id, stamp)
    msg.child_frame_id = str(child_frame_id)
    msg.transform.translation = Vector3(x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3]))
    msg.transform.rotation = _quaternion_msg(*q)
    return msg


def _pose_to_matrix(position, orientation, what: str) -> np.ndarray:
    """(4, 4) transform from a Point/Vector3 and a Quaternion message; ConversionError if bad."""
    p = np.array([position.x, position.y, position.z], dtype=np.float64)
    if not np.isfinite(p).all():
        raise ConversionError(f'{what}: position has non-finite components: {p.tolist()}')
    try:
        R = quaternion_to_rotation_matrix(orientation.x, orientation.y, orientation.z, orientation.w)
    except ConversionError as exc:
        raise ConversionError(f'{what}: {exc}') from None
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def odometry_to_pose_twist(msg: Odometry) -> Tuple[float, np.ndarray, np.ndarray]:
    """``nav_msgs/Odometry`` -> ``(stamp seconds, T_frame_child (4, 4), twist (6,))``.

    The pose is ``child_frame_id`` (the robot base) in ``header.frame_id`` (``odom``) with the
    full 3D rotation; the twist ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s) is in the child frame,
    as REP 105 / nav_msgs define it. Raises :class:`ConversionError` on non-finite values or a
    zero quaternion.
    """
    T = _pose_to_matrix(msg.pose.pose.position, msg.pose.pose.orientation, 'odometry pose')
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    tw = np.array([lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], dtype=np.float64)
    if not np.isfinite(tw).all():
        raise ConversionError(f'odometry twist has non-finite components: {tw.tolist()}')
    return time_to_seconds(msg.header.stamp), T, tw


def transform_to_matrix(msg) -> np.ndarray:
    """``geometry_msgs/TransformStamped`` (or ``Transform``) -> (4, 4) parent <- child transform."""
    tr = getattr(msg, 'transform', msg)
    return _pose_to_matrix(tr.translation, tr.rotation, 'transform')


def make_path(poses: Any, frame_id: str, stamp: StampLike) -> Path:
    """``nav_msgs/Path`` from a ``(P, 5)`` array of ``[t, x, y, z, yaw]`` rows.

    ``t`` is seconds relative to ``stamp`` and must be non-decreasing; pose ``i`` is stamped
    ``stamp + t_i`` (so stamps increase along the path, as Nav2 controllers expect) and carries
    ``frame_id``. The Path header gets ``stamp`` and ``frame_id``. ``P = 0`` gives an empty path.
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 5:
        raise ConversionError(f'poses must have shape (P, 5) [t, x, y, z, yaw], got {arr.shape}')
    if not np.isfinite(arr).all():
        raise ConversionError('poses contain non-finite values')
    if arr.shape[0] > 1 and np.any(np.diff(arr[:, 0]) < 0.0):
        raise ConversionError('pose times t must be non-decreasing')
    header = _header(frame_id, stamp)
    base_ns = time_to_ns(header.stamp)
    path = Path(header=header)
    out = []
    for t, x, y, z, yaw in arr.tolist():
        ps = PoseStamped()
        ps.header = Header(stamp=ns_to_time(base_ns + int(round(t * _NS_PER_S))),
                           frame_id=header.frame_id)
        ps.pose.position = Point(x=x, y=y, z=z)
        ps.pose.orientation = _quaternion_msg(*yaw_to_quaternion(yaw))
        out.append(ps)
    path.poses = out
    return path


# --------------------------------------------------------------------------------------------
# PointCloud2
# --------------------------------------------------------------------------------------------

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
    msg.header = _header(frame_id, stamp)
    msg.height, msg.width = int(height), int(width)
    msg.fields = [PointField(name=name, offset=int(off), datatype=int(dt), count=1)
                  for name, dt, _, off in layout]
    msg.is_bigendian = bool(big_endian)
    msg.point_step = int(point_step)
    msg.row_step = int(row_step)
    msg.data = array.array('B', raw.tobytes())
    msg.is_dense = bool(np.isfinite(pts).all())
    return msg


# --------------------------------------------------------------------------------------------
# Markers (RViz)
# --------------------------------------------------------------------------------------------

DEFAULT_GAUSSIAN_COLOR = (0.2, 0.5, 0.9, 0.35)
DEFAULT_PATH_COLOR = (0.1, 0.9, 0.2, 1.0)
_MIN_MARKER_DIAMETER = 1e-3  # RViz warns about zero scales


def _color_msg(rgba: Sequence[float]) -> ColorRGBA:
    r, g, b, a = (float(v) for v in np.clip(np.asarray(rgba, dtype=np.float64), 0.0, 1.0))
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _check_color(color: ColorLike, n: int) -> np.ndarray:
    c = np.asarray(color, dtype=np.float64)
    if c.shape == (4,):
        c = np.broadcast_to(c, (n, 4))
    if c.shape != (n, 4) or not np.isfinite(c).all():
        raise ConversionError(f'colour must be (4,) or ({n}, 4) finite RGBA, got {c.shape}')
    return c


def delete_all_marker(frame_id: str, stamp: StampLike, ns: str = '') -> Marker:
    """A DELETEALL marker (empty ``ns``: clears every marker of the display)."""
    marker = Marker(header=_header(frame_id, stamp), ns=str(ns), id=0)
    marker.action = Marker.DELETEALL
    return marker


def gaussian_markers(means: Any, rotations: Any, sigmas: Any, frame_id: str, stamp: StampLike,
                     *, ns: str = 'gaussians', start_id: int = 0, n_sigma: float = 2.0,
                     color: ColorLike = DEFAULT_GAUSSIAN_COLOR) -> list:
    """One SPHERE marker per Gaussian, drawn as its ``n_sigma`` ellipsoid.

    ``means`` (N, 3) metres, ``rotations`` (N, 3, 3) whose columns are the principal axes
    (world-from-Gaussian), ``sigmas`` (N, 3) standard deviations along those axes (metres).
    Marker scale is a diameter, so ``scale = 2 * n_sigma * sigma`` (default 2-sigma ellipsoid,
    i.e. ``4 * sigma``), floored at 1 mm. ``color`` is one RGBA or (N, 4).
    """
    mu = np.asarray(means, dtype=np.float64)
    rot = np.asarray(rotations, dtype=np.float64)
    sig = np.asarray(sigmas, dtype=np.float64)
    if mu.ndim != 2 or mu.shape[1] != 3:
        raise ConversionError(f'means must have shape (N, 3), got {mu.shape}')
    n = mu.shape[0]
    if rot.shape != (n, 3, 3):
        raise ConversionError(f'rotations must have shape ({n}, 3, 3), got {rot.shape}')
    if sig.shape != (n, 3):
        raise ConversionError(f'sigmas must have shape ({n}, 3), got {sig.shape}')
    if not (np.isfinite(mu).all() and np.isfinite(sig).all()) or np.any(sig < 0.0):
        raise ConversionError('means and sigmas must be finite (sigmas >= 0)')
    n_sigma = float(n_sigma)
    if not (math.isfinite(n_sigma) and n_sigma > 0.0):
        raise ConversionError(f'n_sigma must be positive, got {n_sigma}')
    colors = _check_color(color, n)
    quats = rotation_matrix_to_quaternion(rot) if n else np.zeros((0, 4))
    diam = np.maximum(2.0 * n_sigma * sig, _MIN_MARKER_DIAMETER)
    header = _header(frame_id, stamp)
    markers = []
    for i in range(n):
        m = Marker(header=Header(stamp=header.stamp, frame_id=header.frame_id),
                   ns=str(ns), id=int(start_id) + i)
        m.type = Marker.SPHERE
        m.action = Marker.ADD
        m.pose.position = Point(x=float(mu[i, 0]), y=float(mu[i, 1]), z=float(mu[i, 2]))
        m.pose.orientation = _quaternion_msg(*quats[i])
        m.scale = Vector3(x=float(diam[i, 0]), y=float(diam[i, 1]), z=float(diam[i, 2]))
        m.color = _color_msg(colors[i])
        markers.append(m)
    return markers


def path_marker(xyz: Any, frame_id: str, stamp: StampLike, *, ns: str = 'path',
                marker_id: int = 0, width: float = 0.05,
                color: ColorLike = DEFAULT_PATH_COLOR) -> Marker:
    """A LINE_STRIP through ``xyz`` (P, 3) metres; ``width`` is the line width in metres."""
    pts = np.asarray(xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConversionError(f'path points must have shape (P, 3), got {pts.shape}')
    if not np.isfinite(pts).all():
        raise ConversionError('path points contain non-finite values')
    width = float(width)
    if not (math.isfinite(width) and width > 0.0):
        raise ConversionError(f'line width must be positive, got {width}')
    m = Marker(header=_header(frame_id, stamp), ns=str(ns), id=int(marker_id))
    m.type = Marker.LINE_STRIP
    m.action = Marker.ADD
    m.pose.orientation = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    m.scale = Vector3(x=width, y=0.0, z=0.0)
    m.color = _color_msg(_check_color(color, 1)[0])
    m.points = [Point(x=x, y=y, z=z) for x, y, z in pts.tolist()]
    return m


def make_marker_array(frame_id: str, stamp: StampLike, *,
                      gaussian_means: Any = None, gaussian_rotations: Any = None,
                      gaussian_sigmas: Any = None,
                      gaussian_color: ColorLike = DEFAULT_GAUSSIAN_COLOR,
                      gaussian_ns: str = 'gaussians', n_sigma: float = 2.0,
                      path_xyz: Any = None, path_color: ColorLike = DEFAULT_PATH_COLOR,
                      path_ns: str = 'path', path_width: float = 0.05,
                      delete_all: bool = True) -> MarkerArray:
    """MarkerArray: DELETEALL first (unless ``delete_all=False``), then Gaussians, then path.

    Gaussians are drawn when all three ``gaussian_*`` arrays are given (see
    :func:`gaussian_markers`; ids 0..N-1 in ``gaussian_ns``); the path when ``path_xyz``
    (P, 3) is given (id 0 in ``path_ns``). Each marker costs ~1 kB on the wire: subsample
    large scenes before calling.
    """
    out = MarkerArray()
    markers = []
    if delete_all:
        markers.append(delete_all_marker(frame_id, stamp))
    given = [a is not None for a in (gaussian_means, gaussian_rotations, gaussian_sigmas)]
    if any(given) and not all(given):
        raise ConversionError('gaussian_means, gaussian_rotations and gaussian_sigmas go together')
    if all(given):
        markers.extend(gaussian_markers(gaussian_means, gaussian_rotations, gaussian_sigmas,
                                        frame_id, stamp, ns=gaussian_ns, n_sigma=n_sigma,
                                        color=gaussian_color))
    if path_xyz is not None:
        markers.append(path_marker(path_xyz, frame_id, stamp, ns=path_ns, width=path_width,
                                   color=path_color))
    out.markers = markers
    return out


# --------------------------------------------------------------------------------------------
# Diagnostics
# --------------------------------------------------------------------------------------------

_LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def _level_byte(level: Union[int, bytes]) -> bytes:
    if isinstance(level, (bytes, bytearray)):
        if len(level) != 1:
            raise ConversionError(f'diagnostic level must be one byte, got {level!r}')
        value = level[0]
    else:
        try:
            value = int(level)
        except (TypeError, ValueError):
            raise ConversionError(f'diagnostic level must be 0..3, got {level!r}') from None
    if value not in _LEVELS:
        raise ConversionError(f'diagnostic level must be 0 (OK), 1 (WARN), 2 (ERROR) or '
                              f'3 (STALE), got {value}')
    return bytes([value])


def _format_value(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return 'true' if value else 'false'
    if isinstance(value, (float, np.floating)):
        return format(float(value), '.9g')
    return str(value)


def make_diagnostic_array(name: str, level: Union[int, bytes], message: str,
                          key_values: Optional[Mapping[str, Any]], stamp: StampLike, *,
                          hardware_id: str = '') -> DiagnosticArray:
    """A DiagnosticArray with one DiagnosticStatus.

    ``level`` is 0 OK, 1 WARN, 2 ERROR, 3 STALE (int or the message's one-byte constants);
    ``key_values`` values are formatted as text (floats with 9 significant digits, bools as
    true/false), in the mapping's order.
    """
    status = DiagnosticStatus()
    status.level = _level_byte(level)
    status.name = str(name)
    status.message = str(message)
    status.hardware_id = str(hardware_id)
    status.values = [KeyValue(key=str(k), value=_format_value(v))
                     for k, v in (key_values or {}).items()]
    arr = DiagnosticArray()
    arr.header = _header('', stamp)
    arr.status = [status]
    return arr


# --------------------------------------------------------------------------------------------
# Planner node messages: goals, empty paths, the map cloud, durations
# --------------------------------------------------------------------------------------------

def stamp_key(stamp: StampLike) -> str:
    """A header stamp as the text ``"sec.nanosec"`` (nanoseconds zero-padded to 9 digits).

    The planner node echoes this key in its /diagnostics answer so a client can find the
    answer to its own goal.
    """
    t = _to_time_msg(stamp)
    return f'{t.sec}.{t.nanosec:09d}'


def goal_to_array(msg: PoseStamped, global_frame: str, what: str = 'goal') -> np.ndarray:
    """A goal (or start) ``PoseStamped`` -> ``(4,)`` ``[x, y, z, yaw]``, metres / rad, map frame.

    The frame must be ``global_frame`` or empty (read as ``global_frame``): the planner has no
    tf2 here. Raises :class:`ConversionError` naming ``what`` and the reason (wrong frame,
    non-finite position, zero quaternion), which the node reports as INVALID_INPUT.
    """
    frame = msg.header.frame_id
    if frame not in ('', global_frame):
        raise ConversionError(f"{what} in frame '{frame}': only '{global_frame}' is supported "
                              f'(no tf2 here; transform it before sending)')
    try:
        return pose_stamped_to_array(msg)
    except ConversionError as exc:
        raise ConversionError(f'{what}: {exc}') from None


def make_empty_path(frame_id: str, stamp: StampLike) -> Path:
    """A ``nav_msgs/Path`` with no poses, stamped ``stamp`` in ``frame_id``.

    Published on failure so that a (late) subscriber of the latched ``plan`` topic never
    receives a stale path.
    """
    return Path(header=_header(frame_id, stamp))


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
    msg.header = _header(frame_id, stamp)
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


def seconds_to_duration(seconds: float):
    """Seconds (finite, >= 0) -> ``builtin_interfaces/Duration`` (e.g. an action's planning_time)."""
    from builtin_interfaces.msg import Duration
    s = float(seconds)
    if not math.isfinite(s) or s < 0:
        raise ConversionError(f'duration must be finite and >= 0, got {s}')
    ns = int(round(s * _NS_PER_S))
    return Duration(sec=ns // _NS_PER_S, nanosec=ns % _NS_PER_S)
