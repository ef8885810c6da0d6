"""Terrain: the walkable surface of a capture is no obstacle, however large its Gaussians; what
rises above the ground into the body band stays one (for the cost, the A* grid and the check)."""
import math

import numpy as np
import pytest

from foci_ros.config import FociConfig
from foci_ros.guess import plan_path
from foci_ros.robot import load_robot
from foci_ros.splat import GaussianScene
from foci_ros.terrain import HeightMap, classify_terrain, ground_candidates, shape_of, surface_height_map
from foci_ros.world import World


def _quat(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]


def _floor_and_box(seed=0):
    """A floor of big flat Gaussians (sigma 0.4-0.9 m, normal up to 25 deg off up, means at z in
    [-0.3, 0]) whose 2-sigma ellipsoids reach into the body band, under a box obstacle (0.6 m
    cube standing on the floor at x = 2, faces of small flat Gaussians, the bottom row's
    ellipsoids reaching below the ground). Returns (scene, floor mask, box mask)."""
    rng = np.random.default_rng(seed)
    fx, fy = np.meshgrid(np.arange(-2.0, 5.01, 0.6), np.arange(-2.0, 2.01, 0.6))
    n_f = fx.size
    floor_m = np.column_stack([fx.ravel(), fy.ravel(), rng.uniform(-0.3, 0.0, n_f)])
    floor_s = np.column_stack([rng.uniform(0.4, 0.9, n_f), rng.uniform(0.3, 0.6, n_f), np.full(n_f, 0.005)])
    tilt = rng.uniform(5.0, 25.0, n_f)
    floor_q = np.array([_quat([math.cos(a), math.sin(a), 0.0], math.radians(t))
                        for a, t in zip(rng.uniform(0, 2 * math.pi, n_f), tilt)])
    box_m, box_q = [], []
    g = np.arange(-0.3, 0.301, 0.05)
    for sign in (-1.0, 1.0):
        for a, b in np.array(np.meshgrid(g, np.arange(0.0, 0.601, 0.05))).reshape(2, -1).T:
            box_m.append([2.0 + sign * 0.3, a, b])        # faces normal to x
            box_q.append(_quat([0, 1, 0], math.pi / 2))
            box_m.append([2.0 + a, sign * 0.3, b])        # faces normal to y
            box_q.append(_quat([1, 0, 0], math.pi / 2))
    box_m = np.array(box_m)
    box_s = np.tile([0.03, 0.03, 0.003], (len(box_m), 1))
    means = np.vstack([floor_m, box_m])
    scene = GaussianScene(means, np.vstack([floor_s, box_s]), np.vstack([floor_q, np.array(box_q)]),
                          np.full(len(means), 0.9), name="floor_box")
    floor = np.r_[np.ones(n_f, bool), np.zeros(len(box_m), bool)]
    return scene, floor, ~floor


@pytest.fixture(scope="module")
def floor_box():
    scene, floor, box = _floor_and_box()
    cfg = FociConfig()
    return scene, floor, box, World(scene, load_robot(cfg.robot.model_file), cfg)


def test_the_floor_goes_and_the_box_stays(floor_box):
    scene, floor, box, world = floor_box
    # the premise: the floor's ellipsoids reach into the body band (0.40-0.70 m), i.e. without
    # the classification they are walls
    top = scene.means[:, 2] + 2.0 * np.sqrt(scene.covariances[:, 2, 2])
    assert np.sum(floor & (top > world.body_band[0])) >= 5
    assert world.terrain_mask[floor].all()
    # of the box only the bottom rows are terrain: at the ground, their ellipsoids far below the
    # body (the legs step over them; the cost leaves them out by collision.step_height anyway)
    low_box = box & world.terrain_mask
    assert low_box.any() and np.all(scene.means[low_box, 2] <= 0.05) and np.all(top[low_box] < 0.2)
    assert not world.terrain_mask[box & (scene.means[:, 2] > 0.05)].any()
    # the cost, the A* grid and the check see the box only
    assert not world.field_mask[floor].any() and world.field_mask[box].sum() > 100
    assert set(world.checker.index.tolist()) <= set(np.flatnonzero(box).tolist())
    # a pose above the floor, 0.5 m beside the box: free (the floor is no wall), and the check
    # names a box Gaussian as the nearest
    rep = world.check(np.array([[2.0, 1.1, 0.55, 0.0]]))
    assert rep.collision_free and box[rep.worst_gaussian]
    # a path along y = 0 through the box is blocked by it and only by it
    grid = world.grid
    occ_x = grid.origin[0] + (np.argwhere(grid.occupied)[:, 0] + 0.5) * grid.voxel_size
    assert len(occ_x) and np.all(np.abs(occ_x - 2.0) < 0.6)
    path = plan_path(grid, np.array([0.0, 0.0, 0.55]), np.array([4.0, 0.0, 0.55]))
    assert np.abs(path[:, 1]).max() > 0.5                   # around the box


def test_without_terrain_the_floor_is_a_wall(floor_box):
    scene, floor, _, _ = floor_box
    cfg = FociConfig().updated({"scene.terrain": False})
    world = World(scene, load_robot(cfg.robot.model_file), cfg)
    assert not world.terrain_mask.any()
    rep = world.check(np.array([[2.0, 1.1, 0.55, 0.0]]))
    assert not rep.collision_free and floor[rep.worst_gaussian]


