"""The planner node in-process: goal in -> Path out, preemption, parameters, bad goals."""
import math
import time

import numpy as np
import pytest

from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from foci_ros.check import ClearanceChecker, densify
from foci_ros.ros.conversions import quaternion_to_yaw


@pytest.fixture(scope="module")
def harness(node_harness):
    return node_harness


def path_array(msg):
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z,
                      quaternion_to_yaw(p.pose.orientation.x, p.pose.orientation.y,
                                        p.pose.orientation.z, p.pose.orientation.w)] for p in msg.poses])


def test_goal_in_path_out(harness):
    node = harness.node
    start = node.builtin.start
    harness.paths.clear()
    harness.send(1.5, 0.0, math.pi / 2)
    paths = harness.wait_paths(1)
    assert len(paths) == 1, "no path within 60 s"
    msg = paths[0]
    assert msg.header.frame_id == "map" and all(p.header.frame_id == "map" for p in msg.poses)
    arr = path_array(msg)
    np.testing.assert_allclose(arr[0, :2], start[:2], atol=1e-3)
    assert np.linalg.norm(arr[-1, :2] - [1.5, 0.0]) < 0.1
    np.testing.assert_allclose(arr[:, 2], 0.55, atol=1e-6)  # the goal's z=0 was set to the height
    q = np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
                  for p in msg.poses])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(q[:, :2], 0.0, atol=1e-12)  # yaw only
    # the quaternions' yaw follows the planned trajectory
    planned = node._last_result.poses[:, 4]
    diff = (arr[:, 3] - planned + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(diff).max() < 1e-6
    assert np.ptp(np.unwrap(arr[:, 3])) > math.radians(60)  # it turns through the doorway
    stamps = np.array([p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec for p in msg.poses])
    assert np.all(np.diff(stamps) > 0)
    checker = ClearanceChecker(node.planner.scene, node.planner.robot)
    assert checker.check(densify(arr, 0.02)).collision_free


@pytest.mark.slow
def test_newer_goal_preempts_older(harness):
    harness.paths.clear()
    harness.send(2.5, 1.5, 0.0)      # first goal
    time.sleep(0.05)
    harness.send(2.5, -1.5, 0.0)     # second goal 50 ms later
    paths = harness.wait_paths(1)
    assert paths, "no path"
    time.sleep(3.0)                  # a stale first result would arrive by now
    assert len(harness.paths) == 1, f"{len(harness.paths)} paths published"
    end = path_array(harness.paths[0])[-1]
    assert np.linalg.norm(end[:2] - [2.5, -1.5]) < 0.1


def test_out_of_range_parameter_is_rejected(harness):
    from rclpy.parameter_client import AsyncParameterClient

    pc = AsyncParameterClient(harness.client, "planner")
    assert pc.wait_for_services(timeout_sec=10.0)
    fut = pc.set_parameters([Parameter("limits.max_velocity", value=-1.0)])
    deadline = time.time() + 10
    while not fut.done() and time.time() < deadline:
        time.sleep(0.05)
    res = fut.result().results[0]
    assert not res.successful and res.reason
    assert harness.node.config.limits.max_velocity == 1.0
    fut = pc.set_parameters([Parameter("weights.jerk", value=0.2)])  # a valid one goes through
    while not fut.done():
        time.sleep(0.05)
    assert fut.result().results[0].successful and harness.node.config.weights.jerk == 0.2


def test_nan_zero_quaternion_and_wrong_frame_goals_answered_invalid_input(harness):
    """Each bad goal gets one INVALID_INPUT (210) answer with its reason within 1 s, an empty
    Path (stamped, map frame) replaces the latched plan, and the next good goal is planned."""
    harness.paths.clear()
    seq = harness.node.goals.seq
    nan_goal = PoseStamped()
    nan_goal.header.frame_id = "map"
    nan_goal.pose.position.x = math.nan
    nan_goal.pose.orientation.w = 1.0
    zero_quat = PoseStamped()
    zero_quat.header.frame_id = "map"
    zero_quat.pose.position.x = 1.5
    zero_quat.pose.orientation.w = 0.0  # all zeros (ROS defaults w to 1): no yaw can be read
    inf_goal = PoseStamped()
    inf_goal.header.frame_id = "map"
    inf_goal.pose.position.y = math.inf
    reasons = {}
    for name, msg in (("nan", nan_goal), ("zero_quat", zero_quat), ("inf", inf_goal)):
        key = harness.publish_goal(msg)
        reasons[name] = (harness.wait_answer(key, 5.0), key)
        time.sleep(0.01)  # distinct stamps
    key = harness.send(1.5, 0.0, 0.0, frame="odom")
    reasons["frame"] = (harness.wait_answer(key, 5.0), key)
    for name, (answer, _) in reasons.items():
        assert answer is not None, f"{name}: no answer on /diagnostics"
        assert answer["goal_code"] == "INVALID_INPUT" and answer["goal_code_value"] == "210", answer
        # (the answer is published from the goal callback itself; the 1 Hz status never has goal_*)
    assert "non-finite" in reasons["nan"][0]["goal_message"]
    assert "non-finite" in reasons["inf"][0]["goal_message"]
    assert "quaternion" in reasons["zero_quat"][0]["goal_message"]
    assert "odom" in reasons["frame"][0]["goal_message"]
    assert harness.node.goals.seq == seq  # none of them became a planning request
    paths = harness.wait_paths(4, 5.0)
    assert len(paths) == 4 and all(not p.poses and p.header.frame_id == "map" for p in paths)
    assert all(p.header.stamp.sec > 0 for p in paths)
    harness.paths.clear()
    harness.send(1.5, 0.5, math.pi / 2)
    paths = harness.wait_paths(1, nonempty=True)
    assert len(paths) == 1
    assert np.linalg.norm(path_array(paths[0])[-1, :2] - [1.5, 0.5]) < 0.1


def _set(harness, name, value):
    from rclpy.parameter_client import AsyncParameterClient

    pc = AsyncParameterClient(harness.client, "planner")
    assert pc.wait_for_services(timeout_sec=10.0)
    fut = pc.set_parameters([Parameter(name, value=value)])
    deadline = time.time() + 30
    while not fut.done() and time.time() < deadline:
        time.sleep(0.05)
    assert fut.done(), f"no answer from the parameter service for {name} within 30 s"
    return fut.result().results[0]


def test_failed_scene_reload_keeps_the_last_good_scene(harness, tmp_path):
    bad = tmp_path / "truncated.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\n"
                    b"property float y\nproperty float z\nend_header\n" + b"\x00" * 100)
    planner_before = harness.node.planner
    res = _set(harness, "scene.splat_path", str(bad))
    assert not res.successful and "kept the previous scene" in res.reason
    assert harness.node.planner is planner_before
    assert harness.node.config.scene.splat_path == "corridor"
    harness.paths.clear()
    harness.send(1.5, -0.5, math.pi / 2)
    assert harness.wait_paths(1), "the old scene no longer plans"


