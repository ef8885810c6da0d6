"""The planner node as Nav2's planner server: compute_path_to_pose, cancel, preemption, lifecycle.

nav2_msgs is not on PyPI: ``make test`` builds a stand-in with the Jazzy ComputePathToPose
definition (test/interfaces, into test_ws/) and sources it; without it these tests skip.
"""
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path as FsPath

import numpy as np
import pytest
import yaml

from conftest import NodeHarness, ros_domain_id
from foci_ros.check import ClearanceChecker, densify
from foci_ros.ros.conversions import make_pose_stamped, quaternion_to_yaw

nav2 = pytest.importorskip("nav2_msgs.action", reason="nav2_msgs not built: run test/interfaces/build.sh "
                           "and source test_ws/install/setup.bash (make test does)")
ComputePathToPose = nav2.ComputePathToPose
ROOT = FsPath(__file__).resolve().parents[1]
#: parameters that make one corridor solve take seconds (time to cancel or preempt it)
SLOW = {"trajectory.samples": 2000, "trajectory.control_points": 100}
FAST = {"trajectory.samples": 0, "trajectory.control_points": 0}


@pytest.fixture(scope="module")
def h():
    from rclpy.action import ActionClient
    harness = NodeHarness(num_threads=6)
    harness.action = ActionClient(harness.client, ComputePathToPose, "compute_path_to_pose")
    assert harness.action.wait_for_server(timeout_sec=10.0), "no compute_path_to_pose server"
    yield harness
    harness.close()


def wait(fut, timeout=60.0):
    deadline = time.time() + timeout
    while not fut.done() and time.time() < deadline:
        time.sleep(0.02)
    assert fut.done(), f"no answer within {timeout} s"
    return fut.result()


def goal_msg(h, x, y, yaw, *, frame="map", start=None, planner_id=""):
    g = ComputePathToPose.Goal()
    g.goal = make_pose_stamped(x, y, 0.0, yaw, frame, h.client.get_clock().now().to_msg())
    if start is not None:
        g.start = make_pose_stamped(*start, frame, h.client.get_clock().now().to_msg())
        g.use_start = True
    g.planner_id = planner_id
    return g


def send(h, goal):
    """(goal handle, result future) of an accepted goal."""
    handle = wait(h.action.send_goal_async(goal), 10.0)
    assert handle.accepted
    return handle, handle.get_result_async()


def set_params(h, values):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    pc = AsyncParameterClient(h.client, "planner")
    assert pc.wait_for_services(timeout_sec=10.0)
    res = wait(pc.set_parameters([Parameter(k, value=v) for k, v in values.items()]), 30.0)
    assert all(r.successful for r in res.results), res


def path_array(msg):
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z,
                      quaternion_to_yaw(p.pose.orientation.x, p.pose.orientation.y,
                                        p.pose.orientation.z, p.pose.orientation.w)] for p in msg.poses])


def wait_running(h, timeout=10.0):
    assert h.wait_until(lambda: h.node.goals.running is not None, timeout), "the goal never started planning"


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_action_goal_returns_path_and_code(h):
    from action_msgs.msg import GoalStatus
    h.paths.clear()
    goal = goal_msg(h, 1.5, 0.0, math.pi / 2, planner_id="GridBased")
    handle, fut = send(h, goal)
    res = wait(fut)
    assert res.status == GoalStatus.STATUS_SUCCEEDED
    r = res.result
    assert r.error_code == ComputePathToPose.Result.NONE and r.error_msg
    assert r.path.header.frame_id == "map" and len(r.path.poses) > 10
    arr = path_array(r.path)
    np.testing.assert_allclose(arr[0, :2], h.node.builtin.start[:2], atol=1e-3)
    assert np.linalg.norm(arr[-1, :2] - [1.5, 0.0]) < 0.1
    assert r.planning_time.sec > 0 or r.planning_time.nanosec > 0
    checker = ClearanceChecker(h.node.planner.scene, h.node.planner.robot)
    assert checker.check(densify(arr, 0.02)).collision_free
    # the same path is published on plan, and the goal is answered on /diagnostics
    published = h.wait_paths(1, 10.0, nonempty=True)
    assert published and len(published[-1].poses) == len(r.path.poses)
    answer = h.wait_answer(f"{goal.goal.header.stamp.sec}.{goal.goal.header.stamp.nanosec:09d}", 5.0)
    assert answer["goal_source"] == "compute_path_to_pose" and answer["goal_code"] == "NONE"


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_action_use_start(h):
    from action_msgs.msg import GoalStatus
    start = (-2.0, 1.0, 0.55, -0.4)
    res = wait(send(h, goal_msg(h, 2.0, -1.0, 0.0, start=start))[1])
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.error_msg
    arr = path_array(res.result.path)
    np.testing.assert_allclose(arr[0, :2], start[:2], atol=1e-3)
    assert abs(arr[0, 3] - start[3]) < 1e-3


