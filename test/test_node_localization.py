"""The node's robot state (REP 105): scans localized, ``odom`` followed, map->odom published,
the plan's start where the robot will be when the plan is published, stale and invalidated
estimates refused with the reason, scans in the wrong frame rejected, runtime parameters applied."""
import math
import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from conftest import NodeHarness
from foci_ros.geometry import matrix_to_xyzyaw, xyzyaw_to_matrix
from foci_ros.ros.conversions import (make_odometry, make_pose_with_cov, pose_with_cov_to_array,
                                      time_to_seconds, transform_to_matrix)
from foci_ros.ros.pointcloud import xyz_to_pointcloud2
from foci_ros.tools.lidar_sim import LidarSimulator
from test_node import path_array

pytest.importorskip("open3d")
pytest.importorskip("kiss_icp")


class LocHarness(NodeHarness):
    """NodeHarness with localization on, plus scan / initialpose / odom publishers and the
    localized_pose, map_to_odom and /diagnostics streams."""

    def __init__(self, parameters=None):
        params = {"localization.enabled": True}
        params.update(parameters or {})
        super().__init__(params)
        c = self.client
        self.poses, self.m2o, self.diags = [], [], []
        c.create_subscription(PoseWithCovarianceStamped, "localized_pose",
                              lambda m: self.poses.append(pose_with_cov_to_array(m)), 10)
        c.create_subscription(TransformStamped, "map_to_odom", self.m2o.append, 10)
        from diagnostic_msgs.msg import DiagnosticArray
        c.create_subscription(DiagnosticArray, "/diagnostics", lambda m: self.diags.append(
            {v.key: v.value for s in m.status for v in s.values}), 50)
        self.scan_pub = c.create_publisher(PointCloud2, "points", qos_profile_sensor_data)
        self.init_pub = c.create_publisher(PoseWithCovarianceStamped, "initialpose", 5)
        self.odom_pub = c.create_publisher(Odometry, "odom", 50)
        self.wait_until(lambda: all(p.get_subscription_count() > 0 for p in
                                    (self.scan_pub, self.init_pub, self.odom_pub)))
        built = self.node.builtin
        self.sim = LidarSimulator(built.mesh_vertices, built.mesh_triangles)

    def now(self):
        return self.client.get_clock().now().nanoseconds * 1e-9

    def scan(self, pose, frame="lidar", seed=1, wait=True):
        """Publish a scan taken at ``pose``; with ``wait``, until the node has handled it (the
        scan callback drops scans while busy: publish again until one is taken). Returns the
        node's localization status."""
        pts = self.sim.scan(xyzyaw_to_matrix(pose), seed=seed)
        rs = self.node.robot_state
        k = rs.scans_processed
        for _ in range(20):
            self.scan_pub.publish(xyz_to_pointcloud2(pts, frame, self.client.get_clock().now().to_msg()))
            if not wait or self.wait_until(lambda: rs.scans_processed > k, 30.0):
                break
        return self.node._loc_status

    def initialpose(self, pose, cov=None):
        """Publish an initialpose (covariance ``cov``, default 0.1 on the diagonal) and wait until
        the node has taken it."""
        rs = self.node.robot_state
        k = rs.initialposes_processed
        self.init_pub.publish(make_pose_with_cov(*[float(v) for v in pose], np.eye(6) * 0.1 if cov is None else cov,
                                                 "map", self.client.get_clock().now().to_msg()))
        assert self.wait_until(lambda: rs.initialposes_processed > k, 30.0), "initialpose not taken"

    def localize(self, pose, n=3):
        """Scans at ``pose`` until one is accepted; returns the localized pose."""
        k = len(self.poses)
        for i in range(n):
            if self.scan(pose, seed=i).startswith("ok"):
                assert self.wait_until(lambda: len(self.poses) > k, 30.0), "localized_pose not received"
                return self.poses[-1]
        raise AssertionError(f"no localized_pose; status {self.node._loc_status}")

    def answer(self, x, y, yaw, timeout=90.0):
        return self.wait_answer(self.send(x, y, yaw), timeout)

    def set(self, **params):
        res = self.node.set_parameters([Parameter(k.replace("__", "."), value=v) for k, v in params.items()])
        assert all(r.successful for r in res), [r.reason for r in res]


