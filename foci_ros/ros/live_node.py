"""The live world in the planner node: scans -> live obstacle layer -> the planner's World, the
``live_obstacles`` cloud, the clear service, diagnostics, and map changes.

The node makes one :class:`LiveNode` at *configure* and calls it from four places:

* the scan callback, after localization accepted a scan (:meth:`LiveNode.on_scan`): the scan in
  the map frame (the accepted ``T_map_base`` and ``localization.lidar_to_base``), the sensor
  origin, the base pose and the stamp go to :meth:`foci_ros.live_world.LiveWorld.on_scan` (layer
  update, re-check of the executing trajectory, staging into the World); a changed layer is
  published on ``live_obstacles``. The LiveWorld is built at the first scan (a node that gets
  none pays nothing), its explained grid then filled in the background;
* every publish on ``plan`` (:meth:`LiveNode.published`): what the robot executes now, for the
  re-check; an empty Path: nothing;
* the first plan of a goal (:meth:`LiveNode.plan_for`): staged obstacles applied, the result
  through the live gate (planned once more when it meets an obstacle staged meanwhile);
* a map change (:meth:`LiveNode.map_changed`): a new LiveWorld on the new World (the layer's
  evidence was explained against the old map). A goal being followed switches to the new map in
  its loop; a latched plan that no loop follows is checked against the new map and, colliding,
  replaced by the stop along it (or an empty Path once it has ended): no plan through an obstacle
  stays latched.

Interface: ``live_obstacles`` (``sensor_msgs/PointCloud2``, transient local: the obstacle voxel
centres, map frame), ``clear_live_obstacles`` (``std_srvs/Trigger``: drops every live obstacle;
the reply says how many), and ``live_*`` keys on /diagnostics (obstacles, cells, ages, update
times, staged, rejected scans).
"""
from __future__ import annotations

import threading
from typing import Any, Callable

import numpy as np
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from ..geometry import matrix_to_xyzyaw
from ..live_world import held_to
from . import conversions as conv
from .pointcloud import xyz_to_pointcloud2
from ..result_codes import ResultCode

__all__ = ["LiveNode"]


