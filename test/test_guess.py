"""Tests of the voxel-grid initial guess (foci_ros.guess)."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from foci_ros.guess import (GridTooLargeError, GuessError, OccupancyGrid, build_occupancy,
                            path_length, path_yaw, plan_path, resample_polyline)
from foci_ros.result_codes import ResultCode

H = 0.55            # planning height, metres
Z_BAND = (0.35, 0.75)
VOXEL = 0.1
INFLATE = 0.25      # robot half width


def floor(x0: float, x1: float, y0: float, y1: float, step: float = 0.1) -> np.ndarray:
    """Flat floor Gaussian means at z = 0, (K, 3)."""
    x, y = np.meshgrid(np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step))
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])


def wall(p0, p1, z1: float = 2.0, step: float = 0.02) -> np.ndarray:
    """Means of a vertical wall from p0 to p1 (x, y), z in [0, z1], (K, 3)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(int(np.ceil(np.linalg.norm(p1 - p0) / step)), 1) + 1
    t = np.linspace(0.0, 1.0, n)
    xy = p0 + t[:, None] * (p1 - p0)
    z = np.arange(0.0, z1 + 1e-9, 0.1)
    return np.column_stack([np.repeat(xy, len(z), axis=0), np.tile(z, n)])


def grid2d(means: np.ndarray, **kw) -> OccupancyGrid:
    args = dict(voxel_size=VOXEL, inflation_radius=INFLATE, min_opacity=0.1, planar_height=H,
                z_band=Z_BAND, max_cells=10_000_000)
    args.update(kw)
    return build_occupancy(means, np.ones(len(means)), **args)


def gap_scene(gap: float = 0.8) -> np.ndarray:
    """Cross wall at x = 0 from y = -4 to 4 with a doorway of width ``gap`` centred at y = 0."""
    return np.vstack([floor(-4, 4, -5, 5), wall((0, -4), (0, -gap / 2)), wall((0, gap / 2), (0, 4))])


def assert_never_blocked(grid: OccupancyGrid, path: np.ndarray, step: float = 0.005,
                         skip_start: float = 0.0) -> None:
    """Sample the polyline finely; no sample (beyond ``skip_start`` metres) is in a blocked cell."""
    dense = resample_polyline(path[:, : grid.ndim], step)
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    dense = dense[s >= skip_start]
    cells = np.floor((dense - grid.origin[: grid.ndim]) / grid.voxel_size).astype(int)
    assert np.all(cells >= 0) and np.all(cells < np.asarray(grid.shape))
    assert not grid.blocked[tuple(cells.T)].any()


def test_path_through_doorway():
    grid = grid2d(gap_scene(0.8))
    start, goal = np.array([-2.0, 1.5, H]), np.array([2.0, 1.5, H])   # around the ends is longer
    path = plan_path(grid, start, goal)
    assert path.shape[1] == 3
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    assert np.all(np.linalg.norm(np.diff(path, axis=0), axis=1) <= VOXEL + 1e-9)
    # crosses x = 0 inside the doorway
    i = np.flatnonzero(np.diff(np.sign(path[:, 0])) != 0)
    assert len(i) >= 1
    assert np.all(np.abs(path[i, 1]) < 0.4)
    assert_never_blocked(grid, path)
    # shortcutting removed the staircase: the path is nearly the two straight legs via the door
    legs = np.linalg.norm(start[:2] - [0, 0]) + np.linalg.norm(goal[:2] - [0, 0])
    assert path_length(path) < 1.02 * legs
    assert np.allclose(path[:, 2], H)


def test_doorway_narrower_than_inflation_is_closed():
    # 0.4 m doorway: free width 0.4 - 2 * 0.25 < 0, the only way is around the wall's ends
    grid = grid2d(gap_scene(0.4))
    path = plan_path(grid, [-2.0, 0.0, H], [2.0, 0.0, H])
    assert np.max(np.abs(path[:, 1])) > 4.0
    assert_never_blocked(grid, path)


