"""End-to-end planning on the built-in scenes: the acceptance criteria of the core."""
import math

import numpy as np
import pytest

from foci_ros import scenes
from foci_ros.check import densify
from foci_ros.config import FociConfig
from foci_ros.planner import Planner, wrap_angle
from foci_ros.result_codes import ResultCode


@pytest.fixture(scope="module")
def corridor(builtin_scene):
    built = builtin_scene("corridor")
    return built, Planner(built.scene, FociConfig())


@pytest.fixture(scope="module")
def pillars(builtin_scene):
    built = builtin_scene("pillars")
    return built, Planner(built.scene, FociConfig())


def independent_check(planner, result):
    """Re-check the published poses with a fresh checker (not the planner's own call)."""
    from foci_ros.check import ClearanceChecker
    checker = ClearanceChecker(planner.scene, planner.robot, sigma_extent=2.0, min_opacity=0.1)
    return checker.check(densify(result.poses[:, 1:5], 0.02))


def assert_limits_hold(planner, result):
    dense = planner.sample(result.control, result.duration_s, rate_hz=200.0)
    lim = planner.config.limits
    slack = 1.0 + 1e-9                       # the limits themselves: the NLP's lie inside them
    assert np.linalg.norm(dense["vel"][:, :2], axis=1).max() <= lim.max_velocity * slack
    assert np.linalg.norm(dense["acc"][:, :2], axis=1).max() <= lim.max_acceleration * slack
    assert np.abs(dense["vel"][:, 3]).max() <= lim.max_yaw_rate * slack
    assert np.abs(dense["acc"][:, 3]).max() <= lim.max_yaw_acceleration * slack
    np.testing.assert_allclose(dense["pose"][:, 2], planner.config.robot.planning_height, atol=1e-9)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_corridor_turns_through_the_doorway(corridor):
    built, planner = corridor
    r = planner.plan(built.start, built.goal)
    assert r.success, r.message
    rep = independent_check(planner, r)
    assert rep.collision_free and rep.min_clearance_m > 0.0
    # the straight line is blocked for the start heading: the robot turns by > 60 deg in the opening
    crossing = np.argmin(np.abs(r.poses[:, 1]))  # the wall is the plane x = 0
    turn = abs(float(wrap_angle(r.poses[crossing, 4] - built.start[3])))
    assert turn > math.radians(60), math.degrees(turn)
    np.testing.assert_allclose(r.poses[0, 1:5], [*built.start[:2], 0.55, built.start[3]], atol=1e-3)
    assert np.linalg.norm(r.poses[-1, 1:3] - built.goal[:2]) < 0.1
    assert abs(wrap_angle(r.poses[-1, 4] - built.goal[3])) < 0.15
    assert np.all(np.diff(r.poses[:, 0]) > 0) and r.poses[1, 0] - r.poses[0, 0] <= 0.1  # >= 10 Hz
    assert_limits_hold(planner, r)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_corridor_with_yaw_frozen_is_not_collision_free(corridor):
    built, _ = corridor
    cfg = FociConfig()
    cfg.collision.freeze_yaw = True
    cfg.planning.max_attempts = 1
    planner = Planner(built.scene, cfg)
    r = planner.plan(built.start, built.goal)
    rep = independent_check(planner, r)
    assert not rep.collision_free and not r.success
    assert r.code == ResultCode.NO_VALID_PATH
    assert np.ptp(r.poses[:, 4]) < 1e-6  # yaw really frozen


@pytest.mark.slow
def test_pillars_default_and_extra_queries(pillars):
    built, planner = pillars
    queries = [(built.start, built.goal)] + list(scenes.extra_queries("pillars"))
    assert len(queries) >= 6
    for start, goal in queries:
        r = planner.plan(start, goal)
        assert r.success, (start, goal, r.code, r.message)
        assert independent_check(planner, r).collision_free
        assert np.linalg.norm(r.poses[-1, 1:3] - goal[:2]) < 0.1
        assert_limits_hold(planner, r)


