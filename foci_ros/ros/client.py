"""A client of the planner node: start the installed executable, send goals, collect answers.

Used by the demo and the soak test (:mod:`foci_ros.tools.demo`, :mod:`foci_ros.tools.soak`) and
by the tests, so that none of them touches rclpy or a message type itself:

* :func:`start_planner` / :func:`stop_planner` run ``<prefix>/lib/foci_ros/planner`` as a
  subprocess, exactly as ``ros2 run`` does, and stop it with SIGINT;
* :class:`PlanClient` is a small rclpy node in its own context that sends goals (``goal_pose``
  topic or the ``compute_path_to_pose`` action) and collects what the planner publishes: the
  ``plan`` paths, the ``plan_markers`` and its per-goal ``/diagnostics`` answers.

Every process using this must run with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a private
``ROS_DOMAIN_ID`` (:func:`require_localhost_env` refuses otherwise).
"""
from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Iterable

import numpy as np

__all__ = ["require_localhost_env", "installed_executable", "installed_config", "installed_setup_script",
           "start_planner", "stop_planner", "PlanClient", "goal_status_name"]


# ----------------------------------------------------------------------------- the node process
def require_localhost_env() -> None:
    """Refuse to touch DDS unless discovery is confined to this machine."""
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or "ROS_DOMAIN_ID" not in os.environ:
        raise SystemExit("demo: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID "
                         "(make demo does)")


def installed_executable(name: str = "planner") -> Path:
    """``<prefix>/lib/foci_ros/<name>`` of the sourced colcon install (what ``ros2 run`` runs)."""
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix("foci_ros")) / "lib" / "foci_ros" / name


def installed_config(name: str = "planner.yaml") -> Path:
    """``<prefix>/share/foci_ros/config/<name>`` of the sourced colcon install."""
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory("foci_ros")) / "config" / name


def installed_setup_script() -> Path | None:
    """The colcon install's ``setup.bash`` next to the installed package, if there is one."""
    from ament_index_python.packages import get_package_prefix
    prefix = Path(get_package_prefix("foci_ros"))
    for cand in (prefix / "setup.bash", prefix.parent / "setup.bash"):
        if cand.exists():
            return cand
    return None


def start_planner(executable: Path, params_file: Path, extra_args: list[str] | None = None,
                  log_path: Path | None = None, setup_script: Path | None = None) -> subprocess.Popen:
    """Start the planner node as a subprocess with a params file (inherits the environment).

    With ``setup_script`` (a colcon ``install/setup.bash``) the command runs in a bash that
    sources it first, as in a user's shell; ``exec`` keeps SIGINT going to the node itself.
    """
    cmd = [str(executable), "--ros-args", "--params-file", str(params_file), *(extra_args or [])]
    if setup_script is not None:
        import shlex
        cmd = ["bash", "-c", f"source {shlex.quote(str(setup_script))} && exec "
               + " ".join(shlex.quote(c) for c in cmd)]
    out = open(log_path, "w") if log_path else subprocess.DEVNULL  # noqa: SIM115 - closed by the OS
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)


