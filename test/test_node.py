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


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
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
    with harness.record_publishes() as published:
        first = harness.send(2.5, 1.5, 0.0)
        time.sleep(0.05)
        second = harness.send(2.5, -1.5, 0.0)     # 50 ms later: the first is queued or solving
        a1, a2 = harness.wait_answer(first, 120.0), harness.wait_answer(second, 120.0)
        assert a1["goal_code"] == "CANCELED" and "preempted" in a1["goal_message"], a1
        assert a2["goal_code"] == "NONE", a2
        # both are decided: whatever either published is in the record by now
        plans = [m for t, m in published if t == "plan"]
    assert len(plans) == 1, f"{len(plans)} paths published"
    end = path_array(plans[0])[-1]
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


def _pose(x=1.5, y=0.0, frame="map", quat=(0.0, 0.0, 0.0, 1.0)):
    """A goal PoseStamped at (x, y) with quaternion ``quat`` (x, y, z, w)."""
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y = x, y
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in quat)
    return msg


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_goals_refused_before_planning_leave_the_executing_plan(harness):
    """Each bad goal gets one answer with its reason (INVALID_INPUT 210 for the message, TF_ERROR
    for a frame without a transform now); none preempts the running goal or publishes anything:
    the executing plan stays latched; the next good goal is planned."""
    node = harness.node
    key = harness.send(1.5, 0.0, math.pi / 2)
    assert harness.wait_answer(key, 120.0)["goal_code"] == "NONE"
    executing = node.execution.current()
    assert executing is not None
    seq = node.goals.seq
    bad = {"nan": _pose(math.nan), "inf": _pose(y=math.inf), "zero_quat": _pose(quat=(0, 0, 0, 0)),
           "pitch": _pose(quat=(0, math.sin(0.75), 0, math.cos(0.75))),  # pitch 1.5 rad
           "roll": _pose(quat=(math.sin(0.1), 0, 0, math.cos(0.1))),      # roll 0.2 rad
           "camera_frame": _pose(frame="camera"), "odom_frame": _pose(frame="odom")}
    answers = {}
    with harness.record_publishes() as published:
        for name, msg in bad.items():
            key = harness.publish_goal(msg)
            answers[name] = harness.wait_answer(key, 10.0)
            assert answers[name] is not None, f"{name}: no answer on /diagnostics"
            time.sleep(0.01)  # distinct stamps
        for name, answer in answers.items():
            want = "TF_ERROR" if name == "odom_frame" else "INVALID_INPUT"
            assert answer["goal_code"] == want, (name, answer)
        m = {k: a["goal_message"] for k, a in answers.items()}
        assert "non-finite" in m["nan"] and "non-finite" in m["inf"] and "quaternion" in m["zero_quat"]
        assert "not planar" in m["pitch"] and "pitch 1.500 rad" in m["pitch"], m["pitch"]
        assert "not planar" in m["roll"] and "roll 0.200 rad" in m["roll"], m["roll"]  # 0.2 > 0.1
        assert "'camera'" in m["camera_frame"] and "odom" in m["camera_frame"]  # what it resolves
        assert "'odom'" in m["odom_frame"] and "map->odom" in m["odom_frame"]
        assert node.goals.seq == seq  # none of them became a planning request (nothing preempted)
        assert not [t for t, _ in published if t in ("plan", "plan_markers")], published
        assert node.execution.current() is executing
    key = harness.send(1.5, 0.5, math.pi / 2)
    assert harness.wait_answer(key, 120.0)["goal_code"] == "NONE"
    assert np.linalg.norm(path_array(harness.wait_paths(1, nonempty=True)[-1])[-1, :2] - [1.5, 0.5]) < 0.1


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_a_slightly_tilted_goal_is_planned_with_its_yaw(harness):
    # within 0.1 rad of planar (a 0.05 rad roll): accepted, the yaw is the ZYX yaw
    from scipy.spatial.transform import Rotation
    q = Rotation.from_euler("ZYX", [0.4, 0.0, 0.05]).as_quat()  # x, y, z, w
    key = harness.publish_goal(_pose(1.5, 0.5, quat=q))
    answer = harness.wait_answer(key, 120.0)
    assert answer["goal_code"] == "NONE", answer
    assert abs(path_array(harness.wait_paths(1, nonempty=True)[-1])[-1, 3] - 0.4) < 0.06


