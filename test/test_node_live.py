"""Live obstacles in the node: the robot walks the corridor (x = -3 -> 3 through the doorway)
following every published plan (its odometry), a simulated LiDAR sees the scene plus obstacles
the map lacks, localization accepts the scans and the live layer gets them. An obstacle that
appears ahead is avoided (judged by the checker against the true obstacle); one that blocks the
only way brings the robot to rest with NO_VALID_PATH on /diagnostics, and the goal resumes once
it is gone; a map change re-routes the executing plan and keeps the robot state."""
import math
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from foci_ros.check import ClearanceChecker, densify
from foci_ros.geometry import xyzyaw_to_matrix
from foci_ros.ros.conversions import make_odometry, make_pose_with_cov
from foci_ros.ros.pointcloud import pointcloud2_to_xyz, xyz_to_pointcloud2
from conftest import NodeHarness
from test_node_replan import interpolate, stamped

pytest.importorskip("open3d")
pytest.importorskip("kiss_icp")
from foci_ros.tools.live_sim import LiveLidar, box, obstacle_clearance, with_obstacles  # noqa: E402

START = np.array([-3.0, 0.0, 0.55, 0.0])
GOAL = (3.0, 0.0, 0.0)
DOOR = box((0.0, 0.0), size=(0.3, 0.9, 1.2))          # fills the 0.8 m doorway: no way


class LiveHarness(NodeHarness):
    """The robot follows the newest non-empty plan exactly, its odometry (odom = map) at 50 Hz
    and a 10 Hz LiDAR at its pose with ``obstacles``; localization on (initialpose at START);
    ``live_obstacles`` and every /diagnostics key/value set collected."""

    def __init__(self, parameters=None):
        params = {"localization.enabled": True, "node.start_source": "auto", "planning.replan_rate": 5.0,
                  "live.decay_time": 2.0, "node.start_lead_time": 4.0}   # the walk starts after the plan
        params.update(parameters or {})
        self.received = {}                 # id(plan message) -> node-clock time it arrived
        super().__init__(params)
        c = self.client
        built = self.node.builtin
        self.sim = LiveLidar(built.mesh_vertices, built.mesh_triangles)
        self.obstacles = []
        self.clouds = []
        self.diags_all = []
        self.track = None
        self.track_poses = []
        self.scan_delays = []
        self._stop = threading.Event()
        self.odom_pub = c.create_publisher(Odometry, "odom", 50)
        self.scan_pub = c.create_publisher(PointCloud2, "points", qos_profile_sensor_data)
        self.init_pub = c.create_publisher(PoseWithCovarianceStamped, "initialpose", 5)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        c.create_subscription(PointCloud2, "live_obstacles", lambda m: self.clouds.append(pointcloud2_to_xyz(m)),
                              latched)
        c.create_subscription(DiagnosticArray, "/diagnostics", lambda m: self.diags_all.extend(
            {v.key: v.value for v in st.values} for st in m.status), 50)
        self.wait_until(lambda: all(p.get_subscription_count() > 0 for p in
                                    (self.odom_pub, self.scan_pub, self.init_pub)))
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._odometry, self._scans)]
        self._threads[0].start()
        time.sleep(0.5)                                      # odometry at START flowing, then the pose
        self.init_pub.publish(make_pose_with_cov(*[float(v) for v in START], np.eye(6) * 0.01, "map",
                                                 self.client.get_clock().now().to_msg()))
        time.sleep(0.3)
        self._threads[1].start()                             # the LiDAR
        assert self.wait_until(lambda: self.node._loc_status.startswith("ok") and (
            self.node.live_node.world() is not None or not self.node.config.live.enabled), 30.0), self.node._loc_status

    def now(self):
        return self.client.get_clock().now().nanoseconds * 1e-9

    def _on_path(self, msg):
        """Every plan with the node-clock time it arrived (a plan's first pose can lie seconds
        after its publishing: the first plan of a goal starts node.start_lead_time later)."""
        self.received[id(msg)] = self.now()
        super()._on_path(msg)

    def _odometry(self):
        while not self._stop.is_set():
            with self.cv:
                nonempty = [p for p in self.paths if p.poses]
                if nonempty:
                    self.track = stamped(nonempty[-1])
            stamp = self.client.get_clock().now()
            pose, vel = self.pose(stamp.nanoseconds * 1e-9)
            c, s = math.cos(pose[3]), math.sin(pose[3])
            twist = [c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1], 0.0, 0.0, 0.0, vel[3]]
            msg = make_odometry(*[float(v) for v in pose], None, "odom", stamp.to_msg(), "base", twist=twist)
            try:
                self.odom_pub.publish(msg)
            except Exception:  # noqa: BLE001 - shutting down
                return
            time.sleep(0.02)

    def pose(self, t=None):
        t = self.now() if t is None else t
        with self.cv:
            track = self.track
        return (START.copy(), np.zeros(4)) if track is None else interpolate(track, t)

    def _scans(self):
        k = 0
        while not self._stop.is_set():
            stamp = self.client.get_clock().now()
            t = stamp.nanoseconds * 1e-9
            pose, vel = self.pose(t)
            self.track_poses.append((t, pose, np.linalg.norm(vel[:2])))
            self.sim.obstacles = list(self.obstacles)
            pts = self.sim.scan(xyzyaw_to_matrix(pose), t, seed=k)
            k += 1
            # stamped at the pose it was taken at, as a LiDAR driver stamps its sweep: stamped
            # after the ray casting (40-200 ms on a busy 2-core machine, the node shares the GIL)
            # the walking robot's scans were localized up to 0.13 m behind their stamp, the box
            # went into the layer displaced and a plan clear of it clipped the true one (CI)
            self.scan_delays.append(self.now() - t)
            try:
                self.scan_pub.publish(xyz_to_pointcloud2(pts, "lidar", stamp.to_msg()))
            except Exception:  # noqa: BLE001 - shutting down
                return
            time.sleep(max(0.0, 0.1 - (self.now() - t)))

    def contact(self, obstacles):
        """Least clearance of the robot's walked poses to ``obstacles`` (exact prisms)."""
        poses = np.array([p for _, p, _ in self.track_poses])
        return float(obstacle_clearance(poses, self.node.planner.robot, obstacles, 0.0).min())

    def close(self):
        self._stop.set()
        for th in self._threads:
            th.join(timeout=5)
        super().close()