@pytest.mark.slow
def test_planted_colliding_trajectory_is_never_published(harness):
    # collision weight 0: the optimiser ignores the walls; the independent check must stop it
    from diagnostic_msgs.msg import DiagnosticArray

    answers = []
    sub = harness.client.create_subscription(
        DiagnosticArray, "/diagnostics",
        lambda m: answers.extend({v.key: v.value for v in s.values} for s in m.status), 50)
    try:
        assert _set(harness, "weights.collision", 0.0).successful
        harness.paths.clear()
        key = harness.send(1.5, 0.0, math.pi / 2)
        deadline = time.time() + 90
        while not any(a.get("goal_stamp") == key for a in answers) and time.time() < deadline:
            time.sleep(0.1)
        answer = [a for a in answers if a.get("goal_stamp") == key][-1]
        published = harness.wait_paths(1, 10.0)
        assert published, "neither a path nor an empty path was published"
        if published[-1].poses:  # the retry may only publish a path that passes the check
            arr = path_array(published[-1])
            checker = ClearanceChecker(harness.node.planner.scene, harness.node.planner.robot)
            assert checker.check(densify(arr, 0.02)).collision_free
            assert answer["goal_code"] == "NONE"
        else:  # failure: an empty Path replaced the latched plan
            assert published[-1].header.frame_id == "map"
            assert answer["goal_code"] in ("NO_VALID_PATH", "TIMEOUT"), answer
            assert "clearance" in answer["goal_message"]
    finally:
        assert _set(harness, "weights.collision", 40.0).successful
        harness.client.destroy_subscription(sub)