@pytest.mark.slow
def test_a_failing_newer_goal_brings_the_robot_to_rest_along_its_path(harness):
    """A valid goal that fails after it preempted the executing one: the failure is answered and
    the robot is brought to rest along its current path (a stop trajectory, markers cleared),
    not stopped by an empty Path; with nothing on its way, an empty Path (markers cleared)."""
    from visualization_msgs.msg import Marker
    from foci_ros import spline
    node = harness.node
    key = harness.send(2.5, 1.5, 0.0)  # a long plan (through the doorway): seconds of motion
    with harness.record_publishes() as published:
        assert harness.wait_answer(key, 120.0)["goal_code"] == "NONE"
        executing = node.execution.current()
        plan_msg = [m for t, m in published if t == "plan"][-1]
        key = harness.send(80.0, 80.0, 0.0)  # valid, but outside the map: fails in the planner
        answer = harness.wait_answer(key, 120.0)
        assert answer["goal_code"] == "GOAL_OUTSIDE_MAP", answer
        t_fail = node._now_s()
    if t_fail >= executing.end_time:
        pytest.skip("the first plan ended before the second goal failed (a very slow machine)")
    assert "brought to rest along its current path" in answer["goal_message"], answer
    after = published[published.index(("plan", plan_msg)) + 1:]
    stops = [m for t, m in after if t == "plan"]
    assert len(stops) == 1 and stops[0].poses, "no stop trajectory on 'plan'"
    stop = stops[0]
    arr = path_array(stop)
    t = np.array([p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec for p in stop.poses])
    # on the executing path: every pose is the executing spline at some progress
    s = np.linspace(executing.start_progress, executing.control.shape[0] - 3, 20000)
    curve = spline.evaluate(executing.control, s, 0)
    d = np.linalg.norm(arr[:, None, :2] - curve[None, :, :2], axis=2).min(axis=1)
    assert d.max() < 2e-3, d.max()
    # it starts where the executing trajectory is at its stamp, and ends at rest, within limits
    s0 = executing.start_progress + (t[0] - executing.t0) * executing.time_scale
    here = spline.evaluate(executing.control, np.array([s0]), 0)[0]
    assert np.linalg.norm(arr[0, :2] - here[:2]) < 1e-3
    v = np.linalg.norm(np.diff(arr[:, :2], axis=0), axis=1) / np.maximum(np.diff(t), 1e-9)
    a_max = node.config.limits.max_acceleration
    assert v[-1] <= a_max * (t[-1] - t[-2]) + 1e-3  # at rest at its end
    assert v.max() <= node.config.limits.max_velocity * 1.02
    markers = [m for tp, m in after if tp == "plan_markers"]
    assert markers and markers[-1].markers[0].action == Marker.DELETEALL
    # once the robot has come to rest, a failure publishes an empty Path (markers cleared)
    cur = node.execution.current()
    assert cur.kind == "stop"
    assert harness.wait_until(lambda: node._now_s() > cur.end_time, 60.0)
    with harness.record_publishes() as published:
        key = harness.send(80.0, 80.0, 0.0)
        answer = harness.wait_answer(key, 120.0)
        assert answer["goal_code"] == "GOAL_OUTSIDE_MAP" and "empty Path" in answer["goal_message"], answer
        plans = [m for t, m in published if t == "plan"]
        assert len(plans) == 1 and not plans[0].poses and plans[0].header.frame_id == "map"
        markers = [m for t, m in published if t == "plan_markers"]
        assert len(markers) == 1 and [m.action for m in markers[0].markers] == [Marker.DELETEALL]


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


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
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
    try:
        assert _set(harness, "weights.collision", 0.0).successful
        with harness.record_publishes() as published:
            key = harness.send(1.5, 0.0, math.pi / 2)
            answer = harness.wait_answer(key, 120.0)
            assert answer is not None
            plans = [m for t, m in published if t == "plan"]
        assert plans, "neither a path, a stop nor an empty path was published"
        checker = ClearanceChecker(harness.node.planner.scene, harness.node.planner.robot)
        for msg in plans:  # whatever came out (the plan, or a stop along the previous one)
            if msg.poses:
                assert checker.check(densify(path_array(msg), 0.02)).collision_free
        if answer["goal_code"] != "NONE":  # the retry may only publish a path that passes the check
            assert answer["goal_code"] in ("NO_VALID_PATH", "TIMEOUT"), answer
            assert "clearance" in answer["goal_message"] or answer["goal_code"] == "TIMEOUT"
            assert "brought to rest" in answer["goal_message"] or "empty Path" in answer["goal_message"]
    finally:
        assert _set(harness, "weights.collision", 40.0).successful


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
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
        with harness.record_publishes() as published:
            key = harness.send(2.0, 1.0, 0.0)
            assert harness.wait_answer(key, 120.0)["goal_code"] == "NONE"
        arr = path_array([m for t, m in published if t == "plan"][-1])
        np.testing.assert_allclose(arr[0, :2], start[:2], atol=1e-3)
        assert abs(arr[0, 3] - start[3]) < 1e-3
        sent = [m for t, m in published if t == "plan_markers"]
        assert sent, "no plan_markers"
        by_ns = {}
        for m in sent[-1].markers:
            by_ns.setdefault(m.ns, []).append(m)
        assert {"robot", "plan", "astar_guess"} <= set(by_ns), set(by_ns)
        assert len(by_ns["robot"]) % harness.node.planner.robot.n_gaussians == 0
        assert all(m.header.frame_id == "map" for m in sent[-1].markers)
        # and a late subscriber of the latched topic gets them
        assert harness.wait_until(lambda: markers and len(markers[-1].markers) == len(sent[-1].markers), 30.0)
    finally:  # entities are destroyed with the harness (not while the executor spins)
        harness.node.robot_state.invalidate("test done")  # later tests start from the scene default again
        assert harness.node.current_start()[1].startswith("the built-in scene's start")


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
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
        assert "brought to rest" in answer["goal_message"] or "empty Path" in answer["goal_message"]