@pytest.mark.parametrize("case", ["nan_goal", "zero_quaternion", "pitched", "unknown_frame", "odom_frame",
                                  "nan_start", "planner_id"])
def test_action_invalid_goals_are_aborted_with_a_reason(h, case):
    """Refused before planning: aborted with the code and reason, nothing preempted, nothing
    published (the executing plan stays)."""
    from action_msgs.msg import GoalStatus
    g = goal_msg(h, 1.5, 0.0, 0.0)
    want, text = ComputePathToPose.Result.UNKNOWN, ""
    if case == "nan_goal":
        g.goal.pose.position.x, want, text = math.nan, 210, "non-finite"
    elif case == "zero_quaternion":
        g.goal.pose.orientation.w, g.goal.pose.orientation.z, want, text = 0.0, 0.0, 210, "quaternion"
    elif case == "pitched":  # 90 degrees of pitch: not a planar goal
        o = g.goal.pose.orientation
        o.x, o.y, o.z, o.w = 0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)
        want, text = 210, "not planar"
    elif case == "unknown_frame":
        g.goal.header.frame_id, want, text = "camera", 210, "'camera'"
    elif case == "odom_frame":  # a frame the node knows, but no map->odom correction yet
        g.goal.header.frame_id, want, text = "odom", ComputePathToPose.Result.TF_ERROR, "map->odom"
    elif case == "nan_start":
        g.use_start = True
        g.start = make_pose_stamped(0.0, 0.0, 0.0, 0.0, "map", h.client.get_clock().now().to_msg())
        g.start.pose.position.y, want, text = math.inf, 210, "start"
    else:
        g.planner_id, want, text = "NavfnPlanner", ComputePathToPose.Result.INVALID_PLANNER, "NavfnPlanner"
    seq = h.node.goals.seq
    with h.record_publishes() as published:
        res = wait(send(h, g)[1], 30.0)
        assert res.status == GoalStatus.STATUS_ABORTED
        assert res.result.error_code == want and text in res.result.error_msg, res.result
        assert not res.result.path.poses and res.result.path.header.frame_id == "map"
        assert h.node.goals.seq == seq  # never became a planning request
        key = f"{g.goal.header.stamp.sec}.{g.goal.header.stamp.nanosec:09d}"
        answer = h.wait_answer(key, 30.0)
        assert answer is not None and int(answer["goal_code_value"]) == want
    assert not [t for t, _ in published if t in ("plan", "plan_markers")]  # the executing plan stays


@pytest.mark.slow
def test_action_cancel(h):
    from action_msgs.msg import GoalStatus
    set_params(h, SLOW)
    try:
        with h.record_publishes() as published:
            handle, fut = send(h, goal_msg(h, 1.5, 0.0, math.pi / 2))
            wait_running(h, 60.0)
            cancel = wait(handle.cancel_goal_async(), 30.0)
            assert len(cancel.goals_canceling) == 1
            res = wait(fut, 60.0)
            assert res.status == GoalStatus.STATUS_CANCELED
            assert res.result.error_code == 209 and "canceled by the action client" in res.result.error_msg
            assert not res.result.path.poses
            # the worker answered it: it has published whatever it would have by now
            assert h.wait_until(lambda: h.node.goals.running is None, 60.0)
        assert not [t for t, _ in published if t == "plan"], "a canceled goal published a path"
    finally:
        set_params(h, FAST)


@pytest.mark.slow
def test_newer_action_goal_preempts_older(h):
    from action_msgs.msg import GoalStatus
    set_params(h, SLOW)
    try:
        first, fut1 = send(h, goal_msg(h, 2.5, 1.5, 0.0))
        wait_running(h)
        seq1 = h.node.goals.running.seq
        second, fut2 = send(h, goal_msg(h, 2.5, -1.5, 0.0))
        res1 = wait(fut1, 60.0)
        assert res1.status == GoalStatus.STATUS_ABORTED
        assert res1.result.error_code == 209 and "preempted" in res1.result.error_msg
        assert f"#{seq1 + 1}" in res1.result.error_msg
        res2 = wait(fut2, 90.0)
        assert res2.result.error_code != 209  # the newer goal was planned to a decision
    finally:
        set_params(h, FAST)