def test_markers_and_initialpose_start(harness):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import DurabilityPolicy
    from visualization_msgs.msg import MarkerArray

    from foci_ros.ros.conversions import make_pose_with_cov
    from foci_ros.state import NoStateError

    markers = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    harness.client.create_subscription(MarkerArray, "plan_markers", markers.append, latched)
    init_pub = harness.client.create_publisher(PoseWithCovarianceStamped, "initialpose", 5)
    try:
        deadline = time.time() + 10
        while init_pub.get_subscription_count() == 0 and time.time() < deadline:
            time.sleep(0.05)
        start = [-2.0, -1.0, 0.0, 0.3]  # without localization, initialpose is the start
        init_pub.publish(make_pose_with_cov(*start, np.eye(6) * 0.01, "map",
                                            harness.client.get_clock().now().to_msg()))
        def start_source():
            try:
                return harness.node.current_start()[1]
            except NoStateError as exc:
                return str(exc)
        deadline = time.time() + 10
        while start_source() != "initialpose" and time.time() < deadline:  # the robot state has it
            time.sleep(0.05)
        assert start_source() == "initialpose"
        harness.paths.clear()
        markers.clear()
        harness.send(2.0, 1.0, 0.0)
        paths = harness.wait_paths(1)
        assert paths
        arr = path_array(paths[0])
        np.testing.assert_allclose(arr[0, :2], start[:2], atol=1e-3)
        assert abs(arr[0, 3] - start[3]) < 1e-3
        deadline = time.time() + 5
        while not markers and time.time() < deadline:
            time.sleep(0.05)
        assert markers, "no plan_markers"
        by_ns = {}
        for m in markers[-1].markers:
            by_ns.setdefault(m.ns, []).append(m)
        assert {"robot", "plan", "astar_guess"} <= set(by_ns), set(by_ns)
        assert len(by_ns["robot"]) % harness.node.planner.robot.n_gaussians == 0
        assert all(m.header.frame_id == "map" for m in markers[-1].markers)
    finally:  # entities are destroyed with the harness (not while the executor spins)
        harness.node.robot_state.invalidate("test done")  # later tests start from the scene default again
        assert harness.node.current_start()[1].startswith("the built-in scene's start")


def test_published_path_starts_and_ends_at_rest(harness):
    """What a controller needs at the node: a standing start and an end at rest, on the spline
    sampled at 200 Hz (first and last 5 ms segments) and on the published Path."""
    harness.paths.clear()
    harness.send(2.0, 1.0, 0.0)
    paths = harness.wait_paths(1, nonempty=True)
    assert paths, "no path"
    r = harness.node._last_result
    arr = path_array(paths[-1])
    np.testing.assert_allclose(arr[:, :2], r.poses[:, 1:3], atol=1e-9)  # the result we resample
    a_max = harness.node.config.limits.max_acceleration
    dense = harness.node.planner.sample(r.control, r.duration_s, 200.0, start_progress=r.start_progress)
    t, xy = dense["t"], dense["pose"][:, :2]
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.diff(t)
    # from rest with |a| <= a_max the mean speed over the first (last) segment is <= a_max dt / 2
    assert seg[0] <= 1.05 * a_max * (t[1] - t[0]) / 2 + 1e-6, seg[:3]
    assert seg[-1] <= 1.05 * a_max * (t[-1] - t[-2]) / 2 + 1e-6, seg[-3:]
    assert np.abs(dense["vel"][0]).max() < 1e-6 and np.abs(dense["vel"][-1]).max() < 1e-6
    # the published Path (its own sample rate) too: stamps give the time between poses
    stamps = np.array([p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec for p in paths[-1].poses])
    v = np.linalg.norm(np.diff(arr[:, :2], axis=0), axis=1) / np.diff(stamps)
    assert v[0] <= 1.05 * a_max * (stamps[1] - stamps[0]) / 2 + 1e-6
    assert v[-1] <= 1.05 * a_max * (stamps[-1] - stamps[-2]) / 2 + 1e-6
    assert v.max() > 0.3  # it does move in between


def test_goal_at_the_start_gives_a_followable_path_or_a_clear_answer(harness):
    start = np.asarray(harness.node.current_start()[0], dtype=float)  # where the next plan starts
    harness.paths.clear()
    key = harness.send(float(start[0]), float(start[1]), float(start[3]) + 1.0)  # same place, turn 1 rad
    answer = harness.wait_answer(key, 60.0)
    assert answer is not None
    if answer["goal_code"] == "NONE":
        paths = harness.wait_paths(1, 10.0, nonempty=True)
        arr = path_array(paths[-1])
        assert len(arr) >= 2  # never a 1-pose path
        assert np.linalg.norm(arr[:, :2] - start[:2], axis=1).max() < 0.2
        assert abs((arr[-1, 3] - (start[3] + 1.0) + math.pi) % (2 * math.pi) - math.pi) < 0.1
    else:
        assert answer["goal_code"] != "UNKNOWN" and answer["goal_message"], answer
        assert all(not p.poses for p in harness.wait_paths(1, 5.0))
