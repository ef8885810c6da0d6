"""Warp overlap kernels against the plain numpy reference and central finite differences."""
import math

import numpy as np
import pytest

from foci_ros.collision import CullGrid, OverlapField, overlap_reference
from foci_ros.robot import RobotModel, anymal, yaw_rotation


def random_scene(rng, n, spread=3.0):
    means = rng.uniform([-spread, -spread, 0.0], [spread, spread, 1.5], size=(n, 3))
    a = rng.normal(size=(n, 3, 3)) * rng.uniform(0.02, 0.15, size=(n, 1, 1))
    covs = a @ a.transpose(0, 2, 1) + np.eye(3) * 1e-4
    return means, covs


def rotated_robot(rng):
    """Anisotropic robot Gaussians, rotated in the base frame (not only axis-aligned)."""
    means = np.array([[0.35, 0.05, 0.0], [0.0, 0.0, 0.05], [-0.3, -0.05, 0.0]])
    covs = []
    for _ in range(3):
        r = yaw_rotation(rng.uniform(-1, 1)) @ np.array(
            [[1, 0, 0], [0, math.cos(0.3), -math.sin(0.3)], [0, math.sin(0.3), math.cos(0.3)]])
        covs.append(r @ np.diag(rng.uniform(0.08, 0.22, 3) ** 2) @ r.T)
    return RobotModel(means, np.array(covs), np.array([1.0, 0.5, 0.3]), np.zeros(3))


def random_points(rng, k):
    return np.c_[rng.uniform(-2, 2, (k, 2)), rng.uniform(0.4, 0.7, k), rng.uniform(-4, 4, k)]


def central_differences(cost, pts, eps=1e-5):
    """(K, 4) central finite differences of the scalar ``cost(points)`` at ``pts``."""
    fd = np.zeros_like(pts)
    for k in range(len(pts)):
        for a in range(4):
            p1, p2 = pts.copy(), pts.copy()
            p1[k, a] += eps
            p2[k, a] -= eps
            fd[k, a] = (cost(p1) - cost(p2)) / (2 * eps)
    return fd


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("brute", [True, False])
def test_value_matches_numpy_reference(seed, brute):
    rng = np.random.default_rng(seed)
    means, covs = random_scene(rng, 1500)
    robot = rotated_robot(rng)
    pts = random_points(rng, 25)
    ref, ref_pp = overlap_reference(pts, robot, means, covs)
    field = OverlapField(means, covs, robot, brute_force=brute, tolerance=1e-9, device="cpu")
    value, _ = field.evaluate(pts, gradient=False)
    assert ref > 1.0  # the test is not vacuous: the robot overlaps the scene
    assert abs(value - ref) / ref < 1e-5
    np.testing.assert_allclose(field.per_point(pts), ref_pp, rtol=1e-4, atol=1e-9 * ref)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("seed", [3, 4])
def test_gradient_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    means, covs = random_scene(rng, 600, spread=2.0)
    robot = rotated_robot(rng)
    pts = random_points(rng, 8)
    field = OverlapField(means, covs, robot, brute_force=True, device="cpu")
    _, grad = field.evaluate(pts)
    fd = central_differences(lambda p: overlap_reference(p, robot, means, covs)[0], pts)
    assert np.abs(fd).max() > 1.0
    rel = np.abs(grad - fd).max() / np.abs(fd).max()
    assert rel < 1e-3
    # every yaw component individually (the rotation of means AND covariances)
    np.testing.assert_allclose(grad[:, 3], fd[:, 3], rtol=1e-3, atol=1e-3 * np.abs(fd).max())


def test_culled_gradient_matches_brute_force():
    rng = np.random.default_rng(7)
    means, covs = random_scene(rng, 3000, spread=4.0)
    robot = anymal()
    pts = random_points(rng, 40)
    brute = OverlapField(means, covs, robot, brute_force=True, device="cpu")
    culled = OverlapField(means, covs, robot, tolerance=1e-7, device="cpu")
    vb, gb = brute.evaluate(pts)
    vc, gc = culled.evaluate(pts)
    assert culled.grid.items.size < 3000 * culled.grid.cell_start.size  # actually culls
    assert abs(vc - vb) / vb < 1e-5
    assert np.linalg.norm(gc - gb) / np.linalg.norm(gb) < 1e-4


