"""Full plans from a moving start: the guess respects the start state (a braking prefix along
the velocity, then A*), and plans from fast starts heading away from the goal succeed."""
import math

import numpy as np
import pytest

from foci_ros.config import FociConfig
from foci_ros.planner import Planner
from moving_starts import sample_starts


@pytest.fixture(scope="module")
def corridor(builtin_scene):
    built = builtin_scene("corridor")
    return built, Planner(built.scene, FociConfig())


def test_the_guess_brakes_along_the_velocity_before_turning_to_the_goal(corridor):
    built, planner = corridor
    start = np.array([-1.5, 0.0, 0.55, -math.pi / 2])   # the scene's start, turned to face -y
    goal = np.asarray(built.goal, dtype=float)          # at +x: the velocity is 90 deg away
    v = np.array([0.0, -0.9, 0.0, 0.0])
    cleared, _ = planner.start_footprint(start)
    path, yaw = planner.guess_path(start, goal, cleared, v)
    a = planner.config.trajectory.speed_ratio * planner.config.limits.max_acceleration
    brake = 0.81 / (2 * a)
    seg = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    on_prefix = arc <= brake - 1e-9
    # the first metre-ish runs straight down -y from the start, holding the start yaw
    np.testing.assert_allclose(path[on_prefix, 0], start[0], atol=1e-9)
    assert np.all(np.diff(path[on_prefix, 1]) < 0)
    np.testing.assert_allclose(yaw[on_prefix], start[3], atol=1e-9)
    k = int(on_prefix.sum())
    assert abs(path[k, 1] - (start[1] - brake)) < 0.06  # the A* part starts where it is at rest
    np.testing.assert_allclose(path[-1], goal[:3])
    # standing: the plain A* guess, unchanged
    plain, plain_yaw = planner.guess_path(start, goal, cleared)
    p0, y0 = planner.guess_path(start, goal, cleared, np.zeros(4))
    np.testing.assert_array_equal(p0, plain)
    np.testing.assert_array_equal(y0, plain_yaw)
    assert np.linalg.norm(plain[3, :2] - start[:2]) > 0 and plain[3, 1] > path[3, 1]  # it differs


def test_the_braking_prefix_stops_before_a_wall(corridor):
    _, planner = corridor
    lo, hi = planner.bounds
    # facing the outer wall at -y, 0.5 m away, at the speed limit
    start = np.array([-1.5, lo[1] + 0.95, 0.55, -math.pi / 2])
    cleared, why = planner.start_footprint(start)
    assert cleared is not None, why
    prefix = planner._braking_prefix(start, np.array([0.0, -1.0, 0.0, 0.0]), cleared)
    full = 1.0 / (2 * planner.config.trajectory.speed_ratio * planner.config.limits.max_acceleration)
    assert prefix is not None and np.linalg.norm(prefix[-1, :2] - start[:2]) < full - 0.1
    assert planner.world.check(prefix, ignore=cleared,
                               ignore_distance=planner.config.check.footprint_distance).collision_free


@pytest.mark.slow
def test_fast_starts_heading_away_from_the_goal_are_planned(corridor):
    """Eight of the measured starts (test/moving_starts.py; the whole set is in the report):
    0.5 - 1.0 m/s, heading 90 - 180 degrees away from the goal, room ahead to brake."""
    built, planner = corridor
    goal = np.asarray(built.goal, dtype=float)
    starts = sample_starts(planner, goal, 8, seed=3)
    assert len(starts) == 8
    failed = []
    for start, vel in starts:
        r = planner.plan(start, goal, start_velocity=vel)
        if not r.success:
            failed.append((start.round(2).tolist(), vel.round(2).tolist(), r.code, r.message))
            continue
        # the plan leaves at the robot's velocity (the start state is a hard constraint)
        assert r.start_speed_mps == pytest.approx(np.linalg.norm(vel[:2]), abs=0.02)
    assert not failed, failed