@pytest.fixture
def loc_harness():
    hs = []

    def make(**params):
        h = LocHarness({k.replace("__", "."): v for k, v in params.items()})
        hs.append(h)
        return h
    yield make
    for h in hs:
        h.close()


TRUTH = np.array([-1.2, 0.4, 0.55, 1.3])


@pytest.mark.slow
def test_scan_localizes_and_the_next_plan_starts_there(loc_harness):
    h = loc_harness()
    assert h.node.localizer is not None
    # seed 0.3 m / 6 degrees off, as RViz's 2D Pose Estimate would
    h.initialpose(TRUTH + np.array([0.25, -0.15, 0.0, math.radians(6)]))
    est = h.localize(TRUTH)
    assert np.linalg.norm(est[:2] - TRUTH[:2]) < 0.05, (est, TRUTH)
    assert abs(math.remainder(est[3] - TRUTH[3], 2 * math.pi)) < math.radians(1)
    # no robot odometry: KISS-ICP's internal frame is not 'odom', so no map->odom is published
    assert not h.m2o and "map->odom not published" in h.node._loc_status
    # the next plan starts at the localized pose (no odometry: localization alone, standing)
    ans = h.answer(1.5, 0.0, math.pi / 2)
    assert ans["goal_code"] == "NONE", ans
    assert "start from localization" in ans["goal_message"]
    first = path_array(h.paths[-1])[0]
    np.testing.assert_allclose(first[:2], est[:2], atol=0.02)


def odom_walker(h, stop, t0, origin_odom, v=0.5, rate=50.0):
    """Publish the robot's odometry: walking at v m/s along its x axis from origin_odom at t0."""
    T0 = xyzyaw_to_matrix(origin_odom)
    while not stop.is_set():
        t = h.now()
        T = T0.copy()
        T[:3, 3] += T0[:3, :3] @ np.array([v * (t - t0), 0.0, 0.0])
        x, y, z, yaw = matrix_to_xyzyaw(T)
        stamp = h.client.get_clock().now().to_msg()
        stamp.sec, stamp.nanosec = int(t), int(round((t - int(t)) * 1e9)) % 1_000_000_000
        h.odom_pub.publish(make_odometry(x, y, z, yaw, None, "odom", stamp, "base", twist=[v, 0, 0, 0, 0, 0]))
        time.sleep(1.0 / rate)


@pytest.mark.slow
def test_odom_moves_the_robot_during_the_plan(loc_harness):
    """The robot walks at 0.5 m/s on 'odom' (its odom frame 3 m / 90 degrees from the map); an
    initialpose fixes map->odom; the Path's first pose is where odometry, extrapolated with its
    twist, puts the robot at the Path's stamp (not where it was when the goal arrived)."""
    h = loc_harness(node__use_scene_start=False)
    stop = threading.Event()
    t0 = h.now()
    origin_odom = np.array([3.0, -1.0, 0.0, -math.pi / 2])      # the robot at t0, in odom
    th = threading.Thread(target=odom_walker, args=(h, stop, t0, origin_odom), daemon=True)
    th.start()
    try:
        start_map = np.array([-2.0, -1.5, 0.55, math.pi / 2])     # where it is at t_i, in the map
        assert h.wait_until(lambda: h.node.robot_state.state.has_odometry, 5.0)
        t_i = h.now()
        h.initialpose(start_map)
        time.sleep(0.2)
        t_goal = h.now()
        ans = h.answer(1.5, 0.0, math.pi / 2)
    finally:
        stop.set()
        th.join(timeout=5)
    assert ans is not None and ans["goal_code"] == "NONE", ans
    assert "odometry+initialpose" in ans["goal_message"], ans
    path = h.paths[-1]
    t_s = time_to_seconds(path.header.stamp)
    assert t_s > t_goal                       # the start is in the future of the goal's arrival
    first = path_array(path)[0]
    # expected: the initialpose at t_i, walked on at 0.5 m/s along its heading (+y) until t_s
    expect = start_map[:2] + np.array([0.0, 0.5 * (t_s - t_i)])
    # (t_i is read before publishing: the pose was given ~ms later; 5 cm = 0.1 s of walking)
    assert np.linalg.norm(first[:2] - expect) < 0.05, (first, expect, t_s - t_i)
    assert abs(math.remainder(first[3] - math.pi / 2, 2 * math.pi)) < 0.02
    assert np.linalg.norm(first[:2] - start_map[:2]) > 0.5 * (t_s - t_goal) - 0.05
    # the trajectory leaves at the robot's velocity: the second pose is further along +y
    second = path_array(path)[1]
    dt = time_to_seconds(path.poses[1].header.stamp) - time_to_seconds(path.poses[0].header.stamp)
    assert (second[1] - first[1]) / dt == pytest.approx(0.5, abs=0.1)


