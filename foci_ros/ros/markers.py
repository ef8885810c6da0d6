"""RViz markers (``visualization_msgs/MarkerArray``): Gaussians as ellipsoids, paths as line
strips, and the node's ``plan_markers`` (the robot's Gaussians along a plan, the path, the A*
guess). Invalid input raises :class:`foci_ros.ros.conversions.ConversionError`."""
from __future__ import annotations

import math
from typing import Any, Sequence, Union

import numpy as np
from geometry_msgs.msg import Point, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from .conversions import (ConversionError, StampLike, make_header, quaternion_msg,
                          rotation_matrix_to_quaternion)

__all__ = ['gaussian_markers', 'path_marker', 'delete_all_marker', 'make_marker_array', 'plan_markers']

ColorLike = Union[Sequence[float], np.ndarray]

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
    marker = Marker(header=make_header(frame_id, stamp), ns=str(ns), id=0)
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
    header = make_header(frame_id, stamp)
    markers = []
    for i in range(n):
        m = Marker(header=Header(stamp=header.stamp, frame_id=header.frame_id),
                   ns=str(ns), id=int(start_id) + i)
        m.type = Marker.SPHERE
        m.action = Marker.ADD
        m.pose.position = Point(x=float(mu[i, 0]), y=float(mu[i, 1]), z=float(mu[i, 2]))
        m.pose.orientation = quaternion_msg(*quats[i])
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
    m = Marker(header=make_header(frame_id, stamp), ns=str(ns), id=int(marker_id))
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
# The planner node's plan_markers
# --------------------------------------------------------------------------------------------

#: RGBA of the robot's Gaussians, cycled over the model's Gaussians
_ROBOT_COLOURS = np.array([[0.1, 0.8, 0.1, 0.6], [0.9, 0.1, 0.1, 0.6], [0.1, 0.2, 0.9, 0.6]])


def plan_markers(poses: np.ndarray, robot: Any, guess_path: np.ndarray, frame_id: str, stamp: Any, *,
                 every_s: float) -> MarkerArray:
    """MarkerArray for ``plan_markers``.

    ``poses``: (P, 5) [t, x, y, z, yaw] (seconds, metres, rad; ``frame_id``); the robot model's
    Gaussians (namespace ``robot``) are drawn every ``every_s`` seconds and at the end; the path
    line is namespace ``plan``; ``guess_path`` ((G, 3) metres, may be empty) namespace
    ``astar_guess``.
    """
    dt = poses[1, 0] - poses[0, 0] if len(poses) > 1 else 1.0
    step = max(1, int(round(every_s / max(dt, 1e-9))))
    idx = sorted(set(range(0, len(poses), step)) | {len(poses) - 1})
    rm, rc = robot.world_gaussians(poses[idx, 1:5])
    w, v = np.linalg.eigh(rc.reshape(-1, 3, 3))
    m = robot.n_gaussians
    colours = np.tile(_ROBOT_COLOURS[np.arange(m) % 3], (len(idx), 1))
    arr = make_marker_array(frame_id, stamp, gaussian_means=rm.reshape(-1, 3), gaussian_rotations=v,
                                 gaussian_sigmas=np.sqrt(np.maximum(w, 0)), gaussian_color=colours,
                                 gaussian_ns="robot", path_xyz=poses[:, 1:4], path_ns="plan")
    if len(guess_path):
        arr.markers.append(path_marker(guess_path, frame_id, stamp, ns="astar_guess",
                                            width=0.03, color=(1.0, 0.6, 0.0, 0.8)))
    return arr
