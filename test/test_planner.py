"""End-to-end planning on the built-in scenes: the acceptance criteria of the core."""
import math

import numpy as np
import pytest

from foci_ros import scenes
from foci_ros.check import densify
from foci_ros.config import FociConfig
from foci_ros.planner import Planner, wrap_angle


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
    slack = 1.02
    assert np.linalg.norm(dense["vel"][:, :2], axis=1).max() <= lim.max_velocity * slack
    assert np.linalg.norm(dense["acc"][:, :2], axis=1).max() <= lim.max_acceleration * slack
    assert np.abs(dense["vel"][:, 3]).max() <= lim.max_yaw_rate * slack
    assert np.abs(dense["acc"][:, 3]).max() <= lim.max_yaw_acceleration * slack
    np.testing.assert_allclose(dense["pose"][:, 2], planner.config.robot.planning_height, atol=1e-9)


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


def test_corridor_with_yaw_frozen_is_not_collision_free(corridor):
    built, _ = corridor
    cfg = FociConfig()
    cfg.collision.freeze_yaw = True
    cfg.planning.max_attempts = 1
    planner = Planner(built.scene, cfg)
    r = planner.plan(built.start, built.goal)
    rep = independent_check(planner, r)
    assert not rep.collision_free and not r.success
    assert r.code == "NO_VALID_PATH"
    assert np.ptp(r.poses[:, 4]) < 1e-6  # yaw really frozen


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
    r = planner.plan(np.array(start, float), np.array(goal, float))
    assert not r.success and r.code == code, (r.code, r.message)
    assert len(r.poses) == 0


def test_start_equal_to_goal_is_a_trivial_success(corridor):
    built, planner = corridor
    r = planner.plan(built.start, built.start.copy())
    assert r.success and len(r.poses) == 1 and r.collision_free


def test_turn_in_place(corridor):
    built, planner = corridor
    goal = built.start.copy()
    goal[3] += 1.0
    r = planner.plan(built.start, goal)
    assert r.success, r.message
    assert np.linalg.norm(r.poses[:, 1:3] - built.start[:2], axis=1).max() < 0.3
    assert abs(wrap_angle(r.poses[-1, 4] - goal[3])) < 0.15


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
        assert r.code in ("NO_VALID_PATH", "TIMEOUT") and "clearance" in r.message