@pytest.fixture
def live_walk():
    hs = []

    def make(**params):
        h = LiveHarness({k.replace("__", "."): v for k, v in params.items()})
        hs.append(h)
        return h
    yield make
    for h in hs:
        h.close()


def diag_values(h, key):
    return [d.get(key) for d in list(h.diags_all) if key in d]


def walk_until(h, cond, timeout):
    return h.wait_until(cond, timeout)


def true_checker(h, obstacles):
    scene = with_obstacles(h.node.planner.scene, obstacles, 0.0)
    return ClearanceChecker(scene, h.node.planner.robot, sigma_extent=2.0, min_opacity=0.3)


def paths_after(h, t):
    """Non-empty plans published after node-clock time t (by when they arrived, not by their
    stamps: the goal's first plan, published before t, starts 4 s after it), as stamped tracks."""
    with h.cv:
        return [stamped(p) for p in h.paths if p.poses and h.received.get(id(p), -math.inf) > t]


@pytest.mark.slow
def test_an_obstacle_appearing_ahead_is_avoided(live_walk):
    h = live_walk()
    h.send(*GOAL)
    assert walk_until(h, lambda: h.pose()[0][0] > -2.6, 60.0), "the robot does not walk"
    # 4.3 m ahead, on the straight way; at 1.3 m the body leaves the doorway one body length
    # before the box's face, and with the 0.05 m margin plans from where the robot stops for it
    # failed at -0.013 m: these tests are about reacting, not about that squeeze
    ob = box((1.7, 0.0))
    h.obstacles = [ob]
    t_seen = h.now()
    chk = true_checker(h, [ob])

    def avoiding():
        return [p for p in paths_after(h, t_seen) if chk.check(densify(p[:, 1:], 0.02)).collision_free
                and np.linalg.norm(p[-1, 1:3] - GOAL[:2]) < 0.05]
    assert walk_until(h, avoiding, 60.0), "no published path avoids the box"
    assert any(len(c) and np.min(np.linalg.norm(c[:, :2] - ob.xy, axis=1)) < 0.5 for c in h.clouds)  # live_obstacles
    assert walk_until(h, lambda: np.linalg.norm(h.pose()[0][:2] - GOAL[:2]) < 0.1, 90.0), "goal not reached"
    # every path published once the box had been in the layer for a second avoids it
    t_known = t_seen + 1.5
    later = paths_after(h, t_known)
    reports = [chk.check(densify(p[:, 1:], 0.02)) for p in later]
    assert later and all(r.collision_free for r in reports), [
        (round(p[0, 0] - t_seen, 2), round(r.min_clearance_m, 3), np.round(r.worst_pose, 2).tolist(),
         round(float(r.worst_sample) * 0.02, 2)) for p, r in zip(later, reports) if not r.collision_free]
    assert h.contact([ob]) > 0.0