# ------------------------------------------------------------------ defined answers (trust)
@pytest.mark.parametrize("start, goal, code", [
    ([math.nan, 0, 0.55, 0], [1.5, 0, 0.55, 0], "INVALID_INPUT"),
    ([-1.5, 0, 0.55, 0], [1.5, math.inf, 0.55, 0], "INVALID_INPUT"),
    ([-50, 0, 0.55, 0], [1.5, 0, 0.55, 0], "START_OUTSIDE_MAP"),
    ([-1.5, 0, 0.55, 0], [1.5, 40, 0.55, 0], "GOAL_OUTSIDE_MAP"),
    ([0.0, 1.5, 0.55, 0], [1.5, 0, 0.55, 0], "START_OCCUPIED"),  # inside the cross wall
    ([-1.5, 0, 0.55, 0], [0.0, -1.8, 0.55, 1.57], "GOAL_OCCUPIED"),
])
def test_bad_queries_get_their_code(corridor, start, goal, code):
    _, planner = corridor
    radius = planner.config.goal.search_radius
    planner.config.goal.search_radius = 0.0   # GOAL_OCCUPIED at once (no nearest-free search)
    try:
        r = planner.plan(np.array(start, float), np.array(goal, float))
    finally:
        planner.config.goal.search_radius = radius
    assert not r.success and r.code == ResultCode[code], (r.code, r.message)
    assert len(r.poses) == 0


def end_speeds(planner, result, rate_hz=200.0):
    """Speeds (m/s) and |yaw rates| (rad/s) of the first and last segments of the poses sampled
    at ``rate_hz`` (finite differences of the published kind of samples, not the spline's own
    derivative)."""
    dense = planner.sample(result.control, result.duration_s, rate_hz=rate_hz,
                           start_progress=result.start_progress)
    t, pose = dense["t"], dense["pose"]
    dt = np.diff(t)
    v = np.linalg.norm(np.diff(pose[:, :2], axis=0), axis=1) / dt
    w = np.abs(np.diff(pose[:, 3])) / dt
    return v[0], v[-1], w[0], w[-1]


def test_start_equal_to_goal_is_a_short_valid_path(corridor):
    built, planner = corridor
    r = planner.plan(built.start, built.start.copy())
    assert r.success and r.collision_free, r.message
    assert len(r.poses) >= 2 and r.poses[-1, 0] > 0  # never a 1-pose Path
    np.testing.assert_allclose(r.poses[:, 1:3], np.broadcast_to(built.start[:2], r.poses[:, 1:3].shape),
                               atol=1e-9)
    v_first, v_last, _, _ = end_speeds(planner, r)
    assert v_first < 1e-6 and v_last < 1e-6


def test_turn_in_place(corridor):
    built, planner = corridor
    goal = built.start.copy()
    goal[3] += 1.0
    r = planner.plan(built.start, goal)
    assert r.success, r.message
    assert np.linalg.norm(r.poses[:, 1:3] - built.start[:2], axis=1).max() < 0.3
    assert abs(wrap_angle(r.poses[-1, 4] - goal[3])) < 0.15
    assert_limits_hold(planner, r)
    _, _, w_first, w_last = end_speeds(planner, r)
    assert w_first < 0.02 and w_last < 0.02  # starts and ends at rest in yaw too


def test_goal_within_tolerance_turns_in_place_exactly(corridor):
    built, planner = corridor
    goal = built.start.copy()
    goal[0] += 0.5 * planner.config.goal.position_tolerance
    goal[3] += 2.0
    r = planner.plan(built.start, goal)
    assert r.success, r.message
    assert "in-place" in r.message and r.ipopt_iterations == 0
    assert len(r.poses) > 10
    assert abs(wrap_angle(r.poses[-1, 4] - goal[3])) < 1e-9
    assert np.linalg.norm(r.poses[-1, 1:3] - goal[:2]) < 1e-9
    assert_limits_hold(planner, r)


