"""Receding-horizon replanning: exact shift, warm start, the publish gate, goal done."""
import math

import numpy as np
import pytest

from foci_ros import spline
from foci_ros.check import ClearanceChecker, densify
from foci_ros.config import FociConfig
from foci_ros.optimizer import ConstraintLayout, shift_multipliers
from foci_ros.planner import Planner
from foci_ros.replan import Replanner, Trajectory
from foci_ros.splat import GaussianScene


@pytest.fixture(scope="module")
def corridor(builtin_scene):
    built = builtin_scene("corridor")
    return built, Planner(built.scene, FociConfig())


@pytest.fixture
def replanner(corridor):
    built, planner = corridor
    rp = Replanner(planner)
    r = rp.plan(built.start, built.goal, 0.0)
    assert r.success, r.message
    return built, planner, rp


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_trajectory_state_matches_the_plan_samples(replanner):
    _, planner, rp = replanner
    cur = rp.current
    r_dense = planner.sample(cur.control, cur.duration, rate_hz=50.0)
    for i in (0, 37, len(r_dense["t"]) - 1):
        pose, vel, acc = cur.state(float(r_dense["t"][i]))
        np.testing.assert_allclose(pose, r_dense["pose"][i], atol=1e-9)
        np.testing.assert_allclose(vel, r_dense["vel"][i], atol=1e-9)
        np.testing.assert_allclose(acc, r_dense["acc"][i], atol=1e-9)
    # after the end: at rest at the end pose
    pose, vel, _ = cur.state(cur.end_time + 5.0)
    np.testing.assert_allclose(pose, r_dense["pose"][-1], atol=1e-12)
    np.testing.assert_allclose(vel, 0.0, atol=1e-9)


def test_shift_multipliers_drops_passed_segments():
    old = ConstraintLayout(head=20, per_segment=10, n_segments=9)
    new = ConstraintLayout(head=20, per_segment=10, n_segments=5)
    lam = np.arange(old.size, dtype=float)
    lam_x = np.arange(12 * 4, dtype=float).reshape(12, 4)
    g, x = shift_multipliers(lam, lam_x, old, new, drop=4)
    assert g.shape == (new.size,) and x.shape == (8, 4)
    np.testing.assert_array_equal(g[:20], lam[:20])
    np.testing.assert_array_equal(g[20:], lam[20 + 40:])  # segment 4 of the old is segment 0 now
    np.testing.assert_array_equal(x, lam_x[4:])
    # another head: its rows start at zero; mismatching segments: no warm multipliers
    other = ConstraintLayout(16, 10, 9)
    lam16 = np.arange(other.size, dtype=float)
    g2, _ = shift_multipliers(lam16, lam_x, other, new, drop=4)
    assert g2.shape == (new.size,)
    assert np.all(g2[:20] == 0) and np.array_equal(g2[20:], lam16[16 + 40:])
    assert shift_multipliers(lam, lam_x, old, new, drop=3) is None


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_replan_is_continuous_and_checked(replanner):
    _, planner, rp = replanner
    before = rp.current
    t = 0.35 * before.duration
    ref_pose, ref_vel, ref_acc = before.state(t)
    measured = ref_pose + np.array([0.015, -0.01, 0.0, math.radians(1.0)])  # localization noise
    res = rp.replan(t, measured)
    assert res.publishable, res.reason
    assert rp.current is res.trajectory and res.switch_time == t
    pose, vel, acc = rp.current.state(t)
    tol = planner.config.planning.replan_continuity_tolerance
    assert np.linalg.norm(pose[:3] - ref_pose[:3]) <= tol and res.continuity_m <= tol
    np.testing.assert_allclose(vel, ref_vel, atol=1e-3)
    np.testing.assert_allclose(acc, ref_acc, atol=1e-2)  # C2 at the switch
    # it ends at rest at the same goal, no later than the trajectory it replaces
    end_pose, end_vel, _ = rp.current.state(rp.current.end_time)
    np.testing.assert_allclose(end_vel, 0.0, atol=1e-4)
    assert np.linalg.norm(end_pose[:2] - before.goal[:2]) <= planner.config.goal.position_tolerance * 1.05
    assert rp.current.end_time == pytest.approx(before.end_time, abs=1e-6)
    # an independent re-check of what would be published (from the switch time on)
    checker = ClearanceChecker(planner.scene, planner.robot, sigma_extent=2.0, min_opacity=0.1)
    assert checker.check(densify(rp.current.poses(50.0)[:, 1:5], 0.02)).collision_free