class LiveNode:
    """The live world of one planner node (module doc).

    Args:
        node: the planner node (config, clock, logger, ``planner``, ``robot_state``,
            ``_publish``, ``_publish_plan``, ``_publish_empty_plan``).
        create_pub: ``(msg_type, topic, qos) -> publisher`` (the node's lifecycle publishers).
    """

    def __init__(self, node: Any, create_pub: Callable) -> None:
        from std_srvs.srv import Trigger
        self.node = node
        self._lock = threading.RLock()
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub = create_pub(PointCloud2, "live_obstacles", latched)
        self.srv = node.create_service(Trigger, "clear_live_obstacles", self._on_clear)
        self._live = None                 # LiveWorld of self._planner's world
        self._planner = None
        self._latched: tuple[float, Any] | None = None   # (t_start, PlanResult) last published
        self.status = "no scan yet"
        self._following = False           # a replanning loop follows the latched plan

    # ------------------------------------------------------------------ the live world
    @property
    def enabled(self) -> bool:
        return bool(self.node.config.live.enabled)

    def world(self, planner: Any = None):
        """The LiveWorld of ``planner`` (default: the node's), or None while there is none yet
        (no scan accepted) or the layer is off."""
        planner = planner if planner is not None else self.node.planner
        with self._lock:
            if self._live is not None and self._planner is planner:
                return self._live
            return None

    def _ensure(self, planner: Any):
        from ..live_world import LiveWorld
        with self._lock:
            if self._live is not None and self._planner is planner:
                return self._live
            if self._live is not None:
                self._live.close()
            cfg = self.node.config
            self._live = LiveWorld(planner.world, cfg, prepare=cfg.live.prepare)
            self._planner = planner
            if self._latched is not None:
                self._register(self._live, *self._latched)
            return self._live

    def close(self) -> None:
        """Stop the background tile builder and the service (cleanup)."""
        with self._lock:
            if self._live is not None:
                self._live.close()
            self._live = None
        try:
            self.node.destroy_service(self.srv)
        except Exception:  # noqa: BLE001 - already gone with the node
            pass

    def reconfigure(self) -> None:
        """``live.*`` parameters changed: a new layer at the next scan (the World's layer cleared)."""
        with self._lock:
            live, self._live = self._live, None
        if live is not None:
            live.close()
            with live.world.lock:
                live.world.remove_layer(live.name)
        self._publish_cloud(np.zeros((0, 3), np.float32))

    # ------------------------------------------------------------------ scans
    def on_scan(self, msg: Any, localizer: Any, planner: Any) -> None:
        """An accepted scan (``localizer.last_good`` is its result) into the live world."""
        if not self.enabled or planner is None or localizer is None:
            return
        res = localizer.last_good
        rs = self.node.robot_state
        t = conv.time_to_seconds(msg.header.stamp)
        if rs is None or res is None or t <= 0 or res.stamp is None or abs(res.stamp - t) > 1e-6:
            return
        try:
            pts = rs._scan_to_lidar(msg)  # the frame handling localization used (TF where needed)
        except ValueError as exc:
            self.status = f"scan not used: {exc}"
            return
        cfg = self.node.config
        T = res.pose @ cfg.localization.T_base_lidar()           # T_map_lidar
        pts = pts @ T[:3, :3].T + T[:3, 3]
        base = matrix_to_xyzyaw(res.pose)
        live = self._ensure(planner)
        try:
            up = live.on_scan(pts, T[:3, 3], t, base_pose=base, now=rs.now())
        except ValueError as exc:
            self.status = f"scan not inserted: {exc}"
            return
        self.status = up.changes.reason
        if up.changes.changed:
            self._publish_cloud(live.cloud())
        if up.collision is not None and not self._following:
            self.node.get_logger().warn(
                f"the latched plan meets a live obstacle at t = {up.collision.time:.2f} s (no replanning "
                f"loop follows it: a Nav2 goal replans through its behaviour tree)", throttle_duration_sec=5.0)

    def _publish_cloud(self, xyz: np.ndarray) -> None:
        frame = self.node.config.node.global_frame
        self.node._publish(self.pub, xyz_to_pointcloud2(np.asarray(xyz, dtype=np.float64).reshape(-1, 3), frame,
                                                        self.node.get_clock().now().to_msg()))

    def clear(self, why: str) -> int:
        """Drop every live obstacle (``why``: for the log); returns how many there were."""
        live = self.world()
        n = live.clear() if live is not None else 0
        self._publish_cloud(np.zeros((0, 3), np.float32))
        if n:
            self.node.get_logger().info(f"cleared {n} live obstacle voxels: {why}")
        return n

    def _on_clear(self, request, response):
        """``clear_live_obstacles``: drop every live obstacle (an operator's override)."""
        n = self.clear("clear_live_obstacles")
        response.success = True
        response.message = f"cleared {n} live obstacle voxels"
        return response

    # ------------------------------------------------------------------ plans
    def published(self, result: Any, t_start: float | None) -> None:
        """``result`` went out on ``plan`` (its first pose at node-clock ``t_start``; None: now);
        ``result`` None: an empty Path."""
        if result is None or len(result.poses) == 0:
            self._latched = None
        else:
            t0 = t_start if t_start is not None else self.node.robot_state.now() if self.node.robot_state else 0.0
            self._latched = (float(t0), result)
        live = self.world()
        if live is not None:
            if self._latched is None:
                live.set_executing(None)
            else:
                self._register(live, *self._latched)

    @staticmethod
    def _register(live, t0: float, result: Any) -> None:
        live.set_executing(t0 + result.poses[:, 0], result.poses[:, 1:], "latched",
                           held_to(live.config, result))

    def plan_for(self, planner: Any, t_start: float | None) -> Callable:
        """The first plan of a goal in the live world: ``plan(start, goal, start_velocity=,
        cancel=)`` like :meth:`Planner.plan`, the staged obstacles applied first and the result
        through the live gate (planned once more when an obstacle staged meanwhile meets it; a
        second meeting fails the goal NO_VALID_PATH)."""
        from ..follow import plan_gated
        live = self.world(planner)
        if live is None:
            return planner.plan

        def plan(start, goal, *, start_velocity=None, cancel=None):
            rs = self.node.robot_state
            t0 = t_start if t_start is not None else (rs.now() if rs is not None else 0.0)
            for _ in range(2):
                r, coll = plan_gated(planner, live, start, goal, t0, start_velocity=start_velocity, cancel=cancel)
                if coll is None:
                    return r
            r.success, r.code = False, ResultCode.NO_VALID_PATH
            r.message = (f"the plan meets a live obstacle seen while it was planned (at t = {coll.time:.2f} s), "
                         f"twice")
            return r

        return plan

    def follows(self) -> bool:
        """Topic goals are followed after their plan (to react to live obstacles): the layer is
        on and localization, which feeds it, too."""
        cfg = self.node.config
        return bool(cfg.live.enabled and cfg.localization.enabled)

    def following(self, on: bool) -> None:
        """A replanning loop follows the latched plan (or stopped doing so)."""
        self._following = on

    # ------------------------------------------------------------------ map changes
    def map_changed(self, planner: Any) -> str:
        """A new planner (map): drop the old layer; check a latched plan no loop follows against
        the new map and replace it when it collides. Returns what was done (for the log)."""
        with self._lock:
            old, self._live, self._planner = self._live, None, None
        if old is not None:
            old.close()
        self._publish_cloud(np.zeros((0, 3), np.float32))
        if self._following or self._latched is None:
            return "live layer rebuilt for the new map"
        return self._recheck_latched(planner)

    def _recheck_latched(self, planner: Any) -> str:
        from ..replan import Trajectory
        from ..stop import stop_along
        t0, result = self._latched
        rs = self.node.robot_state
        now = rs.now() if rs is not None else t0
        times = t0 + result.poses[:, 0]
        keep = times >= now - 1e-9
        if not keep.any():
            keep[-1] = True                                 # ended: the pose it rests at
        rep = planner.world.check(result.poses[keep, 1:])
        if rep.collision_free:
            return "the latched plan is free in the new map"
        if not keep.all() and len(result.control) and now < times[-1]:
            traj = Trajectory.from_plan(result, t0, 0)
            cfg = self.node.config
            stop = stop_along(traj.control, traj.time_scale, traj.start_progress, traj.t0, now, cfg.limits,
                              legged=cfg.robot.legged)
            from ..follow import stop_plan
            self.node._publish_plan(stop_plan(stop), planner, stop.t_switch)
            return (f"the latched plan collides with the new map (clearance {rep.min_clearance_m:.3f} m): "
                    f"replaced by the stop along it ({stop.message})")
        self.node._publish_empty_plan()
        return (f"the latched plan collides with the new map (clearance {rep.min_clearance_m:.3f} m): "
                f"replaced by an empty Path")

    # ------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> dict:
        live = self.world()
        rs = self.node.robot_state
        kv = {"live_enabled": self.enabled, "live_status": self.status}
        if live is not None:
            kv.update(live.stats(rs.now() if rs is not None else None))
        return kv