@pytest.mark.slow
def test_stale_estimate_and_scene_switch_are_refused(loc_harness):
    """No odometry and no localization: the goal fails saying so (no silent start_pose); a
    localization older than max_age is refused with its age; a change to a map in another frame
    (``live.map_same_frame`` false) invalidates it."""
    h = loc_harness(node__use_scene_start=False, localization__max_age=1.5, live__map_same_frame=False)
    ans = h.answer(1.5, 0.0, math.pi / 2)
    assert ans["goal_code"] == "TF_ERROR", ans
    assert "no odometry on 'odom' and no localization" in ans["goal_message"]
    h.initialpose(TRUTH + np.array([0.2, 0.1, 0.0, 0.05]))
    h.localize(TRUTH)
    assert h.wait_until(lambda: any(d.get("localization_age_s", "none") != "none" for d in h.diags[-3:]), 3.0)
    ans = h.answer(1.5, 0.0, math.pi / 2)
    assert ans["goal_code"] == "NONE", ans
    time.sleep(2.0)
    ans = h.answer(1.5, 0.0, math.pi / 2)
    assert ans["goal_code"] == "TF_ERROR" and "> localization.max_age 1.5 s" in ans["goal_message"], ans
    ages = [float(d["localization_age_s"]) for d in h.diags if d.get("localization_age_s", "none") != "none"]
    assert max(ages) > 1.5                                          # /diagnostics shows the age
    h.localize(TRUTH)
    h.set(scene__splat_path="pillars")
    ans = h.answer(8.5, 0.0, 0.0)
    assert ans["goal_code"] == "TF_ERROR" and "scene changed to 'pillars'" in ans["goal_message"], ans


@pytest.mark.slow
def test_symmetric_corridor_is_reported_ambiguous_and_not_a_start(loc_harness):
    """A robot put down in the symmetric corridor with nothing to say where (no initialpose, no
    odometry): its scans fit equally at the 180-degree twin. /diagnostics says 'ambiguous' with
    both hypotheses and the margin, and a goal is answered TF_ERROR with that reason (no start
    from it). An initialpose then resolves it: accepted, the twin named as the implausible
    runner-up, and the next plan starts there."""
    h = loc_harness(node__use_scene_start=False)
    truth = np.array([1.5, 0.0, 0.55, -math.pi / 2])       # the twin of the scene's start
    status = h.scan(truth)
    assert status.startswith("ambiguous") and "fit alike" in status and "no start from it" in status, status
    assert not h.poses
    assert h.wait_until(lambda: any(d.get("localization", "").startswith("ambiguous")
                                    and "localization_hypotheses" in d for d in h.diags), 30.0)
    d = next(d for d in reversed(h.diags) if d.get("localization", "").startswith("ambiguous"))
    import re
    xs = [float(x) for x in re.findall(r"\[(-?[0-9.]+),", d["localization_hypotheses"])[:2]]
    assert sorted(round(x, 1) for x in xs) == [-1.5, 1.5], d["localization_hypotheses"]
    assert abs(float(d["localization_margin"])) < 0.05
    ans = h.answer(-1.5, 1.5, 0.0)
    assert ans["goal_code"] == "TF_ERROR" and "ambiguous" in ans["goal_message"], ans
    h.initialpose(truth + np.array([0.2, -0.2, 0.0, 0.1]),
                  cov=np.diag([0.25, 0.25, 0.0, 0.0, 0.0, 0.07]))          # RViz's covariance
    est = h.localize(truth)
    assert np.linalg.norm(est[:2] - truth[:2]) < 0.05
    assert "implausible" in h.node.robot_state.diagnostics()["localization_hypotheses"]
    ans = h.answer(2.5, -1.5, 0.0)
    assert ans["goal_code"] == "NONE" and "start from localization" in ans["goal_message"], ans