def test_trajectory_starts_and_ends_at_rest(corridor):
    # a controller needs a standing start and an end at rest: velocity zero at both ends of the
    # spline itself, not only at its control points (0.31 m/s on the end segments otherwise)
    built, planner = corridor
    r = planner.plan(built.start, built.goal)
    assert r.success, r.message
    v_first, v_last, w_first, w_last = end_speeds(planner, r)
    lim = planner.config.limits
    # from rest, one 5 ms step at most reaches a_max * dt / 2
    assert v_first < lim.max_acceleration * 0.005 and v_last < lim.max_acceleration * 0.005
    assert w_first < lim.max_yaw_acceleration * 0.005 and w_last < lim.max_yaw_acceleration * 0.005
    dense = planner.sample(r.control, r.duration_s, rate_hz=200.0)
    np.testing.assert_allclose(dense["vel"][[0, -1]], 0.0, atol=1e-4)
    np.testing.assert_allclose(dense["acc"][-1], 0.0, atol=1e-4)
    assert r.max_speed_mps > 0.3  # and it does move in between


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_trajectory_starts_at_the_given_velocity(corridor):
    built, planner = corridor
    v0 = np.array([0.0, 0.3, 0.0, 0.1])  # the corridor start faces +y
    r = planner.plan(built.start, built.goal, start_velocity=v0)
    assert r.success, r.message
    dense = planner.sample(r.control, r.duration_s, rate_hz=200.0)
    np.testing.assert_allclose(dense["vel"][0, [0, 1, 3]], v0[[0, 1, 3]], atol=1e-3)
    np.testing.assert_allclose(dense["vel"][-1], 0.0, atol=1e-4)
    v_first, v_last, _, _ = end_speeds(planner, r)
    assert abs(v_first - 0.3) < 0.01 and v_last < 0.005
    assert_limits_hold(planner, r)
    assert independent_check(planner, r).collision_free


@pytest.mark.parametrize("bad", [[1.0, 0.0, 0.0], [np.nan, 0, 0, 0], [0, np.inf, 0, 0]])
def test_malformed_start_velocity_is_invalid_input(corridor, bad):
    built, planner = corridor
    r = planner.plan(built.start, built.goal, start_velocity=np.array(bad, float))
    assert not r.success and r.code == ResultCode.INVALID_INPUT and len(r.poses) == 0


@pytest.mark.slow
def test_zero_collision_weight_is_never_reported_as_success(corridor):
    # a planted colliding trajectory: without the collision cost the optimiser drives straight
    # through the jamb; the independent check must catch it and the result must be a failure
    built, _ = corridor
    cfg = FociConfig()
    cfg.weights.collision = 0.0
    planner = Planner(built.scene, cfg)
    r = planner.plan(built.start, built.goal)
    rep = independent_check(planner, r)
    assert r.success == rep.collision_free  # never a success with a collision
    if not r.success:
        assert r.code in (ResultCode.NO_VALID_PATH, ResultCode.TIMEOUT) and "clearance" in r.message


# ------------------------------------------------------------------ real-capture behaviour (faint Gaussians, footprint)
def _wall_scene(faint_at_start: bool = True, wall_y_max: float = 0.6):
    """Floor z = 0 over [-2, 5] x [-3, 3]; a wall at x = 1.0 (1 m ahead of a start at the origin)
    from y = -3 to ``wall_y_max``; optionally a faint (opacity 0.4: above check.min_opacity, below
    check.footprint_max_opacity) 0.3 m Gaussian at the start."""
    from foci_ros.splat import GaussianScene
    fx, fy = np.meshgrid(np.arange(-2, 5.01, 0.1), np.arange(-3, 3.01, 0.1))
    floor = np.column_stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)])
    wy, wz = np.meshgrid(np.arange(-3, wall_y_max + 1e-9, 0.05), np.arange(0, 1.21, 0.05))
    wall = np.column_stack([np.full(wy.size, 1.0), wy.ravel(), wz.ravel()])
    means = [floor, wall]
    scales = [np.tile([0.05, 0.05, 0.005], (len(floor), 1)), np.tile([0.005, 0.03, 0.03], (len(wall), 1))]
    opac = [np.full(len(floor), 0.9), np.full(len(wall), 0.9)]
    if faint_at_start:
        means.append([[0.1, 0.05, 0.55]])
        scales.append([[0.3, 0.3, 0.3]])
        opac.append([0.4])
    means = np.vstack(means)
    return GaussianScene(means, np.vstack(scales), np.tile([1.0, 0, 0, 0], (len(means), 1)),
                         np.concatenate(opac), name="wall")


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_footprint_clearing_frees_a_start_inside_a_faint_gaussian():
    from foci_ros.check import ClearanceChecker
    scene = _wall_scene()
    start, goal = np.array([0.0, 0.0, 0.55, 0.0]), np.array([2.5, -1.0, 0.55, 0.0])
    cfg = FociConfig()
    cfg.check.footprint_distance = 0.0                 # clearing off: the old answer
    r = Planner(scene, cfg).plan(start, goal)
    assert r.code == ResultCode.START_OCCUPIED and "clearance -" in r.message
    planner = Planner(scene, FociConfig())
    r = planner.plan(start, goal)
    assert r.success, r.message
    assert r.footprint_cleared == 1
    faint = len(scene) - 1
    # the wall 1 m ahead is avoided along the whole trajectory (checked without the faint one)
    rest = ClearanceChecker(scene.subset(np.arange(len(scene)) != faint), planner.robot)
    assert rest.check(densify(r.poses[:, 1:5], 0.02)).collision_free
    assert r.poses[:, 2].max() > 0.6                   # it went around the wall's end (y = 0.6)
    # the faint Gaussian is ignored only while the robot leaves it: once clear of it, the
    # trajectory never comes back into it
    full = ClearanceChecker(scene, planner.robot)
    dense = densify(r.poses[:, 1:5], 0.02)
    clr = full.check(dense).clearances
    out = int(np.argmax(clr > 0.0))
    assert out > 0 and np.all(clr[out:] > 0.0)
    # an opaque Gaussian in the footprint is a wall: no clearing
    cfg = FociConfig()
    cfg.check.footprint_max_opacity = 0.35
    r = Planner(scene, cfg).plan(start, goal)
    assert r.code == ResultCode.START_OCCUPIED and "footprint_max_opacity" in r.message


