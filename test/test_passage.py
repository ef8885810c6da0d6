"""Narrow passages: the (x, y, yaw) guess of foci_ros.passage and the planner's use of it.

The scenes are rooms of flat surface Gaussians (2-sigma discs touching the faces of boxes); the
body is the default ANYmal box, 1.0 m x 0.5 m.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from foci_ros.check import ClearanceChecker, densify
from foci_ros.config import FociConfig
from foci_ros.geometry import wrap_angle
from foci_ros.guess import GuessError, OccupancyGrid, plan_path
from foci_ros.passage import (PassageGrid, bottleneck, clearance_along, configuration_space, corridor_path,
                              fit_turning, footprint_kernel, grid_clearance, lattice_path, local_half_width,
                              passage_occupancy, turning_length)
from foci_ros.planner import Planner
from foci_ros.splat import GaussianScene
from foci_ros.tools import bench_passage
from foci_ros.result_codes import ResultCode

H = 0.55
BOX = np.array([1.0, 0.5, 0.3])


def passage_scene(width: float, centre: float) -> GaussianScene:
    """A 6 x 4 m room split at x = 0 by a 1.5 m block with one passage of ``width`` metres at
    y = ``centre`` (:func:`foci_ros.tools.bench_passage.passage_scene`)."""
    return bench_passage.passage_scene(width, centre, 1.5)[0]


# a passage 0.7 m wide: the body fits along it (0.1 m each side) but not across (1.0 m long); at
# y = 0.1 the default 0.2 m A* grid, inflated by 0.25 + 0.1 m, has no cell through it
CENTRE = 0.1
START = np.array([-2.0, CENTRE, H, math.pi / 2])     # yaw along the block: must turn to enter
GOAL = np.array([2.0, CENTRE, H, math.pi / 2])


@pytest.fixture(scope="module")
def wide_enough():
    # the body fits with ~0.08 m each side at the passage's centre line: these tests are about
    # the passage search, not the margin (check.min_clearance 0.05 leaves a 3 cm corridor)
    return Planner(passage_scene(0.7, CENTRE), FociConfig().updated({"check.min_clearance": 0.02}))


# ------------------------------------------------------------------------------- primitives
def test_footprint_kernel_is_the_rotated_rectangle():
    v = 0.05
    k0 = footprint_kernel(0.0, v, BOX, np.zeros(3))
    r = k0.shape[0] // 2
    # yaw 0: offsets within +-0.5 m in x and +-0.25 m in y
    assert k0[r + 10, r] and not k0[r + 11, r] and k0[r, r + 5] and not k0[r, r + 6]
    k90 = footprint_kernel(math.pi / 2, v, BOX, np.zeros(3))
    np.testing.assert_array_equal(k90, k0.T)
    # an offset box is reflected: an obstacle ahead of the base blocks a box shifted forward
    ko = footprint_kernel(0.0, v, BOX, np.array([0.3, 0.0, 0.0]))
    ro = ko.shape[0] // 2
    assert ko[ro - 16, ro] and not ko[ro + 16, ro] and not ko[ro - 17, ro] and ko[ro + 4, ro]


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_configuration_space_matches_a_brute_force_reference():
    rng = np.random.default_rng(3)
    occ = rng.random((40, 30)) < 0.01
    grid = PassageGrid(origin=np.array([-1.0, 2.0]), voxel=0.05, occupied=occ)
    n_yaw = 8
    cs = configuration_space(grid, n_yaw, BOX, np.zeros(3))
    obst = grid.centres(np.argwhere(occ))
    for k in range(n_yaw):
        yaw = 2 * math.pi * k / n_yaw
        c, s = math.cos(yaw), math.sin(yaw)
        for i, j in rng.integers(0, [40, 30], size=(150, 2)):
            d = obst - grid.centres(np.array([[i, j]]))[0]
            bx, by = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
            inside = bool(np.any((np.abs(bx) <= 0.5 + 1e-9) & (np.abs(by) <= 0.25 + 1e-9)))
            assert cs[k, i, j] == inside, (k, i, j)


def corridor_grid(width: float, voxel: float = 0.05) -> PassageGrid:
    """A 4 x 3 m window with two walls along x leaving a gap of ``width`` metres (surfaces at
    y = 1.5 +- width / 2) between x = 1.5 and 2.5, open elsewhere."""
    occ = np.zeros((80, 60), dtype=bool)
    g = PassageGrid(origin=np.zeros(2), voxel=voxel, occupied=occ)
    c = g.centres(np.argwhere(np.ones_like(occ)))
    wall = (c[:, 0] > 1.5) & (c[:, 0] < 2.5) & (np.abs(c[:, 1] - 1.5) > width / 2)
    occ[tuple(np.argwhere(np.ones_like(occ))[wall].T)] = True
    return g


@pytest.mark.parametrize("width", [0.4, 0.6, 0.9])
def test_bottleneck_is_the_gap(width):
    g = corridor_grid(width)
    b = bottleneck(g, np.array([0.3, 1.5]), np.array([3.7, 1.5]))
    assert b.connected
    assert 1.5 <= b.xy[0] <= 2.5 and abs(b.xy[1] - 1.5) <= 0.1
    assert abs(local_half_width(g, b.xy) - width / 2) <= 0.5 * g.voxel + 1e-9
    # the cell-centre clearance it bisects on is within a cell of it
    assert abs(b.half_width - width / 2) <= g.voxel + 1e-9


def test_bottleneck_of_separate_regions():
    g = corridor_grid(0.0)
    g.occupied[30:50, :] = True                # a wall across the whole window
    b = bottleneck(g, np.array([0.3, 1.5]), np.array([3.7, 1.5]))
    assert not b.connected and b.half_width == 0.0


def test_searches_keep_the_body_free():
    g = corridor_grid(0.7)
    free = ~configuration_space(g, 32, BOX, np.zeros(3))
    start, goal = np.array([0.6, 1.5, math.pi / 2]), np.array([3.4, 1.5, -math.pi / 2])
    for search in (corridor_path, lattice_path):
        path = search(free, g, start, goal)
        assert path is not None
        np.testing.assert_allclose(path[0], start)
        np.testing.assert_allclose(path[-1, :2], goal[:2])
        assert abs(wrap_angle(path[-1, 2] - goal[2])) < 1e-9
        # every pose between the vertices lies in free lattice nodes (both neighbouring yaws)
        t = np.linspace(0, 1, 30)[:, None]
        dense = np.vstack([a + t * (b - a) for a, b in zip(path[1:-2], path[2:-1])])
        cells = g.cell_of(dense[:, :2])
        k = np.floor(dense[:, 2] / (2 * math.pi / 32)).astype(int)
        assert free[k % 32, cells[:, 0], cells[:, 1]].all() and free[(k + 1) % 32, cells[:, 0], cells[:, 1]].all()
        # inside the gap the body is along it
        gap = (dense[:, 0] > 1.6) & (dense[:, 0] < 2.4)
        assert gap.any() and np.all(np.abs(np.sin(dense[gap, 2])) < math.sin(math.radians(13)))


def test_no_search_passes_a_gap_narrower_than_the_body():
    g = corridor_grid(0.45)
    free = ~configuration_space(g, 32, BOX, np.zeros(3))
    start, goal = np.array([0.6, 1.5, 0.0]), np.array([3.4, 1.5, 0.0])
    assert corridor_path(free, g, start, goal) is None
    assert lattice_path(free, g, start, goal) is None


@pytest.mark.slow
def test_passage_occupancy_is_the_column_test():
    sc = passage_scene(0.7, CENTRE)
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    g = passage_occupancy(sc.means, sc.covariances, np.ones(len(sc), bool), lo=lo, hi=hi, voxel=0.05,
                          z_band=(0.35, 0.75), sigma_extent=2.0)
    c = g.centres(np.argwhere(np.ones(g.shape, bool))).reshape(g.shape + (2,))
    interior = (np.abs(c[..., 0]) < 0.6) & (np.abs(c[..., 1] - CENTRE) > 0.5)   # inside the block
    in_passage = (np.abs(c[..., 0]) < 0.7) & (np.abs(c[..., 1] - CENTRE) < 0.3)
    # surfaces only: the block's faces are occupied, the passage is not
    assert g.occupied[in_passage].sum() == 0
    faces = (np.abs(np.abs(c[..., 1] - CENTRE) - 0.375) < 0.03) & (np.abs(c[..., 0]) < 0.7)
    assert g.occupied[faces].all()
    assert interior.any() and not g.occupied[interior].any()


def test_turning_fit_gives_turns_their_time():
    # a turn in place by pi/2, then a 1 m walk: the turn takes progress in proportion to m * angle
    path = np.array([[0, 0, H], [0, 0, H], [1, 0, H]], dtype=float)
    yaw = np.array([math.pi / 2, 0.0, 0.0])
    m = 1.0
    assert turning_length(path, yaw, m) == pytest.approx(1.0 + math.pi / 2)
    start = np.r_[path[0], yaw[0]]
    end = np.r_[path[-1], yaw[-1]]
    c = fit_turning(path, yaw, 14, start, end, np.zeros(4), m)
    from foci_ros import spline
    s = np.linspace(0, 11, 400)
    pose = spline.evaluate(c, s, 0)
    np.testing.assert_allclose(pose[0], start, atol=1e-9)
    np.testing.assert_allclose(pose[-1], end, atol=1e-9)
    np.testing.assert_allclose(pose[:, 2], H, atol=1e-9)
    # by the turn's share of the progress the yaw is nearly done, the position barely moved
    share = (math.pi / 2) / (1.0 + math.pi / 2)
    at = int(share * 399)
    assert pose[at, 3] < 0.35 and pose[at, 0] < 0.2
    assert pose[int(0.2 * 399), 3] < math.pi / 2 - 0.5 and pose[int(0.2 * 399), 0] < 0.05


def test_clearance_along_a_grid_path():
    means = np.array([[1.0, 1.0, H]])
    grid = OccupancyGrid(origin=np.array([0.0, 0.0, 0.3]), voxel_size=0.1,
                         occupied=np.zeros((20, 20), bool), blocked=np.zeros((20, 20), bool),
                         inflation_radius=0.0, planar_height=H, z_band=(0.3, 0.8))
    grid.occupied[10, 10] = True
    dist = grid_clearance(grid)
    path = np.array([[0.15, 1.05, H], [0.55, 1.05, H]])
    assert clearance_along(grid, dist, path) == pytest.approx(0.5 - 0.05)
    assert means.shape == (1, 3)


# ------------------------------------------------------------------------------- the planner
def test_the_grid_rules_the_passage_out_and_only_a_turned_body_fits(wide_enough):
    p = wide_enough
    with pytest.raises(GuessError) as exc:
        plan_path(p.world.grid, START[:3], GOAL[:3], occupied_radius=p.robot.circumradius_xy)
    assert exc.value.code == ResultCode.NO_VALID_PATH
    sideways = p.world.check(np.array([[0.0, CENTRE, H, math.pi / 2]]))
    along = p.world.check(np.array([[0.0, CENTRE, H, 0.0]]))
    assert not sideways.collision_free and along.collision_free and along.min_clearance_m > 0.08


@pytest.mark.parametrize("turning", [False, True])
def test_passage_guesses_are_turned_along_the_passage(wide_enough, turning):
    p = wide_enough
    cleared = np.zeros(0, dtype=np.int64)
    if turning:
        path, yaw = p._passage_guess(START, GOAL, cleared, turning=True)
        assert p.guess_kind == "passage_turning" and p.guess_yaw_metric == 1.0
    else:
        path, yaw = p.guess_path(START, GOAL, cleared)      # the grid has none: the passage search
        assert p.guess_kind == "passage" and p.guess_yaw_metric == 0.0
    assert "passage search" in p.guess_note
    np.testing.assert_allclose(path[0], START[:3])
    np.testing.assert_allclose(path[-1], GOAL[:3])
    assert yaw[0] == START[3] and abs(wrap_angle(yaw[-1] - GOAL[3])) < 1e-9
    inside = np.abs(path[:, 0]) < 0.75
    assert inside.sum() > 5 and np.all(np.abs(np.sin(yaw[inside])) < math.sin(math.radians(13)))
    rep = p.world.check(densify(np.c_[path, yaw], 0.02))
    if turning:   # the search's own yaws: the body fits, to a grid cell
        assert rep.min_clearance_m > -0.03
        # it has turned before it enters: with its front 0.2 m in, the body is along the passage
        face = np.abs(path[:, 0] + 0.75 + 0.3) < 0.05
        assert face.any() and np.all(np.abs(np.sin(yaw[face])) < math.sin(math.radians(13)))


@pytest.mark.slow
def test_plan_through_a_passage_the_body_passes_only_turned(wide_enough):
    p = wide_enough
    r = p.plan(START, GOAL)
    assert r.success, r.message
    assert "passage search" in r.message
    # a fresh checker on the published poses
    fresh = ClearanceChecker(p.scene, p.robot, sigma_extent=2.0, min_opacity=0.1)
    rep = fresh.check(densify(r.poses[:, 1:5], 0.02))
    assert rep.collision_free, rep.min_clearance_m
    inside = np.abs(r.poses[:, 1]) < 0.75
    assert inside.any() and np.all(np.abs(np.sin(r.poses[inside, 4])) < math.sin(math.radians(12)))
    assert abs(wrap_angle(r.poses[-1, 4] - GOAL[3])) < 0.06


@pytest.mark.slow
def test_a_passage_narrower_than_the_body_says_where_and_how_wide():
    p = Planner(passage_scene(0.45, CENTRE), FociConfig())
    r = p.plan(START, GOAL)
    assert not r.success and r.code == ResultCode.NO_VALID_PATH
    m = re.search(r"narrowest free half-width ([0-9.]+) m at \(([-0-9.]+), ([-0-9.]+)\) < body half-width "
                  r"0\.25 m", r.message)
    assert m, r.message
    width, x, y = (float(v) for v in m.groups())
    assert abs(width - 0.225) <= 0.03
    assert abs(x) <= 0.8 and abs(y - CENTRE) <= 0.15


def test_passage_search_off_keeps_the_grid_answer():
    cfg = FociConfig()
    cfg.guess.passage = False
    p = Planner(passage_scene(0.7, CENTRE), cfg)
    with pytest.raises(GuessError) as exc:
        p.guess_path(START, GOAL, np.zeros(0, dtype=np.int64))
    assert "not connected through free cells" in str(exc.value)


def test_world_obstacles_with_a_layer_and_cleared_gaussians(wide_enough):
    w = wide_enough.world
    n = w.n_static
    means, covs, use = w.obstacles(np.array([0, 5]))
    assert means.shape == (n, 3) and covs.shape == (n, 3, 3) and use.shape == (n,)
    assert not use[0] and not use[5] and use[1:5].all()
    w.set_layer("box", np.array([[0.0, 1.0, H]]), np.eye(3)[None] * 0.01, np.array([0.9]))
    try:
        means, covs, use = w.obstacles(np.array([n]))
        assert means.shape == (n + 1, 3) and not use[n]
        np.testing.assert_allclose(means[n], [0.0, 1.0, H])
    finally:
        w.remove_layer("box")


@pytest.mark.slow
def test_retry_after_a_narrow_grid_guess_turns_and_an_open_one_does_not():
    # at y = 0 the grid's cells happen to fall so that one passes: the A* guess exists
    p = Planner(passage_scene(0.7, 0.0), FociConfig())
    start, goal = np.r_[START[:1], 0.0, START[2:]], np.r_[GOAL[:1], 0.0, GOAL[2:]]
    cleared = np.zeros(0, dtype=np.int64)
    path, yaw = p.guess_path(start, goal, cleared)
    assert p.guess_kind == "astar"
    retry = p._passage_retry(start, goal, cleared, np.zeros(4), path)
    assert retry is not None and p.guess_kind == "passage_turning"
    new_path, new_yaw, (goal_u, length, n_control, n_samples, duration, control) = retry
    assert control.shape == (n_control, 4) and length > np.sum(np.linalg.norm(np.diff(new_path, axis=0), axis=1))
    assert p._limit_ratio(control, duration, 50.0) <= 0.98       # slowed to the limits
    # a guess along the open room keeps its own retry (more control points, heavier weight)
    a, b = np.array([-2.5, -1.5, H, 0.0]), np.array([-1.0, -1.5, H, 0.0])
    path, _ = p.guess_path(a, b, cleared)
    assert p.guess_kind == "astar" and p._passage_retry(a, b, cleared, np.zeros(4), path) is None


@pytest.mark.slow
def test_a_turning_guess_that_passes_the_check_is_the_plan(wide_enough):
    from foci_ros.planner import PlanResult
    p = wide_enough
    cleared = np.zeros(0, dtype=np.int64)
    a, b = np.array([-2.2, -1.0, H, 0.0]), np.array([-1.4, 1.0, H, math.pi / 2])   # open floor
    path, yaw = p._passage_guess(a, b, cleared, turning=True)
    goal_u, _, _, _, duration, control = p._fitted_guess(path, yaw, a, b, np.zeros(4))
    failed = PlanResult(False, ResultCode.NO_VALID_PATH, "clearance -0.1 m", a, b)
    r = p._guess_as_plan(control, a, b, duration, np.zeros(4), cleared, failed)
    assert r.success and r.collision_free and r.limits_ok and "passage guess itself" in r.message
    # a guess through the block fails the same judge: the failure stands
    bad = control.copy()
    bad[3:-3, :2] = [0.0, 1.2]
    assert p._guess_as_plan(bad, a, b, duration, np.zeros(4), cleared, failed) is failed


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_the_passage_search_stays_over_mapped_ground():
    # the passage scene's floor cut at x = 1: the room beyond the block is unknown space
    scene = passage_scene(0.7, CENTRE)
    cut = ~((scene.means[:, 2] < 0.0) & (scene.means[:, 0] > 1.0))
    p = Planner(scene.subset(cut), FociConfig())
    with pytest.raises(GuessError) as exc:
        p._passage_guess(START, GOAL, np.zeros(0, dtype=np.int64))
    assert "over mapped ground" in str(exc.value)
    cfg = FociConfig()
    cfg.guess.unmapped = "free"
    q = Planner(scene.subset(cut), cfg)
    path, _ = q._passage_guess(START, GOAL, np.zeros(0, dtype=np.int64))
    assert path[-1, 0] == GOAL[0]


@pytest.mark.slow
def test_a_margin_that_does_not_fit_the_passage_is_said_not_hidden():
    """The 0.7 m passage leaves the body ~0.08 m a side at its centre line: a 0.12 m margin
    cannot be kept there. With check.narrow_min_clearance 0 the best trajectory that passes
    every other check is the plan, collision-free by a fresh checker, and its answer says the
    margin did not fit; with narrow_min_clearance = min_clearance there is no plan."""
    cfg = FociConfig().updated({"check.min_clearance": 0.12, "check.narrow_min_clearance": 0.0})
    p = Planner(passage_scene(0.7, CENTRE), cfg)
    r = p.plan(START, GOAL)
    assert r.success and r.code == ResultCode.NONE, r.message
    assert "margin (check.min_clearance) does not fit here" in r.message and 0.0 <= r.min_clearance_m < 0.12
    fresh = ClearanceChecker(p.scene, p.robot, sigma_extent=2.0, min_opacity=0.1)
    assert fresh.check(densify(r.poses[:, 1:5], 0.02)).collision_free
    strict = Planner(passage_scene(0.7, CENTRE), cfg.updated({"check.narrow_min_clearance": 0.12}))
    r2 = strict.plan(START, GOAL)
    assert not r2.success and r2.code in (ResultCode.NO_VALID_PATH, ResultCode.TIMEOUT), r2.message