def test_yaw_rotates_the_robot_covariances():
    # one elongated robot Gaussian at the base: its mean does not move with yaw, so any change
    # of cost with yaw comes from the rotated covariance
    robot = RobotModel(np.zeros((1, 3)), np.diag([0.4, 0.05, 0.05])[None] ** 2,
                       np.array([1.0, 0.5, 0.3]), np.zeros(3))
    means = np.array([[0.6, 0.0, 0.0]])
    covs = np.eye(3)[None] * 0.01
    field = OverlapField(means, covs, robot, brute_force=True, device="cpu")
    along, g_along = field.evaluate(np.array([[0.0, 0.0, 0.0, 0.0]]))
    across, _ = field.evaluate(np.array([[0.0, 0.0, 0.0, math.pi / 2]]))
    assert along > 50 * across
    ref_along, _ = overlap_reference(np.array([[0.0, 0.0, 0.0, 0.0]]), robot, means, covs)
    assert abs(along - ref_along) / ref_along < 1e-9


def test_large_gaussians_are_not_lost_by_the_cut():
    rng = np.random.default_rng(8)
    means, covs = random_scene(rng, 500)
    means = np.vstack([means, [[8.0, 0.0, 0.5]]])  # a big Gaussian far from the rest
    covs = np.vstack([covs, (np.eye(3) * 2.0 ** 2)[None]])
    robot = anymal()
    pts = np.array([[5.0, 0.0, 0.5, 0.3], [6.0, 1.0, 0.5, 1.0]])  # far from the small ones
    ref, _ = overlap_reference(pts, robot, means, covs)
    value, _ = OverlapField(means, covs, robot, tolerance=1e-7, device="cpu").evaluate(pts)
    assert ref > 1e-4
    assert abs(value - ref) / ref < 1e-5


def test_points_outside_the_grid_cost_nothing():
    rng = np.random.default_rng(9)
    means, covs = random_scene(rng, 300)
    field = OverlapField(means, covs, anymal(), tolerance=1e-7, device="cpu")
    value, grad = field.evaluate(np.array([[100.0, 100.0, 0.5, 0.0]]))
    assert value == 0.0 and np.all(grad == 0.0)


def test_cull_grid_cut_is_sound():
    # every pair the grid skips has exp(-q/2) below the tolerance
    rng = np.random.default_rng(10)
    means, covs = random_scene(rng, 400)
    robot = anymal()
    tol = 1e-5
    grid = CullGrid.build(means, covs, robot, tol)
    pts = random_points(rng, 60)
    rm, rc = robot.world_gaussians(pts)
    for k in range(len(pts)):
        for j in range(robot.n_gaussians):
            mu = rm[k, j]
            cell = np.floor((mu - grid.origin) / grid.cell_size).astype(int)
            listed = set()
            if np.all(cell >= 0) and np.all(cell < grid.dims):
                c = (cell[0] * grid.dims[1] + cell[1]) * grid.dims[2] + cell[2]
                listed = set(grid.items[grid.cell_start[c]:grid.cell_start[c + 1]].tolist())
            d = mu - means
            inside = np.all(np.abs(d) <= grid.half_extent, axis=1) & (np.sum(d * d, 1) <= grid.radius2)
            s = covs + rc[k, j]
            q = np.einsum("na,na->n", d, np.linalg.solve(s, d[..., None])[..., 0])
            skipped = ~np.isin(np.arange(len(means)), list(listed)) | ~inside
            assert np.all(np.exp(-0.5 * q[skipped]) < tol)


# ------------------------------------------------------------------ measures (integral, peak, peak_opacity)
@pytest.mark.parametrize("measure", ["integral", "peak", "peak_opacity"])
@pytest.mark.parametrize("brute", [True, False])
def test_each_measure_matches_numpy_reference(measure, brute):
    rng = np.random.default_rng(11)
    means, covs = random_scene(rng, 1200)
    opac = rng.uniform(0.1, 1.0, len(means))
    robot = rotated_robot(rng)
    pts = random_points(rng, 20)
    ref, ref_pp = overlap_reference(pts, robot, means, covs, measure=measure, opacities=opac)
    field = OverlapField(means, covs, robot, brute_force=brute, tolerance=1e-9, device="cpu",
                         measure=measure, opacities=opac)
    value, _ = field.evaluate(pts, gradient=False)
    assert ref > 1.0
    assert abs(value - ref) / ref < 1e-5
    np.testing.assert_allclose(field.per_point(pts), ref_pp, rtol=1e-4, atol=1e-9 * ref)


