"""What the planner node makes of a goal message before it is planned, and of a moved goal.

* :func:`goal_in_map`: a goal (or start) ``PoseStamped`` -> map-frame ``[x, y, z, yaw]``, or
  :class:`Refused` with the result code and the reason (INVALID_INPUT for the message itself or a
  frame the node cannot resolve; TF_ERROR for a known frame without a transform now). Frames:
  the global one (or empty) as it is; ``odom`` and ``base`` through the robot state; others
  through TF where tf2_ros imports (:meth:`foci_ros.ros.robot_state.RobotStateBridge.frame_to_map`).
* :func:`moved_goal`: the answer's report of a goal the planner moved off an obstacle.

Poses are (4,) float64 ``[x, y, z, yaw]``, metres / rad.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry import matrix_to_xyzyaw, position_dims
from ..state import NoStateError
from . import conversions as conv
from .robot_state import UnknownFrameError
from ..result_codes import ResultCode

__all__ = ["Refused", "goal_in_map", "moved_goal"]


class Refused(Exception):
    """A goal refused before planning: ``code`` (:class:`ResultCode`) and the reason."""

    def __init__(self, code: ResultCode, reason: str) -> None:
        super().__init__(reason)
        self.code = ResultCode.parse(code)


def goal_in_map(msg: Any, what: str, global_frame: str, robot_state: Any) -> np.ndarray:
    """(4,) map-frame pose of a goal / start ``PoseStamped`` (``robot_state``: the node's
    :class:`~foci_ros.ros.robot_state.RobotStateBridge`, None while unconfigured).

    Raises:
        Refused: INVALID_INPUT (non-finite, zero quaternion, non-planar, unknown frame) or
            TF_ERROR (a known frame without a transform now), with the reason.
    """
    try:
        frame, T = conv.goal_to_matrix(msg, what)
    except conv.ConversionError as exc:
        raise Refused(ResultCode.INVALID_INPUT, str(exc)) from None
    if frame in ("", global_frame):
        return matrix_to_xyzyaw(T)
    try:
        if robot_state is None:
            raise NoStateError("the node is not configured")
        T_map = robot_state.frame_to_map(frame, conv.time_to_seconds(msg.header.stamp))
    except UnknownFrameError as exc:
        raise Refused(ResultCode.INVALID_INPUT, f"{what} in frame '{frame}': {exc}") from None
    except NoStateError as exc:
        raise Refused(ResultCode.TF_ERROR, f"{what} in frame '{frame}' cannot be transformed to '{global_frame}' "
                                  f"now: {exc}") from None
    return matrix_to_xyzyaw(T_map @ T)


def moved_goal(requested: np.ndarray, planned: np.ndarray, *, legged: bool, search_radius: float) -> dict:
    """/diagnostics key/values of a goal the planner moved (occupied: the nearest free pose
    within ``goal.search_radius`` metres), {} when it was not: ``goal_moved`` (the sentence for
    the answer and the log), ``goal_requested`` and ``goal_planned`` (poses) and ``goal_moved_m``."""
    dims = position_dims(legged)
    planned = np.asarray(planned, dtype=np.float64)
    shift = float(np.linalg.norm(planned[dims] - np.asarray(requested, dtype=np.float64)[dims]))
    if shift < 1e-6:
        return {}
    req, got = np.round(requested, 3).tolist(), np.round(planned, 3).tolist()
    return {"goal_moved": (f"goal moved: the requested goal {req} is occupied, planned to the nearest free "
                           f"pose {got}, {shift:.3f} m away (goal.search_radius {search_radius} m; 0 answers "
                           f"GOAL_OCCUPIED instead)"),
            "goal_requested": req, "goal_planned": got, "goal_moved_m": round(shift, 4)}
