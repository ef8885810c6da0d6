"""The ``planner`` node: goals in, collision-checked ``nav_msgs/Path`` with yaw out.

Run: ``ros2 run foci_ros planner --ros-args --params-file config/planner.yaml``.

Interface (Nav2 conventions; frames from parameters):

=====================  ==================================  ===========================================
topic                  type                                QoS
=====================  ==================================  ===========================================
``goal_pose`` (in)     geometry_msgs/PoseStamped           reliable, volatile, depth 5 (RViz 2D Goal)
``initialpose`` (in)   geometry_msgs/PoseWithCovStamped    reliable, volatile, depth 5 (RViz 2D Pose)
``points`` (in)        sensor_msgs/PointCloud2             sensor data (best effort, depth 5)
``plan`` (out)         nav_msgs/Path                       reliable, transient local, depth 1
``plan_markers`` (out) visualization_msgs/MarkerArray      reliable, transient local, depth 1
``localized_pose``     geometry_msgs/PoseWithCovStamped    reliable, volatile, depth 10
``odometry``           nav_msgs/Odometry                   reliable, volatile, depth 10
``/diagnostics``       diagnostic_msgs/DiagnosticArray     reliable, volatile, depth 10
=====================  ==================================  ===========================================

The node only translates messages and parameters; planning is :class:`foci_ros.planner.Planner`
and localization :class:`foci_ros.localization.MapLocalizer`. Planning runs on a worker thread:
the executor keeps serving goals and parameters during a solve, a newer goal cancels the running
solve, and a result whose goal has been superseded is dropped, never published.
"""
from __future__ import annotations

import dataclasses
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data)
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from ..config import ConfigError, FociConfig, ParamSpec, parameter_specs
from . import conversions as conv

#: groups whose change needs a new Planner (scene structures depend on them)
_REBUILD_GROUPS = ("scene", "robot", "collision", "guess", "check")


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """ROS parameter descriptor (description, range, read-only) from a config spec."""
    types = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
             float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
             list: ParameterType.PARAMETER_DOUBLE_ARRAY}
    d = ParameterDescriptor(name=spec.name, type=types[spec.type], description=spec.description,
                            read_only=spec.read_only)
    if spec.type is float and spec.lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi),
                                                     step=0.0)]
    if spec.type is int and spec.lo is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=0)]
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.length:
        d.additional_constraints = f"{spec.length} numbers"
    return d


@dataclass
class _Request:
    seq: int
    goal: np.ndarray  # (4,) map frame
    received: float
    stamp: str  # the goal message's header stamp "sec.nanosec", echoed in the answer


