"""``make demo``: run the installed planner exactly as ``ros2 run`` does, and ask it for a path.

1. starts ``<prefix>/lib/foci_ros/planner --ros-args --params-file config/planner.yaml`` as a
   subprocess (the default scene: the corridor);
2. from a second node (this process) sends the scene's default goal as Nav2's bt_navigator
   would: a ``compute_path_to_pose`` action goal (nav2_msgs/action/ComputePathToPose), and prints
   the result code; where nav2_msgs does not import it publishes the goal on ``goal_pose``
   instead, as RViz would (and says so);
3. waits for the result and ``plan`` (and ``plan_markers``), prints a one-screen summary, writes
   a top-down plot;
4. stops the planner with SIGINT and checks it exits with code 0.

The process must run with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a private
``ROS_DOMAIN_ID`` (the Makefile sets both); it refuses to start otherwise.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np


def require_localhost_env() -> None:
    """Refuse to touch DDS unless discovery is confined to this machine."""
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or "ROS_DOMAIN_ID" not in os.environ:
        raise SystemExit("demo: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID "
                         "(make demo does)")


def installed_executable(name: str = "planner") -> Path:
    """``<prefix>/lib/foci_ros/<name>`` of the sourced colcon install (what ``ros2 run`` runs)."""
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix("foci_ros")) / "lib" / "foci_ros" / name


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


class PlanClient:
    """A tiny rclpy node that sends goals and collects ``plan`` / ``plan_markers`` messages."""

    def __init__(self, domain_id: int | None = None, namespace: str = "") -> None:
        """A client node on ``domain_id`` (default ROS_DOMAIN_ID) in ``namespace`` (the planner's)."""
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from visualization_msgs.msg import MarkerArray

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(domain_id if domain_id is not None
                                                     else os.environ["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("foci_demo_client", context=self.ctx, namespace=namespace)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.paths: list = []
        self.markers: list = []
        self._cv = threading.Condition()
        self.node.create_subscription(PathMsg, "plan", self._on_path, latched)
        self.node.create_subscription(MarkerArray, "plan_markers", self._on_markers, latched)
        self.goal_pub = self.node.create_publisher(
            PoseStamped, "goal_pose", QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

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
        fut = client.send_goal_async(req)
        while not fut.done() and time.time() < deadline:
            time.sleep(0.02)
        handle = fut.result() if fut.done() else None
        if handle is None or not handle.accepted:
            return None, None
        res_fut = handle.get_result_async()
        while not res_fut.done() and time.time() < deadline:
            time.sleep(0.02)
        if not res_fut.done():
            return None, None
        res = res_fut.result()
        return res.status, res.result

    def _on_path(self, msg) -> None:
        with self._cv:
            self.paths.append(msg)
            self._cv.notify_all()

    def _on_markers(self, msg) -> None:
        self.markers.append(msg)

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

    def send_goal(self, goal: np.ndarray, frame: str = "map") -> None:
        """Publish a goal [x, y, z, yaw] (map frame)."""
        from .conversions import make_pose_stamped
        self.goal_pub.publish(make_pose_stamped(float(goal[0]), float(goal[1]), float(goal[2]),
                                                float(goal[3]), frame, self.node.get_clock().now().to_msg()))

    def wait_path(self, n: int = 1, timeout: float = 120.0):
        """The n-th received Path, or None after ``timeout`` seconds."""
        with self._cv:
            self._cv.wait_for(lambda: len(self.paths) >= n, timeout)
            return self.paths[n - 1] if len(self.paths) >= n else None

    def close(self) -> None:
        self.executor.shutdown()
        self._thread.join(timeout=5)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def path_to_array(msg) -> np.ndarray:
    """(P, 5) [t, x, y, z, yaw] from a nav_msgs/Path (t from the pose stamps)."""
    from .conversions import quaternion_to_yaw
    rows = []
    t0 = None
    for p in msg.poses:
        t = p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec
        t0 = t if t0 is None else t0
        o = p.pose.orientation
        rows.append([t - t0, p.pose.position.x, p.pose.position.y, p.pose.position.z,
                     quaternion_to_yaw(o.x, o.y, o.z, o.w)])
    return np.array(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default=None, help="params file (default: the installed config/planner.yaml)")
    ap.add_argument("--plot", default="out/demo.png")
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args(argv)
    require_localhost_env()
    from ament_index_python.packages import get_package_share_directory

    from ..check import ClearanceChecker, densify
    from ..maps import load_configured
    from ..config import load_config
    from ..tools.plot import plot_plan
    from ..robot import load_robot

    params = Path(args.params or Path(get_package_share_directory("foci_ros")) / "config" / "planner.yaml")
    exe = installed_executable()
    cfg = load_config(params)
    scene, built = load_configured(cfg.scene)
    goal = built.goal if built is not None else None
    if goal is None:
        print("demo: the configured scene is a PLY without a default goal; use a built-in scene")
        return 2
    log = Path(os.environ.get("ROS_LOG_DIR", "/tmp")) / "planner_demo.log"
    print(f"demo: starting {exe} --ros-args --params-file {params}  (log: {log})")
    t0 = time.time()
    proc = start_planner(exe, params, log_path=log, setup_script=installed_setup_script())
    client = PlanClient()
    use_action = client.action_client() is not None
    code = 1
    try:
        if not client.wait_for_planner(60.0, action=use_action):
            print("demo: the planner did not come up within 60 s; see the log")
            return 1
        t_goal = time.time()
        if use_action:
            from .nav2_action import ACTION_NAME
            print(f"demo: planner up after {time.time() - t0:.1f} s; sending goal {np.round(goal, 3).tolist()} "
                  f"as a {ACTION_NAME} action goal (nav2_msgs/action/ComputePathToPose)")
            status, result = client.compute_path(goal, args.timeout)
            if result is None:
                print(f"demo: no action result within {args.timeout} s; see {log}")
                return 1
            from ..planner import RESULT_CODES
            from action_msgs.msg import GoalStatus
            names = {v: k for k, v in RESULT_CODES.items()}
            states = {GoalStatus.STATUS_SUCCEEDED: "SUCCEEDED", GoalStatus.STATUS_ABORTED: "ABORTED",
                      GoalStatus.STATUS_CANCELED: "CANCELED"}
            print(f"demo: action result: error_code {result.error_code} "
                  f"({names.get(result.error_code, '?')}), status {states.get(status, status)}, planning_time "
                  f"{result.planning_time.sec + 1e-9 * result.planning_time.nanosec:.2f} s: {result.error_msg}")
            if result.error_code != 0 or not result.path.poses:
                return 1
            msg = result.path
        else:
            print(f"demo: nav2_msgs not importable, so no compute_path_to_pose action here; sending goal "
                  f"{np.round(goal, 3).tolist()} on goal_pose")
            client.send_goal(goal)
            msg = client.wait_path(1, args.timeout)
            if msg is None:
                print(f"demo: no path within {args.timeout} s; see {log}")
                return 1
        latency = time.time() - t_goal
        client.wait_path(1, 5.0)  # the same path on the latched plan topic (and plan_markers)
        poses = path_to_array(msg)
        time.sleep(0.3)
        guess = None
        for arr in client.markers[-1:]:
            for m in arr.markers:
                if m.ns == "astar_guess":
                    guess = np.array([[p.x, p.y, p.z] for p in m.points])
        robot = load_robot(cfg.robot.model_file)
        keep = scene.opacities >= cfg.scene.min_opacity
        rep = ClearanceChecker(scene.subset(keep), robot).check(densify(poses[:, 1:5], 0.02))
        yaw = np.unwrap(poses[:, 4])
        speed = np.linalg.norm(np.diff(poses[:, 1:3], axis=0), axis=1) / np.maximum(np.diff(poses[:, 0]), 1e-9)
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_plan(args.plot, scene.subset(keep), robot, poses, guess, height=cfg.robot.planning_height,
                  title=f"foci_ros demo: {cfg.scene.splat_path}, goal -> Path in {latency:.2f} s")
        print("-" * 72)
        print(f" scene           {cfg.scene.splat_path}: {len(scene)} Gaussians (min opacity {cfg.scene.min_opacity})")
        print(f" path            {len(msg.poses)} poses in frame '{msg.header.frame_id}', "
              f"{poses[-1, 0]:.2f} s long, {float(np.sum(np.linalg.norm(np.diff(poses[:, 1:4], axis=0), axis=1))):.2f} m")
        print(f" start -> end    {np.round(poses[0, 1:5], 3).tolist()} -> {np.round(poses[-1, 1:5], 3).tolist()}")
        print(f" goal error      {np.linalg.norm(poses[-1, 1:3] - goal[:2]):.3f} m")
        print(f" yaw             from {np.degrees(yaw[0]):.0f} to {np.degrees(yaw[-1]):.0f} deg, range "
              f"{np.degrees(np.ptp(yaw)):.0f} deg (turns to pass the doorway)")
        print(f" max speed       {speed.max():.2f} m/s")
        print(f" clearance       {rep.min_clearance_m:.3f} m (independent box vs 2-sigma check): "
              f"{'collision-free' if rep.collision_free else 'COLLISION'}")
        print(f" goal -> path    {latency:.2f} s (planner start-up {t_goal - t0:.1f} s)")
        print(f" plot            {args.plot}")
        print("-" * 72)
        code = 0 if rep.collision_free else 1
    finally:
        client.close()
        rc = stop_planner(proc)
        print(f"demo: planner stopped with SIGINT, exit code {rc}")
        if rc != 0:
            code = 1
    return code


if __name__ == "__main__":
    sys.exit(main())