@pytest.mark.slow
def test_warm_start_needs_fewer_iterations_than_cold(builtin_scene):
    built = builtin_scene("corridor")
    cfg = FociConfig()  # iteration counts are compared: a loaded machine must not cut the solves
    cfg.planning.time_budget = cfg.planning.replan_time_budget = 60.0
    planner = Planner(built.scene, cfg)
    iters = {}
    for mode, kw in (("warm", {}), ("cold", {"warm": False})):
        rp = Replanner(planner)
        assert rp.plan(built.start, built.goal, 0.0).success
        counts = []
        for t in (0.6, 1.2, 1.8, 2.4):
            pose, _, _ = rp.current.state(t)
            res = rp.replan(t, pose, **kw)
            assert res.trajectory is not None, res.reason
            counts.append(res.iterations)
        iters[mode] = counts
    # the same queries (same switch times from the same first plan): warm < cold, each time
    assert all(w < c for w, c in zip(iters["warm"], iters["cold"])), iters
    assert sum(iters["warm"]) * 2 <= sum(iters["cold"]), iters


def test_exact_shift_keeps_the_trajectory(replanner):
    # the warm start is the executing trajectory itself: with no iterations allowed the candidate
    # equals it from the switch time on
    _, planner, rp = replanner
    cur = rp.current
    t = 1.3
    s_abs = cur.progress(t)
    drop = 4 * int(s_abs // 4)
    q = cur.control[drop:]
    s = np.linspace(s_abs - drop, q.shape[0] - 3, 50)
    np.testing.assert_allclose(spline.evaluate(q, s), spline.evaluate(cur.control, s + drop), atol=1e-12)


@pytest.mark.slow
def test_replan_failing_the_check_is_not_publishable(corridor):
    # the map changes: a wall of Gaussians appears across the remaining path. Without a
    # collision cost the optimiser keeps the old path through it, the independent check (on
    # the new map) fails, and the replan must not be adopted.
    built, _ = corridor
    base = Planner(built.scene, FociConfig())
    rp0 = Replanner(base)
    r = rp0.plan(built.start, built.goal, 0.0)
    assert r.success
    t_block = 0.75 * rp0.current.duration
    p_block, _, _ = rp0.current.state(t_block)
    n = 200
    rng = np.random.default_rng(1)
    means = p_block[:3] + np.c_[rng.uniform(-0.6, 0.6, n), rng.uniform(-0.6, 0.6, n), rng.uniform(-0.4, 0.4, n)]
    sc = built.scene
    blocked = GaussianScene(means=np.r_[sc.means, means], scales=np.r_[sc.scales, np.full((n, 3), 0.05)],
                            rotations=np.r_[sc.rotations, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))],
                            opacities=np.r_[sc.opacities, np.ones(n)])
    cfg = FociConfig()
    cfg.weights.collision = 0.0
    changed = Planner(blocked, cfg)
    rp = Replanner(changed)
    rp.adopt(r, 0.0)  # the executing trajectory, planned on the old map
    executing = rp.current
    t = 0.3 * executing.duration
    pose, _, _ = executing.state(t)
    res = rp.replan(t, pose)
    assert res.trajectory is not None and res.plan is not None
    assert not res.plan.collision_free
    assert not res.publishable and "clearance" in res.reason
    assert rp.current is executing  # kept: nothing was adopted


def test_goal_done_within_tolerance(replanner):
    _, planner, rp = replanner
    cur = rp.current
    res = rp.replan(cur.end_time - 0.05, cur.goal.copy())
    assert res.goal_reached and not res.publishable
    far = cur.state(0.5)[0]
    assert not rp.goal_reached(0.5, far)
    assert rp.goal_reached(cur.end_time + 0.1, far)  # the executing trajectory has ended


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_drift_beyond_the_limit_resets_from_the_measured_pose(replanner):
    built, planner, rp = replanner
    t = 0.5
    pose, _, _ = rp.current.state(t)
    measured = pose + np.array([0.0, planner.config.planning.replan_max_drift + 0.1, 0.0, 0.0])
    res = rp.replan(t, measured, np.zeros(4))
    assert res.reset
    if res.publishable:
        np.testing.assert_allclose(rp.current.state(t)[0][:2], measured[:2], atol=1e-3)