@pytest.mark.slow
def test_occupied_goal_plans_to_the_nearest_free_pose():
    scene = _wall_scene(faint_at_start=False)
    planner = Planner(scene, FociConfig())
    start = np.array([0.0, -1.0, 0.55, 0.0])
    goal = np.array([1.3, -1.0, 0.55, 0.0])           # the box (x 0.8 .. 1.8) cuts the wall
    assert not planner.checker.check(goal[None]).collision_free
    r = planner.plan(start, goal)
    assert r.success, r.message
    assert 0.15 < r.goal_shift_m <= planner.config.goal.search_radius
    assert "nearest free pose" in r.message
    assert planner.checker.check(r.goal[None]).collision_free
    assert np.linalg.norm(r.poses[-1, 1:3] - r.goal[:2]) <= planner.config.goal.position_tolerance * 1.05
    assert independent_check(planner, r).collision_free
    # centred on the wall: no free pose within the search radius -> GOAL_OCCUPIED, with clearance
    r = planner.plan(start, np.array([1.0, -1.5, 0.55, 0.0]))
    assert r.code == ResultCode.GOAL_OCCUPIED and not r.success
    assert "box clearance -" in r.message and "search_radius" in r.message


@pytest.mark.slow
def test_unsolvable_query_is_answered_within_the_budget():
    # a doorway narrower than the body: A* (inflated by the half width only) passes it, the
    # optimiser cannot; the budget, not the attempt count, ends the query
    from foci_ros.splat import GaussianScene
    floor = _wall_scene(faint_at_start=False, wall_y_max=-3.0)     # floor (+ a stub)
    parts = []
    for sign in (-1.0, 1.0):            # cross wall, jambs at y = +-0.31: a 0.62 m gap, 0.42 m
        wy, wz = np.meshgrid(sign * (0.31 + np.arange(0.0, 2.7, 0.05)), np.arange(0, 1.21, 0.05))
        parts.append(np.column_stack([np.full(wy.size, 1.0), wy.ravel(), wz.ravel()]))  # inside 2 sigma
    side = []
    for y in (-3.0, 3.0):                                          # side walls close the room
        wx, wz = np.meshgrid(np.arange(-2.0, 5.0 + 1e-9, 0.05), np.arange(0, 1.21, 0.05))
        side.append(np.column_stack([wx.ravel(), np.full(wx.size, y), wz.ravel()]))
    for x in (-2.0, 5.0):                                          # end walls
        wy, wz = np.meshgrid(np.arange(-3.0, 3.0 + 1e-9, 0.05), np.arange(0, 1.21, 0.05))
        parts.append(np.column_stack([np.full(wy.size, x), wy.ravel(), wz.ravel()]))
    cross, side = np.vstack(parts), np.vstack(side)
    means = np.vstack([floor.means, cross, side])
    scales = np.vstack([floor.scales, np.tile([0.005, 0.05, 0.03], (len(cross), 1)),
                        np.tile([0.03, 0.005, 0.03], (len(side), 1))])
    scene = GaussianScene(means, scales, np.tile([1.0, 0, 0, 0], (len(means), 1)),
                          np.r_[floor.opacities, np.full(len(cross) + len(side), 0.9)])
    cfg = FociConfig()
    cfg.guess.inflation = 0.0
    cfg.guess.voxel_size = 0.1
    cfg.planning.time_budget = 1.5
    cfg.planning.max_attempts = 20
    cfg.planning.weight_escalation = 1.5
    planner = Planner(scene, cfg)
    r = planner.plan(np.array([-0.5, 0.0, 0.55, 0.0]), np.array([2.5, 0.0, 0.55, 0.0]))
    assert not r.success
    assert r.code == ResultCode.TIMEOUT, (r.code, r.message)
    assert len(planner.attempt_log) == r.attempts >= 1      # the optimiser ran (A* passed)
    assert r.attempts < cfg.planning.max_attempts            # stopped by the budget
    assert "time budget" in r.message


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_gaussians_below_check_min_opacity_are_no_obstacles():
    scene = _wall_scene()
    scene.opacities[-1] = 0.2                         # the start Gaussian: fainter than 0.3
    start, goal = np.array([0.0, 0.0, 0.55, 0.0]), np.array([2.5, -1.0, 0.55, 0.0])
    planner = Planner(scene, FociConfig())
    assert planner.config.check.min_opacity == 0.3
    r = planner.plan(start, goal)
    assert r.success and r.footprint_cleared == 0, r.message
    # the checker holds the Gaussians >= 0.3 opaque that are no terrain and can come within the
    # search margin of the body band
    w = planner.world
    sz = 2.0 * np.sqrt(scene.covariances[:, 2, 2].astype(np.float64))
    lo, hi = w.body_band
    near = (scene.means[:, 2] + sz >= lo - w.search_margin) & (scene.means[:, 2] - sz <= hi + w.search_margin)
    want = np.flatnonzero((scene.opacities >= 0.3) & ~w.terrain_mask & near)
    np.testing.assert_array_equal(planner.checker.index, want)
    assert w.terrain_mask.any()                        # the floor
    cfg = FociConfig()
    cfg.check.min_opacity = 0.1                       # judged as before: cleared from the footprint
    r = Planner(scene, cfg).plan(start, goal)
    assert r.success and r.footprint_cleared == 1, r.message