@pytest.mark.slow
def test_goals_in_odom_and_base_are_transformed_to_the_map():
    """The node knows map->odom (an initialpose with odometry) and odom->base (odometry): goals
    in 'odom' and 'base' are planned to their map pose; an unknown frame is refused naming it."""
    import threading
    from nav_msgs.msg import Odometry

    from conftest import NodeHarness
    from foci_ros.geometry import matrix_to_xyzyaw, rigid_inverse, xyzyaw_to_matrix
    from foci_ros.ros.conversions import make_odometry, make_pose_with_cov
    from geometry_msgs.msg import PoseWithCovarianceStamped
    h = NodeHarness({"node.use_scene_start": False}, namespace="/frames")
    stop = threading.Event()
    odom_base = np.array([1.0, -0.5, 0.55, 0.3])        # the robot standing, in odom
    map_base = np.array([-2.0, -1.0, 0.55, 0.5])        # ... and in the map (the initialpose)
    odom_pub = h.client.create_publisher(Odometry, "odom", 50)
    init_pub = h.client.create_publisher(PoseWithCovarianceStamped, "initialpose", 5)

    def odometry():
        while not stop.is_set():
            try:
                odom_pub.publish(make_odometry(*[float(v) for v in odom_base], None, "odom",
                                               h.client.get_clock().now().to_msg(), "base"))
            except Exception:  # noqa: BLE001 - shutting down
                return
            time.sleep(0.02)
    th = threading.Thread(target=odometry, daemon=True)
    th.start()
    try:
        assert h.wait_until(lambda: h.node.robot_state.state.has_odometry, 30.0)
        assert h.wait_until(lambda: init_pub.get_subscription_count() > 0, 30.0)
        init_pub.publish(make_pose_with_cov(*[float(v) for v in map_base], np.eye(6) * 0.01, "map",
                                            h.client.get_clock().now().to_msg()))
        assert h.wait_until(lambda: h.node.robot_state.state.correction is not None, 30.0)
        T_map_odom = xyzyaw_to_matrix(map_base) @ rigid_inverse(xyzyaw_to_matrix(odom_base))
        map_goal = np.array([2.0, 1.0, 0.55, 0.0])  # a goal known to plan from here
        odom_goal = matrix_to_xyzyaw(rigid_inverse(T_map_odom) @ xyzyaw_to_matrix(map_goal))
        assert np.linalg.norm(odom_goal[:2] - map_goal[:2]) > 1.0  # the frames differ
        for frame, goal, expect in (
                ("odom", odom_goal, xyzyaw_to_matrix(map_goal)),
                ("base", [1.0, 0.0, 0.0, 0.0], xyzyaw_to_matrix(map_base) @ xyzyaw_to_matrix([1.0, 0, 0, 0]))):
            want = matrix_to_xyzyaw(expect)
            key = h.send(goal[0], goal[1], goal[3], frame=frame)
            answer = h.wait_answer(key, 120.0)
            assert answer["goal_code"] == "NONE", (frame, answer)
            end = path_array(h.wait_paths(1, nonempty=True)[-1])[-1]
            assert np.linalg.norm(end[:2] - want[:2]) < 0.03, (frame, end, want)
            assert abs(math.remainder(end[3] - want[3], 2 * math.pi)) < 0.06, (frame, end, want)
        key = h.send(1.0, 0.0, 0.0, frame="camera_link")
        answer = h.wait_answer(key, 30.0)
        assert answer["goal_code"] == "INVALID_INPUT" and "'camera_link'" in answer["goal_message"], answer
    finally:
        stop.set()
        th.join(timeout=5)
        h.close()


@pytest.mark.slow
def test_a_goal_burst_ends_with_the_latest_goal_planned(harness):
    """goal_pose is depth 5: in a burst the latest goal wins. Goals the node sees are answered
    (preempted ones CANCELED); the last one is always received and planned."""
    keys = []
    for i in range(40):
        keys.append(harness.send(1.5, -0.5 + 0.02 * (i % 10), math.pi / 2))
    last = harness.wait_answer(keys[-1], 120.0)
    assert last is not None and last["goal_code"] == "NONE", last
    end = path_array(harness.wait_paths(1, nonempty=True)[-1])[-1]
    assert np.linalg.norm(end[:2] - [1.5, -0.5 + 0.02 * 9]) < 0.05
    with harness.cv:
        seen = {a["goal_stamp"]: a for a in harness.answers if a.get("goal_stamp") in keys[:-1]}
    assert all(a["goal_code"] == "CANCELED" and "preempted" in a["goal_message"] for a in seen.values()), seen
