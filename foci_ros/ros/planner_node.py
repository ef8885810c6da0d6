"""The ``planner`` lifecycle node: goals in, collision-checked ``nav_msgs/Path`` with yaw out.

Run: ``ros2 run foci_ros planner --ros-args --params-file config/planner.yaml`` (or
``ros2 launch foci_ros planner.launch.py``).

Lifecycle (rclpy managed node, Nav2 style): *configure* loads the scene, builds the planner and
localizer and warms the collision kernels; *activate* starts serving goals and publishes the map
cloud; *deactivate* cancels the running solve and stops serving; *cleanup* releases the scene.
With ``node.autostart`` (default true) the node configures and activates itself at start-up,
so ``ros2 run`` works without a lifecycle manager.

Interface (Nav2 conventions; frames from parameters): the topics, the action, their types and
QoS are listed once, in the README's "ROS interface" table.

Every goal (topic or action) gets exactly one answer: a /diagnostics message with its stamp,
sequence number, result code and message, and one log line, as soon as it is decided. Planning
runs on a worker thread: a newer goal (topic or action) preempts the running one, whose answer
is CANCELED (209) and whose result is never published.

What a failure does to the executing plan (docs/nav2.md, "Failures and the executing plan"):
a goal refused before planning (not active; non-finite, zero-quaternion or non-planar pose, a
frame the node cannot resolve: INVALID_INPUT 210; no transform or robot state now: TF_ERROR)
preempts nothing and publishes nothing. A goal that was queued (it preempted the running one)
and then fails brings the robot to rest along the path it is executing: a stop trajectory on
``plan`` (:mod:`foci_ros.ros.execution`), or an empty Path when nothing is on its way; the
markers are cleared with it. A goal moved off an obstacle (``goal.search_radius``) succeeds
and says so in its answer (requested and planned pose, distance).

The node only translates messages and parameters; planning is :class:`foci_ros.planner.Planner`,
localization :class:`foci_ros.localization.MapLocalizer`, message building
:mod:`foci_ros.ros.conversions`, :mod:`~foci_ros.ros.pointcloud`, :mod:`~foci_ros.ros.markers` and
:mod:`~foci_ros.ros.diagnostics`, and the action server :mod:`foci_ros.ros.nav2_action`.
"""
from __future__ import annotations

import dataclasses
import sys
import threading
import time
from typing import Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from ..config import ConfigError, FociConfig, parameter_specs
from . import conversions as conv
from .diagnostics import make_diagnostic_array
from .execution import Execution
from .goal_intake import Refused, goal_in_map, moved_goal
from .goal_queue import GoalQueue, GoalRequest, Outcome
from .markers import make_marker_array, plan_markers
from .parameters import declare_all
from .pointcloud import make_map_cloud
from .process import WORKER_JOIN_TIMEOUT_S, run
from ..result_codes import ResultCode

__all__ = ["PlannerNode", "Outcome", "main"]

#: groups whose change needs a new Planner (scene structures depend on them)
_REBUILD_GROUPS = ("scene", "robot", "collision", "guess", "check")
#: result codes (Nav2's ComputePathToPose codes plus CANCELED 209 and INVALID_INPUT 210)
_CANCELED, _INVALID = ResultCode.CANCELED, ResultCode.INVALID_INPUT