class PlannerNode(Node):
    """rclpy wrapper of the FOCI planner (see the module docstring for the interface)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("planner", **kwargs)
        self._specs = parameter_specs()
        for name, spec in self._specs.items():
            self.declare_parameter(name, spec.default, _descriptor(spec))
        values = {name: self.get_parameter(name).value for name in self._specs}
        try:
            self.config = FociConfig().updated(values)
        except ConfigError as exc:
            self.get_logger().fatal(f"invalid parameter: {exc}")
            raise
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._request: _Request | None = None
        self._seq = 0
        self._shutdown = False
        self._initialpose: np.ndarray | None = None
        self._localized: np.ndarray | None = None
        self._last_result = None
        self._last_result_msg = "no goal yet"
        self._scene_msg = ""
        self._loc_status = "no scan yet"
        self.planner = None
        self.builtin = None
        self.localizer = None

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        reliable5 = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
        self.plan_pub = self.create_publisher(Path, "plan", latched)
        self.marker_pub = self.create_publisher(MarkerArray, "plan_markers", latched)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, "localized_pose", 10)
        self.odom_pub = self.create_publisher(Odometry, "odometry", 10)

        self._load_scene(self.config)  # raises on a bad start-up scene: nothing to keep
        self.create_subscription(PoseStamped, "goal_pose", self._on_goal, reliable5)
        self.create_subscription(PoseWithCovarianceStamped, "initialpose", self._on_initialpose, reliable5)
        self._scan_group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(PointCloud2, "points", self._on_points, qos_profile_sensor_data,
                                 callback_group=self._scan_group)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_timer(1.0, self._publish_diagnostics)
        self._tf = None
        try:  # TF map -> odom only where tf2_ros exists (apt installs; not on PyPI)
            from tf2_ros import TransformBroadcaster
            self._tf = TransformBroadcaster(self)
        except ImportError:
            self.get_logger().info("tf2_ros not available: map->odom is published as poses only")
        self._worker = threading.Thread(target=self._work, name="foci-planner", daemon=True)
        self._worker.start()
        self.get_logger().info(f"ready: {self._scene_msg}; waiting for goals on 'goal_pose'")

    # ------------------------------------------------------------------ scene / planner
    def _load_scene(self, cfg: FociConfig) -> None:
        """Build scene, planner and localizer for ``cfg``; on failure nothing changes."""
        from ..maps import load_configured
        from ..planner import Planner

        t0 = time.perf_counter()
        scene, built = load_configured(cfg.scene)
        planner = Planner(scene, cfg)
        localizer = self._make_localizer(planner.scene, cfg)
        with self._lock:
            self.planner, self.builtin, self.localizer = planner, built, localizer
            self.config = cfg
        self._scene_msg = (f"scene '{cfg.scene.splat_path}' with {len(planner.scene)} Gaussians on "
                           f"{planner.overlap.device}, loaded in {time.perf_counter() - t0:.2f} s")

    def _make_localizer(self, scene, cfg: FociConfig):
        if not cfg.localization.enabled:
            return None
        try:
            from ..localization import MapLocalizer
        except ImportError as exc:  # open3d / kiss-icp missing: plan without localization
            self.get_logger().warn(f"localization disabled: {exc}")
            return None
        return MapLocalizer(scene, dataclasses.replace(cfg.localization))

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in self._specs}
        try:
            new_cfg = self.config.updated(changes)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        rebuild = any(name.split(".")[0] in _REBUILD_GROUPS for name in changes)
        if rebuild:
            try:
                self._load_scene(new_cfg)
            except Exception as exc:  # noqa: BLE001 - any failure keeps the last good scene
                msg = f"kept the previous scene: {type(exc).__name__}: {exc}"
                self.get_logger().error(msg)
                return SetParametersResult(successful=False, reason=msg)
            self.get_logger().info(self._scene_msg)
        elif any(name.startswith("localization.") for name in changes):
            try:  # a new localizer for the new parameters (the map stays)
                localizer = self._make_localizer(self.planner.scene, new_cfg)
            except Exception as exc:  # noqa: BLE001 - keep the running localizer
                msg = f"kept the previous localizer: {type(exc).__name__}: {exc}"
                self.get_logger().error(msg)
                return SetParametersResult(successful=False, reason=msg)
            with self._lock:
                self.config = new_cfg
                self.localizer = localizer
                self._localized = None
                self.planner.update_config(new_cfg)
            self._loc_status = "localizer rebuilt for new parameters; no scan yet"
        else:
            with self._lock:
                self.config = new_cfg
                if self.planner is not None:
                    self.planner.update_config(new_cfg)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs
    def _frame_ok(self, frame: str, what: str) -> bool:
        want = self.config.node.global_frame
        if frame not in ("", want):
            self.get_logger().error(f"rejected {what} in frame '{frame}': only '{want}' is supported "
                                    f"(no tf2 here; transform it before sending)")
            return False
        return True

    def _on_goal(self, msg: PoseStamped) -> None:
        if not self._frame_ok(msg.header.frame_id, "goal"):
            return
        try:
            goal = conv.pose_stamped_to_array(msg)
        except conv.ConversionError as exc:
            self.get_logger().error(f"rejected goal: {exc}")
            return
        if self.config.robot.legged:
            goal[2] = self.config.robot.planning_height
        stamp = f"{msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}"
        with self._wake:
            self._seq += 1
            dropped, self._request = self._request, _Request(self._seq, goal, time.monotonic(), stamp)
            planner = self.planner
            self._wake.notify()
        if dropped is not None:  # queued but never started: answer it too
            self._answer(dropped, "CANCELED", "superseded by a newer goal before planning started")
        if planner is not None:
            planner.cancel()  # preempt a running solve; the worker picks the newest goal
        self.get_logger().info(f"goal #{self._seq}: {np.round(goal, 3).tolist()}")

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        if not self._frame_ok(msg.header.frame_id, "initialpose"):
            return
        try:
            pose = conv.pose_with_cov_to_array(msg)
        except conv.ConversionError as exc:
            self.get_logger().error(f"rejected initialpose: {exc}")
            return
        self._initialpose = pose
        self._localized = None  # a new manual pose overrides the old estimate
        if self.localizer is not None:
            self.localizer.set_pose(pose)
        self.get_logger().info(f"initial pose {np.round(pose, 3).tolist()}")

    def _on_points(self, msg: PointCloud2) -> None:
        loc = self.localizer
        if loc is None:
            return
        try:
            pts = conv.pointcloud2_to_xyz(msg)
        except conv.ConversionError as exc:
            self._loc_status = f"rejected scan: {exc}"
            self.get_logger().error(self._loc_status)
            return
        if len(pts) < 100:
            self._loc_status = f"rejected scan: only {len(pts)} finite points"
            self.get_logger().warn(self._loc_status)
            return
        if loc.last_good is None and self._initialpose is None and self._localized is None:
            loc.set_pose(self._fallback_start())
        res = loc.update(pts)
        if not res.accepted:
            self._loc_status = f"alignment rejected ({res.reason}); kept the last map->odom"
            self.get_logger().warn(self._loc_status, throttle_duration_sec=2.0)
            return
        self._localized = np.asarray(res.pose_xyzyaw, dtype=np.float64)
        self._loc_status = f"ok: fitness {res.fitness:.2f}, rmse {res.inlier_rmse:.3f} m, {res.time_s * 1e3:.0f} ms"
        x, y, z, yaw = self._localized.tolist()
        frame = self.config.node.global_frame
        self.pose_pub.publish(conv.make_pose_with_cov(x, y, z, yaw, res.covariance, frame, msg.header.stamp))
        self.odom_pub.publish(conv.make_odometry(x, y, z, yaw, res.covariance, frame, msg.header.stamp,
                                                 child_frame_id=self.config.node.base_frame))
        if self._tf is not None:
            self._tf.sendTransform(conv.make_transform(loc.map_to_odom, frame, "odom", msg.header.stamp))

    def _fallback_start(self) -> np.ndarray:
        cfg = self.config
        if cfg.node.use_scene_start and self.builtin is not None:
            return np.asarray(self.builtin.start, dtype=np.float64).copy()
        return np.asarray(cfg.node.start_pose, dtype=np.float64)

    def current_start(self) -> tuple[np.ndarray, str]:
        """Start pose for the next plan and where it came from."""
        if self._localized is not None:
            return self._localized.copy(), "localization"
        if self._initialpose is not None:
            return self._initialpose.copy(), "initialpose"
        return self._fallback_start(), "parameter"

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        while True:
            with self._wake:
                while self._request is None and not self._shutdown:
                    self._wake.wait()
                if self._shutdown:
                    return
                req, self._request = self._request, None
                planner = self.planner
            start, source = self.current_start()
            try:
                result = planner.plan(start, req.goal)
            except Exception as exc:  # noqa: BLE001 - the node must survive any planner bug
                self.get_logger().error(f"goal #{req.seq}: planner error {type(exc).__name__}: {exc}")
                self._answer(req, "UNKNOWN", f"planner error {type(exc).__name__}: {exc}")
                continue
            with self._lock:
                stale = self._seq != req.seq
            if stale:
                self.get_logger().info(f"goal #{req.seq} superseded; its result is dropped")
                self._answer(req, "CANCELED", "superseded by a newer goal; result dropped")
                continue
            self._last_result = result
            if result.success:
                self._publish_plan(result, planner)
                self._last_result_msg = (f"goal #{req.seq}: path of {result.path_length_m:.2f} m, "
                                         f"clearance {result.min_clearance_m:.3f} m, "
                                         f"{result.total_time_s:.2f} s (start from {source})")
                self.get_logger().info(self._last_result_msg)
            else:
                self._last_result_msg = (f"goal #{req.seq} FAILED {result.code} "
                                         f"({result.code_value}): {result.message}; nothing published")
                self.get_logger().error(self._last_result_msg)
            self._answer(req, result.code, self._last_result_msg, result)

    def _answer(self, req: _Request, code: str, message: str, result=None) -> None:
        """One diagnostics message per goal: its stamp, result code and message."""
        from ..planner import RESULT_CODES
        self._publish_diagnostics(extra={"goal_stamp": req.stamp, "goal_seq": req.seq, "goal_code": code,
                                         "goal_code_value": RESULT_CODES.get(code, 200),
                                         "goal_message": message,
                                         "goal_time_s": result.total_time_s if result is not None else 0.0})

    def _publish_plan(self, result, planner) -> None:
        frame = self.config.node.global_frame
        stamp = self.get_clock().now().to_msg()
        self.plan_pub.publish(conv.make_path(result.poses, frame, stamp))
        if not self.config.node.publish_markers:
            return
        poses = result.poses
        dt = poses[1, 0] - poses[0, 0] if len(poses) > 1 else 1.0
        step = max(1, int(round(self.config.node.marker_every_s / max(dt, 1e-9))))
        idx = sorted(set(range(0, len(poses), step)) | {len(poses) - 1})
        rm, rc = planner.robot.world_gaussians(poses[idx, 1:5])
        w, v = np.linalg.eigh(rc.reshape(-1, 3, 3))
        m = planner.robot.n_gaussians
        colours = np.tile(np.array([[0.1, 0.8, 0.1, 0.6], [0.9, 0.1, 0.1, 0.6], [0.1, 0.2, 0.9, 0.6]])[
            np.arange(m) % 3], (len(idx), 1))
        arr = conv.make_marker_array(frame, stamp, gaussian_means=rm.reshape(-1, 3), gaussian_rotations=v,
                                     gaussian_sigmas=np.sqrt(np.maximum(w, 0)), gaussian_color=colours,
                                     gaussian_ns="robot", path_xyz=poses[:, 1:4], path_ns="plan")
        if len(result.guess_path):
            arr.markers.append(conv.path_marker(result.guess_path, frame, stamp, ns="astar_guess",
                                                width=0.03, color=(1.0, 0.6, 0.0, 0.8)))
        self.marker_pub.publish(arr)

    def _publish_diagnostics(self, extra: dict | None = None) -> None:
        r = self._last_result
        level = 0 if r is None or r.success else 1
        kv = {"scene": self.config.scene.splat_path,
              "gaussians": len(self.planner.scene) if self.planner else 0,
              "device": self.planner.overlap.device if self.planner else "",
              "last_result": self._last_result_msg,
              "last_code": r.code if r is not None else "NONE",
              "last_total_time_s": r.total_time_s if r is not None else 0.0,
              "localization": self._loc_status, **(extra or {})}
        self.diag_pub.publish(conv.make_diagnostic_array("foci_ros: planner", level, self._last_result_msg,
                                                         kv, self.get_clock().now().to_msg()))

    def destroy_node(self) -> None:
        with self._wake:
            self._shutdown = True
            self._wake.notify_all()
        if self.planner is not None:
            self.planner.cancel()
        self._worker.join(timeout=10.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run foci_ros planner``; exits 0 on SIGINT / SIGTERM."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = PlannerNode()
        executor = MultiThreadedExecutor(num_threads=2)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - start-up failure: one clear line, non-zero exit
        print(f"planner: {type(exc).__name__}: {exc}", file=sys.stderr)
        code = 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
