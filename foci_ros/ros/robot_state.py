"""The node's robot state (REP 105): ``odom`` in, scans localized against the map, map->odom out.

Translates messages for :class:`foci_ros.state.RobotState` (the logic: odometry history,
extrapolation, staleness, composing transforms) and :class:`foci_ros.localization.MapLocalizer`.

Topics: ``odom`` in (the robot's state estimator: the pose of ``node.base_frame`` in
``node.odom_frame`` with the body twist); ``localized_pose`` (the map pose of each accepted scan),
``odometry`` (the same pose with the body twist at the scan time) and ``map_to_odom`` (the
correction, also on /tf where tf2_ros imports) out; types and QoS in the README's "ROS interface"
table.

With robot odometry, each scan is localized with the odometry at the scan's stamp as the
prediction (no KISS-ICP) and ``map -> odom`` is the correction between the localized pose and
that odometry. Without it the localizer runs its own odometry (KISS-ICP) and no map -> odom is
published (KISS-ICP's internal frame is not the robot's ``odom``). Where ``tf2_ros`` imports
(apt installs; not on PyPI) TF supplies ``odom -> base`` when no ``odom`` messages arrive and
transforms scans from other frames into ``localization.lidar_frame``; without it a scan in any
other frame is rejected with the reason.
"""
from __future__ import annotations

import statistics
import threading
from collections import deque
from typing import Any, Callable

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy

from ..config import FociConfig
from ..geometry import matrix_to_xyzyaw, rigid_inverse, xyzyaw_to_matrix
from ..state import NoStateError, RobotState
from . import conversions as conv
from .pointcloud import pointcloud2_to_xyz

__all__ = ["RobotStateBridge", "NoStateError", "UnknownFrameError"]


class UnknownFrameError(ValueError):
    """A frame the node cannot resolve to the map frame at all (not a missing estimate)."""

#: planning time assumed before any plan was timed (node.start_lead_time < 0), seconds
_FIRST_LEAD_S = 0.5
#: the covariance of a seed that carries no information (every hypothesis competes), m^2 / rad^2
_NO_PRIOR = np.eye(6) * 1e6