class PlannerNode(LifecycleNode):
    """rclpy lifecycle wrapper of the FOCI planner (see the module docstring for the interface)."""

    #: odometry, localization, map->odom and the plans' start (:mod:`foci_ros.ros.robot_state`);
    #: None while unconfigured
    robot_state = None
    #: the live obstacle layer (:mod:`foci_ros.ros.live_node`); None while unconfigured
    live_node = None

    def __init__(self, *, on_finalized: Callable[[], None] | None = None, **kwargs) -> None:
        """``on_finalized``: called after the lifecycle *shutdown* transition (``main`` ends the
        process then); other ``kwargs`` go to rclpy's node."""
        super().__init__("planner", **kwargs)
        self._on_finalized = on_finalized
        # an invalid transition (configure while active) is answered success = false instead of
        # raising RCLError out of the service callback (which ends rclpy's executor)
        self._service_change_state.callback = self._on_change_state_request
        self._specs = parameter_specs()
        values = declare_all(self, self._specs)
        try:
            self.config = FociConfig().updated(values)
        except ConfigError as exc:
            self.get_logger().fatal(f"invalid parameter: {exc}")
            raise
        self._lock = threading.RLock()
        self.goals = GoalQueue()
        #: the trajectory the robot is executing (the last published plan, replan or stop)
        self.execution = Execution()
        self._active = False
        self._worker: threading.Thread | None = None
        #: planner threads that were still busy when stopped (not waited for; see stop_worker)
        self.abandoned_workers: list[threading.Thread] = []
        self._last_result = None
        self._last_result_msg = "no goal yet"
        self._last_code = ResultCode.NONE
        self._scene_msg = ""
        self._loc_status = "no scan yet"
        self._configure_error = ""
        self.planner = None
        self.builtin = None
        self.localizer = None
        self.action_server = None
        self.action_status = "not configured"
        self._entities: list = []  # (kind, handle) created by configure, destroyed by cleanup
        self._tf = None

        # diagnostics are served in every lifecycle state (a manager sees why configure failed)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_timer(1.0, self._publish_diagnostics)
        if self.config.node.autostart:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise RuntimeError(f"configure failed: {self._configure_error}")
            if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                raise RuntimeError("activate failed")
        else:
            self.get_logger().info("autostart is off: waiting for the configure transition")

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the scene, build planner and localizer, warm the kernels, create the interface."""
        try:
            self._load_scene(self.config)
            self._warm_up()
        except Exception as exc:  # noqa: BLE001 - a bad scene leaves the node unconfigured
            self._configure_error = f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"configure failed: {self._configure_error}")
            return TransitionCallbackReturn.FAILURE
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        reliable5 = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
        self.plan_pub = self._pub(Path, "plan", latched)
        self.marker_pub = self._pub(MarkerArray, "plan_markers", latched)
        self.map_pub = self._pub(PointCloud2, "map_cloud", latched)
        from .robot_state import RobotStateBridge  # odom in; localized_pose, odometry, map_to_odom out
        self.robot_state = RobotStateBridge(self, self.config, self._pub, self._sub, self._publish)
        from .live_node import LiveNode  # live_obstacles, clear_live_obstacles; scans -> the World
        self.live_node = LiveNode(self, self._pub)
        self._sub(PoseStamped, "goal_pose", self._on_goal, reliable5)
        self._sub(PoseWithCovarianceStamped, "initialpose", self._on_initialpose, reliable5)
        # depth 1: a scan callback slower than the sensor works on the newest scan, not a queue
        # of old ones (measured: 0.5-1.4 s behind with depth 5 while planning on 2 cores)
        self._sub(PointCloud2, "points", self._on_points, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE),
                  callback_group=MutuallyExclusiveCallbackGroup())
        from .nav2_action import create_server
        self.action_server, self.action_status = create_server(self)
        if self.action_server is not None:
            self.get_logger().info(self.action_status)
        else:
            self.get_logger().warn(self.action_status)
        generation = self.goals.restart()
        self._worker = threading.Thread(target=self._work, args=(generation,), name="foci-planner",
                                        daemon=True)
        self._worker.start()
        self.get_logger().info(f"configured: {self._scene_msg}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start serving goals; publish the map cloud (latched)."""
        ret = super().on_activate(state)  # enables the lifecycle publishers
        if ret != TransitionCallbackReturn.SUCCESS:
            return ret
        self._active = True
        self._publish_map_cloud()
        self.get_logger().info("active: waiting for goals on 'goal_pose'"
                               + (" and 'compute_path_to_pose'" if self.action_server else ""))
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop serving: cancel the queued and the running goal (answered CANCELED)."""
        self._active = False
        self._cancel_all("canceled: the node was deactivated")
        self.get_logger().info("inactive: goals are rejected until activated again")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the worker and release the interface and the scene."""
        self._release("canceled: the node was cleaned up")
        self.get_logger().info("unconfigured: scene released")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Cancel any goal (logged as canceled by shutdown) and release everything; then the
        process ends (``on_finalized``): a finalized node serves nothing."""
        self._active = False
        self._release("canceled by shutdown")
        if self._on_finalized is not None:
            self.get_logger().info("finalized: the process ends")
            self._on_finalized()
        return TransitionCallbackReturn.SUCCESS

    def _on_change_state_request(self, req, resp):
        """The ``change_state`` service: rclpy's handler, with transitions that are invalid in
        the current state answered ``success = false`` (and logged) instead of crashing."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        try:
            return self._LifecycleNodeMixin__on_change_state(req, resp)
        except _rclpy.RCLError as exc:
            state = self._state_machine.current_state[1]
            self.get_logger().warn(f"lifecycle transition {req.transition.id} "
                                   f"'{req.transition.label}' refused in state '{state}': {exc}")
            resp.success = False
            return resp

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release everything; the node goes back to unconfigured."""
        self._active = False
        self._release("canceled: lifecycle error")
        return TransitionCallbackReturn.SUCCESS

    def _pub(self, msg_type, topic: str, qos):
        pub = self.create_lifecycle_publisher(msg_type, topic, qos)
        self._entities.append(("pub", pub))
        return pub

    def _sub(self, msg_type, topic: str, callback, qos, **kwargs):
        sub = self.create_subscription(msg_type, topic, callback, qos, **kwargs)
        self._entities.append(("sub", sub))
        return sub

    def _release(self, reason: str) -> None:
        self.stop_worker(reason)
        if self.action_server is not None:
            self.action_server.destroy()
            self.action_server, self.action_status = None, "not configured"
        for kind, handle in reversed(self._entities):
            if kind == "pub":
                self.destroy_lifecycle_publisher(handle)
            else:
                self.destroy_subscription(handle)
        self._entities.clear()
        with self._lock:
            self.planner = self.builtin = self.localizer = None
        self.execution.clear()
        if self.robot_state is not None:
            self.robot_state.close()
        self.robot_state = None
        if self.live_node is not None:
            self.live_node.close()
        self.live_node = None

    def stop_worker(self, reason: str = "canceled by shutdown", timeout: float | None = None) -> bool:
        """Cancel the queued and running goals with ``reason`` and join the worker thread for at
        most ``timeout`` seconds (default :data:`WORKER_JOIN_TIMEOUT_S`). Returns whether it ended.

        A cancelled solve stops at its next IPOPT iteration and skips the cost evaluations in
        between, but a solver build (CasADi, seconds on a loaded CPU) cannot be interrupted: a
        worker still busy after ``timeout`` is not waited for. Its running goal is answered
        CANCELED with ``reason`` from this thread (the answer is claimed once, so the worker's
        own later answer is dropped); the thread is a daemon of a retired generation and takes
        no more goals.
        """
        timeout = WORKER_JOIN_TIMEOUT_S if timeout is None else timeout
        self.goals.stop()
        self._cancel_all(reason)
        worker, self._worker = self._worker, None
        if worker is None or worker is threading.current_thread():
            return True
        worker.join(timeout=timeout)
        if not worker.is_alive():
            return True
        running = self.goals.running
        if running is not None:
            self._finish(running, _CANCELED, f"goal #{running.seq} {reason} (the planner thread was "
                                             f"busy, e.g. building a solver, and not waited for)")
        self.abandoned_workers.append(worker)
        self.get_logger().warn(f"the planner thread was still busy {timeout} s after the stop "
                               f"request; not waiting for it")
        return False

    @property
    def serving(self) -> bool:
        """True while active (goals are planned); otherwise goals are answered and rejected."""
        return self._active and self.planner is not None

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

    def _warm_up(self) -> None:
        """One overlap evaluation so the collision kernels are compiled before the first goal."""
        t0 = time.perf_counter()
        lo, hi = self.planner.bounds
        probe = np.array([[*(0.5 * (lo + hi)), 0.0]] * 4, dtype=np.float64)
        self.planner.overlap.evaluate(probe, gradient=True)
        self._scene_msg += f"; kernels warmed in {time.perf_counter() - t0:.2f} s"

    def _make_localizer(self, scene, cfg: FociConfig):
        if not cfg.localization.enabled:
            return None
        try:
            from ..localization import MapLocalizer
        except ImportError as exc:  # open3d / kiss-icp missing: plan without localization
            self.get_logger().warn(f"localization disabled: {exc}")
            return None
        return MapLocalizer(scene, dataclasses.replace(cfg.localization))

    def _publish_map_cloud(self) -> None:
        n = self.config.node.map_cloud_max_points
        planner = self.planner
        if n <= 0 or planner is None or not self._active:
            return
        scene = planner.scene
        msg = make_map_cloud(scene.means, scene.opacities, self.config.node.global_frame,
                             self.get_clock().now().to_msg(), max_points=n)
        self._publish(self.map_pub, msg)

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in self._specs}
        try:
            new_cfg = self.config.updated(changes)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        rebuild = any(name.split(".")[0] in _REBUILD_GROUPS for name in changes)
        old_scene = self.config.scene
        if self.planner is None:  # unconfigured: the next configure uses the new values
            self.config = new_cfg
            return SetParametersResult(successful=True)
        if rebuild:
            try:
                self._load_scene(new_cfg)
            except Exception as exc:  # noqa: BLE001 - any failure keeps the last good scene
                msg = f"kept the previous scene: {type(exc).__name__}: {exc}"
                self.get_logger().error(msg)
                return SetParametersResult(successful=False, reason=msg)
            self.get_logger().info(self._scene_msg)
            self._publish_map_cloud()
            if (self.robot_state is not None and new_cfg.scene != old_scene
                    and not new_cfg.live.map_same_frame):  # another frame: the old pose means nothing here
                self.robot_state.invalidate(f"scene changed to '{new_cfg.scene.splat_path}'")
            if self.live_node is not None:  # a new layer; a latched plan through the new map is replaced
                self.get_logger().info(f"map change: {self.live_node.map_changed(self.planner)}")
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
                self.planner.update_config(new_cfg)
            self._loc_status = "localizer rebuilt for new parameters; no scan yet"
        else:
            with self._lock:
                self.config = new_cfg
                self.planner.update_config(new_cfg)
            if "node.map_cloud_max_points" in changes:
                self._publish_map_cloud()
            if self.live_node is not None and any(n.startswith("live.") for n in changes):
                self.live_node.reconfigure()
        if self.robot_state is not None:
            self.robot_state.update_config(self.config)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ goals
    def receive(self, goal_msg: PoseStamped, source: str, *, start_msg: PoseStamped | None = None,
                done: Callable[[Outcome], None] | None = None) -> int:
        """A goal message (and a start with the action's ``use_start``): checked, resolved to the
        map frame and queued (:meth:`submit`), or refused at once.

        Refused before planning (answered here; the running goal and the executing plan are not
        touched): the node is not active (UNKNOWN); a non-finite position, a zero quaternion, a
        non-planar orientation or a frame the node cannot resolve (INVALID_INPUT); a known frame
        without a transform now, or no robot state to start from (TF_ERROR). Goals in
        ``node.odom_frame`` are transformed with the map->odom correction, goals in
        ``node.base_frame`` with the robot's state at the goal's stamp. Returns the sequence
        number, or 0 when refused.
        """
        from ..state import NoStateError
        stamp = conv.stamp_key(goal_msg.header.stamp)
        if not self.serving:
            self.reject(stamp, source, ResultCode.UNKNOWN, f"rejected {source} goal: the planner is not active", done)
            return 0
        frame, rs = self.config.node.global_frame, self.robot_state
        try:
            goal = goal_in_map(goal_msg, "goal", frame, rs)
            start = goal_in_map(start_msg, "start", frame, rs) if start_msg is not None else None
            if start is None:  # a start must exist now (the worker reads it again when it plans)
                self.start_state()
        except Refused as exc:
            self.reject(stamp, source, exc.code, f"rejected goal: {exc}", done)
            return 0
        except NoStateError as exc:
            self.reject(stamp, source, ResultCode.TF_ERROR, f"rejected goal: {exc}", done)
            return 0
        return self.submit(goal, stamp, source, start=start, done=done)

    def submit(self, goal: np.ndarray, stamp: str, source: str, *, start: np.ndarray | None = None,
               done: Callable[[Outcome], None] | None = None) -> int:
        """Queue a planning request; it preempts the queued and the running one.

        ``goal`` / ``start``: (4,) [x, y, z, yaw], metres / rad, map frame (``start`` None: the
        current start, see :meth:`current_start`). ``done`` is called once with the
        :class:`Outcome` (from the worker thread or here). Returns the goal's sequence number,
        or 0 when it was answered at once (the node is not active).
        """
        received = time.monotonic()
        if not self.serving:
            self.reject(stamp, source, ResultCode.UNKNOWN, f"rejected {source} goal: the planner is not active", done)
            return 0
        goal = np.asarray(goal, dtype=np.float64).copy()
        if start is not None:
            start = np.asarray(start, dtype=np.float64).copy()
        if self.config.robot.legged:
            goal[2] = self.config.robot.planning_height
            if start is not None:
                start[2] = self.config.robot.planning_height
        # the running goal is marked preempted: its cancel check stops its solve, and the worker
        # then takes this one
        req, dropped, _ = self.goals.push(goal, received, stamp, source, start=start, done=done)
        self.get_logger().info(f"goal #{req.seq} from {source}: {np.round(goal, 3).tolist()}")
        if dropped is not None:  # queued but never started: answer it too
            self._finish(dropped, _CANCELED, f"preempted by a newer goal on {source} (#{req.seq}) "
                                             f"before planning started")
        return req.seq

    def reject(self, stamp: str, source: str, code: ResultCode, reason: str,
               done: Callable[[Outcome], None] | None = None) -> None:
        """Answer a goal that never becomes a planning request (``code``, e.g. INVALID_INPUT)."""
        self._finish(GoalRequest(0, None, time.monotonic(), stamp, source, done=done), code, reason)

    def cancel_goal(self, seq: int, reason: str) -> bool:
        """Cancel request ``seq`` if it is queued or running; False when it is already decided."""
        where, req = self.goals.cancel(seq, reason)  # a running one is marked: its solve stops
        if where == "queued":
            self._finish(req, _CANCELED, reason)
        return bool(where)

    def _cancel_all(self, reason: str) -> None:
        queued, _ = self.goals.cancel_all(reason)  # the running one is marked: its solve stops
        if queued is not None:
            self._finish(queued, _CANCELED, reason)

    def _on_goal(self, msg: PoseStamped) -> None:
        self.receive(msg, "goal_pose")

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            ps = PoseStamped(header=msg.header, pose=msg.pose.pose)
            pose = conv.goal_to_array(ps, self.config.node.global_frame, "initialpose")
        except conv.ConversionError as exc:
            self.get_logger().error(f"rejected {exc}")
            return
        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        if self.robot_state is not None:  # the map->odom correction (with odometry) or the start; the seed
            self.robot_state.on_initialpose(msg.header.stamp, pose, self.localizer, covariance=cov)
        if self.live_node is not None:  # live voxels placed with the pose it corrects are no evidence
            self.live_node.clear("an initial pose")
        self.get_logger().info(f"initial pose {np.round(pose, 3).tolist()}")

    def _on_points(self, msg: PointCloud2) -> None:
        loc = self.localizer
        if loc is None or not self._active:
            return
        rs = self.robot_state
        if rs is None:  # released meanwhile
            return
        # frame check, odometry at the scan's stamp, localization, localized_pose / odometry / map->odom
        self._loc_status = rs.on_scan(msg, loc, self._fallback_start)
        if not self._loc_status.startswith("ok"):
            self.get_logger().warn(self._loc_status, throttle_duration_sec=2.0)
        elif self.live_node is not None:  # the accepted scan -> live layer -> re-check, the World
            self.live_node.on_scan(msg, loc, self.planner)

    def _fallback_start(self) -> np.ndarray:
        cfg = self.config
        if cfg.node.use_scene_start and self.builtin is not None:
            return np.asarray(self.builtin.start, dtype=np.float64).copy()
        return np.asarray(cfg.node.start_pose, dtype=np.float64)

    def current_start(self) -> tuple[np.ndarray, str]:
        """Start pose for the next plan, (4,) [x, y, z, yaw] map frame, and where it came from
        (see :meth:`start_state`; raises NoStateError)."""
        _, pose, _, source = self.start_state()
        return pose, source

    def start_state(self) -> tuple[float | None, np.ndarray, np.ndarray | None, str]:
        """``(t_start, start (4,), velocity (4,) or None, source)`` of a plan started now.

        The robot's state (map frame) at ``t_start``, the node-clock time (seconds) the plan is
        expected to be published, from odometry + localization (``robot_state``); with
        ``node.start_source = auto`` and none of them, a built-in scene's default start
        (``node.use_scene_start``; ``t_start`` None, standing). Raises
        :class:`foci_ros.state.NoStateError` with the reason otherwise.
        """
        from ..state import NoStateError
        rs = self.robot_state
        if rs is None:
            raise NoStateError("no robot state: the node is not configured")
        try:
            return rs.start_for_plan()
        except NoStateError as exc:
            cfg = self.config.node
            if cfg.start_source == "auto" and self.builtin is not None:
                if cfg.use_scene_start:
                    return None, np.asarray(self.builtin.start, dtype=np.float64).copy(), None, \
                        f"the built-in scene's start ({exc})"
                raise NoStateError(f"{exc} (node.use_scene_start is off: the built-in scene's "
                                   f"default start is not used)") from None
            raise

    # ------------------------------------------------------------------ worker
    def _work(self, generation: int) -> None:
        while True:
            req = self.goals.take(generation)
            if req is None:
                return
            try:
                self._plan_one(req, self.planner)
            finally:
                self.goals.finished(req)

    def _plan_one(self, req: GoalRequest, planner) -> None:
        from ..state import NoStateError
        t_read, t_start, velocity = time.monotonic(), None, None
        if req.start is not None:
            start, source = req.start, "the action's start"
        else:
            try:  # where the robot will be when the plan is published, and its velocity
                t_start, start, velocity, source = self.start_state()
            except NoStateError as exc:
                self._finish(req, ResultCode.TF_ERROR, f"goal #{req.seq}: {exc}")
                return
            if t_start is not None:  # following the executing plan: continue it at t_start
                start, velocity, source = self._continue_executing(t_start, start, velocity, source)
        plan = planner.plan if self.live_node is None else self.live_node.plan_for(planner, t_start)
        try:
            result = plan(start, req.goal, start_velocity=velocity, cancel=self.goals.cancel_check(req))
        except Exception as exc:  # noqa: BLE001 - the node must survive any planner bug
            self._finish(req, ResultCode.UNKNOWN, f"goal #{req.seq}: planner error {type(exc).__name__}: {exc}")
            return
        reason = self.goals.cancel_reason(req)
        if reason:  # preempted, canceled, deactivated or shutting down: the result is dropped
            self._finish(req, _CANCELED, f"goal #{req.seq} {reason}; result dropped", result=result)
            return
        self._last_result = result
        if result.success:
            path = self._publish_plan(result, planner, t_start)
            if self.robot_state is not None and t_start is not None:
                self.robot_state.record_plan_time(time.monotonic() - t_read)
            msg = (f"goal #{req.seq}: path of {result.path_length_m:.2f} m, clearance "
                   f"{result.min_clearance_m:.3f} m, {result.total_time_s:.2f} s (start from {source})")
            moved = moved_goal(req.goal, result.goal, legged=self.config.robot.legged,
                               search_radius=self.config.goal.search_radius)
            if moved:
                msg += f"; {moved['goal_moved']}"
                self.get_logger().warn(f"goal #{req.seq}: {moved['goal_moved']}")
            self._finish(req, result.code, msg, result=result, path=path, extra=moved)
            if (self.config.planning.replan_rate > 0 or self._live_follows()) and req.done is None:
                self._replan(req, planner, result, t_start)  # topic goals only
        else:
            self._finish(req, result.code, f"goal #{req.seq} FAILED {result.code} ({result.code_value}): "
                                           f"{result.message}", result=result)

    def _continue_executing(self, t_start: float, start: np.ndarray, velocity: np.ndarray,
                            source: str) -> tuple[np.ndarray, np.ndarray, str]:
        """The plan's start: the executing trajectory's state at ``t_start`` while the robot
        follows it (:meth:`foci_ros.ros.execution.Execution.continuation`), else the measured
        one as given."""
        from ..state import NoStateError
        rs = self.robot_state
        if rs is None:
            return start, velocity, source
        now = rs.now()
        try:
            measured, _, _ = rs.state_at(now)
        except NoStateError:
            return start, velocity, source
        cont = self.execution.continuation(t_start, now, measured, self.config.planning.replan_max_drift)
        if cont is None:
            return start, velocity, source
        pose, vel = cont
        if self.config.robot.legged:
            pose[2] = self.config.robot.planning_height
        return pose, vel, f"{source}, continuing the executing plan"

    def _replan(self, req: GoalRequest, planner, result, t_start: float | None) -> None:
        """Stay with topic goal ``req`` and replan it (:func:`foci_ros.ros.replanning.replan_loop`)
        until it is reached, preempted, canceled or the node stops."""
        from .replanning import ReplanPorts, replan_loop
        goals = self.goals

        def should_exit() -> bool:
            return bool(goals.cancel_reason(req) or goals.queued is not None or goals.stopped
                        or (self.config.planning.replan_rate <= 0 and not self._live_follows()))

        ports = ReplanPorts(
            publish_plan=lambda plan, t_s: self._publish_plan(plan, self.planner or planner, t_s),
            publish_diagnostics=lambda extra: self._publish_diagnostics(extra=extra),
            robot_state=lambda: self.robot_state, replan_rate=lambda: self.config.planning.replan_rate,
            should_exit=should_exit, logger=self.get_logger(),
            live=lambda: self.live_node.world() if self.live_node is not None else None,
            planner=lambda: self.planner)
        if self.live_node is not None:
            self.live_node.following(True)
        try:
            replan_loop(ports, req.seq, planner, result, t_start, goal=req.goal)
        finally:
            if self.live_node is not None:
                self.live_node.following(False)

    def _live_follows(self) -> bool:
        """A topic goal is followed after its plan even without tick replans, to react to live
        obstacles (the live layer on and fed by localization)."""
        return self.live_node is not None and self.live_node.follows()

    def _finish(self, req: GoalRequest, code: ResultCode, message: str, *, result=None, path: Path | None = None,
                extra: dict | None = None) -> None:
        """Answer ``req`` exactly once: log line, /diagnostics, ``done``.

        A planning request (``seq`` > 0) that failed had preempted the running goal: the robot is
        brought to rest along the path it is executing (:meth:`_bring_to_rest`), and the answer
        says so. A goal refused before planning (``seq`` 0) publishes nothing.
        """
        if not self.goals.claim_answer(req):
            return
        code = ResultCode.parse(code)
        value = int(code)
        failed = code not in (ResultCode.NONE, _CANCELED)
        if failed:
            path = None  # the action's result path is empty on failure
            if req.seq > 0:
                message += f"; {self._bring_to_rest()}"
        log = self.get_logger()
        line = f"{req.source} goal #{req.seq} (stamp {req.stamp}): {code} ({value}): {message}"
        if code == ResultCode.NONE:  # one call site per severity (rclpy refuses to mix them)
            log.info(line)
        elif code == _CANCELED:
            log.warn(line)
        else:
            log.error(line)
        self._last_result_msg, self._last_code = message, code
        outcome = Outcome(req.seq, code, value, message, path, result, time.monotonic() - req.received)
        self._publish_diagnostics(extra={
            "goal_stamp": req.stamp, "goal_seq": req.seq, "goal_source": req.source, "goal_code": code.name,
            "goal_code_value": value, "goal_message": message,
            "goal_time_s": result.total_time_s if result is not None else 0.0, **(extra or {})})
        if req.done is not None:
            try:
                req.done(outcome)
            except Exception as exc:  # noqa: BLE001 - a broken hook must not stop the worker
                log.error(f"goal #{req.seq}: completion hook failed: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ outputs
    def _publish(self, pub, msg) -> bool:
        """Publish unless the context is already shut down (Ctrl-C); never raises."""
        if pub is None or not self.context.ok():
            return False
        try:
            pub.publish(msg)
            return True
        except Exception:  # noqa: BLE001 - the context went away between the check and publish
            return False

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _bring_to_rest(self) -> str:
        """After a failed goal: a stop trajectory along the executing path (the same poses,
        re-timed to decelerate within the limits, :func:`foci_ros.stop.stop_along`) when the
        robot is on its way, else an empty Path; markers cleared with it. Returns what was done."""
        if not self._entities:
            return "nothing published (the node is released)"
        cfg = self.config
        now = self._now_s()
        what, stop = self.execution.stop(now, cfg.limits, legged=cfg.robot.legged)
        if what == "stopping":
            return "the robot keeps coming to rest on the stop trajectory already published"
        frame = cfg.node.global_frame
        stamp = conv.ns_to_time(int(round(now * 1e9)))
        if what == "idle":
            self._publish_empty_plan(stamp)
            return "nothing was executing: an empty Path on 'plan'"
        self._publish(self.plan_pub, conv.make_path(stop.poses, frame, stamp))
        if self.live_node is not None:  # the stop is what the robot executes now: re-checked too
            from ..follow import stop_plan
            self.live_node.published(stop_plan(stop), now)
        planner = self.planner
        if cfg.node.publish_markers and planner is not None:
            self._publish(self.marker_pub, plan_markers(stop.poses, planner.robot, np.zeros((0, 3)), frame,
                                                        stamp, every_s=cfg.node.marker_every_s))
        else:
            self._publish(self.marker_pub, make_marker_array(frame, stamp))
        return (f"the robot is brought to rest along its current path: a stop trajectory of "
                f"{stop.stop_distance_m:.2f} m, {stop.stop_time_s:.2f} s on 'plan'")

    def _publish_empty_plan(self, stamp=None) -> None:
        """An empty Path on ``plan`` (and DELETEALL markers): nothing is executing any more."""
        if not self._entities:
            return
        frame = self.config.node.global_frame
        stamp = self.get_clock().now().to_msg() if stamp is None else stamp
        self.execution.clear()
        if self.live_node is not None:
            self.live_node.published(None, None)
        self._publish(self.plan_pub, conv.make_empty_path(frame, stamp))
        self._publish(self.marker_pub, make_marker_array(frame, stamp))  # DELETEALL only

    def _publish_plan(self, result, planner, t_start: float | None = None) -> Path:
        """Path (stamped ``t_start``, node-clock seconds, the time its first pose refers to; None:
        now) and markers."""
        frame = self.config.node.global_frame
        stamp = (self.get_clock().now().to_msg() if t_start is None
                 else conv.ns_to_time(int(round(t_start * 1e9))))
        path = conv.make_path(result.poses, frame, stamp)
        self._publish(self.plan_pub, path)
        if result.control is not None and len(result.control) >= 4:
            self.execution.record_plan(result.control, result.duration_s, result.start_progress,
                                       conv.time_to_seconds(stamp))
        else:  # a stop along the executing path (the live world's reaction): no spline of its own
            self.execution.record_stop(conv.time_to_seconds(stamp), result.duration_s)
        if self.live_node is not None:  # what the robot executes now: re-checked at every layer change
            self.live_node.published(result, t_start)
        if not self.config.node.publish_markers:
            return path
        self._publish(self.marker_pub, plan_markers(result.poses, planner.robot, result.guess_path, frame, stamp,
                                                    every_s=self.config.node.marker_every_s))
        return path

    def _publish_diagnostics(self, extra: dict | None = None) -> None:
        r = self._last_result
        planner = self.planner
        level = 0 if self._last_code in (ResultCode.NONE, _CANCELED) else 1
        if planner is None and self._configure_error:
            level = 2
        state = "active" if self._active else ("inactive" if planner is not None else "unconfigured")
        kv = {"state": state, "scene": self.config.scene.splat_path,
              "gaussians": len(planner.scene) if planner else 0,
              "device": planner.overlap.device if planner else "",
              "action": self.action_status,
              "last_result": self._last_result_msg,
              "last_code": self._last_code,
              "last_total_time_s": r.total_time_s if r is not None else 0.0,
              "localization": self._loc_status,
              **(self.robot_state.diagnostics() if self.robot_state is not None else {}),
              **(self.live_node.diagnostics() if self.live_node is not None else {}), **(extra or {})}
        if self._configure_error:
            kv["configure_error"] = self._configure_error
        self._publish(self.diag_pub, make_diagnostic_array(
            "foci_ros: planner", level, self._last_result_msg, kv, self.get_clock().now().to_msg()))

    def destroy_node(self) -> None:
        """Cancel any goal (answered "canceled by shutdown"), stop the worker, destroy the node."""
        self._active = False
        self.stop_worker("canceled by shutdown")
        if self.action_server is not None:
            self.action_server.destroy()
            self.action_server = None
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run foci_ros planner``; exits 0 on SIGINT / SIGTERM. The process's
    life (signals, the executor thread, the bounded shutdown) is :func:`foci_ros.ros.process.run`."""
    return run(lambda on_finalized: PlannerNode(on_finalized=on_finalized), args)


if __name__ == "__main__":
    sys.exit(main())