def test_goal_at_the_start_inside_a_faint_gaussian_is_not_occupied():
    # the goal's box overlaps the same cleared Gaussian as the start: judged with the clearing
    planner = Planner(_wall_scene(), FociConfig())
    start = np.array([0.0, 0.0, 0.55, 0.0])
    r = planner.plan(start, start.copy())
    assert r.success and r.code == ResultCode.NONE, r.message
    assert np.linalg.norm(r.poses[:, 1:3] - start[:2], axis=1).max() < 1e-3


# ---------------------------------------------------------------------- margin, limits, budget
@pytest.mark.slow
def test_the_margin_is_held_by_the_check():
    # the box 0.03 m from the wall (x = 1.0, 2-sigma extent 0.01 m): free at a 0.02 m margin,
    # rejected at the default 0.05 m
    scene = _wall_scene(faint_at_start=False)
    poses = np.array([[0.46, y, 0.55, 0.0] for y in np.linspace(-2.0, -1.0, 11)])
    world = Planner(scene, FociConfig()).world
    assert world.margin == FociConfig().check.min_clearance == 0.05
    rep = world.check(poses)
    assert rep.min_clearance_m == pytest.approx(0.03, abs=2e-3)
    assert not rep.collision_free
    loose = Planner(scene, FociConfig().updated({"check.min_clearance": 0.02})).world
    assert loose.check(poses).collision_free
    # the sampled free goal keeps the margin too: a goal there is moved away from the wall
    p = Planner(scene, FociConfig())
    r = p.plan(np.array([-1.0, -1.5, 0.55, 0.0]), poses[5].copy())
    assert r.success and r.goal_shift_m > 0 and r.min_clearance_m > 0.05, r.message


@pytest.mark.slow
def test_plans_keep_the_margin_and_report_their_clearance():
    scene = _wall_scene(faint_at_start=False)
    planner = Planner(scene, FociConfig())
    r = planner.plan(np.array([0.0, 0.0, 0.55, 0.0]), np.array([2.5, -1.0, 0.55, 0.0]))
    assert r.success, r.message
    rep = independent_check(planner, r)
    assert r.min_clearance_m > 0.05 and rep.min_clearance_m > 0.05
    assert r.min_clearance_m == pytest.approx(rep.min_clearance_m, abs=0.01)  # 0.05 vs 0.02 m densification