class RobotStateBridge:
    """Odometry, localization and TF for one planner node.

    Args:
        node: the rclpy node (its clock and logger are used).
        config: the node's current config.
        create_pub: ``(msg_type, topic, qos) -> publisher`` (the node's lifecycle publishers).
        create_sub: ``(msg_type, topic, callback, qos) -> subscription``.
        publish: ``(publisher, msg) -> bool``, publishing unless the context is shut down.

    Thread-safe: the odometry callback, the scan callback and the planning worker may call in
    concurrently.
    """

    def __init__(self, node: Any, config: FociConfig, create_pub: Callable, create_sub: Callable,
                 publish: Callable) -> None:
        self.node = node
        self.config = config
        self._publish = publish
        self._lock = threading.RLock()
        self.state = RobotState(max_age=config.localization.max_age, odom_timeout=config.node.odom_timeout,
                                start_source=config.node.start_source, fixed_start=config.node.start_pose)
        self._plan_times: deque[float] = deque(maxlen=5)
        self._seeded: Any = None            # the localizer object last seeded
        self._last_odom_msg = -1e18         # node-clock seconds of the last 'odom' message
        self.odom_status = "no odometry yet"
        self.loc_status = "no scan yet"
        #: the last relocalization's hypotheses (LocalizationResult.hypotheses), best first
        self.hypotheses: list = []
        #: scans and initialposes handled so far (whatever the outcome)
        self.scans_processed = 0
        self.initialposes_processed = 0
        self.last_source = ""
        self.pose_pub = create_pub(PoseWithCovarianceStamped, "localized_pose", 10)
        self.odom_pub = create_pub(Odometry, "odometry", 10)
        self.m2o_pub = create_pub(TransformStamped, "map_to_odom", 10)
        create_sub(Odometry, "odom", self.on_odometry,
                   QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        self.tf_buffer = self.tf_broadcaster = None
        self._tf_timer = None
        try:  # TF only where tf2_ros exists (apt installs; not on PyPI)
            from tf2_ros import Buffer, TransformBroadcaster, TransformListener
            self.tf_buffer = Buffer()
            self._tf_listener = TransformListener(self.tf_buffer, node)
            self.tf_broadcaster = TransformBroadcaster(node)
            self._tf_timer = node.create_timer(0.05, self._poll_tf_odometry)
        except ImportError:
            node.get_logger().info("tf2_ros not available: odometry from 'odom' only, map->odom as "
                                   "messages only, scans must be in localization.lidar_frame")

    def close(self) -> None:
        """Stop the TF polling timer (the publishers and subscriptions belong to the node's
        lifecycle entities and are destroyed with them)."""
        if self._tf_timer is not None:
            self.node.destroy_timer(self._tf_timer)
            self._tf_timer = None

    # ---------------------------------------------------------------- config / time
    def update_config(self, config: FociConfig) -> None:
        """Apply new node / localization parameters (ages, start source, fixed start)."""
        with self._lock:
            self.config = config
            s = self.state
            s.max_age = float(config.localization.max_age)
            s.odom_timeout = float(config.node.odom_timeout)
            s.start_source = config.node.start_source
            s.fixed_start = np.asarray(config.node.start_pose, dtype=np.float64).copy()

    def now(self) -> float:
        """The node clock, seconds."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _stamp_seconds(self, stamp) -> float:
        t = conv.time_to_seconds(stamp)
        return t if t > 0 else self.now()

    # ---------------------------------------------------------------- queries
    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray, str]:
        """``(pose (4,) [x, y, z, yaw] map frame, velocity (4,) [vx, vy, vz, yaw_rate] map frame,
        source)`` at node-clock time ``t`` seconds (may be in the future: extrapolated; staleness
        is judged now); raises :class:`NoStateError` with the reason."""
        now = self.now()
        with self._lock:
            return self.state.state_at(t, now)

    def frame_to_map(self, frame: str, t: float | None = None) -> np.ndarray:
        """``T_map_frame`` (4, 4) for a pose given in ``frame`` at node-clock time ``t`` (None or
        <= 0: now): ``node.odom_frame`` through the map->odom correction
        (:meth:`foci_ros.state.RobotState.map_from_odom`), ``node.base_frame`` through the robot's
        state at ``t``, any other frame through TF where tf2_ros imports.

        Raises:
            UnknownFrameError: a frame this node cannot resolve (no TF here).
            NoStateError: a known frame without a valid transform now (the reason says why).
        """
        n = self.config.node
        now = self.now()
        t = now if t is None or t <= 0 else t
        if frame in ("", n.global_frame):
            return np.eye(4)
        with self._lock:
            if frame == n.odom_frame:
                return self.state.map_from_odom(now)
            if frame == n.base_frame:
                return xyzyaw_to_matrix(self.state.state_at(t, now)[0])
        if self.tf_buffer is None:
            raise UnknownFrameError(f"frame '{frame}' is not one this node resolves ('{n.global_frame}', "
                                    f"'{n.odom_frame}' through map->odom, '{n.base_frame}' through the robot's "
                                    f"state; other frames need tf2_ros, which does not import here)")
        try:
            from rclpy.time import Time
            tf = self.tf_buffer.lookup_transform(n.global_frame, frame, Time())
        except Exception as exc:  # noqa: BLE001 - any TF failure: no transform now, with its text
            raise NoStateError(f"no TF from '{frame}' to '{n.global_frame}' ({exc})") from None
        return conv.transform_to_matrix(tf)

    def lead_time(self) -> float:
        """Seconds between reading the state and publishing the plan (``node.start_lead_time``,
        or the median of the last planning times when it is negative)."""
        lead = float(self.config.node.start_lead_time)
        if lead >= 0:
            return lead
        with self._lock:
            return statistics.median(self._plan_times) if self._plan_times else _FIRST_LEAD_S

    def start_for_plan(self) -> tuple[float, np.ndarray, np.ndarray, str]:
        """``(t_start, pose (4,), velocity (4,), source)`` for a plan started now: the state at
        ``t_start = now + lead_time()``, the time the plan is expected to be published (its Path
        is stamped with it). Raises :class:`NoStateError`."""
        now = self.now()
        t = now + self.lead_time()
        with self._lock:
            pose, vel, source = self.state.state_at(t, now)
        self.last_source = source
        return t, pose, vel, source

    def record_plan_time(self, seconds: float) -> None:
        """Feed the measured time from reading the state to publishing (for ``lead_time``)."""
        with self._lock:
            self._plan_times.append(float(seconds))

    def invalidate(self, reason: str) -> None:
        """Drop every estimate (scene change); odometry stays."""
        with self._lock:
            self.state.invalidate(reason)
            self._seeded = None
        self.loc_status = f"invalidated: {reason}"

    def diagnostics(self) -> dict[str, Any]:
        """Key/values for /diagnostics: estimate age, odometry and localization status, source."""
        t = self.now()
        with self._lock:
            age = self.state.estimate_age(t)
            try:
                _, _, source = self.state.state_at(t)
            except NoStateError as exc:
                source = str(exc)
        out = {"localization_age_s": round(age, 3) if age is not None else "none",
               "localization_max_age_s": self.config.localization.max_age,
               "odometry": self.odom_status, "robot_state": source, "localization": self.loc_status}
        if self.hypotheses:  # the last relocalization: best and runner-up, score margin
            h = self.hypotheses
            out["localization_hypotheses"] = "; ".join(
                f"{x['pose']} score {x['score']:.3f} ({'plausible' if x['plausible'] else 'implausible'}"
                f"{'' if x['valid'] else ', fails the gate'})" for x in h[:3])
            if len(h) > 1:
                out["localization_margin"] = round(h[0]["score"] - h[1]["score"], 4)
        return out

    # ---------------------------------------------------------------- inputs
    def on_odometry(self, msg: Odometry) -> None:
        """``odom`` callback: frames checked (``node.odom_frame`` -> ``node.base_frame``), sample
        stored; a bad message is logged and dropped."""
        n = self.config.node
        frame, child = msg.header.frame_id, msg.child_frame_id
        if frame not in ("", n.odom_frame) or child not in ("", n.base_frame):
            self.odom_status = (f"rejected odometry '{frame}' -> '{child}': expected '{n.odom_frame}' -> "
                                f"'{n.base_frame}'")
            self.node.get_logger().error(self.odom_status, throttle_duration_sec=2.0)
            return
        try:
            stamp, T, twist = conv.odometry_to_pose_twist(msg)
            stamp = stamp if stamp > 0 else self.now()
            with self._lock:
                self.state.add_odometry(stamp, T, twist)
        except (conv.ConversionError, ValueError) as exc:
            self.odom_status = f"rejected odometry: {exc}"
            self.node.get_logger().error(self.odom_status, throttle_duration_sec=2.0)
            return
        self._last_odom_msg = self.now()
        self.odom_status = f"ok: last at {stamp:.3f} s"

    def _poll_tf_odometry(self) -> None:
        """Where tf2_ros imports and no ``odom`` messages arrive: odom -> base from TF (the twist
        from the last two lookups)."""
        if self.tf_buffer is None or self.now() - self._last_odom_msg < self.config.node.odom_timeout:
            return
        n = self.config.node
        try:
            from rclpy.time import Time
            tf = self.tf_buffer.lookup_transform(n.odom_frame, n.base_frame, Time())
        except Exception:  # noqa: BLE001 - no TF yet: nothing to add
            return
        stamp = self._stamp_seconds(tf.header.stamp)
        T = conv.transform_to_matrix(tf)
        with self._lock:
            twist = np.zeros(6)
            try:
                T0, _ = self.state.odometry_at(stamp - 0.05)
                d = rigid_inverse(T0) @ T
                twist[:3] = d[:3, 3] / 0.05
                twist[5] = np.arctan2(d[1, 0], d[0, 0]) / 0.05
            except NoStateError:
                pass
            self.state.add_odometry(stamp, T, twist)
        self.odom_status = f"ok (TF): last at {stamp:.3f} s"

    def on_initialpose(self, stamp, pose: np.ndarray, localizer: Any,
                       covariance: np.ndarray | None = None) -> None:
        """An operator's pose estimate (4,) map frame at ``stamp`` with its (6, 6) covariance (or
        None): the correction (with odometry) or the start pose, and the localizer's seed (the
        covariance bounds which relocalization hypotheses are plausible)."""
        t = self._stamp_seconds(stamp)
        T = xyzyaw_to_matrix(pose)
        with self._lock:
            self.state.set_operator_pose(t, T)
            try:
                odom, _ = self.state.odometry_at(t)
            except NoStateError:
                odom = None
            if localizer is not None:
                localizer.set_pose(T, odom_pose=odom, covariance=covariance)
                self._seeded = localizer
            self.initialposes_processed += 1

    def _scan_to_lidar(self, msg) -> np.ndarray:
        """(N, 3) points in ``localization.lidar_frame``; ValueError with the reason otherwise."""
        want = self.config.localization.lidar_frame
        frame = msg.header.frame_id
        pts = pointcloud2_to_xyz(msg)
        if frame == want:
            return pts
        if not frame:
            raise ValueError(f"scan has no header.frame_id (expected localization.lidar_frame '{want}')")
        if self.tf_buffer is None:
            raise ValueError(f"scan in frame '{frame}', expected localization.lidar_frame '{want}' "
                             f"(no tf2_ros here to transform it)")
        try:
            tf = self.tf_buffer.lookup_transform(want, frame, msg.header.stamp)
        except Exception as exc:  # noqa: BLE001 - any TF failure is a rejection with its text
            raise ValueError(f"scan in frame '{frame}': no TF to '{want}' ({exc})") from None
        T = conv.transform_to_matrix(tf)
        return pts @ T[:3, :3].T + T[:3, 3]

    def on_scan(self, msg, localizer: Any, fallback_seed: Callable[[], np.ndarray]) -> str:
        """Localize one ``points`` message; publishes the pose, odometry and map -> odom.

        ``fallback_seed()`` gives the localizer's first seed when no state exists (it says
        nothing of where the robot is: every relocalization hypothesis competes). An ambiguous
        relocalization (:attr:`foci_ros.localization.LocalizationResult.ambiguous`) is no plan
        start and invalidates the estimate it contradicts. Returns the status line (also in
        :attr:`loc_status`).
        """
        try:
            return self._on_scan(msg, localizer, fallback_seed)
        finally:
            self.scans_processed += 1

    def _on_scan(self, msg, localizer: Any, fallback_seed: Callable[[], np.ndarray]) -> str:
        try:
            pts = self._scan_to_lidar(msg)
        except ValueError as exc:
            self.loc_status = f"rejected scan: {exc}"
            return self.loc_status
        if len(pts) < 100:
            self.loc_status = f"rejected scan: only {len(pts)} finite points"
            return self.loc_status
        t = self._stamp_seconds(msg.header.stamp)
        with self._lock:
            try:
                T_odom, twist = self.state.odometry_at(t)
            except NoStateError:
                T_odom, twist = None, None
            if self._seeded is not localizer:
                try:
                    seed, cov = self.state.state_at(t)[0], None
                except NoStateError:  # a fallback seed says nothing of where the robot is
                    seed, cov = np.asarray(fallback_seed(), dtype=np.float64), _NO_PRIOR
                localizer.set_pose(seed, odom_pose=T_odom, covariance=cov)
                self._seeded = localizer
        res = localizer.update(pts, stamp=t, odom_pose=T_odom)
        self.hypotheses = res.hypotheses or self.hypotheses
        if res.ambiguous:
            # not a plan start, nor is the estimate it contradicts (an initialpose the scan does
            # not fit, or a correction from before the robot was lost)
            with self._lock:
                self.state.invalidate(f"localization is {res.reason}")
            self.loc_status = f"{res.reason}; no start from it"
            return self.loc_status
        if not res.accepted:
            self.loc_status = f"alignment rejected ({res.reason}); kept the last map->odom"
            return self.loc_status
        with self._lock:
            if T_odom is not None:
                T_map_odom = localizer.map_to_odom
                self.state.set_correction(t, T_map_odom, "localization")
                body_twist = twist
            else:
                T_map_odom = None
                self.state.set_localized(t, res.pose)
                _, vel, _ = self.state.state_at(t)
                R = res.pose[:3, :3]
                body_twist = np.concatenate([R.T @ vel[:3], R.T @ np.array([0.0, 0.0, vel[3]])])
        cfg = self.config
        frame, base = cfg.node.global_frame, cfg.node.base_frame
        x, y, z, yaw = matrix_to_xyzyaw(res.pose).tolist()
        self._publish(self.pose_pub, conv.make_pose_with_cov(x, y, z, yaw, res.covariance, frame, msg.header.stamp))
        self._publish(self.odom_pub, conv.make_odometry(x, y, z, yaw, res.covariance, frame, msg.header.stamp,
                                                        child_frame_id=base, twist=body_twist))
        if T_map_odom is not None:
            tf = conv.make_transform(T_map_odom, frame, cfg.node.odom_frame, msg.header.stamp)
            self._publish(self.m2o_pub, tf)
            if self.tf_broadcaster is not None:
                self.tf_broadcaster.sendTransform(tf)
        where = "map->odom corrected" if T_map_odom is not None else "no robot odometry: map->odom not published"
        self.loc_status = (f"ok: fitness {res.fitness:.2f}, rmse {res.inlier_rmse:.3f} m, "
                           f"{res.time_s * 1e3:.0f} ms; {where}")
        return self.loc_status

