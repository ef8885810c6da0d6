"""Rigid-body geometry: angles, rotations, quaternions and (4, 4) transforms (numpy only).

The one place these are written; every other module imports them from here.

Conventions:

* Angles are radians; positions metres.
* ``T_a_b`` is a (4, 4) float64 rigid transform taking coordinates in frame ``b`` to frame ``a``
  (the pose of ``b`` in ``a``): ``p_a = T_a_b[:3, :3] @ p_b + T_a_b[:3, 3]``.
* Quaternions here are ``(w, x, y, z)`` (scalar first, Hamilton convention) and rotate vectors
  from a local frame into the parent frame (``v_parent = R(q) v_local``). ROS messages order
  them ``(x, y, z, w)``: :mod:`foci_ros.ros.conversions` reorders at the message boundary.
* Twists are body-frame ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s), as ``nav_msgs/Odometry``
  carries them (in its ``child_frame_id``).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "position_dims",
    "wrap_angle",
    "xyzyaw_to_matrix",
    "matrix_to_xyzyaw",
    "rigid_inverse",
    "hat",
    "so3_exp",
    "so3_log",
    "integrate_twist",
    "interpolate_pose",
    "twist_to_map_velocity",
    "nearest_rotation",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "quat_multiply",
    "ZERO_QUAT_NORM",
]

#: Quaternions with a norm below this are "zero" (cannot be normalised).
ZERO_QUAT_NORM: float = 1e-12


# ----------------------------------------------------------------------------- angles
def position_dims(legged: bool) -> list[int]:
    """State indices of the position a robot moves in: x, y for a legged robot (z is fixed at
    the planning height), x, y, z otherwise (a pose is [x, y, z, yaw])."""
    return [0, 1] if legged else [0, 1, 2]


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle(s) wrapped to ``[-pi, pi)``, radians.

    Args:
        a: a float or an array of any shape, radians.

    Returns:
        ``(a + pi) mod 2 pi - pi`` with numpy's floored modulo: an ``np.float64`` for a scalar,
        an array of ``a``'s shape otherwise.
    """
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


# ----------------------------------------------------------------------------- planar poses
def xyzyaw_to_matrix(xyzyaw: Sequence[float] | np.ndarray) -> np.ndarray:
    """``[x, y, z, yaw]`` (metres, radians; roll = pitch = 0) -> (4, 4) float64 transform."""
    x, y, z, yaw = (float(v) for v in np.asarray(xyzyaw, dtype=np.float64).reshape(4))
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])


def matrix_to_xyzyaw(T: np.ndarray) -> np.ndarray:
    """(4, 4) transform -> (4,) ``[x, y, z, yaw]``; yaw = heading of the x axis in the xy plane."""
    T = np.asarray(T, dtype=np.float64)
    return np.array([T[0, 3], T[1, 3], T[2, 3], math.atan2(T[1, 0], T[0, 0])])


# ----------------------------------------------------------------------------- SE(3)
def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform: ``T_b_a`` from ``T_a_b`` (float64, exact for a
    rotation block, no general matrix inverse)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def hat(w: np.ndarray) -> np.ndarray:
    """(3,) vector -> (3, 3) skew-symmetric matrix ``[w]x`` (``[w]x v = w x v``)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the (3, 3) rotation by ``|w|`` radians about the axis ``w / |w|``.

    Args:
        w: (3,) rotation vector, radians.

    Returns:
        (3, 3) float64 ``exp([w]x)``; below 1e-12 rad the first-order ``I + [w]x``.
    """
    th = float(np.linalg.norm(w))
    K = hat(w)
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th ** 2 * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (3,) rotation vector (radians, angle in ``[0, pi]``); the inverse of
    :func:`so3_exp` (near pi the axis comes from the symmetric part)."""
    c = float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-9:
        return 0.5 * v
    if math.pi - th < 1e-6:  # near pi: axis from the symmetric part
        A = (R + np.eye(3)) / 2.0
        axis = A[:, int(np.argmax(np.diag(A)))]
        return th * axis / np.linalg.norm(axis)
    return th / (2.0 * math.sin(th)) * v


def integrate_twist(T: np.ndarray, twist: Sequence[float] | np.ndarray, dt: float) -> np.ndarray:
    """Pose after moving with a constant body-frame twist for ``dt`` seconds.

    Args:
        T: (4, 4) start pose ``T_frame_base``.
        twist: (6,) ``[vx, vy, vz, wx, wy, wz]`` in the base frame (m/s, rad/s).
        dt: seconds (may be negative: back in time).

    Returns:
        (4, 4) ``T @ exp(dt * twist^)`` -- the exact SE(3) exponential, so a constant forward
        speed with a yaw rate moves along a circular arc.
    """
    xi = np.asarray(twist, dtype=np.float64).reshape(6) * float(dt)
    v, w = xi[:3], xi[3:]
    th = float(np.linalg.norm(w))
    K = hat(w)
    if th < 1e-9:
        V = np.eye(3) + 0.5 * K
    else:
        V = (np.eye(3) + (1.0 - math.cos(th)) / th ** 2 * K
             + (th - math.sin(th)) / th ** 3 * (K @ K))
    E = np.eye(4)
    E[:3, :3] = so3_exp(w)
    E[:3, 3] = V @ v
    return np.asarray(T, dtype=np.float64) @ E


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    """Pose a fraction ``s`` in [0, 1] of the way from ``T0`` to ``T1`` ((4, 4) each; rotation
    by slerp, i.e. along the geodesic; translation linearly)."""
    R0, R1 = T0[:3, :3], T1[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R0 @ so3_exp(s * so3_log(R0.T @ R1))
    out[:3, 3] = (1.0 - s) * T0[:3, 3] + s * T1[:3, 3]
    return out


def twist_to_map_velocity(T_map_base: np.ndarray, twist: Sequence[float] | np.ndarray) -> np.ndarray:
    """Body twist -> the planner's (4,) ``[vx, vy, vz, yaw_rate]`` in the map frame (m/s, rad/s).

    The linear velocity is rotated into the map frame; the yaw rate is the map-z component of the
    angular velocity.
    """
    tw = np.asarray(twist, dtype=np.float64).reshape(6)
    R = np.asarray(T_map_base, dtype=np.float64)[:3, :3]
    v = R @ tw[:3]
    w = R @ tw[3:]
    return np.array([v[0], v[1], v[2], w[2]])


# ----------------------------------------------------------------------------- rotations
def nearest_rotation(matrices: np.ndarray) -> np.ndarray:
    """Project (..., 3, 3) matrices onto SO(3) (SVD); a reflection gets its last axis flipped.

    For an ellipsoid the flip changes nothing (it is symmetric about each axis), which is why
    eigenvector matrices with determinant -1 are accepted.
    """
    m = np.array(matrices, dtype=np.float64)  # copy
    m[..., :, 2] *= np.where(np.linalg.det(m) < 0.0, -1.0, 1.0)[..., None]
    u, _, vt = np.linalg.svd(m)  # polar decomposition: u @ vt is the closest orthogonal matrix
    u[..., :, 2] *= np.where(np.linalg.det(u @ vt) < 0.0, -1.0, 1.0)[..., None]
    return u @ vt


def _normalise_quats(q: np.ndarray) -> np.ndarray:
    """Return float64 unit quaternions; raises ValueError on zero norm."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~(n > ZERO_QUAT_NORM)):
        raise ValueError("zero-norm quaternion")
    return q / n