@pytest.mark.slow
def test_limits_are_met_exactly_by_an_iterate_that_overshoots():
    # IPOPT stopped after a few iterations: its iterate exceeds the limits (by a few %); the plan
    # is slowed down to meet them exactly instead of failing or publishing the overshoot
    from foci_ros.optimizer import limit_ratio
    scene = _wall_scene(faint_at_start=False)
    over = 0
    for max_iter in (8, 9, 10):
        cfg = FociConfig().updated({"ipopt.max_iter": max_iter, "planning.max_attempts": 1})
        p = Planner(scene, cfg)
        r = p.plan(np.array([0.0, 0.0, 0.55, 0.0]), np.array([2.5, -1.0, 0.55, 1.0]))
        raw = limit_ratio(p.last_solve.control, p.last_solve.time_scale, cfg)
        if raw > 1.0:
            over += 1
            assert r.success and r.limits_ok, r.message
            assert "slowed down" in r.message
            assert r.duration_s == pytest.approx((r.control.shape[0] - 3) / p.last_solve.time_scale * raw, rel=1e-6)
        lim = cfg.limits
        assert r.max_speed_mps <= lim.max_velocity and r.max_accel_mps2 <= lim.max_acceleration
        assert r.max_yaw_rate_rps <= lim.max_yaw_rate and r.max_yaw_accel_rps2 <= lim.max_yaw_acceleration
        assert_limits_hold(p, r)
    assert over >= 2                                  # the case exists (it failed or overshot before)


@pytest.mark.slow
def test_retime_keeps_a_moving_start():
    from foci_ros.optimizer import limit_ratio
    from foci_ros import spline
    planner = Planner(_wall_scene(faint_at_start=False), FociConfig())
    r = planner.plan(np.array([0.0, 0.0, 0.55, 0.0]), np.array([-1.5, 2.0, 0.55, 1.0]),
                     start_velocity=np.array([-0.5, 0.3, 0.0, 0.2]))
    assert r.success, r.message
    m = (r.control.shape[0] - 3) / r.duration_s
    ratio = limit_ratio(r.control, m, planner.config)
    fast = r.duration_s * ratio / 1.04                # 4 % over the limits
    v0 = spline.evaluate(r.control, np.zeros(1), 1)[0] * (r.control.shape[0] - 3) / fast
    control, duration = planner.retime(r.control, fast, v0)
    m2 = (control.shape[0] - 3) / duration
    assert limit_ratio(control, m2, planner.config) <= 1.0
    np.testing.assert_allclose(spline.evaluate(control, np.zeros(1), 0)[0], r.control[0] / 6 + 4 * r.control[1] / 6
                               + r.control[2] / 6, atol=1e-12)                      # start position
    np.testing.assert_allclose(spline.evaluate(control, np.zeros(1), 1)[0] * m2, v0, atol=1e-9)  # start velocity
    np.testing.assert_array_equal(control[3:], r.control[3:])
    same, d = planner.retime(r.control, r.duration_s, v0)
    assert same is r.control and d == r.duration_s   # within the limits: untouched


def test_a_check_past_its_deadline_times_out():
    import time

    from foci_ros.world import CheckTimeout
    world = Planner(_wall_scene(faint_at_start=False), FociConfig()).world
    poses = densify(np.array([[0.0, 0.0, 0.55, 0.0], [0.0, 2.0, 0.55, 0.0]]), 0.01)
    with pytest.raises(CheckTimeout):
        world.check(poses, deadline=time.perf_counter() - 1.0)
    assert world.check(poses, deadline=time.perf_counter() + 60.0).n_samples == len(poses)


@pytest.mark.slow
def test_a_tiny_budget_on_a_big_scene_is_held(builtin_scene):
    built = builtin_scene("hall")                    # 240k Gaussians
    cfg = FociConfig().updated({"planning.time_budget": 0.3})
    planner = Planner(built.scene, cfg)
    planner.plan(built.start, built.goal)            # builds the solver (not interruptible)
    for _ in range(2):
        r = planner.plan(built.start, built.goal)
        assert r.total_time_s <= cfg.planning.time_budget + 0.2, (r.total_time_s, r.code, r.message)
        assert r.success or r.code == ResultCode.TIMEOUT, r.message
