"""Nav2's planner-server action on the planner node: ``compute_path_to_pose``.

Type ``nav2_msgs/action/ComputePathToPose`` (Jazzy): goal ``goal`` and ``start``
(PoseStamped), ``planner_id``, ``use_start``; result ``path`` (nav_msgs/Path),
``planning_time`` (Duration), ``error_code`` (uint16), ``error_msg``. Nav2's bt_navigator calls
it through its ComputePathToPose behaviour-tree node, so this node can replace Nav2's
planner_server.

* ``nav2_msgs`` is imported lazily: without it (it is not on PyPI) the action is off, the node
  logs why, and the topic interface works as before.
* Error codes: Nav2's (NONE 0, UNKNOWN 200 ... NO_VALID_PATH 208) plus the node's CANCELED 209
  and INVALID_INPUT 210 (non-finite, zero-quaternion or non-planar poses, a frame the node cannot
  resolve; goals in odom and base are transformed: :meth:`PlannerNode.receive`).
* Every goal is accepted, also while the node is inactive: it is then aborted with UNKNOWN 200
  ("the planner is not active"), so the client learns why.
* ``planner_id`` must be empty or ``node.planner_id`` (default ``GridBased``, what Nav2's default
  behaviour trees send); anything else is aborted with INVALID_PLANNER 201.
* ``use_start`` true plans from ``start``; false from the robot's current start (localization,
  initialpose or the fallback parameter).
* Cancel: the running solve stops at its next IPOPT iteration (each goal's solve polls its own
  cancel check); the goal ends CANCELED with error_code 209. Preemption: a newer action goal or a ``goal_pose`` message aborts the older
  action goal with error_code 209 ("preempted ..."), as Nav2's planner server aborts the goal
  it replaces.
* Every action goal is also answered on /diagnostics and in the log, like topic goals.
"""
from __future__ import annotations

import threading
from typing import TYPE_CHECKING

from . import conversions as conv
from ..result_codes import ResultCode

if TYPE_CHECKING:  # pragma: no cover
    from .planner_node import Outcome, PlannerNode

ACTION_NAME = "compute_path_to_pose"
SOURCE = ACTION_NAME


def load_action_type():
    """``(ComputePathToPose class or None, reason)``; the reason says why the action is off."""
    try:
        from nav2_msgs.action import ComputePathToPose
    except ImportError as exc:
        return None, (f"action '{ACTION_NAME}' off: nav2_msgs is not importable ({exc}); install "
                      f"ros-jazzy-nav2-msgs (or source a workspace with it); goal_pose still works")
    return ComputePathToPose, ""


def create_server(node: "PlannerNode"):
    """``(ComputePathToPoseServer or None, status line)`` for ``node``; never raises ImportError."""
    action_type, reason = load_action_type()
    if action_type is None:
        return None, reason
    server = ComputePathToPoseServer(node, action_type)
    return server, f"action '{ACTION_NAME}' ({action_type.__module__}) is served"


class ComputePathToPoseServer:
    """rclpy ActionServer answering ComputePathToPose goals through the node's planning queue.

    Each accepted goal's execute callback waits (on an executor thread of a reentrant group)
    for the node's :class:`~foci_ros.ros.planner_node.Outcome` and turns it into the result.
    """

    def __init__(self, node: "PlannerNode", action_type) -> None:
        from rclpy.action import ActionServer
        from rclpy.callback_groups import ReentrantCallbackGroup

        self._node = node
        self._type = action_type
        self._server = ActionServer(node, action_type, ACTION_NAME, execute_callback=self._execute,
                                    goal_callback=self._on_goal, cancel_callback=self._on_cancel,
                                    callback_group=ReentrantCallbackGroup())

    def destroy(self) -> None:
        """Destroy the action server (lifecycle cleanup)."""
        self._server.destroy()

    # rclpy callbacks ----------------------------------------------------------------------
    def _on_goal(self, goal_request):
        # every goal is accepted and answered with a result code, also while the node is
        # inactive (UNKNOWN, "not active"): a client then learns why, not just "rejected"
        from rclpy.action import GoalResponse
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle):
        from rclpy.action import CancelResponse
        return CancelResponse.ACCEPT

    def _execute(self, goal_handle):
        node = self._node
        request = goal_handle.request
        stamp = conv.stamp_key(request.goal.header.stamp)
        done = threading.Event()
        box: dict = {}

        def finished(outcome: "Outcome") -> None:
            box["outcome"] = outcome
            done.set()

        seq = self._submit(request, stamp, finished)
        canceled = False
        while not done.wait(0.02):
            if goal_handle.is_cancel_requested and not canceled:
                canceled = True
                node.cancel_goal(seq, "canceled by the action client")
        outcome = box["outcome"]
        result = self._result(outcome)
        if outcome.code == ResultCode.NONE:
            goal_handle.succeed()
        elif outcome.code == ResultCode.CANCELED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return result

    # helpers ------------------------------------------------------------------------------
    def _submit(self, request, stamp: str, finished) -> int:
        """Validate the goal and queue it; rejections are answered at once (returns 0)."""
        node = self._node
        cfg = node.config.node
        if request.planner_id not in ("", cfg.planner_id):
            node.reject(stamp, SOURCE, ResultCode.INVALID_PLANNER,
                        f"unknown planner_id '{request.planner_id}' (this node serves '' and "
                        f"'{cfg.planner_id}'; parameter node.planner_id)", finished)
            return 0
        return node.receive(request.goal, SOURCE, start_msg=request.start if request.use_start else None,
                            done=finished)

    def _result(self, outcome: "Outcome"):
        result = self._type.Result()
        if outcome.path is not None:
            result.path = outcome.path
        else:
            result.path = conv.make_empty_path(self._node.config.node.global_frame,
                                               self._node.get_clock().now().to_msg())
        result.planning_time = conv.seconds_to_duration(max(0.0, outcome.time_s))
        result.error_code = int(outcome.code_value)
        result.error_msg = outcome.message
        return result
