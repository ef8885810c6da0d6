"""Translation between ROS 2 messages and numpy arrays: time, rotations, poses, paths.

This module is pure: it imports message types only (no rclpy node, no executor), so it can be
used and tested without a ROS context. The other message codecs of the node live beside it:
:mod:`foci_ros.ros.pointcloud` (``PointCloud2``), :mod:`foci_ros.ros.markers` (RViz markers)
and :mod:`foci_ros.ros.diagnostics` (``DiagnosticArray``). Here:

* stamps: ``builtin_interfaces/Time`` <-> integer nanoseconds / float seconds;
* rotations: yaw and ``(x, y, z, w)`` quaternions (ROS order; the math is
  :mod:`foci_ros.geometry`, which orders them ``(w, x, y, z)``);
* poses: ``PoseStamped`` / ``PoseWithCovarianceStamped`` -> ``(4,)`` array ``[x, y, z, yaw]``
  (metres, radians, in the message's frame); and back to ``PoseWithCovarianceStamped`` and
  ``nav_msgs/Odometry``; ``Odometry`` / ``TransformStamped`` <-> (4, 4) transforms;
* trajectories: ``(P, 5)`` array ``[t, x, y, z, yaw]`` <-> ``nav_msgs/Path``;
* the planner node's goals, empty paths and action durations.

Invalid input raises :class:`ConversionError` (a ``ValueError``) with a message that says what is
wrong; nothing here raises anything else for malformed messages.

A note on message fields: with ``ROS_PYTHON_CHECK_FIELDS`` unset (the Jazzy default), rclpy
messages do not type-check assignments, and serialising an ``int`` or ``numpy.float32`` stored in
a ``float64`` field silently sends garbage (a numpy integer in an integer field raises
``SystemError`` on publish). Every builder here and in the sibling codecs therefore converts to
plain ``float`` / ``int`` before assigning.
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence, Tuple, Union

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseStamped,
    PoseWithCovarianceStamped,
    Quaternion,
    Vector3,
)
from nav_msgs.msg import Odometry, Path
from std_msgs.msg import Header

from ..geometry import nearest_rotation, quat_to_rotmat, rotmat_to_quat

__all__ = [
    'ConversionError',
    'StampLike',
    'time_to_ns',
    'time_to_seconds',
    'ns_to_time',
    'add_seconds',
    'make_header',
    'yaw_to_quaternion',
    'quaternion_to_yaw',
    'quaternion_to_rotation_matrix',
    'rotation_matrix_to_quaternion',
    'quaternion_msg',
    'pose_to_array',
    'pose_stamped_to_array',
    'pose_with_cov_to_array',
    'pose_with_cov_covariance',
    'make_pose_stamped',
    'make_pose_with_cov',
    'make_odometry',
    'make_transform',
    'odometry_to_pose_twist',
    'transform_to_matrix',
    'make_path',
    'path_to_array',
    'stamp_key',
    'goal_to_array',
    'goal_to_matrix',
    'MAX_GOAL_TILT_RAD',
    'make_empty_path',
    'seconds_to_duration',
]

# Quaternions with a smaller norm carry no orientation (RViz and Nav2 send unit quaternions).
_MIN_QUATERNION_NORM = 1e-6
_NS_PER_S = 1_000_000_000
_INT32_MAX = 2**31 - 1

StampLike = Union[Time, float, int, Any]  # Time msg, seconds, or anything with .to_msg()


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


def make_header(frame_id: str, stamp: StampLike) -> Header:
    """A ``std_msgs/Header`` (any stamp :data:`StampLike` accepts)."""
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


def quaternion_msg(x: float, y: float, z: float, w: float) -> Quaternion:
    """A ``geometry_msgs/Quaternion`` (components converted to plain floats)."""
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
    pose.orientation = quaternion_msg(*yaw_to_quaternion(values[3]))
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
    return PoseStamped(header=make_header(frame_id, stamp), pose=_pose_msg(x, y, z, yaw))


def make_pose_with_cov(x: float, y: float, z: float, yaw: float, cov6x6: Any, frame_id: str,
                       stamp: StampLike) -> PoseWithCovarianceStamped:
    """``PoseWithCovarianceStamped``; ``cov6x6`` is (6, 6) or (36,) over (x, y, z, rx, ry, rz)."""
    msg = PoseWithCovarianceStamped()
    msg.header = make_header(frame_id, stamp)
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
    msg.header = make_header(frame_id, stamp)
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
    msg.header = make_header(frame_id, stamp)
    msg.child_frame_id = str(child_frame_id)
    msg.transform.translation = Vector3(x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3]))
    msg.transform.rotation = quaternion_msg(*q)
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
    header = make_header(frame_id, stamp)
    base_ns = time_to_ns(header.stamp)
    path = Path(header=header)
    out = []
    for t, x, y, z, yaw in arr.tolist():
        ps = PoseStamped()
        ps.header = Header(stamp=ns_to_time(base_ns + int(round(t * _NS_PER_S))),
                           frame_id=header.frame_id)
        ps.pose.position = Point(x=x, y=y, z=z)
        ps.pose.orientation = quaternion_msg(*yaw_to_quaternion(yaw))
        out.append(ps)
    path.poses = out
    return path


def path_to_array(msg: Path) -> np.ndarray:
    """``nav_msgs/Path`` -> ``(P, 5)`` ``[t, x, y, z, yaw]`` (seconds from the first pose's stamp,
    metres, rad, in the path's frame): the inverse of :func:`make_path` up to the time origin."""
    rows = []
    t0 = None
    for p in msg.poses:
        t = p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec
        t0 = t if t0 is None else t0
        o = p.pose.orientation
        rows.append([t - t0, p.pose.position.x, p.pose.position.y, p.pose.position.z,
                     quaternion_to_yaw(o.x, o.y, o.z, o.w)])
    return np.array(rows)


# --------------------------------------------------------------------------------------------
# Planner node messages: goals, empty paths, durations
# --------------------------------------------------------------------------------------------

def stamp_key(stamp: StampLike) -> str:
    """A header stamp as the text ``"sec.nanosec"`` (nanoseconds zero-padded to 9 digits).

    The planner node echoes this key in its /diagnostics answer so a client can find the
    answer to its own goal.
    """
    t = _to_time_msg(stamp)
    return f'{t.sec}.{t.nanosec:09d}'


def goal_to_array(msg: PoseStamped, global_frame: str, what: str = 'goal') -> np.ndarray:
    """A pose estimate (``initialpose``) ``PoseStamped`` -> ``(4,)`` ``[x, y, z, yaw]``, metres /
    rad, map frame (roll and pitch dropped; goals go through :func:`goal_to_matrix`).

    The frame must be ``global_frame`` or empty (read as ``global_frame``). Raises
    :class:`ConversionError` naming ``what`` and the reason (wrong frame, non-finite position,
    zero quaternion).
    """
    frame = msg.header.frame_id
    if frame not in ('', global_frame):
        raise ConversionError(f"{what} in frame '{frame}': only '{global_frame}' is supported")
    try:
        return pose_stamped_to_array(msg)
    except ConversionError as exc:
        raise ConversionError(f'{what}: {exc}') from None


#: goals are planar: |roll| and |pitch| (ZYX Euler angles) at most this, rad
MAX_GOAL_TILT_RAD = 0.1


def goal_to_matrix(msg: PoseStamped, what: str = 'goal',
                   max_tilt: float = MAX_GOAL_TILT_RAD) -> Tuple[str, np.ndarray]:
    """A goal (or start) ``PoseStamped`` -> ``(frame_id, T_frame_goal (4, 4))``, metres.

    The planner plans position and yaw: a goal whose orientation has ``|roll|`` or ``|pitch|``
    (ZYX Euler angles) above ``max_tilt`` rad is refused rather than silently flattened. Raises
    :class:`ConversionError` naming ``what`` and the reason (non-finite position, zero
    quaternion, not planar), which the node reports as INVALID_INPUT. The frame is the caller's
    to resolve (the node knows map, odom and base).
    """
    T = _pose_to_matrix(msg.pose.position, msg.pose.orientation, what)
    R = T[:3, :3]
    pitch = math.asin(float(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = math.atan2(R[2, 1], R[2, 2])
    if abs(roll) > max_tilt or abs(pitch) > max_tilt:
        raise ConversionError(f'{what} orientation is not planar: roll {roll:.3f} rad, pitch {pitch:.3f} rad '
                              f'(at most {max_tilt} rad each: the planner plans yaw only)')
    return msg.header.frame_id, T


def make_empty_path(frame_id: str, stamp: StampLike) -> Path:
    """A ``nav_msgs/Path`` with no poses, stamped ``stamp`` in ``frame_id``.

    Published on failure so that a (late) subscriber of the latched ``plan`` topic never
    receives a stale path.
    """
    return Path(header=make_header(frame_id, stamp))


def seconds_to_duration(seconds: float):
    """Seconds (finite, >= 0) -> ``builtin_interfaces/Duration`` (e.g. an action's planning_time)."""
    from builtin_interfaces.msg import Duration
    s = float(seconds)
    if not math.isfinite(s) or s < 0:
        raise ConversionError(f'duration must be finite and >= 0, got {s}')
    ns = int(round(s * _NS_PER_S))
    return Duration(sec=ns // _NS_PER_S, nanosec=ns % _NS_PER_S)