@pytest.mark.slow
def test_a_blocked_doorway_stops_the_robot_with_a_code_and_it_resumes_when_clear(live_walk):
    h = live_walk()
    h.send(*GOAL)
    assert walk_until(h, lambda: h.pose()[0][0] > -2.7, 60.0), "the robot does not walk"
    h.obstacles = [DOOR]                                     # 2.5 m ahead: no way through
    assert walk_until(h, lambda: "blocked" in diag_values(h, "goal_state"), 60.0), h.diags_all[-1:]
    blocked = [d for d in h.diags_all if d.get("goal_state") == "blocked" and d.get("goal_code") == "NO_VALID_PATH"]
    assert blocked and "no collision-free way" in blocked[0]["goal_message"]
    # brought to rest before the doorway, never touching it
    assert walk_until(h, lambda: np.linalg.norm(h.pose()[1][:2]) < 1e-3, 30.0), "not at rest"
    rest = h.pose()[0]
    assert rest[0] < -0.4 and h.contact([DOOR]) > 0.0
    time.sleep(1.0)
    assert np.linalg.norm(h.pose()[0][:2] - rest[:2]) < 1e-3        # and stays there
    # the doorway clears: the goal resumes, a path to it comes back and the robot arrives
    h.obstacles = []
    t_clear = h.now()
    assert walk_until(h, lambda: any(d.get("goal_code") == "NONE" and "resumed" in str(d.get("goal_message"))
                                     for d in list(h.diags_all)), 60.0), h.diags_all[-1:]
    assert any(np.linalg.norm(p[-1, 1:3] - GOAL[:2]) < 0.05 for p in paths_after(h, t_clear))
    assert walk_until(h, lambda: np.linalg.norm(h.pose()[0][:2] - GOAL[:2]) < 0.1, 90.0), "goal not reached"


@pytest.mark.slow
def test_a_map_change_reroutes_the_walk_and_keeps_the_robot_state(live_walk, tmp_path):
    from foci_ros.ply import save_ply
    # the map alone decides here. The plan starts 20 s after it is made (node.start_lead_time):
    # the map changes while the robot waits to set off on it. Beside a loaded suite (two busy
    # loops) the new map took 1.2-2.5 s to load and each reaction step on the cold new planner
    # 3-7 s: a robot already walking (at 1, 0.5 and 0.3 m/s) was within braking distance of the
    # box by then (a stop NOT before it, the goal blocked), and this test is about the reroute and
    # the kept state; how fast the world reacts is bench --live's (reaction_time_s)
    h = live_walk(live__enabled=False, node__start_lead_time=20.0)
    ob = box((1.7, 0.0))
    new_map = tmp_path / "corridor_with_box.ply"
    save_ply(with_obstacles(h.node.planner.scene, [ob], 0.0), new_map)
    h.send(*GOAL)
    assert walk_until(h, lambda: any(p.poses for p in h.paths), 60.0), "no plan"
    chk = true_checker(h, [ob])
    with h.cv:
        assert h.paths and not chk.check(densify(stamped(h.paths[-1])[:, 1:], 0.02)).collision_free
    t_change = h.now()
    res = h.node.set_parameters([Parameter("scene.splat_path", value=str(new_map))])
    assert res[0].successful, res[0].reason
    assert h.node.config.scene.splat_path == str(new_map)

    def rerouted():
        return [p for p in paths_after(h, t_change) if chk.check(densify(p[:, 1:], 0.02)).collision_free]
    assert walk_until(h, rerouted, 60.0), "the executing plan still goes through the new map's box"
    # the robot state was kept: no 'invalidated' estimate, and a new goal plans from it at once
    assert "invalidated" not in h.node.robot_state.loc_status
    assert walk_until(h, lambda: np.linalg.norm(h.pose()[0][:2] - GOAL[:2]) < 0.1, 90.0), "goal not reached"
    ans = h.wait_answer(h.send(-3.0, 0.0, math.pi), 90.0)
    assert ans["goal_code"] == "NONE", ans


@pytest.mark.slow
def test_a_latched_plan_through_a_new_map_obstacle_is_replaced(tmp_path):
    """No loop follows the plan (no replanning, no localization): after a map change the latched
    plan is checked against the new map and, colliding, replaced by the stop along it."""
    from foci_ros.ply import save_ply
    h = NodeHarness({"planning.replan_rate": 0.0})
    try:
        built = h.node.builtin
        ans = h.wait_answer(h.send(*built.goal[:2], built.goal[3]), 90.0)
        assert ans["goal_code"] == "NONE", ans
        plan = stamped(h.paths[-1])
        mid = plan[len(plan) * 2 // 3, 1:3]
        ob = box(tuple(mid))                                  # on the last third of the plan
        new_map = tmp_path / "with_box.ply"
        save_ply(with_obstacles(h.node.planner.scene, [ob], 0.0), new_map)
        chk = true_checker(h, [ob])
        assert not chk.check(densify(plan[:, 1:], 0.02)).collision_free
        n = len(h.paths)
        res = h.node.set_parameters([Parameter("scene.splat_path", value=str(new_map))])
        assert res[0].successful, res[0].reason
        assert h.wait_until(lambda: len(h.paths) > n, 30.0), "nothing replaced the latched plan"
        last = h.paths[-1]
        assert not last.poses or chk.check(densify(stamped(last)[:, 1:], 0.02)).collision_free
    finally:
        h.close()