@pytest.mark.parametrize("measure", ["integral", "peak", "peak_opacity"])
def test_each_measure_gradient_matches_central_differences(measure):
    rng = np.random.default_rng(12)
    means, covs = random_scene(rng, 500, spread=2.0)
    opac = rng.uniform(0.1, 1.0, len(means))
    robot = rotated_robot(rng)
    pts = random_points(rng, 6)
    field = OverlapField(means, covs, robot, brute_force=True, device="cpu", measure=measure,
                         opacities=opac)
    _, grad = field.evaluate(pts)
    fd = central_differences(
        lambda p: overlap_reference(p, robot, means, covs, measure=measure, opacities=opac)[0], pts)
    assert np.abs(fd).max() > 0.5
    assert np.abs(grad - fd).max() / np.abs(fd).max() < 1e-3
    np.testing.assert_allclose(grad[:, 3], fd[:, 3], rtol=1e-3, atol=1e-3 * np.abs(fd).max())


def test_peak_measure_culled_keeps_large_flat_gaussians():
    # a large flat Gaussian (sigmas 0.74 / 0.17 / 1e-3 m) near the robot: the integral fades with
    # its size, the peak measure does not; the culled field matches brute force for both
    rng = np.random.default_rng(13)
    means, covs = random_scene(rng, 2000, spread=4.0)
    r = yaw_rotation(0.5)
    big = r @ np.diag([0.74, 0.17, 1e-3]) ** 2 @ r.T
    means = np.vstack([means, [[6.0, 0.0, 0.2]]])
    covs = np.vstack([covs, big[None]])
    opac = np.r_[rng.uniform(0.1, 1.0, 2000), 0.9]
    robot = anymal()
    pts = np.r_[random_points(rng, 30), [[6.2, 0.3, 0.45, 0.2], [5.5, -0.4, 0.5, 1.0]]]
    for measure in ("integral", "peak", "peak_opacity"):
        brute = OverlapField(means, covs, robot, brute_force=True, device="cpu", measure=measure,
                             opacities=opac)
        culled = OverlapField(means, covs, robot, tolerance=1e-7, device="cpu", measure=measure,
                              opacities=opac)
        vb, gb = brute.evaluate(pts)
        vc, gc = culled.evaluate(pts)
        assert abs(vc - vb) / vb < 1e-5
        assert np.linalg.norm(gc - gb) / np.linalg.norm(gb) < 1e-4
        ref_pp = overlap_reference(pts[-2:], robot, means, covs, measure=measure, opacities=opac)[1]
        np.testing.assert_allclose(culled.per_point(pts)[-2:], ref_pp, rtol=1e-5)
    # the big Gaussian alone, same pose: the peak measure is much larger relative to a small one
    small = np.eye(3)[None] * 0.02 ** 2
    at = np.array([[6.2, 0.3, 0.45, 0.2]])
    rel = lambda m: (overlap_reference(at, robot, means[-1:], covs[-1:], measure=m)[0]
                     / overlap_reference(at, robot, means[-1:], small, measure=m)[0])
    assert rel("peak") > 3 * rel("integral")


def test_cleared_gaussians_skip_only_the_leading_points():
    rng = np.random.default_rng(14)
    means, covs = random_scene(rng, 400, spread=1.5)
    robot = anymal()
    pts = random_points(rng, 10)
    cleared = np.zeros(len(means), dtype=bool)
    cleared[rng.choice(len(means), 60, replace=False)] = True
    for measure in ("integral", "peak", "peak_opacity"):
        field = OverlapField(means, covs, robot, tolerance=1e-9, device="cpu", measure=measure)
        full = field.per_point(pts)
        field.set_cleared(cleared, n_near=4)
        part = field.per_point(pts)
        ref = overlap_reference(pts, robot, means, covs, measure=measure, cleared=cleared, n_near=4)[1]
        np.testing.assert_allclose(part, ref, rtol=1e-5, atol=1e-12)
        assert np.all(part[:4] < full[:4]) and np.array_equal(part[4:], full[4:])
        field.set_cleared(None)
        np.testing.assert_array_equal(field.per_point(pts), full)