@pytest.mark.slow
def test_topic_goal_preempts_action_goal(h):
    from action_msgs.msg import GoalStatus
    set_params(h, SLOW)
    try:
        handle, fut = send(h, goal_msg(h, 2.5, 1.5, 0.0))
        wait_running(h)
        key = h.send(1.5, 0.0, math.pi / 2)
        res = wait(fut, 60.0)
        assert res.status == GoalStatus.STATUS_ABORTED
        assert res.result.error_code == 209 and "goal_pose" in res.result.error_msg
        assert h.wait_answer(key, 90.0) is not None  # the topic goal gets its own answer
    finally:
        set_params(h, FAST)


@pytest.mark.slow
def test_a_moved_goal_is_reported_and_search_radius_0_turns_the_move_off(h, capfd):
    """An occupied goal (inside the cross wall) is moved to the nearest free pose: the result is
    NONE, and error_msg, the log and /diagnostics give the requested and the planned pose and
    the distance; the Path ends at the planned pose. goal.search_radius 0: GOAL_OCCUPIED."""
    from action_msgs.msg import GoalStatus
    g = goal_msg(h, 0.0, 1.5, math.pi / 2)
    res = wait(send(h, g)[1], 120.0)
    assert res.status == GoalStatus.STATUS_SUCCEEDED and res.result.error_code == 0, res.result
    msg = res.result.error_msg
    assert "goal moved" in msg and "[0.0, 1.5, 0.55, 1.571]" in msg, msg
    key = f"{g.goal.header.stamp.sec}.{g.goal.header.stamp.nanosec:09d}"
    answer = h.wait_answer(key, 30.0)
    planned = np.array(yaml.safe_load(answer["goal_planned"]))
    assert yaml.safe_load(answer["goal_requested"]) == [0.0, 1.5, 0.55, 1.571]
    shift = float(answer["goal_moved_m"])
    assert 0.05 < shift <= h.node.config.goal.search_radius + 1e-9
    assert np.linalg.norm(planned[:2] - [0.0, 1.5]) == pytest.approx(shift, abs=2e-3)
    assert f"{shift:.3f} m away" in msg and str(planned.tolist()) in msg
    end = path_array(res.result.path)[-1]
    assert np.linalg.norm(end[:2] - planned[:2]) <= h.node.config.goal.position_tolerance * 1.05
    assert "goal moved" in capfd.readouterr().err  # a warning line of its own in the log
    set_params(h, {"goal.search_radius": 0.0})
    try:
        res = wait(send(h, goal_msg(h, 0.0, 1.5, math.pi / 2))[1], 120.0)
        assert res.result.error_code == ComputePathToPose.Result.GOAL_OCCUPIED, res.result
        assert "collides" in res.result.error_msg
    finally:
        set_params(h, {"goal.search_radius": 0.5})


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_late_subscriber_after_failure_gets_the_stop_or_an_empty_path(h):
    """After a failed goal the latched plan is what the failure published: the stop trajectory
    along the executing path (the robot was on its way) or an empty Path, never the old plan."""
    import rclpy
    from nav_msgs.msg import Path
    ok = wait(send(h, goal_msg(h, 1.5, 0.0, math.pi / 2))[1])
    assert ok.result.error_code == 0
    with h.record_publishes() as published:
        bad = wait(send(h, goal_msg(h, 80.0, 80.0, 0.0))[1])  # far outside the map
        assert bad.result.error_code == ComputePathToPose.Result.GOAL_OUTSIDE_MAP, bad.result
        assert not bad.result.path.poses  # the action's result path is empty on failure
    plans = [m for t, m in published if t == "plan"]
    assert len(plans) == 1
    if plans[0].poses:
        assert "brought to rest" in bad.result.error_msg
        assert len(plans[0].poses) < len(ok.result.path.poses)
    else:
        assert "empty Path" in bad.result.error_msg
    late = rclpy.create_node("late_subscriber", context=h.ctx)
    got = []
    late.create_subscription(Path, "plan", got.append, h.latched)
    h.executor.add_node(late)
    try:
        assert h.wait_until(lambda: got, 30.0), "the late subscriber received nothing"
        assert len(got) == 1 and len(got[0].poses) == len(plans[0].poses)
        assert got[0].header.frame_id == "map" and got[0].header.stamp == plans[0].header.stamp
        assert got[0].header.stamp.sec > 0
    finally:
        h.executor.remove_node(late)
        late.destroy_node()


def test_map_cloud_is_latched_with_opacity(h):
    import rclpy
    from sensor_msgs.msg import PointCloud2
    from foci_ros.ros.pointcloud import decimate_indices
    late = rclpy.create_node("map_viewer", context=h.ctx)
    got = []
    late.create_subscription(PointCloud2, "map_cloud", got.append, h.latched)
    h.executor.add_node(late)
    try:
        assert h.wait_until(lambda: got, 10.0), "no map_cloud"
        msg = got[0]
        assert msg.header.frame_id == "map"
        assert [f.name for f in msg.fields] == ["x", "y", "z", "opacity"]
        scene = h.node.planner.scene
        idx = decimate_indices(len(scene), h.node.config.node.map_cloud_max_points)
        assert msg.width == len(idx) and msg.point_step == 16 and len(msg.data) == 16 * msg.width
        data = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(-1, 4)
        np.testing.assert_allclose(data[:, :3], scene.means[idx], atol=1e-5)
        np.testing.assert_allclose(data[:, 3], scene.opacities[idx], atol=1e-6)
    finally:
        h.executor.remove_node(late)
        late.destroy_node()


# ---------------------------------------------------------------------------- lifecycle

@pytest.mark.slow
def test_lifecycle_transitions():
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    lc = NodeHarness({"node.autostart": False}, wait_for_goal_sub=False, namespace="/lifecycle")
    try:
        change = lc.client.create_client(ChangeState, "planner/change_state")
        get = lc.client.create_client(GetState, "planner/get_state")
        assert change.wait_for_service(timeout_sec=10.0) and get.wait_for_service(timeout_sec=10.0)

        def state():
            return wait(get.call_async(GetState.Request()), 10.0).current_state.id

        def transition(tid):
            return wait(change.call_async(ChangeState.Request(transition=Transition(id=tid))), 60.0).success

        assert state() == State.PRIMARY_STATE_UNCONFIGURED
        assert lc.node.planner is None and lc.goal_pub.get_subscription_count() == 0
        assert transition(Transition.TRANSITION_CONFIGURE)
        assert state() == State.PRIMARY_STATE_INACTIVE and lc.node.planner is not None
        assert lc.wait_until(lambda: lc.goal_pub.get_subscription_count() > 0)
        key = lc.send(1.5, 0.0, 0.0)  # inactive: answered, not planned
        answer = lc.wait_answer(key, 30.0)
        assert answer is not None and "not active" in answer["goal_message"], answer
        # an action goal too: accepted, then aborted with UNKNOWN (200) and the reason
        from action_msgs.msg import GoalStatus
        from rclpy.action import ActionClient
        action = ActionClient(lc.client, ComputePathToPose, "compute_path_to_pose")
        assert action.wait_for_server(timeout_sec=30.0)
        handle = wait(action.send_goal_async(goal_msg(lc, 1.5, 0.0, 0.0)), 30.0)
        assert handle.accepted
        res = wait(handle.get_result_async(), 30.0)
        assert res.status == GoalStatus.STATUS_ABORTED
        assert res.result.error_code == ComputePathToPose.Result.UNKNOWN and "not active" in res.result.error_msg
        assert transition(Transition.TRANSITION_ACTIVATE)
        assert state() == State.PRIMARY_STATE_ACTIVE
        lc.paths.clear()
        key = lc.send(1.5, 0.0, math.pi / 2)
        assert lc.wait_answer(key, 60.0)["goal_code"] == "NONE"
        assert lc.wait_paths(1, 10.0, nonempty=True)
        assert transition(Transition.TRANSITION_DEACTIVATE)
        assert state() == State.PRIMARY_STATE_INACTIVE
        key = lc.send(1.5, 0.0, 0.0)
        assert "not active" in lc.wait_answer(key, 5.0)["goal_message"]
        assert transition(Transition.TRANSITION_CLEANUP)
        assert state() == State.PRIMARY_STATE_UNCONFIGURED and lc.node.planner is None
        assert lc.wait_until(lambda: lc.goal_pub.get_subscription_count() == 0)
        assert transition(Transition.TRANSITION_CONFIGURE)  # configure again after cleanup
        assert transition(Transition.TRANSITION_ACTIVATE)
        key = lc.send(1.5, 0.0, math.pi / 2)
        assert lc.wait_answer(key, 60.0)["goal_code"] == "NONE"
        assert transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert state() == State.PRIMARY_STATE_FINALIZED and lc.node.planner is None
    finally:
        lc.close()


def test_configure_failure_leaves_the_node_unconfigured_with_the_reason():
    lc = NodeHarness({"node.autostart": False, "scene.splat_path": "/nonexistent/map.ply"},
                     wait_for_goal_sub=False, namespace="/broken")
    try:
        from rclpy.lifecycle import TransitionCallbackReturn
        assert lc.node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert lc.node.planner is None
        assert "nonexistent" in lc.node._configure_error
    finally:
        lc.close()