@pytest.mark.slow
def test_bench_replan_quick_records(tmp_path):
    import json

    from foci_ros.tools.bench import bench_cli
    out = tmp_path / "replan.json"
    assert bench_cli(["--replan", "--quick", "--devices", "cpu", "--json", str(out)]) == 0
    recs = json.loads(out.read_text())
    assert len(recs) == 1
    r = recs[0]
    assert r["variant"] == "replan" and r["scene"] == "corridor" and r["mode"] == "warm"
    assert r["replans"] == 20 and 0.0 <= r["replan_success"] <= 1.0
    assert 0 < r["replan_time_s"] <= r["replan_time_p95_s"] <= r["replan_time_max_s"]
    assert r["published_collision_free"] and r["continuity_error_m"] <= 0.01
    assert r["full_plan_success"] and r["full_plan_s"] > 0


@pytest.mark.slow
def test_replans_from_a_faint_start_footprint_succeed_like_the_plan():
    # the robot starts inside a faint Gaussian (cleared from its footprint by the full plan):
    # a warm replan, a cold one (A* from the reference state) and a reset from the measured pose
    # are judged with the same clearing and succeed while it is still inside
    from test_planner import _wall_scene
    scene = _wall_scene()
    faint = len(scene) - 1
    cfg = FociConfig()
    cfg.planning.replan_time_budget = 60.0   # (solver builds included): not what is tested here
    cfg.check.min_clearance = 0.0            # a 5-iteration cold replan keeps 0.04 m: nor is the margin
    planner = Planner(scene, cfg)
    start, goal = np.array([0.0, 0.0, 0.55, 0.0]), np.array([2.5, -1.0, 0.55, 0.0])
    rp = Replanner(planner)
    r = rp.plan(start, goal, 0.0)
    assert r.success and r.footprint_cleared == 1, r.message
    first = rp.current
    np.testing.assert_array_equal(first.cleared, [faint])
    t = 0.3
    pose, _, _ = first.state(t)
    assert faint in planner.world.footprint(pose)[0]            # still inside the faint Gaussian
    rest = ClearanceChecker(scene.subset(np.arange(len(scene)) != faint), planner.robot)
    full = ClearanceChecker(scene, planner.robot)

    def assert_leaves_it(res):
        assert res.publishable, res.reason
        assert res.plan.footprint_cleared == 1
        dense = densify(rp.current.poses(50.0)[:, 1:5], 0.02)
        assert rest.check(dense).collision_free               # everything else is avoided
        clr = full.check(dense).clearances                    # the faint one only while leaving it
        out = int(np.argmax(clr > 0.0))
        assert out > 0 and np.all(clr[out:] > 0.0)

    res = rp.replan(t, pose)                                    # warm
    assert_leaves_it(res)
    np.testing.assert_array_equal(res.trajectory.cleared, [faint])
    t_out = 2.0                                                 # once out of it, it is a wall
    later = rp.replan(t_out, rp.current.state(t_out)[0])
    assert faint not in planner.world.footprint(rp.current.state(t_out)[0])[0]
    assert later.publishable and later.plan.footprint_cleared == 0 and len(later.trajectory.cleared) == 0
    rp.adopt(r, 0.0)
    assert_leaves_it(rp.replan(t, pose, warm=False))            # cold: A* on the cleared grid
    rp.adopt(r, 0.0)
    t = 1.0                                                     # the robot stayed at the start:
    res = rp.replan(t, start.copy(), np.zeros(4))               # drift -> a full plan from there
    assert res.reset
    assert_leaves_it(res)