@pytest.mark.slow
def test_an_initialpose_4m_from_the_scans_is_refused(loc_harness):
    """An operator's initialpose 4 m from where the scans are taken: the scan fits a spot near
    the seed fairly and the truth clearly better, so the node reports the seed inconsistent
    ('ambiguous'), does not plan from the initialpose it contradicts (TF_ERROR), and plans
    again once a consistent initialpose comes."""
    h = loc_harness(node__use_scene_start=False)
    truth = np.array([-2.5, -1.5, 0.55, 0.0])
    h.initialpose(truth + np.array([4.0, 0.0, 0.0, 0.0]))
    status = h.scan(truth)
    assert status.startswith("ambiguous") and "inconsistent" in status, status
    ans = h.answer(2.5, 1.5, 0.0)
    assert ans["goal_code"] == "TF_ERROR" and "inconsistent" in ans["goal_message"], ans
    h.initialpose(truth + np.array([0.2, 0.1, 0.0, 0.05]))
    est = h.localize(truth)
    assert np.linalg.norm(est[:2] - truth[:2]) < 0.05


@pytest.mark.slow
def test_scan_in_the_wrong_frame_is_rejected(loc_harness):
    h = loc_harness()
    h.initialpose(TRUTH)
    for frame in ("map", ""):
        assert "rejected scan" in h.scan(TRUTH, frame=frame), h.node._loc_status
        assert "localization.lidar_frame 'lidar'" in h.node._loc_status
        assert not h.poses
        h.node._loc_status = ""
    h.localize(TRUTH)              # the same scan in the LiDAR frame is accepted


@pytest.mark.slow
def test_runtime_localization_parameter_takes_effect(loc_harness):
    """localization.max_rmse set at runtime rebuilds the localizer: a strict gate rejects the scan
    that the default accepts, and relaxing it again accepts."""
    h = loc_harness()
    h.initialpose(TRUTH)
    h.localize(TRUTH)
    old = h.node.localizer
    h.set(localization__max_rmse=0.02)
    assert h.node.localizer is not old and h.node.localizer.config.max_rmse == 0.02
    n = len(h.poses)
    assert "max_rmse 0.02" in h.scan(TRUTH, seed=5), h.node._loc_status
    assert len(h.poses) == n
    h.set(localization__max_rmse=0.5)
    h.localize(TRUTH)


@pytest.mark.slow
def test_map_to_odom_is_the_correction_with_robot_odometry(loc_harness):
    """With robot odometry the scans are localized with it as the prediction and map->odom is
    published as the correction between the localized pose and that odometry."""
    h = loc_harness()
    stop = threading.Event()
    origin_odom = np.array([10.0, 5.0, 0.0, 0.7])               # odom: an arbitrary frame
    th = threading.Thread(target=odom_walker, args=(h, stop, h.now(), origin_odom, 0.0), daemon=True)
    th.start()
    try:
        assert h.wait_until(lambda: h.node.robot_state.state.has_odometry, 5.0)
        h.initialpose(TRUTH + np.array([0.2, 0.1, 0.0, 0.05]))
        est = h.localize(TRUTH)
        assert h.wait_until(lambda: h.m2o, 3.0)
    finally:
        stop.set()
        th.join(timeout=5)
    assert np.linalg.norm(est[:2] - TRUTH[:2]) < 0.05
    tf = h.m2o[-1]
    assert tf.header.frame_id == "map" and tf.child_frame_id == "odom"
    # map->odom composed with the robot's odometry gives the localized pose
    T = transform_to_matrix(tf) @ xyzyaw_to_matrix(origin_odom)
    np.testing.assert_allclose(matrix_to_xyzyaw(T)[:2], est[:2], atol=1e-3)
    assert "map->odom corrected" in h.node._loc_status