def test_closed_room_no_valid_path():
    room = np.vstack([floor(-4, 4, -4, 4), wall((-1, -1), (1, -1)), wall((1, -1), (1, 1)),
                      wall((1, 1), (-1, 1)), wall((-1, 1), (-1, -1))])
    grid = grid2d(room)
    with pytest.raises(GuessError) as exc:
        plan_path(grid, [0.0, 0.0, H], [3.0, 3.0, H])
    assert exc.value.code == ResultCode.NO_VALID_PATH
    with pytest.raises(GuessError) as exc:
        plan_path(grid, [3.0, 3.0, H], [0.0, 0.0, H])
    assert exc.value.code == ResultCode.NO_VALID_PATH
    # inside the room is fine
    path = plan_path(grid, [-0.3, -0.3, H], [0.3, 0.3, H])
    assert path_length(path) == pytest.approx(math.hypot(0.6, 0.6))


def test_start_goal_errors():
    grid = grid2d(gap_scene())
    cases = [([0.0, 2.0, H], [2.0, 2.0, H], "START_OCCUPIED"),
             ([-2.0, 2.0, H], [0.0, -2.0, H], "GOAL_OCCUPIED"),
             ([50.0, 0.0, H], [2.0, 2.0, H], "START_OUTSIDE_MAP"),
             ([-2.0, 2.0, H], [2.0, -40.0, H], "GOAL_OUTSIDE_MAP")]
    for start, goal, code in cases:
        with pytest.raises(GuessError) as exc:
            plan_path(grid, start, goal)
        assert exc.value.code == ResultCode[code]
        assert isinstance(exc.value, ValueError)


def test_start_in_inflated_zone_connects():
    grid = grid2d(gap_scene())
    start = np.array([-0.15, 2.0, H])          # 0.15 m from the wall: blocked but not occupied
    assert grid.blocked[grid.cell_of(start)] and not grid.occupied[grid.cell_of(start)]
    path = plan_path(grid, start, [2.0, -2.0, H])
    np.testing.assert_array_equal(path[0], start)
    assert_never_blocked(grid, path, skip_start=0.5)
    # the connecting segment may cross the inflated zone but never an occupied cell
    dense = resample_polyline(path[:, :2], 0.005)
    cells = np.floor((dense - grid.origin[:2]) / VOXEL).astype(int)
    assert not grid.occupied[tuple(cells.T)].any()
    # same near the goal, on the far side of the wall
    path = plan_path(grid, [-2.0, 2.0, H], [0.12, 2.5, H])
    assert path[-1, 0] == 0.12 and np.all(path[-3:, 0] > 0)


def test_detour_length_near_optimal():
    # a 2 m x 2 m box obstacle centred at the origin; the optimal detour hugs the inflated box
    box = np.vstack([floor(-4, 4, -3, 3), wall((-1, -1), (1, -1)), wall((1, -1), (1, 1)),
                     wall((1, 1), (-1, 1)), wall((-1, 1), (-1, -1))])
    grid = grid2d(box)
    path = plan_path(grid, [-3.0, 0.0, H], [3.0, 0.0, H])
    assert_never_blocked(grid, path)
    a = 1.0 + INFLATE                               # half side of the inflated square
    optimal = 2 * math.hypot(3.0 - a, a) + 2 * a    # via its two corners
    length = path_length(path)
    assert abs(length - optimal) / optimal < 0.10, (length, optimal)


def test_floor_does_not_block_2d():
    means = floor(-3, 3, -3, 3)
    grid = grid2d(means)
    assert not grid.occupied.any() and not grid.blocked.any()
    start, goal = np.array([-2.5, -2.0, H]), np.array([2.5, 1.7, H])
    path = plan_path(grid, start, goal)
    assert path_length(path) == pytest.approx(np.linalg.norm(goal - start), abs=1e-9)
    # the same means in 3D: the floor blocks its own layer, but not the plane at H
    g3 = build_occupancy(means, np.ones(len(means)), voxel_size=VOXEL, inflation_radius=INFLATE,
                         planar_height=None, z_band=None, max_cells=10_000_000)
    assert g3.ndim == 3 and g3.occupied.any()