def quat_to_rotmat(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices of quaternions.

    Args:
        q: ``(..., 4)`` quaternions ``(w, x, y, z)``; normalised internally
            (in float64), so they need not be unit length.

    Returns:
        ``(..., 3, 3)`` float64 rotation matrices ``R`` with ``v_parent = R v_local``.

    Raises:
        ValueError: if a quaternion has (near) zero norm or the last axis is not 4.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    q = _normalise_quats(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3), dtype=np.float64)
    r[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[..., 0, 1] = 2.0 * (x * y - w * z)
    r[..., 0, 2] = 2.0 * (x * z + w * y)
    r[..., 1, 0] = 2.0 * (x * y + w * z)
    r[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[..., 1, 2] = 2.0 * (y * z - w * x)
    r[..., 2, 0] = 2.0 * (x * z - w * y)
    r[..., 2, 1] = 2.0 * (y * z + w * x)
    r[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


def rotmat_to_quat(r: ArrayLike) -> NDArray[np.float64]:
    """Quaternions of rotation matrices (Shepperd's method, vectorised).

    Each quaternion is computed from its largest component, which keeps 180-degree rotations
    exact.

    Args:
        r: ``(..., 3, 3)`` proper rotation matrices (see :func:`nearest_rotation` for matrices
            that are only nearly orthonormal).

    Returns:
        ``(..., 4)`` float64 unit quaternions ``(w, x, y, z)`` with ``w >= 0``.
    """
    r = np.asarray(r, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {r.shape}")
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    tr = r00 + r11 + r22
    # Four candidate solutions; pick the numerically best-conditioned one.
    cand = np.stack([tr, r00, r11, r22], axis=-1)
    k = np.argmax(cand, axis=-1)
    out = np.empty(r.shape[:-2] + (4,), dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        # k == 0: w largest
        t = 0.5 * np.sqrt(np.maximum(1.0 + tr, 1e-300))
        qw = np.stack([t, (r21 - r12) / (4 * t), (r02 - r20) / (4 * t), (r10 - r01) / (4 * t)], -1)
        t = 0.5 * np.sqrt(np.maximum(1.0 + r00 - r11 - r22, 1e-300))
        qx = np.stack([(r21 - r12) / (4 * t), t, (r01 + r10) / (4 * t), (r02 + r20) / (4 * t)], -1)
        t = 0.5 * np.sqrt(np.maximum(1.0 - r00 + r11 - r22, 1e-300))
        qy = np.stack([(r02 - r20) / (4 * t), (r01 + r10) / (4 * t), t, (r12 + r21) / (4 * t)], -1)
        t = 0.5 * np.sqrt(np.maximum(1.0 - r00 - r11 + r22, 1e-300))
        qz = np.stack([(r10 - r01) / (4 * t), (r02 + r20) / (4 * t), (r12 + r21) / (4 * t), t], -1)
    for idx, qc in enumerate((qw, qx, qy, qz)):
        sel = k == idx
        out[sel] = qc[sel]
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    out *= np.where(out[..., :1] < 0.0, -1.0, 1.0)
    return out


def quat_multiply(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``).

    Args:
        a: ``(..., 4)`` quaternions ``(w, x, y, z)``.
        b: ``(..., 4)`` quaternions, broadcastable against ``a``.

    Returns:
        ``(..., 4)`` float64 quaternions.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )
