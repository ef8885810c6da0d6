"""The live world (foci_ros.live_world) and the goal follower (foci_ros.follow): live obstacles
staged into the World without waiting for its lock, the executing trajectory re-checked, the
publish gate; the follower avoiding an obstacle, stopping where none is free and resuming, coming
back to the shorter way, and following a map change. Obstacles come as synthetic scans of a
box's faces (an ideal sensor) on the built-in corridor, walked from x = -3 to x = 3 through its
doorway; the clock is the test's."""
import threading
import time

import numpy as np
import pytest

from foci_ros.config import FociConfig
from foci_ros.follow import GoalFollower, StopTrajectory, plan_gated
from foci_ros.live_world import LiveWorld
from foci_ros.planner import Planner
from foci_ros.tools.live_sim import box, obstacle_clearance, with_obstacles
from foci_ros.result_codes import ResultCode

START = np.array([-3.0, 0.0, 0.55, 0.0])
GOAL = np.array([3.0, 0.0, 0.55, 0.0])
LIDAR_Z = 0.75


def config(**live):
    cfg = FociConfig()
    cfg.planning.time_budget = 60.0          # not about timing: a loaded machine must not fail plans
    cfg.planning.replan_time_budget = 60.0
    cfg.live.full_plan_budget = 60.0
    cfg.live.min_hits = 1
    cfg.live.prepare = False
    cfg.live.max_unexplained_fraction = 1.0   # the synthetic scans hold the obstacles alone
    for k, v in live.items():
        setattr(cfg.live, k, v)
    return cfg


@pytest.fixture(scope="module")
def corridor(builtin_scene):
    return builtin_scene("corridor")


def box_scan(ob, origin):
    """Points on the faces of ``ob`` within 10 m of ``origin``, its map-frame "scan"."""
    pts = ob.surface_points(0.0, spacing=0.03)
    return pts[np.linalg.norm(pts - origin, axis=1) < 9.5]


def see(live, ob, pose, t):
    """One scan of ``ob`` from the base pose ``pose`` at time t."""
    o = pose[:3] + [0.0, 0.0, LIDAR_Z - 0.55]
    return live.on_scan(box_scan(ob, o), o, t, base_pose=pose)


def forget(live, pose, t):
    """A scan of the static map alone at time t: voxels not hit for live.decay_time decay."""
    o = pose[:3] + [0.0, 0.0, LIDAR_Z - 0.55]
    m = live.world.scene.means
    return live.on_scan(m[np.linalg.norm(m - o, axis=1) < 3.0], o, t, base_pose=pose)


def true_clear(poses, robot, obstacles, t=0.0):
    return float(obstacle_clearance(poses, robot, obstacles, t).min())


@pytest.mark.slow
def test_a_scan_does_not_wait_for_a_running_plan(corridor):
    planner = Planner(corridor.scene, config())
    live = LiveWorld(planner.world, planner.config, prepare=False)
    ob = box((1.5, 0.0))
    held, release = threading.Event(), threading.Event()

    def plan_running():                       # what Planner.plan does for a whole query
        with planner.world.lock:
            held.set()
            release.wait(30)

    th = threading.Thread(target=plan_running)
    th.start()
    assert held.wait(10)
    t0 = time.perf_counter()
    up = see(live, ob, START, 0.0)
    assert time.perf_counter() - t0 < 5.0      # it returned with the lock held elsewhere
    assert up.changes.changed and not up.applied and live.pending
    assert "live" not in planner.world.layer_sizes           # staged, not in the World yet
    release.set()
    th.join()
    assert live.apply_pending() and not live.pending          # the planning thread applies it
    assert planner.world.layer_sizes["live"] == len(live.obstacles()) > live.layer.size() > 20  # shadows too
    # a scan with the World free applies at once
    up = see(live, box((1.5, 1.2)), START, 0.1)
    assert up.applied and planner.world.layer_sizes["live"] == len(live.obstacles())


@pytest.mark.slow
def test_the_executing_trajectory_is_rechecked_and_the_gate_holds(corridor):
    planner = Planner(corridor.scene, config())
    live = LiveWorld(planner.world, planner.config, prepare=False)
    r = planner.plan(START, GOAL)
    assert r.success, r.message
    live.set_executing(10.0 + r.poses[:, 0], r.poses[:, 1:])
    ob = box((1.6, 0.0))
    assert true_clear(r.poses[:, 1:], planner.robot, [ob]) < 0    # the plan runs through the box
    up = see(live, ob, START, 10.0)
    c = up.collision
    assert c is not None and live.react.is_set()
    assert 10.0 < c.time < 10.0 + r.duration_s and abs(c.pose[0] - 1.6) < 1.0
    assert true_clear(c.pose[None], planner.robot, [ob]) < 0.15  # where it meets the box
    assert up.time_s < 2.0 and up.recheck_time_s < up.time_s
    # from a time after that sample on nothing collides any more
    assert live.collision(c.time + r.duration_s) is None
    # the gate: the same trajectory is refused; one far from the box passes
    assert live.gate(10.0 + r.poses[:, 0], r.poses[:, 1:]) is not None
    assert live.gate(np.array([0.0, 1.0]), np.array([[-3.0, 0.0, 0.55, 0.0], [-2.8, 0.0, 0.55, 0.0]])) is None
    # a time jump back clears the layer; an older scan by less is dropped
    n = live.layer.size()
    assert not see(live, ob, START, 9.95).changes.accepted and live.layer.size() == n
    up = see(live, box((1.6, 1.5)), START, 2.0)
    assert live.counters.time_jumps == 1 and up.changes.accepted
    assert np.all(np.abs(live.cloud()[:, 1] - 1.5) < 0.5)     # only the new box is left
    assert live.clear() > 0 and live.layer.size() == 0


@pytest.mark.slow
def test_a_narrow_trajectory_is_held_to_the_clearance_it_was_accepted_with(corridor):
    """A plan accepted as narrow (check.narrow_min_clearance: the margin does not fit, the body
    does) passes the gate and the re-check at that clearance; held to check.min_clearance they
    refused every narrow way (the real ScanNet room: the follower stood blocked where a way
    existed)."""
    from foci_ros.live_world import held_to
    from types import SimpleNamespace
    planner = Planner(corridor.scene, config())
    live = LiveWorld(planner.world, planner.config, prepare=False)
    ob = box((1.6, 0.0))
    see(live, ob, START, 0.0)
    cc = planner.config.check
    assert cc.narrow_min_clearance < cc.min_clearance
    # a pose beside the box, between the two clearances from it
    for y in np.arange(1.2, 0.3, -0.005):
        pose = np.array([[1.6, y, 0.55, 0.0]])
        c = live.gate(np.array([5.0]), pose)
        if c is not None:
            break
    assert c is not None and cc.narrow_min_clearance < c.clearance_m <= cc.min_clearance, c
    narrow = held_to(planner.config, SimpleNamespace(narrow_ok=True))
    assert narrow == cc.narrow_min_clearance and held_to(planner.config, SimpleNamespace(narrow_ok=False)) is None
    assert live.gate(np.array([5.0]), pose, narrow) is None
    live.set_executing(np.array([5.0, 6.0]), np.repeat(pose, 2, axis=0), "executing")
    assert live.collision(4.0) is not None
    live.set_executing(np.array([5.0, 6.0]), np.repeat(pose, 2, axis=0), "executing", narrow)
    assert live.collision(4.0) is None
    # nearer than the narrow clearance it is refused either way
    inside = np.array([[1.6, 0.0, 0.55, 0.0]])
    assert live.gate(np.array([5.0]), inside, narrow) is not None


def follow(planner, live, result, t0=0.0, rate=10.0):
    f = GoalFollower(planner, result, t0, goal=GOAL, live=live, replan_rate=lambda: rate)
    return f


def robot_state(f):
    def state_at(t):
        pose, vel, _ = f.executing.state(t)
        return pose, vel
    return state_at


def box_appears(corridor, **live):
    """A follower on the corridor's plan and a box that a scan at t = 1 s shows on its way:
    (planner, live world, follower, box, [now])."""
    planner = Planner(corridor.scene, config(**live))
    lw = LiveWorld(planner.world, planner.config, prepare=False)
    f = follow(planner, lw, planner.plan(START, GOAL))
    ob = box((1.6, 0.0))
    now = [1.0]
    pose, _ = robot_state(f)(now[0])
    assert see(lw, ob, pose, now[0]).collision is not None
    return planner, lw, f, ob, now


@pytest.mark.slow
def test_the_follower_goes_around_a_box_that_appears(corridor):
    planner, live, f, ob, now = box_appears(corridor, brake_first=0.0)   # warm replan, then full plan
    step = f.step(lambda: now[0], robot_state(f), tick=False)
    assert step.action == "publish" and step.kind in ("avoid", "full"), (step.kind, step.reason, step.tried)
    assert step.collision is not None and step.t_s > now[0]
    poses = step.plan.poses[:, 1:]
    assert true_clear(poses, planner.robot, [ob]) > 0.0              # around the true box
    assert planner.world.check(poses).collision_free                  # and the scene + the layer
    np.testing.assert_allclose(poses[-1, :2], GOAL[:2], atol=0.05)
    assert live.collision(now[0]) is None                             # the new one is registered
    assert f.counters["reactions"] == 1


@pytest.mark.slow
def test_brake_first_stops_at_once_then_goes_around(corridor):
    """live.brake_first: the reaction's first publish is the stop along the path (no warm replan
    tried), the next step's full plan from the braking state goes around the true box."""
    planner, live, f, ob, now = box_appears(corridor, brake_first=10.0)
    first = f.step(lambda: now[0], robot_state(f), tick=False)
    assert first.action == "publish" and first.kind == "stop" and first.again and not first.blocked, first.reason
    assert first.replan is None and "braking first" in first.tried[0]          # no warm replan waited for
    st = f.executing
    assert isinstance(st, StopTrajectory) and st.stop.stops_before and st.stop.limits_ok
    assert true_clear(first.plan.poses[:, 1:], planner.robot, [ob]) > 0.0
    nxt = f.step(lambda: now[0], robot_state(f), tick=False)
    assert nxt.action == "publish" and nxt.kind == "resume", (nxt.kind, nxt.reason)
    poses = nxt.plan.poses[:, 1:]
    assert true_clear(poses, planner.robot, [ob]) > 0.0 and planner.world.check(poses).collision_free
    np.testing.assert_allclose(poses[-1, :2], GOAL[:2], atol=0.05)
    assert not f.stopped and f.counters["stops"] == 1 and f.counters["resumed"] == 1


@pytest.mark.slow
def test_the_follower_stops_before_a_blocked_doorway_and_resumes(corridor):
    planner = Planner(corridor.scene, config(blocked_timeout=30.0, full_replan_period=0.5))
    live = LiveWorld(planner.world, planner.config, prepare=False)
    r = planner.plan(START, GOAL)
    f = follow(planner, live, r)
    door = box((0.0, 0.0), size=(0.3, 0.9, 1.2))                    # fills the 0.8 m doorway
    now = [1.2]
    pose, _ = robot_state(f)(now[0])
    see(live, door, pose, now[0])
    steps = [f.step(lambda: now[0], robot_state(f), tick=False)]
    while steps[-1].again:
        steps.append(f.step(lambda: now[0], robot_state(f), tick=False))
    stop = [s for s in steps if s.kind == "stop"]
    assert stop and f.stopped, [(s.kind, s.reason) for s in steps]
    assert any(s.blocked and s.code == ResultCode.NO_VALID_PATH and "no collision-free way" in s.reason for s in steps)
    st = f.executing
    assert isinstance(st, StopTrajectory) and st.stop.stops_before and st.stop.limits_ok
    rest, vel, _ = st.state(st.end_time + 1.0)
    assert np.allclose(vel, 0.0) and rest[0] < -0.5                  # at rest, before the doorway
    assert true_clear(stop[0].plan.poses[:, 1:], planner.robot, [door]) > 0.0
    # the stop keeps to the executing path: its poses lie on it
    cur = f.rp.current
    on_path = cur.poses(200.0)[:, 1:3]
    d = np.linalg.norm(stop[0].plan.poses[:, None, 1:3] - on_path[None], axis=2).min(axis=1)
    assert d.max() < 0.01
    # still there: retries (every full_replan_period) find nothing
    now[0] += 1.0
    s = f.step(lambda: now[0], robot_state(f), tick=True)
    assert s.action == "none" and s.code == ResultCode.NO_VALID_PATH and f.stopped
    # the doorway clears (its voxels decay): the next retry resumes to the goal
    now[0] += planner.config.live.decay_time
    forget(live, rest, now[0])
    assert live.layer.size() == 0
    s = f.step(lambda: now[0], robot_state(f), tick=True)
    assert s.action == "publish" and s.kind == "resume" and not f.stopped, s.reason
    np.testing.assert_allclose(s.plan.poses[-1, 1:3], GOAL[:2], atol=0.05)
    assert planner.world.check(s.plan.poses[:, 1:]).collision_free


@pytest.mark.slow
def test_an_obstacle_on_the_braking_path_is_replanned_at_once(corridor):
    """Braking before a blocked doorway, a second obstacle is seen on the braking path (a person
    stepping in): the full plan is tried at once, not after live.full_replan_period, and only
    once per stop."""
    planner = Planner(corridor.scene, config(blocked_timeout=60.0, full_replan_period=30.0))
    live = LiveWorld(planner.world, planner.config, prepare=False)
    f = follow(planner, live, planner.plan(START, GOAL))
    door = box((0.0, 0.0), size=(0.3, 0.9, 1.2))
    now = [1.2]
    see(live, door, robot_state(f)(now[0])[0], now[0])
    s = f.step(lambda: now[0], robot_state(f), tick=False)
    while s.again:
        s = f.step(lambda: now[0], robot_state(f), tick=False)
    assert f.stopped and s.code == ResultCode.NO_VALID_PATH, s.reason
    st = f.executing
    tries = f.counters["full_plans"]
    now[0] = st.t_switch + 0.05                    # still braking
    s = f.step(lambda: now[0], robot_state(f), tick=True)
    assert f.counters["full_plans"] == tries       # nothing new: the retry waits for the period
    # a person steps onto the braking path: where the robot's front comes to rest
    rest, _, _ = st.state(st.end_time)
    front = rest[:2] + 0.6 * np.array([np.cos(rest[3]), np.sin(rest[3])])
    person = box((float(front[0]), float(front[1])), size=(0.3, 0.3, 1.2))
    see(live, person, robot_state(f)(now[0])[0], now[0])
    assert live.collision(now[0]) is not None
    s = f.step(lambda: now[0], robot_state(f), tick=False)
    assert f.counters["full_plans"] == tries + 1, (s.kind, s.reason)     # at once
    assert f.stopped and s.action == "none" and s.code == ResultCode.NO_VALID_PATH
    s = f.step(lambda: now[0], robot_state(f), tick=False)
    assert f.counters["full_plans"] == tries + 1                         # once per stop


@pytest.mark.slow
def test_a_blocked_goal_is_abandoned_after_the_timeout(corridor):
    planner = Planner(corridor.scene, config(blocked_timeout=0.0, full_replan_period=0.1))
    live = LiveWorld(planner.world, planner.config, prepare=False)
    r = planner.plan(START, GOAL)
    f = follow(planner, live, r)
    now = [1.2]
    see(live, box((0.0, 0.0), size=(0.3, 0.9, 1.2)), robot_state(f)(now[0])[0], now[0])
    s = f.step(lambda: now[0], robot_state(f), tick=False)
    while s.action != "finish":
        assert s.action in ("publish", "none")
        now[0] += 0.2
        s = f.step(lambda: now[0], robot_state(f), tick=True)
    assert s.kind == "stop" and s.code == ResultCode.NO_VALID_PATH and "abandoned" in s.reason


@pytest.mark.slow
def test_the_way_back_when_the_box_is_gone(corridor):
    planner = Planner(corridor.scene, config(full_replan_period=0.2))
    live = LiveWorld(planner.world, planner.config, prepare=False)
    ob = box((1.3, 0.0), size=(0.4, 2.0, 1.2))
    see(live, ob, START, 0.0)
    r, coll = plan_gated(planner, live, START, GOAL, 0.0)
    assert r.success and coll is None
    assert true_clear(r.poses[:, 1:], planner.robot, [ob]) > 0       # a detour
    f = follow(planner, live, r)
    now = [1.0]
    s = f.step(lambda: now[0], robot_state(f), tick=True)
    assert s.kind == "replan"
    before = f.executing.end_time
    forget(live, robot_state(f)(1.1)[0], 0.0 + planner.config.live.decay_time + 0.1)   # the box is gone
    assert live.layer.size() == 0 and live.removals >= 1
    now[0] = 1.3
    s = f.step(lambda: now[0], robot_state(f), tick=True)
    assert s.action == "publish" and s.kind == "shorter", (s.kind, s.reason)
    assert f.executing.end_time < 0.9 * before
    assert true_clear(s.plan.poses[:, 1:], planner.robot, [ob]) < 0  # where the box stood


@pytest.mark.slow
def test_a_map_change_reroutes_the_executing_trajectory(corridor):
    cfg = config()
    planner = Planner(corridor.scene, cfg)
    r = planner.plan(START, GOAL)
    f = follow(planner, None, r, rate=0.0)
    wall = box((1.6, 0.0), size=(0.4, 0.6, 1.2))
    new_map = Planner(with_obstacles(corridor.scene, [wall], 0.0), cfg)        # the box is in the map now
    assert not new_map.world.check(r.poses[:, 1:]).collision_free
    live = LiveWorld(new_map.world, cfg, prepare=False)
    f.switch_world(new_map, live)
    now = [0.8]
    s = f.step(lambda: now[0], robot_state(f), tick=False)
    assert s.action == "publish" and s.kind in ("avoid", "full", "stop"), (s.kind, s.reason)
    if s.kind == "stop":                                         # braking first: the next step plans
        s = f.step(lambda: now[0], robot_state(f), tick=False)
    assert new_map.world.check(s.plan.poses[:, 1:]).collision_free
    assert true_clear(s.plan.poses[:, 1:], planner.robot, [wall]) > 0


@pytest.mark.slow
def test_obstacles_have_a_shadow_behind_their_seen_face(corridor):
    """A face seen from the sensor gets live.shadow_depth of voxels behind it (the box's unseen
    depth), none in front; off with shadow_depth = 0."""
    from foci_ros.world import World
    from foci_ros.robot import load_robot
    cfg = config()
    world = World(corridor.scene, load_robot(cfg.robot.model_file), cfg)
    live = LiveWorld(world, cfg, prepare=False)
    o = np.array([-3.0, 0.0, LIDAR_Z])
    face = np.array([[1.05, y, z] for y in np.arange(-0.25, 0.26, 0.03) for z in np.arange(0.3, 1.0, 0.03)])
    live.on_scan(face, o, 0.0)
    g = live.obstacles()
    real, shadow = g.means[g.ids >= 0], g.means[g.ids < 0]
    assert len(real) == live.layer.size() > 10 and len(shadow) >= 2 * len(real)
    assert real[:, 0].max() < 1.1 and shadow[:, 0].min() > 1.1          # behind the face only
    assert shadow[:, 0].max() < 1.1 + cfg.live.shadow_depth + 0.11
    assert world.layer_sizes["live"] == len(g)                          # the planner sees them too
    cfg0 = config(shadow_depth=0.0)
    live0 = LiveWorld(World(corridor.scene, load_robot(cfg0.robot.model_file), cfg0), cfg0, prepare=False)
    live0.on_scan(face, o, 0.0)
    assert np.all(live0.obstacles().ids >= 0)


@pytest.mark.slow
def test_a_map_obstacle_is_not_forgotten_when_the_first_reaction_finds_no_way(corridor):
    """No live world (the map alone): the first step after the map change finds no way in its
    budgets (the node under load); every later step still sees the map's box on the executing
    trajectory, and the robot is brought to rest before it (the one-time check forgot it and the
    robot walked through the box)."""
    cfg = config()
    planner = Planner(corridor.scene, cfg)
    r = planner.plan(START, GOAL)
    f = follow(planner, None, r, rate=0.0)
    wall = box((1.6, 0.0), size=(0.4, 0.6, 1.2))
    starved = config(full_plan_budget=0.05, brake_first=0.0)        # keeps going while it retries
    starved.planning.replan_time_budget = 1e-3                     # no warm replan, no full plan fits
    new_map = Planner(with_obstacles(corridor.scene, [wall], 0.0), starved)
    f.switch_world(new_map, None)
    state = robot_state(f)
    now = [0.8]
    first = f.step(lambda: now[0], state, tick=False)
    assert first.action != "publish" and first.collision is not None, (first.action, first.kind, first.reason)
    stop = None
    while now[0] < r.duration_s and stop is None:
        now[0] += 0.1
        s = f.step(lambda: now[0], state, tick=True)
        if s.action == "publish":
            stop = s
        else:
            assert s.collision is not None, f"the map's box was forgotten at t = {now[0]:.1f} s: {s.reason}"
    assert stop is not None and stop.kind == "stop", "nothing was published before the box"
    assert true_clear(stop.plan.poses[:, 1:], planner.robot, [wall]) > 0.0      # at rest before it
