"""RViz markers of a plan: the robot's Gaussians along the path, the path, the A* guess."""
from __future__ import annotations

from typing import Any

import numpy as np
from visualization_msgs.msg import MarkerArray

from . import conversions as conv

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
    arr = conv.make_marker_array(frame_id, stamp, gaussian_means=rm.reshape(-1, 3), gaussian_rotations=v,
                                 gaussian_sigmas=np.sqrt(np.maximum(w, 0)), gaussian_color=colours,
                                 gaussian_ns="robot", path_xyz=poses[:, 1:4], path_ns="plan")
    if len(guess_path):
        arr.markers.append(conv.path_marker(guess_path, frame_id, stamp, ns="astar_guess",
                                            width=0.03, color=(1.0, 0.6, 0.0, 0.8)))
    return arr