# ---------------------------------------------------------------------------- YAML, shutdown

@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_namespaced_node_reads_the_shipped_yaml(tmp_path):
    """`-r __ns:=/anymal --params-file` with the shipped YAML's root key (a changed value)."""
    import rclpy
    from foci_ros.ros.planner_node import PlannerNode
    shipped = ROOT / "config" / "planner.yaml"
    doc = yaml.safe_load(shipped.read_text())
    (root_key,) = doc.keys()
    doc[root_key]["ros__parameters"]["limits"]["max_velocity"] = 0.5
    doc[root_key]["ros__parameters"]["localization"]["enabled"] = False
    params = tmp_path / "planner.yaml"
    params.write_text(yaml.safe_dump(doc))
    ctx = rclpy.Context()
    rclpy.init(args=["--ros-args", "-r", "__ns:=/anymal", "--params-file", str(params)], context=ctx,
               domain_id=ros_domain_id())
    node = None
    try:
        node = PlannerNode(context=ctx)
        assert node.get_namespace() == "/anymal"
        assert node.get_parameter("limits.max_velocity").value == 0.5
        assert node.config.limits.max_velocity == 0.5
        assert node.planner.config.limits.max_velocity == 0.5
    finally:
        if node is not None:
            node.destroy_node()
        ctx.try_shutdown()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_during_a_solve_is_clean(tmp_path, sig):
    """SIGINT / SIGTERM while a goal is being planned: exit 0, no traceback, the goal canceled by
    shutdown (and answered so on /diagnostics before the node goes)."""
    from foci_ros.ros.client import PlanClient
    log = tmp_path / "planner.log"
    env = dict(os.environ, PYTHONPATH=f"{ROOT}:{os.environ.get('PYTHONPATH', '')}")
    args = [sys.executable, "-m", "foci_ros.ros.planner_node", "--ros-args", "-r", "__ns:=/ctrl_c",
            "-p", "localization.enabled:=false", "-p", "node.use_scene_start:=true"]
    args += [a for k, v in SLOW.items() for a in ("-p", f"{k}:={v}")]
    with open(log, "w") as out:
        proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    client = PlanClient(ros_domain_id(), namespace="/ctrl_c")  # not the module's in-process planner
    try:
        assert client.wait_for_planner(90.0), log.read_text()
        # the planner's /diagnostics is matched too: its answer can reach us before it exits
        deadline = time.time() + 60
        while client.node.count_publishers("/diagnostics") == 0 and time.time() < deadline:
            time.sleep(0.05)
        key = client.send_goal(np.array([1.5, 0.0, 0.55, math.pi / 2]))
        deadline = time.time() + 60
        while "goal #1 from goal_pose" not in log.read_text() and time.time() < deadline:
            time.sleep(0.05)
        assert "goal #1 from goal_pose" in log.read_text(), log.read_text()
        # planning now (the solver build or the solve of a multi-second problem): both must end
        # in a clean exit with the goal answered
        proc.send_signal(sig)
        rc = proc.wait(timeout=30)
        assert client.wait_answers([key], 10.0), log.read_text()
        answer = client.answers[key]
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
    text = log.read_text()
    assert rc == 0, text
    assert "Traceback" not in text and "context is invalid" not in text, text
    assert "goal #1" in text and "canceled by shutdown" in text, text
    assert "preempted" not in text, text
    assert answer["goal_code"] == "CANCELED" and "canceled by shutdown" in answer["goal_message"], answer


def test_the_action_type_has_nav2s_jazzy_definition():
    """The fields and constants bt_navigator relies on (nav2_msgs 1.3, jazzy)."""
    goal, result = ComputePathToPose.Goal, ComputePathToPose.Result
    assert goal.get_fields_and_field_types() == {
        "goal": "geometry_msgs/PoseStamped", "start": "geometry_msgs/PoseStamped",
        "planner_id": "string", "use_start": "boolean"}
    assert result.get_fields_and_field_types() == {
        "path": "nav_msgs/Path", "planning_time": "builtin_interfaces/Duration",
        "error_code": "uint16", "error_msg": "string"}
    assert ComputePathToPose.Feedback.get_fields_and_field_types() == {}
    from foci_ros.result_codes import ResultCode
    for name in ("NONE", "UNKNOWN", "INVALID_PLANNER", "TF_ERROR", "START_OUTSIDE_MAP", "GOAL_OUTSIDE_MAP",
                 "START_OCCUPIED", "GOAL_OCCUPIED", "TIMEOUT", "NO_VALID_PATH"):
        assert getattr(result, name) == ResultCode[name], name        # the enum is Nav2's numbers