class FakeTF:
    """Stand-in for tf2_ros (not on PyPI): a Buffer answering fixed transforms, a broadcaster
    that records what it sends. Installed into sys.modules before the node configures."""

    def __init__(self, transforms):
        import types
        self.transforms = transforms      # (target, source) -> (4, 4) T_target_source
        self.sent = []
        fake = self
        mod = types.ModuleType("tf2_ros")

        class Buffer:
            def lookup_transform(self, target, source, time):
                if (target, source) not in fake.transforms:
                    raise LookupError(f"no transform {target} <- {source}")
                from foci_ros.ros.conversions import make_transform
                return make_transform(fake.transforms[(target, source)], target, source, 0.0)

        class TransformListener:
            def __init__(self, buffer, node):
                pass

        class TransformBroadcaster:
            def __init__(self, node):
                pass

            def sendTransform(self, tf):
                fake.sent.append(tf)
        mod.Buffer, mod.TransformListener, mod.TransformBroadcaster = Buffer, TransformListener, TransformBroadcaster
        self.module = mod


@pytest.mark.slow
def test_tf_transforms_scans_and_broadcasts_map_to_odom(loc_harness, monkeypatch):
    """Where tf2_ros imports: a scan in another frame (a 'velodyne' frame rotated 90 degrees and
    shifted from the LiDAR frame) is transformed by TF and localizes; map->odom goes on /tf.
    (tf2_ros is not on PyPI: a stand-in module answers the lookups.)"""
    T_lidar_velodyne = xyzyaw_to_matrix([0.1, -0.05, 0.02, math.pi / 2])
    tf = FakeTF({("lidar", "velodyne"): T_lidar_velodyne})
    monkeypatch.setitem(__import__("sys").modules, "tf2_ros", tf.module)
    h = loc_harness()
    assert h.node.robot_state.tf_buffer is not None
    stop = threading.Event()
    th = threading.Thread(target=odom_walker, args=(h, stop, h.now(), np.zeros(4), 0.0), daemon=True)
    th.start()
    try:
        assert h.wait_until(lambda: h.node.robot_state.state.has_odometry, 5.0)
        h.initialpose(TRUTH + np.array([0.2, 0.1, 0.0, 0.05]))
        pts = h.sim.scan(xyzyaw_to_matrix(TRUTH), seed=2)               # LiDAR frame
        T = np.linalg.inv(T_lidar_velodyne)
        in_velodyne = pts @ T[:3, :3].T + T[:3, 3]
        k = len(h.poses)
        rs = h.node.robot_state
        for _ in range(3):
            n = rs.scans_processed
            h.scan_pub.publish(xyz_to_pointcloud2(in_velodyne, "velodyne", h.client.get_clock().now().to_msg()))
            if h.wait_until(lambda: rs.scans_processed > n, 30.0) and h.node._loc_status.startswith("ok"):
                break
        assert h.wait_until(lambda: len(h.poses) > k, 30.0), h.node._loc_status
        assert h.wait_until(lambda: tf.sent, 30.0)
    finally:
        stop.set()
        th.join(timeout=5)
    est = h.poses[-1]
    assert np.linalg.norm(est[:2] - TRUTH[:2]) < 0.05, est
    assert abs(math.remainder(est[3] - TRUTH[3], 2 * math.pi)) < math.radians(1)
    sent = tf.sent[-1]
    assert sent.header.frame_id == "map" and sent.child_frame_id == "odom"
    np.testing.assert_allclose(matrix_to_xyzyaw(transform_to_matrix(sent))[:2], est[:2], atol=1e-3)  # odom = origin
    # a frame TF cannot resolve is still rejected, with TF's reason
    h.node._loc_status = ""
    assert "no TF to 'lidar'" in h.scan(TRUTH, frame="camera"), h.node._loc_status


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_cleanup_releases_the_robot_state(loc_harness, monkeypatch):
    """Lifecycle cleanup drops the robot state (and its TF timer); configure builds a new one."""
    tf = FakeTF({})
    monkeypatch.setitem(__import__("sys").modules, "tf2_ros", tf.module)
    h = loc_harness()
    node = h.node
    bridge = node.robot_state
    assert bridge._tf_timer is not None
    from rclpy.lifecycle import TransitionCallbackReturn
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert node.robot_state is None and bridge._tf_timer is None
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.robot_state is not None and node.robot_state is not bridge