@pytest.mark.slow
def test_a_layer_across_the_kept_tail_is_seen_by_the_next_replan():
    # clearances of the unchanged tail carry over from the last check only while the world is the
    # same: a layer that appears across the tail (fixed beyond a short receding window) must make
    # the next replan fail the check instead of inheriting the old clearances
    from test_planner import _wall_scene
    cfg = FociConfig()
    cfg.planning.replan_horizon = 0.5
    cfg.planning.replan_time_budget = 60.0
    planner = Planner(_wall_scene(faint_at_start=False, wall_y_max=-3.0), cfg)   # an open floor
    rp = Replanner(planner)
    assert rp.plan(np.array([-1.5, 0.0, 0.55, 0.0]), np.array([4.5, 0.0, 0.55, 0.0]), 0.0).success
    t = 0.6
    res = rp.replan(t, rp.current.state(t)[0])
    assert res.publishable, res.reason
    cur = rp.current
    t2 = t + 0.1
    p_block, _, _ = cur.state(cur.t0 + 0.6 * cur.duration)
    n = 10
    means = p_block[:3] + np.random.default_rng(1).uniform(-0.05, 0.05, (n, 3))
    planner.world.set_layer("wall", means, np.tile(np.eye(3) * 0.03 ** 2, (n, 1, 1)), np.ones(n))
    # it touches only samples beyond the window of the next replan (those whose clearance could be
    # carried over), not its end
    poses = cur.poses(50.0)
    hit = poses[planner.world.check(poses[:, 1:5]).clearances <= 0.0, 0]
    fixed_from = t2 + (int(cur.progress(t2)) + math.ceil(0.5 * cur.time_scale) + 3 - cur.progress(t2)) / cur.time_scale
    assert len(hit) and fixed_from < hit.min() and hit.max() < cur.end_time - 0.1
    res = rp.replan(t2, rp.current.state(t2)[0])
    assert res.trajectory is not None and not res.publishable
    assert "clearance" in res.reason and not res.plan.collision_free
    assert rp.current is cur
    planner.world.remove_layer("wall")                      # gone again: the replan is fine
    res = rp.replan(t2, rp.current.state(t2)[0])
    assert res.publishable, res.reason


@pytest.mark.slow
def test_replan_loop_runs_on_its_ports_alone(corridor):
    # the node's replanning loop driven by plain callables: a robot that follows every published
    # plan exactly, a clock, diagnostics and an exit after three published replans
    import time

    from foci_ros.ros.replanning import ReplanPorts, replan_loop
    built, _ = corridor
    cfg = FociConfig()
    cfg.planning.replan_time_budget = 60.0   # a loaded machine must not reject the replans
    planner = Planner(built.scene, cfg)
    r = planner.plan(built.start, built.goal)
    assert r.success
    t_base = time.monotonic()
    plans = [(0.0, r)]
    diags, logs = [], []

    def at(entry, t):
        """Pose (4,) of a published plan (switch time, PlanResult) at time t, interpolated."""
        t_s, plan = entry
        poses = plan.poses
        i = int(np.clip(np.searchsorted(poses[:, 0], t - t_s), 1, len(poses) - 1))
        a = np.clip((t - t_s - poses[i - 1, 0]) / (poses[i, 0] - poses[i - 1, 0]), 0.0, 1.0)
        return poses[i - 1, 1:] + a * (poses[i, 1:] - poses[i - 1, 1:])

    class Robot:
        def now(self):
            return time.monotonic() - t_base

        def state_at(self, t):
            return at(plans[-1], t), None, "test"

    class Log:
        def info(self, msg):
            logs.append(msg)

        warn = info

    robot = Robot()
    ports = ReplanPorts(publish_plan=lambda plan, t_s: plans.append((t_s, plan)),
                        publish_diagnostics=diags.append, robot_state=lambda: robot,
                        replan_rate=lambda: 10.0, should_exit=lambda: len(plans) > 3, logger=Log())
    stats = replan_loop(ports, 7, planner, r, 0.0)
    assert stats["replans_published"] == 3 == len(plans) - 1, (stats, logs)
    assert diags and diags[-1]["goal_seq"] == 7 and diags[-1]["replans_published"] == 3
    for old, (t_new, new) in zip(plans, plans[1:]):
        assert t_new > old[0]   # each takes over later, where the one it replaces is then
        assert np.linalg.norm(new.poses[0, 1:3] - at(old, t_new)[:2]) < 0.01 + 2e-3
