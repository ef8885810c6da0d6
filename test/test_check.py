"""Tests of the independent clearance check (foci_ros.check)."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from foci_ros.check import ClearanceChecker, densify, exact_sign_clearance, mahalanobis_to_box
from foci_ros.robot import anymal
from foci_ros.splat import GaussianScene

ROBOT = anymal()          # box 1.0 x 0.5 x 0.3 m centred on the base
H = 0.55


def make_scene(means, scales, rotations=None, opacities=None) -> GaussianScene:
    means = np.asarray(means, np.float32).reshape(-1, 3)
    n = len(means)
    scales = np.broadcast_to(np.asarray(scales, np.float32), (n, 3)).copy()
    if rotations is None:
        rotations = np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1))
    if opacities is None:
        opacities = np.ones(n, np.float32)
    return GaussianScene(means, scales, np.asarray(rotations, np.float32),
                         np.asarray(opacities, np.float32), name="test")


def random_scene(rng: np.random.Generator, n: int, n_large: int = 0) -> GaussianScene:
    means = rng.uniform([-3, -3, 0], [3, 3, 2], size=(n, 3))
    scales = np.exp(rng.normal(np.log(0.04), 0.6, size=(n, 3)))
    scales[:n_large] = rng.uniform(0.3, 2.0, size=(n_large, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    opac = rng.uniform(0.0, 1.0, size=n)
    return make_scene(means, scales, q, opac)


def brute_force(scene, robot, poses, sigma_extent=2.0, min_opacity=0.1, min_clearance=0.0):
    """Reference: the same bound over ALL Gaussians, one pose at a time, written plainly; pairs
    it does not clear (<= min_clearance) take the exact-sign bound (tested on its own below).

    Returns (S,) per-pose minimum clearance and (S,) index of the minimising Gaussian.
    """
    keep = np.flatnonzero(np.asarray(scene.opacities, np.float64) >= min_opacity)
    mu = np.asarray(scene.means, np.float64)[keep]
    from foci_ros.splat import covariances_from
    # float64 from the scales (as the checker): the float32 covariances lose thin axes
    cov = covariances_from(np.asarray(scene.scales, np.float64), np.asarray(scene.rotations, np.float64))[keep]
    sig_min = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, 0], 0))
    half = np.asarray(robot.box_size, np.float64) / 2
    out, arg = np.full(len(poses), np.inf), np.full(len(poses), -1)
    for k, (x, y, z, yaw) in enumerate(poses):
        r = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        centre = np.array([x, y, z]) + r @ robot.box_offset
        local = (mu - centre) @ r                      # rows: R^T (mu - centre)
        near = np.clip(local, -half, half)
        diff = near - local
        d = np.linalg.norm(diff, axis=1)
        clear = np.empty(len(mu))
        out_ = d > 1e-12
        u = (diff[out_] / d[out_, None]) @ r.T         # back to the map frame
        clear[out_] = d[out_] - sigma_extent * np.sqrt(np.einsum("ka,kab,kb->k", u, cov[out_], u))
        depth = np.min(half - np.abs(local[~out_]), axis=1)
        clear[~out_] = -depth - sigma_extent * sig_min[~out_]
        low = clear <= min_clearance
        if low.any():
            c6 = np.stack([cov[low][:, 0, 0], cov[low][:, 1, 1], cov[low][:, 2, 2], cov[low][:, 0, 1],
                           cov[low][:, 0, 2], cov[low][:, 1, 2]], axis=1)
            clear[low] = exact_sign_clearance(mu[low], c6, sig_min[low], np.tile(centre, (low.sum(), 1)),
                                              np.full(low.sum(), yaw), half, sigma_extent)
        if len(clear):
            j = int(np.argmin(clear))
            out[k], arg[k] = clear[j], keep[j]
    return out, arg


def random_poses(rng, s):
    return np.column_stack([rng.uniform(-3, 3, s), rng.uniform(-3, 3, s), rng.uniform(0.2, 1.8, s),
                            rng.uniform(-4, 4, s)])


def compare(scene, poses, **kw):
    chk = ClearanceChecker(scene, ROBOT, **kw)
    rep = chk.check(poses)
    ref, arg = brute_force(scene, ROBOT, poses, sigma_extent=kw.get("sigma_extent", 2.0),
                           min_clearance=kw.get("min_clearance", 0.0))
    margin = chk.search_margin
    exact = ref <= margin
    np.testing.assert_allclose(rep.clearances[exact], ref[exact], rtol=0, atol=1e-9)
    assert np.all(rep.clearances[~exact] > margin)
    if ref.min() <= margin:
        assert rep.min_clearance_m == pytest.approx(ref.min(), abs=1e-9)
        assert rep.worst_sample == int(np.argmin(ref))
        assert rep.worst_gaussian == arg[rep.worst_sample]
        np.testing.assert_array_equal(rep.worst_pose, poses[rep.worst_sample])
    assert rep.collision_free == bool(ref.min() > chk.min_clearance)
    assert rep.n_samples == len(poses)
    return rep, ref


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.slow
def test_matches_brute_force_random(seed):
    rng = np.random.default_rng(seed)
    scene = random_scene(rng, 5000, n_large=30)       # KD-tree bucket plus brute-force large ones
    poses = random_poses(rng, 60)
    rep, ref = compare(scene, poses)
    assert np.isfinite(ref).all()
    # many buckets searched with trees (small brute-force threshold), chunked pairs
    compare(scene, poses, brute_force_max=8, max_pairs=5000)
    compare(scene, poses, sigma_extent=3.0, search_margin=2.0, min_clearance=0.1)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 300), n_large=st.integers(0, 5),
       s=st.integers(1, 20))
@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_matches_brute_force_hypothesis(seed, n, n_large, s):
    rng = np.random.default_rng(seed)
    scene = random_scene(rng, n, n_large=min(n_large, n))
    compare(scene, random_poses(rng, s), brute_force_max=int(rng.integers(1, 50)))


def test_known_answer_isotropic():
    # box face at x = 0.5; a sigma 0.1 Gaussian 1.0 m beyond it: clearance 1.0 - 2 * 0.1
    scene = make_scene([[1.5, 0.0, H]], [0.1, 0.1, 0.1])
    pose = np.array([[0.0, 0.0, H, 0.0]])
    rep = ClearanceChecker(scene, ROBOT, search_margin=1.0).check(pose)
    assert rep.min_clearance_m == pytest.approx(0.8, abs=1e-6)
    assert rep.collision_free and rep.worst_gaussian == 0 and rep.worst_sample == 0
    # beyond the default 0.5 m search margin the value is only known to exceed the margin
    rep = ClearanceChecker(scene, ROBOT).check(pose)
    assert rep.min_clearance_m > 0.5 and rep.collision_free
    # required clearance above the true one -> not collision free
    rep = ClearanceChecker(scene, ROBOT, min_clearance=0.9).check(pose)
    assert rep.min_clearance_m == pytest.approx(0.8, abs=1e-6) and not rep.collision_free


def test_mean_inside_box():
    scene = make_scene([[0.3, 0.1, H + 0.05]], [0.02, 0.05, 0.04])
    rep = ClearanceChecker(scene, ROBOT).check(np.array([[0.0, 0.0, H, 0.0]]))
    depth = min(0.5 - 0.3, 0.25 - 0.1, 0.15 - 0.05)
    assert rep.min_clearance_m == pytest.approx(-depth - 2 * 0.02, abs=1e-6)
    assert not rep.collision_free


def test_flat_floor_gaussian_is_not_a_collision():
    # box bottom at H - 0.15 = 0.4 m; floor Gaussian at z = 0, in-plane 0.1, sigma_z 0.005
    flat = make_scene([[0.2, -0.1, 0.0]], [0.1, 0.1, 0.005])
    rep = ClearanceChecker(flat, ROBOT).check(np.array([[0.0, 0.0, H, 0.7]]))
    assert rep.collision_free
    assert rep.min_clearance_m == pytest.approx(0.4 - 2 * 0.005, abs=1e-6)
    blob = make_scene([[0.2, -0.1, 0.0]], [0.3, 0.3, 0.3])
    rep = ClearanceChecker(blob, ROBOT).check(np.array([[0.0, 0.0, H, 0.7]]))
    assert not rep.collision_free
    assert rep.min_clearance_m == pytest.approx(0.4 - 0.6, abs=1e-6)


def test_box_rotates_with_yaw():
    # a small Gaussian 0.4 m to the left (+y) of the base
    scene = make_scene([[0.0, 0.4, H]], [0.02, 0.02, 0.02])
    chk = ClearanceChecker(scene, ROBOT)
    rep = chk.check(np.array([[0.0, 0.0, H, 0.0], [0.0, 0.0, H, math.pi / 2]]))
    assert rep.clearances[0] == pytest.approx(0.4 - 0.25 - 0.04, abs=1e-6)   # half width
    assert rep.clearances[1] < 0                                            # half length 0.5
    assert not rep.collision_free and rep.worst_sample == 1
    assert chk.check(np.array([[0.0, 0.0, H, 0.0]])).collision_free


def test_box_offset_is_rotated():
    robot = type(ROBOT)(ROBOT.means, ROBOT.covariances, ROBOT.box_size, np.array([0.3, 0.0, 0.0]))
    scene = make_scene([[0.0, 0.9, H]], [0.01, 0.01, 0.01])
    rep = ClearanceChecker(scene, robot, search_margin=1.0).check(np.array([[0.0, 0.0, H, math.pi / 2]]))
    # box centre at (0, 0.3); far face (length 1.0 along y) at y = 0.8
    assert rep.min_clearance_m == pytest.approx(0.1 - 0.02, abs=1e-6)


def test_large_gaussian_far_away_is_found():
    rng = np.random.default_rng(3)
    small = rng.uniform([-20, -20, 0], [20, 20, 2], size=(20000, 3))
    means = np.vstack([small, [[6.0, 0.0, H]]])
    scales = np.vstack([np.full((20000, 3), 0.03), [[3.0, 3.0, 3.0]]])
    scene = make_scene(means, scales)
    pose = np.array([[0.0, 0.0, H, 0.0]])
    rep = ClearanceChecker(scene, ROBOT).check(pose)
    assert rep.worst_gaussian == 20000
    assert rep.min_clearance_m == pytest.approx(5.5 - 6.0, abs=1e-5)


def test_low_opacity_ignored_and_empty():
    scene = make_scene([[0.0, 0.0, H]], [0.1, 0.1, 0.1], opacities=[0.05])
    rep = ClearanceChecker(scene, ROBOT, min_opacity=0.1).check(np.array([[0.0, 0.0, H, 0.0]] * 3))
    assert rep.collision_free and rep.min_clearance_m == math.inf
    assert rep.worst_sample == -1 and rep.worst_gaussian == -1 and np.all(np.isnan(rep.worst_pose))
    assert np.all(np.isinf(rep.clearances)) and rep.n_samples == 3
    assert rep.to_dict()["collision_free"] is True


def test_densify_spacing():
    poses = np.array([[0, 0, H, 0], [1, 0, H, 0], [1, 0, H, 1.0], [1, 0, H, 1.0], [1, 2, H + 0.5, -1.0]])
    out = densify(poses, 0.05, math.radians(3))
    d = np.diff(out, axis=0)
    assert np.all(np.linalg.norm(d[:, :3], axis=1) <= 0.05 + 1e-12)
    assert np.all(np.abs(d[:, 3]) <= math.radians(3) + 1e-12)
    np.testing.assert_array_equal(out[0], poses[0])
    np.testing.assert_array_equal(out[-1], poses[-1])
    for p in poses:
        assert np.any(np.all(out == p, axis=1))
    assert len(out) == 1 + 20 + math.ceil(1.0 / math.radians(3)) + 1 + max(
        math.ceil(math.sqrt(4.25) / 0.05), math.ceil(2.0 / math.radians(3)))
    assert densify(poses[:1], 0.1).shape == (1, 4)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_check_time_many_poses():
    """500 poses against 200k Gaussians (timing target lives in the benchmarks)."""
    rng = np.random.default_rng(0)
    n = 200_000
    fx = rng.uniform([0, 0, 0], [40, 25, 0.0], size=(n // 2, 3))
    wall = np.column_stack([rng.uniform(0, 40, n // 2), rng.choice([0.0, 12.5, 25.0], n // 2),
                            rng.uniform(0, 2, n // 2)])
    scales = np.exp(rng.normal(np.log(0.05), 0.4, size=(n, 3)))
    scales[: n // 2, 2] = 0.005
    scene = make_scene(np.vstack([fx, wall]), scales)
    chk = ClearanceChecker(scene, ROBOT)
    poses = np.column_stack([np.linspace(2, 38, 500), np.full(500, 6.0), np.full(500, H), np.zeros(500)])
    chk.check(poses[:10])
    t0 = time.perf_counter()
    rep = chk.check(poses)
    dt = time.perf_counter() - t0
    print(f"\ncheck 500 poses / {n} Gaussians: {dt * 1e3:.1f} ms")
    assert rep.collision_free
    assert dt < 3.0


# ------------------------------------------------------------------ exact-sign clearance (flat Gaussians)
def _pairs(rng, k, flat=True):
    """Random Gaussian/box pairs near the box: (mu, cov (k,3,3), cov6, sigma_min, centre, yaw)."""
    mu = rng.uniform([-1.5, -1.2, -0.8], [1.5, 1.2, 0.8], (k, 3))
    q = rng.normal(size=(k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    sig = np.exp(rng.normal(np.log(0.2), 0.8, (k, 3)))
    if flat:
        sig[: k // 2, 2] = 1e-3                                   # plates like the garden's
    from foci_ros.splat import covariances_from
    cov = covariances_from(sig, q).astype(np.float64)
    cov6 = np.stack([cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2], cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]], 1)
    return mu, cov, cov6, sig.min(axis=1), np.zeros((k, 3)), rng.uniform(-3, 3, k)


def test_mahalanobis_to_box_satisfies_the_kkt_conditions():
    rng = np.random.default_rng(20)
    mu, cov, cov6, _, centre, yaw = _pairs(rng, 400)
    half = ROBOT.box_size / 2
    q, v = mahalanobis_to_box(mu, cov6, centre, yaw, half)
    for i in range(len(mu)):
        c, s = math.cos(yaw[i]), math.sin(yaw[i])
        r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        a = np.linalg.inv(r.T @ cov[i] @ r)
        m = r.T @ (mu[i] - centre[i])
        y = v[i] + m                                   # the minimiser, box frame
        assert np.all(np.abs(y) <= half + 1e-9)
        assert q[i] == pytest.approx(v[i] @ a @ v[i], rel=1e-5, abs=1e-12)
        g = 2 * a @ v[i]                               # gradient of the objective at y
        scale = max(1.0, np.abs(g).max())
        for ax in range(3):                            # KKT of min over a box (convex: optimal)
            if abs(y[ax]) < half[ax] - 1e-9:
                assert abs(g[ax]) <= 1e-5 * scale
            elif y[ax] > 0:
                assert g[ax] <= 1e-5 * scale
            else:
                assert g[ax] >= -1e-5 * scale


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_exact_sign_clearance_is_sound_and_tighter():
    rng = np.random.default_rng(21)
    mu, cov, cov6, smin, centre, yaw = _pairs(rng, 300)
    half = ROBOT.box_size / 2
    k = 2.0
    from foci_ros.check import box_clearance
    old = box_clearance(mu, cov6, smin, centre, yaw, half, k)
    new = exact_sign_clearance(mu, cov6, smin, centre, yaw, half, k)
    assert np.all(new >= old - 1e-12)
    # dense samples of the box: inside-ellipsoid points exist  <=>  clearance <= 0
    g = np.linspace(-1, 1, 21)
    box = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) * half
    # and the true gap (sampled ellipsoid surface to the box) is never below the clearance
    sph = rng.normal(size=(4000, 3))
    sph /= np.linalg.norm(sph, axis=1, keepdims=True)
    rescued = 0
    for i in range(len(mu)):
        c, s = math.cos(yaw[i]), math.sin(yaw[i])
        r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        pts = box @ r.T + centre[i]
        d = pts - mu[i]
        inside = np.einsum("na,ab,nb->n", d, np.linalg.inv(cov[i]), d) <= k * k
        if inside.any():
            assert new[i] <= 1e-9
        ev, vec = np.linalg.eigh(cov[i])
        surf = mu[i] + k * (sph * np.sqrt(np.maximum(ev, 0))) @ vec.T
        loc = (surf - centre[i]) @ r
        gap = np.linalg.norm(loc - np.clip(loc, -half, half), axis=1).min()
        assert new[i] <= gap + 1e-6
        rescued += bool(old[i] <= 0 < new[i])
    assert rescued >= 5                                  # flat Gaussians the old bound rejected


def test_flat_gaussian_beside_the_box_is_not_a_false_wall():
    # a large flat plate (sigmas 0.74 / 0.17 / 1e-3 m, as in the garden capture) 3 cm under the
    # box's bottom face, its mean 0.8 m beyond the box: disjoint, but the mean-direction bound
    # sees the plate's 1.48 m half length and calls it a wall
    box_bottom = H - ROBOT.box_size[2] / 2
    scene = make_scene([[1.3, 0.0, box_bottom - 0.03]], [0.74, 0.17, 1e-3], opacities=[0.9])
    chk = ClearanceChecker(scene, ROBOT)
    pose = np.array([[0.0, 0.0, H, 0.0]])
    rep = chk.check(pose)
    from foci_ros.check import box_clearance
    old = box_clearance(chk.means, chk.cov6, chk.sigma_min, chk.box_centres(pose), pose[:, 3],
                        chk.box_half, 2.0)
    assert old[0] < -0.5
    assert rep.collision_free and rep.min_clearance_m == pytest.approx(0.03 - 2e-3, abs=2e-3)
    # 5 cm lower, the box cuts the plate
    assert not chk.check(np.array([[0.0, 0.0, H - 0.05, 0.0]])).collision_free


def _primal_reference(mu, factor, centre, yaw, half, k, rng, starts=6):
    """Independent reference: min over |z| <= 1 of the distance from mu + k L z to the box, by SLSQP
    from several starts (a general-purpose solver, not the checker's trust-region enumeration)."""
    from scipy.optimize import minimize

    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    d, g = r.T @ (mu - centre), k * r.T @ factor
    f = lambda z: float(np.sum((d + g @ z - np.clip(d + g @ z, -half, half)) ** 2))  # noqa: E731
    best = np.inf
    for _ in range(starts):
        z0 = rng.normal(size=3)
        z0 /= max(1.0, np.linalg.norm(z0))
        res = minimize(f, z0, method="SLSQP", constraints=[{"type": "ineq", "fun": lambda z: 1 - z @ z}],
                       options={"ftol": 1e-16, "maxiter": 500})
        best = min(best, res.fun)
    return math.sqrt(max(best, 0.0))


def test_needle_beside_the_box_is_judged_exactly():
    """A disc-shaped Gaussian as real 3DGS makes them (sigma 3.2e-8, 0.077, 0.016 m), parallel to the
    box's +x face 1 cm beyond it and reaching past its +y edge: the separating-plane bound through
    the nearest box point sees 2 x 0.077 m along that direction and reports about -0.07 m (a wall);
    the checker reports the exact gap, 1 cm."""
    from foci_ros.check import box_clearance, box_ellipsoid_distance
    from foci_ros.splat import flat_surface_rotation, quat_to_rotmat

    half = ROBOT.box_size / 2
    centre = np.array([0.0, 0.0, H])
    mu = centre + np.array([half[0] + 0.01, half[1] + 0.08, 0.0])
    # local axes: x -> map y (0.077), y -> map z (0.016), z (thin) -> map x
    q = flat_surface_rotation(np.array([[1.0, 0.0, 0.0]]), tangents=np.array([[0.0, 1.0, 0.0]]))
    sig = np.array([0.077, 0.016, 3.2e-8])
    scene = make_scene([mu], sig, q, [0.9])
    chk = ClearanceChecker(scene, ROBOT)
    pose = np.array([[0.0, 0.0, H, 0.0]])
    old = box_clearance(chk.means, chk.cov6, chk.sigma_min, chk.box_centres(pose), pose[:, 3], chk.box_half, 2.0)
    assert old[0] < -0.06
    rep = chk.check(pose)
    factor = quat_to_rotmat(q[0].astype(np.float64)) * sig
    ref = _primal_reference(mu, factor, centre, 0.0, half, 2.0, np.random.default_rng(0), starts=2)
    assert ref == pytest.approx(0.01, abs=1e-6)
    assert rep.collision_free and rep.min_clearance_m == pytest.approx(ref, abs=1e-7)
    # 2 cm closer (x), the disc cuts the box: a collision
    assert not chk.check(np.array([[0.02, 0.0, H, 0.0]])).collision_free


@pytest.mark.slow
def test_needle_at_other_yaws_matches_the_reference():
    from foci_ros.check import box_ellipsoid_distance
    from foci_ros.splat import flat_surface_rotation, quat_to_rotmat

    half = ROBOT.box_size / 2
    centre = np.array([0.0, 0.0, H])
    mu = centre + np.array([half[0] + 0.01, half[1] + 0.08, 0.0])
    q = flat_surface_rotation(np.array([[1.0, 0.0, 0.0]]), tangents=np.array([[0.0, 1.0, 0.0]]))
    factor = quat_to_rotmat(q[0]) * np.array([0.077, 0.016, 3.2e-8])
    for yaw in (0.3, -1.2, 2.5):
        d = box_ellipsoid_distance(mu[None], factor[None], centre[None], np.array([yaw]), half, 2.0)[0]
        r = _primal_reference(mu, factor, centre, yaw, half, 2.0, np.random.default_rng(1))
        assert d == pytest.approx(r, abs=1e-7) if r > 1e-6 else d <= 1e-9


@pytest.mark.parametrize("shape", ["needle", "disc", "general"])
@pytest.mark.slow
def test_box_ellipsoid_distance_matches_an_optimisation_reference(shape):
    """Random needles (two thin axes), discs (one) and general ellipsoids around the box: the
    distance is the reference's on disjoint pairs, <= 0 on meeting ones, and the checker's
    re-judged clearance is never above it (sound)."""
    from foci_ros.check import box_ellipsoid_distance, exact_sign_clearance
    from foci_ros.check import _sym6
    from foci_ros.splat import quat_to_rotmat

    rng = np.random.default_rng({"needle": 1, "disc": 2, "general": 3}[shape])
    half = ROBOT.box_size / 2
    n_disjoint = n_meet = 0
    for _ in range(30):
        q = rng.normal(size=4)
        sig = np.exp(rng.normal(np.log(0.08), 0.7, 3))
        if shape == "needle":
            sig[:2] = rng.uniform(1e-9, 1e-6, 2)
        elif shape == "disc":
            sig[0] = rng.uniform(1e-9, 1e-6)
        factor = quat_to_rotmat(q / np.linalg.norm(q)) * sig
        mu = rng.uniform(-1.0, 1.0, 3) * (half + 0.25)
        centre, yaw = np.zeros(3), float(rng.uniform(-3, 3))
        d = box_ellipsoid_distance(mu[None], factor[None], centre[None], np.array([yaw]), half, 2.0)[0]
        ref = _primal_reference(mu, factor, centre, yaw, half, 2.0, rng, starts=4)
        cov6 = _sym6((factor @ factor.T)[None])
        chk = exact_sign_clearance(mu[None], cov6, np.array([sig.min()]), centre[None], np.array([yaw]),
                                   half, 2.0, factor=factor[None])[0]
        if ref > 1e-6:
            n_disjoint += 1
            assert d == pytest.approx(ref, abs=1e-7)
            assert 0 < chk <= ref + 1e-9
        else:
            n_meet += 1
            assert d <= 1e-9 and chk <= 1e-9
    assert n_disjoint >= 8 and n_meet >= 3