def stop_planner(proc: subprocess.Popen, timeout: float = 20.0) -> int:
    """SIGINT (Ctrl-C), then wait; returns the exit code (kills after ``timeout``)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            return -9
    return proc.returncode


def goal_status_name(status: int | None) -> str:
    """``action_msgs/GoalStatus`` code -> ``SUCCEEDED`` / ``ABORTED`` / ``CANCELED`` (else the number)."""
    from action_msgs.msg import GoalStatus
    names = {GoalStatus.STATUS_SUCCEEDED: "SUCCEEDED", GoalStatus.STATUS_ABORTED: "ABORTED",
             GoalStatus.STATUS_CANCELED: "CANCELED"}
    return names.get(status, str(status))


# ----------------------------------------------------------------------------- the client node
class PlanClient:
    """A tiny rclpy node that sends goals and collects ``plan``, ``plan_markers`` and answers.

    Attributes:
        node: the rclpy node (its own context, spun on a daemon thread).
        paths: every ``nav_msgs/Path`` received on ``plan``, in order.
        markers: every ``MarkerArray`` received on ``plan_markers``.
        answers: the planner's per-goal ``/diagnostics`` answers, ``goal_stamp`` -> its key/values
            (``goal_code``, ``goal_message``, ...), the latest per stamp.
    """

    def __init__(self, domain_id: int | None = None, namespace: str = "") -> None:
        """A client node on ``domain_id`` (default ROS_DOMAIN_ID) in ``namespace`` (the planner's)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from visualization_msgs.msg import MarkerArray

        from .process import Spinner

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(domain_id if domain_id is not None
                                                     else os.environ["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("foci_demo_client", context=self.ctx, namespace=namespace)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.paths: list = []
        self.markers: list = []
        self.answers: dict[str, dict[str, str]] = {}
        self._cv = threading.Condition()
        self.node.create_subscription(PathMsg, "plan", self._on_path, latched)
        self.node.create_subscription(MarkerArray, "plan_markers", self._on_markers, latched)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                      QoSProfile(depth=100))
        self.goal_pub = self.node.create_publisher(
            PoseStamped, "goal_pose", QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._spinner = Spinner(self.executor, name="foci-client", label="client").start()

    def action_client(self):
        """An ActionClient for ``compute_path_to_pose``, or None where nav2_msgs does not import."""
        if getattr(self, "_action", None) is None:
            try:
                from nav2_msgs.action import ComputePathToPose
            except ImportError:
                return None
            from rclpy.action import ActionClient
            self._action_type = ComputePathToPose
            self._action = ActionClient(self.node, ComputePathToPose, "compute_path_to_pose")
        return self._action

    def compute_path(self, goal: np.ndarray, timeout: float = 120.0, frame: str = "map",
                     planner_id: str = ""):
        """Send a ComputePathToPose goal [x, y, z, yaw] (map frame) and wait for its result.

        Returns ``(status, result)`` (action_msgs GoalStatus code, ComputePathToPose.Result);
        ``(None, None)`` when the goal was rejected or nothing came within ``timeout`` seconds.
        """
        from .conversions import make_pose_stamped
        client = self.action_client()
        if client is None:
            raise RuntimeError("nav2_msgs is not importable: no compute_path_to_pose client")
        req = self._action_type.Goal()
        req.goal = make_pose_stamped(float(goal[0]), float(goal[1]), float(goal[2]), float(goal[3]),
                                     frame, self.node.get_clock().now().to_msg())
        req.planner_id = planner_id
        deadline = time.time() + timeout
        fut = self._on_executor(lambda: client.send_goal_async(req), deadline)
        while fut is not None and not fut.done() and time.time() < deadline:
            time.sleep(0.02)
        handle = fut.result() if fut is not None and fut.done() else None
        if handle is None or not handle.accepted:
            return None, None
        res_fut = self._on_executor(handle.get_result_async, deadline)
        if res_fut is None:
            return None, None
        while not res_fut.done() and time.time() < deadline:
            time.sleep(0.02)
        if not res_fut.done():
            return None, None
        res = res_fut.result()
        return res.status, res.result

    def _on_executor(self, call, deadline: float):
        """``call()`` run on the executor's thread; its return value (None past ``deadline``).

        rclpy Jazzy's ActionClient sends a goal (or result) request and only then records its
        sequence number, unlocked: an executor on another thread that takes the server's quick
        answer in between drops it ("Ignoring unexpected goal response") and the future never
        completes (seen once in the loaded suite). On the executor's own thread nothing is taken
        until the call has returned."""
        box: dict = {}

        def run():
            box["value"] = call()
        task = self.executor.create_task(run)
        while not task.done() and time.time() < deadline:
            time.sleep(0.005)
        if task.done():
            task.result()  # raises what the call raised
        return box.get("value")

    def _on_path(self, msg) -> None:
        with self._cv:
            self.paths.append(msg)
            self._cv.notify_all()

    def _on_markers(self, msg) -> None:
        self.markers.append(msg)

    def _on_diagnostics(self, msg) -> None:
        for st in msg.status:
            kv = {v.key: v.value for v in st.values}
            if "goal_stamp" in kv:
                with self._cv:
                    self.answers[kv["goal_stamp"]] = kv
                    self._cv.notify_all()

    def wait_for_planner(self, timeout: float, action: bool = False) -> bool:
        """Wait until the planner subscribes to ``goal_pose`` (it is up and matched); with
        ``action`` also until its ``compute_path_to_pose`` server is discovered."""
        deadline = time.time() + timeout
        while self.goal_pub.get_subscription_count() == 0:
            if time.time() > deadline:
                return False
            time.sleep(0.1)
        if action:
            client = self.action_client()
            return client is not None and client.wait_for_server(timeout_sec=max(0.1, deadline - time.time()))
        return True

    def send_goal(self, goal: np.ndarray, frame: str = "map") -> str:
        """Publish a goal [x, y, z, yaw] (metres, rad, ``frame``) on ``goal_pose``, stamped now.

        Returns its stamp as the planner's answers key it (``"sec.nanosec"``, see
        :meth:`wait_answers`).
        """
        from .conversions import make_pose_stamped, stamp_key
        stamp = self.node.get_clock().now().to_msg()
        self.goal_pub.publish(make_pose_stamped(float(goal[0]), float(goal[1]), float(goal[2]),
                                                float(goal[3]), frame, stamp))
        return stamp_key(stamp)

    def wait_path(self, n: int = 1, timeout: float = 120.0):
        """The n-th received Path, or None after ``timeout`` seconds."""
        with self._cv:
            self._cv.wait_for(lambda: len(self.paths) >= n, timeout)
            return self.paths[n - 1] if len(self.paths) >= n else None

    def wait_answers(self, keys: Iterable[str], timeout: float) -> bool:
        """Wait until the planner has answered every goal stamp in ``keys``; False on timeout."""
        keys = list(keys)
        with self._cv:
            return self._cv.wait_for(lambda: all(k in self.answers for k in keys), timeout)

    def close(self) -> None:
        from .process import drain_executor
        self._spinner.close(5.0)
        self.node.destroy_node()
        drain_executor(self.executor, 0.0)
        self.ctx.try_shutdown()