def test_opacity_and_band_filter():
    pillar = wall((0, 0), (0, 0.02))
    means = np.vstack([floor(-2, 2, -2, 2), pillar])
    opac = np.ones(len(means))
    opac[-len(pillar):] = 0.05                      # transparent pillar: ignored
    g = build_occupancy(means, opac, voxel_size=VOXEL, inflation_radius=INFLATE, min_opacity=0.1,
                        planar_height=H, z_band=Z_BAND, max_cells=10**6)
    assert not g.occupied.any()
    g = build_occupancy(means, np.ones(len(means)), voxel_size=VOXEL, inflation_radius=INFLATE,
                        min_opacity=0.1, planar_height=H, z_band=(2.5, 3.0), max_cells=10**6)
    assert not g.occupied.any()                     # the pillar stays below the band
    g = build_occupancy(means, np.ones(len(means)), voxel_size=VOXEL, inflation_radius=INFLATE,
                        min_opacity=0.1, planar_height=H, z_band=Z_BAND, max_cells=10**6)
    assert g.occupied.sum() >= 1
    # inflation: every blocked cell centre is within the radius of an occupied one
    occ = g.cell_centres(np.argwhere(g.occupied))
    blk = g.cell_centres(np.argwhere(g.blocked))
    d = np.min(np.linalg.norm(blk[:, None] - occ[None], axis=2), axis=1)
    assert np.all(d <= INFLATE + 1e-9)
    free = g.cell_centres(np.argwhere(~g.blocked))
    d = np.min(np.linalg.norm(free[:, None] - occ[None], axis=2), axis=1)
    assert np.all(d > INFLATE)


def test_max_cells():
    with pytest.raises(GridTooLargeError) as exc:
        grid2d(gap_scene(), max_cells=1000)
    assert exc.value.code == ResultCode.UNKNOWN and isinstance(exc.value, GuessError)
    assert str(exc.value).startswith("UNKNOWN: grid too large: ")


def test_3d_window():
    # flying robot: a 4 m x 4 m wall at x = 0 with a 1.2 m x 1.2 m window centred at (y, z) = (0, 0)
    yz = np.stack(np.meshgrid(np.arange(-2, 2.001, 0.05), np.arange(-2, 2.001, 0.05)), -1).reshape(-1, 2)
    yz = yz[np.max(np.abs(yz), axis=1) > 0.6]
    means = np.column_stack([np.zeros(len(yz)), yz])
    means = np.vstack([means, [[-2.5, 0, 0], [2.5, 0, 0]]])   # widen the map along x
    grid = build_occupancy(means, np.ones(len(means)), voxel_size=0.2, inflation_radius=0.3,
                           min_opacity=0.1, planar_height=None, z_band=None, max_cells=10**6)
    assert grid.ndim == 3
    start, goal = np.array([-2.0, 0.8, -0.9]), np.array([2.0, -0.7, 1.1])
    path = plan_path(grid, start, goal)
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    i = np.flatnonzero(np.diff(np.sign(path[:, 0])) != 0)
    assert np.all(np.max(np.abs(path[i, 1:]), axis=1) < 0.6)   # through the window
    assert_never_blocked(grid, path)
    with pytest.raises(GuessError) as exc:
        plan_path(grid, [0.0, 1.0, 1.0], goal)
    assert exc.value.code == ResultCode.START_OCCUPIED


def test_path_yaw_blends_and_is_continuous():
    grid = grid2d(gap_scene())
    path = plan_path(grid, [-2.0, 1.5, H], [2.0, 1.5, H])
    for start_yaw, goal_yaw in [(0.0, 0.0), (3.0, -3.0), (-3.1, 1.5), (math.pi, math.pi / 2)]:
        yaw = path_yaw(path, start_yaw, goal_yaw)
        assert yaw.shape == (len(path),)
        assert yaw[0] == start_yaw
        k = (yaw[-1] - goal_yaw) / (2 * math.pi)
        assert abs(k - round(k)) < 1e-12
        assert np.max(np.abs(np.diff(yaw))) < 0.5
    # away from the ends the yaw follows the travel direction
    yaw = path_yaw(path, 0.0, 0.0)
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1))])
    mid = (s > 1.1) & (s < 1.8)                     # first leg, heading to the door
    want = math.atan2(path[len(path) // 2, 1] - 1.5, path[len(path) // 2, 0] + 2.0)
    assert np.allclose(np.cos(yaw[mid] - want), 1.0, atol=1e-3)


def test_path_yaw_straight_and_degenerate():
    path = np.column_stack([np.linspace(0, 5, 51), np.zeros(51), np.full(51, H)])
    np.testing.assert_allclose(path_yaw(path, 0.0, 0.0), 0.0, atol=1e-12)
    yaw = path_yaw(path, 0.0, 2 * math.pi)            # goal unwrapped to 0
    assert yaw[-1] == pytest.approx(0.0)
    yaw = path_yaw(path[::-1], 0.0, math.pi)           # travelling along -x
    assert np.max(np.abs(np.diff(yaw))) < 0.5
    assert abs(math.cos(yaw[25] - math.pi) - 1) < 1e-9
    rev = path_yaw(path[::-1], 0.0, 0.0, allow_reverse=True)   # walk backwards, no turn
    np.testing.assert_allclose(np.cos(rev), 1.0, atol=1e-9)
    # start == goal
    yaw = path_yaw(np.array([[1.0, 1.0, H], [1.0, 1.0, H]]), 0.2, 1.0)
    assert yaw[0] == 0.2 and yaw[-1] == pytest.approx(1.0)


def test_path_length_and_resample():
    p = np.array([[0, 0, 0], [3, 4, 0], [3, 4, 1]], float)
    assert path_length(p) == pytest.approx(6.0)
    assert path_length(p[:1]) == 0.0
    r = resample_polyline(p, 0.3)
    assert np.all(np.linalg.norm(np.diff(r, axis=0), axis=1) <= 0.3 + 1e-12)
    assert path_length(r) == pytest.approx(6.0)
    for v in p:
        assert np.any(np.all(r == v, axis=1))


def test_query_time_large_grid():
    """40 m x 25 m hall at 0.1 m (about 100k cells) with pillars: one query well under a second."""
    rng = np.random.default_rng(0)
    parts = [floor(0, 40, 0, 25, step=0.25), wall((0, 0), (40, 0), step=0.1), wall((40, 0), (40, 25), step=0.1),
             wall((40, 25), (0, 25), step=0.1), wall((0, 25), (0, 0), step=0.1)]
    for cx, cy in rng.uniform([3, 3], [37, 22], size=(60, 2)):
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        ring = np.column_stack([cx + 0.3 * np.cos(ang), cy + 0.3 * np.sin(ang)])
        parts.append(np.column_stack([np.repeat(ring, 5, axis=0), np.tile(np.linspace(0, 2, 5), len(ring))]))
    means = np.vstack(parts)
    t0 = time.perf_counter()
    grid = grid2d(means)
    build = time.perf_counter() - t0
    assert grid.n_cells > 100_000
    start, goal = np.array([1.0, 1.0, H]), np.array([39.0, 24.0, H])
    for p in (start, goal):
        assert not grid.blocked[grid.cell_of(p)]
    plan_path(grid, start, goal)                     # warm-up
    t0 = time.perf_counter()
    n = 5
    for _ in range(n):
        path = plan_path(grid, start, goal)
    per_query = (time.perf_counter() - t0) / n
    print(f"\n40x25 m grid {grid.shape}: build {build * 1e3:.1f} ms, query {per_query * 1e3:.1f} ms")
    assert per_query < 1.0
    assert_never_blocked(grid, path)
    assert path_length(path) < 1.1 * np.linalg.norm(goal - start)


# ------------------------------------------------------------------ extent occupancy (2-sigma reach, not only means)
def flat_gaussian_cov(sigmas, yaw: float = 0.0, tilt: float = 0.0) -> np.ndarray:
    """Covariance (3, 3) of a Gaussian with std devs ``sigmas`` (x, y, z of its own frame),
    rotated by ``tilt`` about x, then ``yaw`` about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    ct, st = math.cos(tilt), math.sin(tilt)
    rx = np.array([[1, 0, 0], [0, ct, -st], [0, st, ct]])
    r = rz @ rx
    return r @ np.diag(np.asarray(sigmas, float) ** 2) @ r.T


def extent_reference(grid: OccupancyGrid, mean, cov, k: float) -> np.ndarray:
    """Independent reference: a column is reached if min over z in the band of the Mahalanobis
    square (full 3x3 inverse) at the cell centre is <= k^2. q(z) is a quadratic in z, recovered
    exactly from three evaluations, and minimised over the band in closed form."""
    nx, ny = grid.shape
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    c = grid.cell_centres(np.column_stack([ix.ravel(), iy.ravel()]))
    inv = np.linalg.inv(cov)
    z0, z1 = grid.z_band

    def q(z):
        d = np.column_stack([c, np.full(len(c), z)]) - mean
        return np.einsum("na,ab,nb->n", d, inv, d)

    zm = 0.5 * (z0 + z1)
    f0, fm, f1 = q(z0), q(zm), q(z1)
    h = zm - z0
    a = (f0 - 2 * fm + f1) / (2 * h * h)          # q = a (z - zm)^2 + b (z - zm) + fm
    b = (f1 - f0) / (2 * h)
    zs = np.clip(zm - b / (2 * a), z0, z1)
    qmin = np.minimum(np.minimum(f0, f1), a * (zs - zm) ** 2 + b * (zs - zm) + fm)
    return (qmin <= k * k).reshape(nx, ny)


def test_extent_occupancy_marks_a_voxel_only_a_large_gaussian_covers():
    # a large, flat, tilted Gaussian (sigmas 0.74 / 0.17 / ~0 m as in the garden capture) whose
    # mean lies below the band: no mean is in the band, yet its 2-sigma ellipsoid reaches it
    big_mean = np.array([2.0, 0.0, 0.2])
    big_cov = flat_gaussian_cov([0.17, 0.74, 1e-4], yaw=1.2, tilt=0.35)
    means = np.vstack([floor(-1, 5, -3, 3), big_mean])
    covs = np.vstack([np.repeat((np.eye(3) * 0.02 ** 2)[None], len(means) - 1, axis=0), big_cov[None]])
    by_means = grid2d(means)
    by_extent = grid2d(means, covariances=covs, sigma_extent=2.0)
    assert not by_means.occupied.any()            # the old grid sees nothing at body height
    only_big = by_extent.occupied & ~by_means.occupied
    assert only_big.sum() >= 3
    # exactly the columns the ellipsoid reaches (brute-force reference over z)
    ref = extent_reference(by_extent, big_mean, big_cov, 2.0)
    np.testing.assert_array_equal(by_extent.occupied, ref)
    # A* no longer runs through it
    start, goal = np.array([0.0, 0.0, H]), np.array([4.0, 0.2, H])
    assert np.any(by_extent.blocked[tuple(np.array(
        [by_extent.cell_of(p) for p in resample_polyline(np.array([start, goal]), 0.05)]).T)])
    path = plan_path(by_extent, start, goal)
    assert_never_blocked(by_extent, path, skip_start=0.3)


def test_extent_occupancy_marks_a_rail_thinner_than_a_cell_above_the_band():
    # a bar 0.8 m up (sigma_xy 1 cm, sigma_z 4 cm; band top 0.75): its mean is above the band and
    # its ellipsoid reaches no cell centre, but 2 sigma_z reaches into the band over its mean
    rail = np.array([[1.03, 0.47, 0.80], [1.23, 0.47, 0.80], [1.43, 0.47, 0.80]])
    cov = np.repeat((np.diag([0.01, 0.01, 0.04]) ** 2)[None], 3, axis=0)
    high = rail + [0.0, 0.0, 0.2]                     # 2 sigma_z no longer reaches the band
    means = np.vstack([floor(0, 3, -1, 1), rail, high + [0.0, -0.4, 0.0]])
    covs = np.vstack([np.repeat((np.eye(3) * 0.02 ** 2)[None], len(means) - 6, axis=0), cov, cov])
    by_means = grid2d(means)
    by_extent = grid2d(means, covariances=covs, sigma_extent=2.0)
    assert not by_means.occupied.any()
    for p in rail:
        assert by_extent.occupied[by_extent.cell_of(p)], p
    for p in high + [0.0, -0.4, 0.0]:
        assert not by_extent.occupied[by_extent.cell_of(p)], p


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_extent_occupancy_matches_brute_force_random(seed):
    rng = np.random.default_rng(seed)
    mean = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.2])
    cov = flat_gaussian_cov(rng.uniform(0.05, 0.6, 3), yaw=rng.uniform(-3, 3), tilt=rng.uniform(-1.5, 1.5))
    means = np.vstack([floor(-3, 3, -3, 3, step=0.5), mean])
    covs = np.vstack([np.repeat((np.eye(3) * 1e-4)[None], len(means) - 1, axis=0), cov[None]])
    grid = grid2d(means, covariances=covs, sigma_extent=2.0)
    ref = extent_reference(grid, mean, cov, 2.0) | grid2d(means).occupied
    np.testing.assert_array_equal(grid.occupied, ref)


@pytest.mark.slow
def test_extent_occupancy_3d_matches_voxel_centres():
    rng = np.random.default_rng(5)
    mean = np.array([0.1, -0.2, 0.3])
    cov = flat_gaussian_cov([0.5, 0.2, 0.05], yaw=0.7, tilt=0.5)
    means = np.vstack([rng.uniform(-2, 2, (50, 3)), mean])
    covs = np.vstack([np.repeat((np.eye(3) * 1e-6)[None], 50, axis=0), cov[None]])
    grid = build_occupancy(means, np.ones(len(means)), voxel_size=0.1, inflation_radius=0.1,
                           covariances=covs, sigma_extent=2.0, margin=0.5)
    cells = np.argwhere(np.ones(grid.shape, dtype=bool))
    d = grid.cell_centres(cells) - mean
    inside = (np.einsum("na,ab,nb->n", d, np.linalg.inv(cov), d) <= 4.0).reshape(grid.shape)
    mean_cells = build_occupancy(means, np.ones(len(means)), voxel_size=0.1, inflation_radius=0.1,
                                 margin=0.5).occupied
    assert inside.sum() > 50
    np.testing.assert_array_equal(grid.occupied, inside | mean_cells)


def test_excluded_gaussians_leave_the_grid():
    means = np.vstack([floor(-2, 2, -2, 2), [[0.0, 0.0, H]]])
    covs = np.repeat((np.eye(3) * 0.1 ** 2)[None], len(means), axis=0)
    full = grid2d(means, covariances=covs)
    assert full.occupied[full.cell_of(np.array([0.0, 0.0, H]))]
    cleared = grid2d(means, covariances=covs, exclude=np.array([len(means) - 1]))
    assert not cleared.occupied.any()
    assert cleared.shape == full.shape


def test_occupied_end_connects_when_the_caller_judged_it_free():
    means = np.vstack([floor(-3, 3, -2, 2), [[0.0, 0.0, H]]])
    covs = np.repeat((np.eye(3) * 0.05 ** 2)[None], len(means), axis=0)
    grid = grid2d(means, covariances=covs)
    start, goal = np.array([0.0, 0.0, H]), np.array([2.0, 0.0, H])
    with pytest.raises(GuessError) as exc:
        plan_path(grid, start, goal)
    assert exc.value.code == ResultCode.START_OCCUPIED
    path = plan_path(grid, start, goal, occupied_radius=0.3)
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_allclose(path[-1], goal)
    # the straight connection leaves the occupied cells within occupied_radius of the start;
    # from its first free point on, the path never enters an occupied cell
    cells = np.array([grid.cell_of(p) for p in resample_polyline(path, 0.01)])
    blocked = grid.blocked[tuple(cells.T)]
    leg = int(np.flatnonzero(~blocked)[0])
    assert leg * 0.01 < 0.3 + INFLATE + 3 * VOXEL
    assert not grid.occupied[tuple(cells[leg:].T)].any()


@pytest.mark.parametrize("seed", [0, 1])
def test_extent_warp_kernel_matches_numpy(seed):
    from foci_ros.extents import mark_extents, mark_extents_warp
    rng = np.random.default_rng(seed)
    n = 3000
    means = rng.uniform([-4, -4, -0.5], [4, 4, 1.5], (n, 3))
    covs = np.stack([flat_gaussian_cov(s, yaw=y, tilt=t) for s, y, t in zip(
        np.exp(rng.normal(np.log(0.1), 1.0, (n, 3))), rng.uniform(-3, 3, n), rng.uniform(-1.5, 1.5, n))])
    covs = covs.astype(np.float32).astype(np.float64)        # the values the kernel reads
    use = rng.uniform(size=n) < 0.8
    lo, shape = np.array([-5.0, -5.0]), (50, 50)
    a, b = np.zeros(shape, bool), np.zeros(shape, bool)
    mark_extents_warp(a, lo, 0.2, means, covs, 2.0, Z_BAND, use)
    mark_extents(b, lo, 0.2, means[use], covs[use], 2.0, Z_BAND)
    assert 100 < b.sum() < b.size - 100
    np.testing.assert_array_equal(a, b)


def test_extent_occupancy_falls_back_to_numpy_without_warp_cpu(monkeypatch):
    # where Warp cannot compile CPU kernels (a GPU host without warp-clang) the numpy marking runs
    import foci_ros.guess as guess_mod
    rng = np.random.default_rng(5)
    means = np.vstack([floor(-1, 3, -2, 2), rng.uniform([0, -1, 0.3], [2, 1, 0.8], (40, 3))])
    covs = np.array([np.diag(rng.uniform(0.01, 0.3, 3)) ** 2 for _ in range(len(means))])
    ref = grid2d(means, covariances=covs, sigma_extent=2.0)

    def broken(*args, **kwargs):
        raise RuntimeError("no CPU compiler")

    monkeypatch.setattr(guess_mod, "mark_extents_warp", broken)
    got = grid2d(means, covariances=covs, sigma_extent=2.0)
    assert ref.occupied.sum() > 0
    np.testing.assert_array_equal(got.occupied, ref.occupied)


def test_unmapped_space_is_blocked_not_occupied():
    from foci_ros.guess import mapped_ground
    # two floored rooms 1 m apart with nothing between them (a scan's unmapped gap), no walls
    means = np.vstack([floor(0, 3, 0, 2), floor(4, 7, 0, 2)])
    free_grid = grid2d(means)
    grid = grid2d(means, ground_radius=0.3)
    assert grid.unmapped is not None and not grid.occupied.any()
    # a cell between the rooms is unmapped, one inside a room is not
    assert grid.unmapped[grid.cell_of(np.array([3.5, 1.0, H]))]
    assert not grid.unmapped[grid.cell_of(np.array([1.5, 1.0, H]))]
    np.testing.assert_array_equal(grid.blocked, free_grid.blocked | grid.unmapped)
    a, b = np.array([1.0, 1.0, H]), np.array([6.0, 1.0, H])
    assert len(plan_path(free_grid, a, b)) >= 2        # unknown taken as free: straight across
    with pytest.raises(GuessError) as exc:
        plan_path(grid, a, b)
    assert exc.value.code == ResultCode.NO_VALID_PATH
    # the mask against a brute-force reference (cell centres within the radius of a ground mean)
    mask = mapped_ground(means, np.ones(len(means), bool), grid.origin[:2], grid.voxel_size, grid.shape, 0.3)
    centres = grid.cell_centres(np.argwhere(np.ones(grid.shape, bool)))
    cells = np.floor((means[:, :2] - grid.origin[:2]) / grid.voxel_size).astype(int)
    ground_centres = grid.cell_centres(np.unique(cells, axis=0))
    d = np.min(np.linalg.norm(centres[:, None] - ground_centres[None], axis=2), axis=1)
    np.testing.assert_array_equal(mask.ravel(), d <= 0.3 + 1e-9)


def test_ground_is_near_z_zero_only():
    from foci_ros.guess import mapped_ground
    high = floor(0, 2, 0, 2) + np.array([0.0, 0.0, 0.5])       # a table top, not ground
    m = mapped_ground(high, np.ones(len(high), bool), np.array([-1.0, -1.0]), 0.1, (40, 40), 0.3)
    assert not m.any()