def test_what_rises_from_the_ground_into_the_body_band_stays_an_obstacle():
    # next to flat ground: a vertical plate standing on the ground (mean at z = 0, normal
    # horizontal) reaching 0.6 m up, and a needle below the ground pointing up into the band
    flat = [[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [1.2, 0.0, -0.1]]
    means = np.array(flat + [[0.6, 1.0, 0.0], [1.2, 1.0, -0.2]])
    scales = np.array([[0.5, 0.5, 0.005]] * 3 + [[0.3, 0.3, 0.003], [0.003, 0.003, 0.35]])
    rots = np.array([[1.0, 0, 0, 0]] * 3 + [_quat([1, 0, 0], math.pi / 2), [1.0, 0, 0, 0]])
    scene = GaussianScene(means, scales, rots, np.full(5, 0.9))
    surface = HeightMap.plane()
    terrain = classify_terrain(scene.means, scene.covariances, surface, flatness=0.3, max_tilt_deg=45.0,
                               tolerance=0.05, body_bottom=0.40, sigma_extent=2.0)
    np.testing.assert_array_equal(terrain, [True, True, True, False, False])
    # a blob whose ellipsoid stays below the body is ground too, whatever its shape; above the
    # surface (by more than the tolerance) it is not
    blob = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.15]])
    cov = np.tile(np.diag([0.2, 0.05, 0.1]) ** 2, (2, 1, 1))
    np.testing.assert_array_equal(classify_terrain(blob, cov, surface, flatness=0.3, max_tilt_deg=45.0,
                                                   tolerance=0.05, body_bottom=0.40), [True, False])
    np.testing.assert_array_equal(classify_terrain(blob, cov, surface, flatness=0.3, max_tilt_deg=45.0,
                                                   tolerance=0.05), [False, False])


def test_the_surface_follows_uneven_ground():
    # ground at z = 0 for x < 2 and a 0.15 m step up beyond: flat up-facing Gaussians on both
    rng = np.random.default_rng(1)
    xy = rng.uniform([0.0, 0.0], [4.0, 2.0], (400, 2))
    z = np.where(xy[:, 0] < 2.0, 0.0, 0.15) + rng.normal(0, 0.01, 400)
    means = np.c_[xy, z]
    covs = np.tile(np.diag([0.1, 0.1, 0.002]) ** 2, (400, 1, 1))
    cand = ground_candidates(means, covs, np.full(400, 0.9), min_opacity=0.3, flatness=0.3,
                             max_tilt_deg=45.0, max_offset=0.2)
    assert cand.all()
    hm = surface_height_map(means, cand, cell=1.0, min_count=5)
    h = hm.height_at(np.array([[0.5, 1.0], [1.5, 1.0], [2.5, 1.0], [3.5, 1.0], [10.0, 1.0]]))
    np.testing.assert_allclose(h, [0.0, 0.0, 0.15, 0.15, 0.15], atol=0.01)
    # the median of each column: a flat Gaussian 0.1 m above the upper ground is terrain there,
    # not 0.1 m above the lower one
    probe = np.array([[3.0, 1.0, 0.22], [1.0, 1.0, 0.1]])
    t = classify_terrain(probe, covs[:2], hm, flatness=0.3, max_tilt_deg=45.0, tolerance=0.08)
    np.testing.assert_array_equal(t, [True, False])
    # no candidates: the plane z = 0
    assert surface_height_map(means, np.zeros(400, bool), cell=1.0, min_count=5).height_at(xy[:3]).tolist() == [0, 0, 0]


def test_shape_of_gives_sorted_sigmas_and_the_normal():
    q = _quat([1, 0, 0], math.radians(30))
    sc = GaussianScene(np.zeros((1, 3)), np.array([[0.5, 0.2, 0.01]]), q[None], np.ones(1))
    sig, n = shape_of(sc.covariances)
    np.testing.assert_allclose(sig[0], [0.01, 0.2, 0.5], rtol=1e-5)
    assert math.degrees(math.acos(abs(n[0, 2]))) == pytest.approx(30.0, abs=1e-3)


def test_layers_are_classified_with_the_static_surface(floor_box):
    scene, floor, box, world = floor_box
    f = np.flatnonzero(floor)[:3]
    try:
        world.set_layer("ground", scene.means[f].astype(np.float64), scene.covariances[f].astype(np.float64),
                        np.full(3, 0.9))
        assert world.cost.layer is None                       # none of them is in the cost
        assert world._layer_checker is None                   # nor in the check
        np.testing.assert_array_equal(world.grid.occupied, world.static_grid.occupied)
    finally:
        world.remove_layer("ground")


def test_terrain_is_mapped_ground_for_the_unmapped_test(floor_box):
    """Terrain is no obstacle, but it is the floor: with ``guess.unmapped: blocked`` the cells
    over the terrain floor stay free (a floor made only of terrain Gaussians once blocked the
    whole grid), and the cells beyond the floor's reach stay blocked."""
    scene, floor, _, world = floor_box
    assert world.config.guess.unmapped == "blocked" and world.terrain_mask[floor].all()
    grid = world.static_grid
    assert grid.unmapped is not None
    xy = np.array([[0.0, 0.0], [-1.0, 1.0], [4.0, -1.0]])                    # over the floor
    ij = np.floor((xy - grid.origin[:2]) / grid.voxel_size).astype(int)
    assert not grid.unmapped[tuple(ij.T)].any()
    assert world.ground()[0][floor].all() and (world.ground()[1][floor] > 0).all() and not world.obstacles()[2][floor].any()
    far = world.config.guess.ground_radius + 0.7                             # beyond every floor mean
    out = np.array([[-2.0 - far, 0.0], [5.0 + far, 0.0]])
    ij = np.floor((out - grid.origin[:2]) / grid.voxel_size).astype(int)
    inside = np.all((ij >= 0) & (ij < np.array(grid.unmapped.shape)), axis=1)
    assert grid.unmapped[tuple(ij[inside].T)].all()
