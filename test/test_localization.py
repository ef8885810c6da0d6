"""Tests of foci_ros.localization (ICP localization in a splat) and foci_ros.lidar_sim.

Scans are simulated by ray casting the built-in scenes' true surfaces (their triangle meshes);
the map is the scene's Gaussians. The lidar sits 0.2 m above the base, the base at the planning
height (0.55 m), so the lidar is 0.75 m above the floor.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foci_ros import localization as loc_mod
from foci_ros.config import ConfigError, FociConfig, LocalizationConfig
from foci_ros.geometry import matrix_to_xyzyaw, xyzyaw_to_matrix
from foci_ros.localization import LocalizationResult, MapLocalizer, localize_once, voxel_subsample
from foci_ros.scans import load_scan
from foci_ros.tools.localize import main as localize_cli

o3d = pytest.importorskip("open3d")
pytest.importorskip("kiss_icp")

from foci_ros import scenes  # noqa: E402
from foci_ros.tools.lidar_sim import LidarSimulator, beam_directions, simulate_scan  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "real"
KITTI = REAL / "kitti"
LIDAR_HEIGHT = 0.2
T_BASE_LIDAR = np.eye(4)
T_BASE_LIDAR[2, 3] = LIDAR_HEIGHT
EXTRINSIC = tuple(T_BASE_LIDAR.reshape(-1).tolist())


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error in metres, rotation error in degrees) of T_est vs T_true."""
    E = np.linalg.inv(T_true) @ T_est
    ang = math.degrees(math.acos(float(np.clip((np.trace(E[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return float(np.linalg.norm(E[:3, 3])), ang


@pytest.fixture(scope="module")
def corridor(builtin_scene):
    b = builtin_scene("corridor")
    return b, LidarSimulator(b.mesh_vertices, b.mesh_triangles)


@pytest.fixture(scope="module")
def pillars(builtin_scene):
    b = builtin_scene("pillars")
    return b, LidarSimulator(b.mesh_vertices, b.mesh_triangles)


def scan_at(sim: LidarSimulator, xyzyaw, seed: int = 0, T_base_lidar: np.ndarray = T_BASE_LIDAR) -> np.ndarray:
    return sim.scan(xyzyaw_to_matrix(xyzyaw) @ T_base_lidar, seed=seed)


# ----------------------------------------------------------------------------- lidar_sim
def test_beam_pattern():
    d = beam_directions(32, (-15.0, 15.0), 0.4)
    assert d.shape == (32 * 900, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    elev = np.degrees(np.arcsin(d[:, 2]))
    assert elev.min() == pytest.approx(-15.0) and elev.max() == pytest.approx(15.0)
    with pytest.raises(ValueError):
        beam_directions(0)
    with pytest.raises(ValueError):
        beam_directions(16, (10.0, -10.0))


def test_lidar_sim_ranges_in_a_box():
    box = o3d.geometry.TriangleMesh.create_box(4.0, 4.0, 4.0)
    v = np.asarray(box.vertices) - 2.0           # cube [-2, 2]^3 around the origin
    t = np.asarray(box.triangles)
    T = np.eye(4)
    T[:3, :3] = xyzyaw_to_matrix([0, 0, 0, 0.3])[:3, :3]  # rotated sensor: ranges still match
    pts = simulate_scan(v, t, T, n_beams=16, vertical_fov=(-10, 10), horizontal_res_deg=1.0,
                        range_noise_std=0.0)
    assert pts.shape == (16 * 360, 3)           # closed box: every ray hits
    pm = pts @ T[:3, :3].T                       # map frame
    np.testing.assert_allclose(np.abs(pm).max(axis=1), 2.0, atol=1e-4)  # on the cube's faces
    near = simulate_scan(v, t, T, n_beams=16, vertical_fov=(-10, 10), horizontal_res_deg=1.0,
                         range_noise_std=0.0, max_range=2.05)
    assert 0 < len(near) < len(pts)              # max_range drops the far (corner) returns


def test_lidar_sim_scene_scan(corridor):
    b, sim = corridor
    pts = scan_at(sim, b.start, seed=1)
    assert pts.dtype == np.float64 and pts.shape[1] == 3
    assert 20_000 < len(pts) <= 32 * 900          # ~29k rays, few misses inside the room
    again = scan_at(sim, b.start, seed=1)
    np.testing.assert_array_equal(pts, again)      # deterministic for a seed
    # noise-free points lie on the true surfaces
    clean = sim.scan(xyzyaw_to_matrix(b.start) @ T_BASE_LIDAR, range_noise_std=0.0)
    T = xyzyaw_to_matrix(b.start) @ T_BASE_LIDAR
    pm = (clean @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(b.mesh_vertices.astype(np.float32)),
                     o3d.core.Tensor(b.mesh_triangles.astype(np.uint32)))
    assert rc.compute_distance(o3d.core.Tensor(pm)).numpy().max() < 1e-3


# ----------------------------------------------------------------------------- helpers
def test_voxel_subsample_keeps_real_points():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (5000, 3))
    idx = voxel_subsample(pts, 0.25)
    keys = np.floor(pts[idx] / 0.25).astype(int)
    assert len(np.unique(keys, axis=0)) == len(idx) == 64          # one per occupied voxel
    pri = rng.uniform(size=len(pts))
    idx2 = voxel_subsample(pts, 0.25, priority=pri)
    allk = np.floor(pts / 0.25).astype(int)
    for i in idx2[:10]:                                              # the winner has max priority
        same = np.all(allk == allk[i], axis=1)
        assert pri[i] == pri[same].max()
    assert len(voxel_subsample(np.zeros((0, 3)), 0.1)) == 0


def test_config_validation():
    LocalizationConfig().validate()
    with pytest.raises(ValueError, match="min_fitness"):
        LocalizationConfig(min_fitness=1.5).validate()
    with pytest.raises(ValueError, match="lidar_to_base"):
        LocalizationConfig(lidar_to_base=(1.0,) * 16).validate()
    with pytest.raises(ValueError, match="icp_method"):
        LocalizationConfig(icp_method="magic").validate()
    with pytest.raises(ValueError, match="min_range"):
        LocalizationConfig(min_range=10.0, max_range=5.0).validate()


# ----------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("offset", [(0.5, 0.0, 10.0), (0.0, -0.5, -10.0), (-0.354, 0.354, 10.0),
                                    (0.354, 0.354, -10.0)])
def test_converges_from_half_metre_ten_degrees(corridor, offset):
    b, sim = corridor
    truth = np.array([-2.0, -1.0, scenes.PLANNING_HEIGHT, 0.4])
    scan = scan_at(sim, truth, seed=3)
    dx, dy, dyaw = offset
    init = truth + np.array([dx, dy, 0.0, math.radians(dyaw)])
    res = localize_once(b.scene, scan, init, LocalizationConfig(lidar_to_base=EXTRINSIC))
    assert res.accepted, res.reason
    e_t, e_r = pose_error(res.pose, xyzyaw_to_matrix(truth))
    e0_t, _ = pose_error(xyzyaw_to_matrix(init), xyzyaw_to_matrix(truth))
    assert e0_t > 0.45
    assert e_t < 0.05 and e_r < 1.0, (e_t, e_r)
    assert res.fitness >= 0.9 and res.inlier_rmse < 0.07
    # covariance: symmetric positive definite, small for a well-constrained room
    assert res.covariance.shape == (6, 6)
    np.testing.assert_allclose(res.covariance, res.covariance.T, atol=1e-15)
    assert np.linalg.eigvalsh(res.covariance).min() > 0
    assert np.sqrt(res.covariance[0, 0]) < 0.01


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_methods_agree(pillars):
    """The Gauss-Newton loop over the prebuilt NNS index and Open3D's registration_icp agree."""
    b, sim = pillars
    truth = b.start
    scan = scan_at(sim, truth, seed=4)
    init = truth + np.array([0.3, -0.2, 0.0, math.radians(5)])
    out = {}
    for method in ("gauss_newton", "open3d"):
        out[method] = localize_once(b.scene, scan, init,
                                    LocalizationConfig(lidar_to_base=EXTRINSIC, icp_method=method))
        assert out[method].accepted
        e_t, e_r = pose_error(out[method].pose, xyzyaw_to_matrix(truth))
        assert e_t < 0.05 and e_r < 1.0
    d_t, d_r = pose_error(out["gauss_newton"].pose, out["open3d"].pose)
    assert d_t < 0.005 and d_r < 0.1
    assert out["gauss_newton"].fitness == pytest.approx(out["open3d"].fitness, abs=0.01)
    assert out["gauss_newton"].inlier_rmse == pytest.approx(out["open3d"].inlier_rmse, abs=0.003)


def drive(start, n=20, step=0.2, dyaw_deg=2.0):
    """Poses (x, y, z, yaw) of a drive: ``step`` metres forward, then turn ``dyaw_deg``."""
    x, y, z, yaw = (float(v) for v in start)
    out = []
    for _ in range(n):
        out.append(np.array([x, y, z, yaw]))
        x += step * math.cos(yaw)
        y += step * math.sin(yaw)
        yaw += math.radians(dyaw_deg)
    return out


@pytest.mark.parametrize("use_odometry", [True, False])
@pytest.mark.slow
def test_drive_tracks_within_5cm(pillars, use_odometry):
    b, sim = pillars
    poses = drive(b.start)
    # precondition: the drive stays clear of the pillars (no scan from inside a solid)
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(b.mesh_vertices.astype(np.float32)),
                     o3d.core.Tensor(b.mesh_triangles.astype(np.uint32)))
    lid = np.array([[p[0], p[1], p[2] + LIDAR_HEIGHT] for p in poses], np.float32)
    assert rc.compute_distance(o3d.core.Tensor(lid)).numpy().min() > 0.3

    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC, use_odometry=use_odometry))
    loc.set_pose(poses[0] + np.array([0.2, -0.15, 0.0, math.radians(4)]))
    worst = 0.0
    for k, p in enumerate(poses):
        res = loc.update(scan_at(sim, p, seed=100 + k), stamp=0.1 * k)
        assert isinstance(res, LocalizationResult)
        assert res.accepted, (k, res.reason)
        e_t, e_r = pose_error(res.pose, xyzyaw_to_matrix(p))
        assert e_t < 0.05 and e_r < 1.0, (k, e_t, e_r)
        worst = max(worst, e_t)
        # map_to_odom @ odom pose reproduces the published pose
        if use_odometry:
            np.testing.assert_allclose(loc.map_to_odom @ res.odom_pose, res.pose, atol=1e-9)
        else:
            np.testing.assert_allclose(loc.map_to_odom, np.eye(4))
    assert loc.last_good is res
    np.testing.assert_allclose(res.pose_xyzyaw[:3], poses[-1][:3], atol=0.05)


def test_extrinsic_with_rotation(corridor):
    """A lidar mounted yawed by 90 deg and 0.3 m forward still localizes the base."""
    b, sim = corridor
    T_bl = xyzyaw_to_matrix([0.3, 0.0, 0.25, math.pi / 2])
    truth = np.array([2.0, 1.0, scenes.PLANNING_HEIGHT, -2.5])
    scan = scan_at(sim, truth, seed=5, T_base_lidar=T_bl)
    cfg = LocalizationConfig(lidar_to_base=tuple(T_bl.reshape(-1)))
    res = localize_once(b.scene, scan, truth + np.array([0.2, 0.2, 0.0, 0.1]), cfg)
    assert res.accepted
    e_t, e_r = pose_error(res.pose, xyzyaw_to_matrix(truth))
    assert e_t < 0.05 and e_r < 1.0


# ----------------------------------------------------------------------------- gate
@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_scan_of_another_scene_is_rejected_and_pose_kept(corridor, pillars):
    bc, simc = corridor
    bp, simp = pillars
    loc = MapLocalizer(bc.scene, LocalizationConfig(lidar_to_base=EXTRINSIC))
    poses = drive(np.array([-3.0, -1.5, scenes.PLANNING_HEIGHT, 0.3]), n=6, step=0.15, dyaw_deg=1.0)
    loc.set_pose(poses[0])
    for k, p in enumerate(poses[:3]):
        assert loc.update(scan_at(simc, p, seed=k)).accepted
    good = loc.last_good
    m2o = loc.map_to_odom
    # a scan of the pillars hall, against the corridor map
    foreign = scan_at(simp, bp.start, seed=9)
    res = loc.update(foreign)
    assert not res.accepted
    assert "fitness" in res.reason or "rmse" in res.reason
    assert res.fitness < 0.5 or res.inlier_rmse / 0.5 > 0.5     # gate distance 2 x 0.25 m voxel
    np.testing.assert_array_equal(loc.map_to_odom, m2o)              # correction kept
    assert loc.last_good is good
    np.testing.assert_allclose(res.pose, m2o @ res.odom_pose)         # pose = odometry prediction
    assert np.all(np.diag(res.covariance) >= 1e2)
    # tracking resumes with the right scans
    for k, p in enumerate(poses[3:]):
        r = loc.update(scan_at(simc, p, seed=10 + k))
        assert r.accepted, r.reason
        assert pose_error(r.pose, xyzyaw_to_matrix(p))[0] < 0.05


@pytest.mark.slow
def test_recovers_after_garbage_scans(corridor, pillars):
    """Four foreign scans while the robot keeps moving: rejected, then tracking resumes (the
    coarse ICP stages run again after ``relocalize_after`` consecutive rejections)."""
    bc, simc = corridor
    bp, simp = pillars
    loc = MapLocalizer(bc.scene, LocalizationConfig(lidar_to_base=EXTRINSIC))
    poses = drive(np.array([-3.2, -1.6, scenes.PLANNING_HEIGHT, 0.35]), n=12, step=0.12)
    loc.set_pose(poses[0])
    for k, p in enumerate(poses):
        garbage = 4 <= k < 8
        scan = scan_at(simp, bp.start, seed=k) if garbage else scan_at(simc, p, seed=k)
        r = loc.update(scan)
        assert r.accepted != garbage, (k, r.reason)
        if not garbage:
            assert pose_error(r.pose, xyzyaw_to_matrix(p))[0] < 0.05, k
    # KISS-ICP, fed the foreign scans, ran away (its constant-velocity model integrated a bogus
    # rotation); the scan was recovered from the last good pose and the odometry restarted.
    assert loc.n_odometry_resets == 1


@pytest.mark.slow
def test_hall_converges(builtin_scene):
    """The largest built-in map (243k Gaussians): seeded 0.5 m / 10 deg off, then a short drive."""
    b = builtin_scene("hall")
    sim = LidarSimulator(b.mesh_vertices, b.mesh_triangles)
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC))
    poses = drive(b.start, n=5)
    loc.set_pose(poses[0] + np.array([0.35, 0.35, 0.0, math.radians(-10)]))
    for k, p in enumerate(poses):
        r = loc.update(scan_at(sim, p, seed=k))
        assert r.accepted, r.reason
        e_t, e_r = pose_error(r.pose, xyzyaw_to_matrix(p))
        assert e_t < 0.05 and e_r < 1.0, (k, e_t, e_r)


# ----------------------------------------------------------------------------- hypotheses
#: what RViz's 2D Pose Estimate sends: 0.5 m and 15 degrees standard deviation
RVIZ_COV = np.diag([0.25, 0.25, 0.0, 0.0, 0.0, math.radians(15.0) ** 2])
#: a seed that says nothing of where the robot is (a fallback start)
NO_PRIOR = np.eye(6) * 1e6


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_symmetric_corridor_is_ambiguous_without_a_prior_and_resolved_by_an_initialpose(corridor):
    """The corridor is symmetric under a half turn about its centre: a scan at the default start
    fits equally at its twin (1.5, 0, -90 deg). From a seed that says nothing, both are
    hypotheses: rejected as ambiguous, both reported, the margin ~0. An operator's initialpose
    near the truth makes the twin implausible: accepted, the twin reported as the runner-up."""
    b, sim = corridor
    truth = np.asarray(b.start, dtype=float)            # (-1.5, 0, 90 deg)
    twin = np.array([1.5, 0.0, truth[2], -math.pi / 2])
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC, use_odometry=False))
    scan = scan_at(sim, truth, seed=4)
    for seed in (np.array([0.0, 0.0, truth[2], 0.0]), twin):   # the map's centre; the twin itself
        loc.reset()
        loc.set_pose(seed, covariance=NO_PRIOR)
        r = loc.update(scan)
        assert not r.accepted and r.ambiguous, r.reason
        assert r.reason.startswith("ambiguous") and "fit alike" in r.reason, r.reason
        assert abs(r.margin) < 0.05
        top = [np.array(h["pose"]) for h in r.hypotheses[:2]]
        for want in (truth, twin):
            assert any(np.linalg.norm(p[:2] - want[:2]) < 0.05 and abs(math.remainder(p[2] - want[3], 2 * math.pi))
                       < 0.05 for p in top), (want, r.hypotheses[:3])
        assert loc.last_good is None                      # nothing accepted, no map->odom change
    loc.reset()
    loc.set_pose(truth + np.array([0.25, -0.2, 0.0, math.radians(8)]), covariance=RVIZ_COV)
    r = loc.update(scan)
    assert r.accepted and not r.ambiguous, r.reason
    assert pose_error(r.pose, xyzyaw_to_matrix(truth))[0] < 0.03
    runner = r.hypotheses[1]
    assert not runner["plausible"] and np.linalg.norm(np.array(runner["pose"][:2]) - twin[:2]) < 0.05


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("cov", [RVIZ_COV, None], ids=["initialpose", "no_covariance"])
def test_a_wrong_seed_4m_away_is_not_accepted(corridor, cov):
    """Seeded 4 m from where the scan was taken (the other half of the corridor): ICP from the
    seed finds a fair fit near it (fitness ~0.83), but the truth fits clearly better (score
    margin > 0.2): rejected as ambiguous, the seed inconsistent, the truth among the hypotheses."""
    b, sim = corridor
    truth = np.array([-2.5, -1.5, scenes.PLANNING_HEIGHT, 0.0])
    seed = truth + np.array([4.0, 0.0, 0.0, 0.0])
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC, use_odometry=False))
    loc.set_pose(seed, covariance=cov)
    r = loc.update(scan_at(sim, truth, seed=5))
    assert not r.accepted and r.ambiguous, r.reason
    assert "fits better" in r.reason and "inconsistent" in r.reason, r.reason
    assert r.margin < -LocalizationConfig().min_margin
    poses = [np.array(h["pose"]) for h in r.hypotheses if h["valid"]]
    assert any(np.linalg.norm(p[:2] - truth[:2]) < 0.05 for p in poses), r.hypotheses
    np.testing.assert_allclose(r.pose_xyzyaw, seed, atol=1e-9)     # the estimate stays the seed
    # without the search (search_radius 0) the near fit was accepted: 4 m wrong
    old = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC, use_odometry=False, search_radius=0.0))
    old.set_pose(seed)
    r0 = old.update(scan_at(sim, truth, seed=5))
    assert r0.accepted and pose_error(r0.pose, xyzyaw_to_matrix(truth))[0] > 3.5


def test_planar_search_finds_the_pose_from_far_away(corridor):
    """The correlative search alone: from a seed 3 m and 120 degrees off, the true pose is among
    its candidates (within a grid step and a yaw step)."""
    b, sim = corridor
    truth = np.array([2.2, 1.1, scenes.PLANNING_HEIGHT, 2.0])
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC, use_odometry=False))
    pts = scan_at(sim, truth, seed=6)
    src = pts[voxel_subsample(pts, 0.25)] @ T_BASE_LIDAR[:3, :3].T + T_BASE_LIDAR[:3, 3]
    seed = xyzyaw_to_matrix(truth + np.array([-3.0, 0.0, 0.0, math.radians(120)]))
    cands = loc._map.planar_candidates(src, seed, 5.0, 6, 0.5, 20.0)
    assert 1 <= len(cands) <= 6
    errs = [pose_error(T, xyzyaw_to_matrix(truth)) for T in cands]
    assert any(t < 0.3 and r < 8.0 for t, r in errs), errs


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_foreign_scan_rejected_without_odometry(corridor, pillars):
    bc, _ = corridor
    bp, simp = pillars
    init = np.array([-2.0, -1.0, scenes.PLANNING_HEIGHT, 0.4])
    for pose in (bp.start, bp.goal):
        res = localize_once(bc.scene, scan_at(simp, pose, seed=2), init,
                            LocalizationConfig(lidar_to_base=EXTRINSIC))
        assert not res.accepted, (res.fitness, res.inlier_rmse)


def test_too_few_points_rejected(corridor):
    b, sim = corridor
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC))
    loc.set_pose(b.start)
    m2o = loc.map_to_odom
    res = loc.update(np.array([[1.0, 0.0, 0.0], [0.1, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    assert not res.accepted and "too few points" in res.reason
    np.testing.assert_array_equal(loc.map_to_odom, m2o)
    np.testing.assert_allclose(res.pose_xyzyaw, b.start, atol=1e-9)
    with pytest.raises(ValueError):
        loc.update(np.zeros((10, 2)))


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_deskew_path_with_timestamps(corridor):
    """deskew=True hands per-point times to KISS-ICP and aligns its motion-compensated frame."""
    b, sim = corridor
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC, deskew=True))
    poses = drive(np.array([-3.0, -1.5, scenes.PLANNING_HEIGHT, 0.3]), n=3, step=0.1)
    loc.set_pose(poses[0])
    for k, p in enumerate(poses):
        scan = scan_at(sim, p, seed=k)
        az = np.arctan2(scan[:, 1], scan[:, 0])           # a spinning lidar's time ~ azimuth
        r = loc.update(scan, timestamps=(az + np.pi) / (2 * np.pi))
        assert r.accepted and pose_error(r.pose, xyzyaw_to_matrix(p))[0] < 0.05
    with pytest.raises(ValueError, match="timestamps"):
        loc.update(scan, timestamps=np.zeros(3))


def test_set_pose_forms(corridor):
    b, _ = corridor
    loc = MapLocalizer(b.scene, LocalizationConfig(use_odometry=False))
    loc.set_pose(b.start)
    np.testing.assert_allclose(loc.predict(), xyzyaw_to_matrix(b.start))
    loc.set_pose(xyzyaw_to_matrix([1.0, 2.0, 0.5, 0.1]))
    np.testing.assert_allclose(matrix_to_xyzyaw(loc.predict()), [1.0, 2.0, 0.5, 0.1])
    with pytest.raises(ValueError):
        loc.set_pose(np.ones((4, 4)))
    with pytest.raises(ValueError):
        loc.set_pose([0.0, 0.0, np.nan, 0.0])


def test_map_target_prepared_once(corridor):
    b, _ = corridor
    loc = MapLocalizer(b.scene, LocalizationConfig())
    pts = loc.target_points
    assert 1000 < loc.n_map_points == len(pts) < len(b.scene)      # voxel-subsampled
    # floaters (opacity < 0.1) are excluded: every target point is a surface Gaussian mean
    keep = b.scene.opacities >= 0.1
    means = b.scene.means[keep].astype(np.float64)
    from scipy.spatial import cKDTree
    assert cKDTree(means).query(pts)[0].max() < 1e-6
    assert loc.n_estimated_normals == 0                              # flat Gaussians carry normals
    with pytest.raises(ValueError):
        MapLocalizer(b.scene.subset(np.arange(5)), LocalizationConfig())


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_isotropic_gaussians_get_estimated_normals(corridor):
    """Point-only splats (isotropic Gaussians) have no meaningful smallest axis: normals are
    estimated from the neighbours, and localization still works."""
    from foci_ros.splat import GaussianScene

    b, sim = corridor
    sc = b.scene
    iso = GaussianScene(means=sc.means, scales=np.full_like(sc.scales, 0.03),
                        rotations=np.tile(np.array([1.0, 0, 0, 0], np.float32), (len(sc), 1)),
                        opacities=sc.opacities, name="iso")
    truth = np.array([-2.0, -1.0, scenes.PLANNING_HEIGHT, 0.4])
    cfg = LocalizationConfig(lidar_to_base=EXTRINSIC)
    loc = MapLocalizer(iso, cfg)
    assert loc.n_estimated_normals == loc.n_map_points
    res = localize_once(iso, scan_at(sim, truth, seed=6), truth + np.array([0.3, 0.3, 0, 0.1]), cfg)
    assert res.accepted
    e_t, e_r = pose_error(res.pose, xyzyaw_to_matrix(truth))
    assert e_t < 0.05 and e_r < 1.0


# ----------------------------------------------------------------------------- files / CLI
@pytest.fixture(scope="module")
def scan_files(tmp_path_factory, corridor, pillars):
    """A corridor scan (truth known) and a pillars scan, as PCD, PLY and KITTI .bin."""
    d = tmp_path_factory.mktemp("scans")
    bc, simc = corridor
    bp, simp = pillars
    truth = np.array([-2.0, -1.0, scenes.PLANNING_HEIGHT, 0.4])
    pts = scan_at(simc, truth, seed=7)
    foreign = scan_at(simp, bp.start, seed=8)
    files = {}
    for name, arr in (("corridor", pts), ("pillars", foreign)):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(arr))
        for ext in (".pcd", ".ply"):
            f = d / f"{name}{ext}"
            assert o3d.io.write_point_cloud(str(f), pc)
            files[name + ext] = f
        f = d / f"{name}.bin"
        np.column_stack([arr, np.ones(len(arr))]).astype("<f4").tofile(f)
        files[name + ".bin"] = f
    return truth, pts, files


@pytest.mark.parametrize("ext", [".pcd", ".ply", ".bin"])
def test_load_scan_round_trip(scan_files, ext):
    _, pts, files = scan_files
    got = load_scan(files["corridor" + ext])
    assert got.dtype == np.float64 and got.shape == pts.shape
    np.testing.assert_allclose(got, pts, atol=1e-5 * (1 + np.abs(pts).max()))  # float32 storage


def test_load_scan_npy(tmp_path):
    a = np.random.default_rng(0).normal(size=(50, 4))
    np.save(tmp_path / "s.npy", a)
    np.testing.assert_allclose(load_scan(tmp_path / "s.npy"), a[:, :3])


def test_load_scan_bad_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_scan(tmp_path / "missing.pcd")
    (tmp_path / "short.bin").write_bytes(b"\x00" * 10)
    with pytest.raises(ValueError, match="(?i)kitti"):
        load_scan(tmp_path / "short.bin")
    (tmp_path / "garbage.ply").write_bytes(b"hello, not a ply\n")
    with pytest.raises(ValueError, match="PLY"):
        load_scan(tmp_path / "garbage.ply")
    (tmp_path / "garbage.pcd").write_bytes(b"\x00\x01\x02 binary junk")
    with pytest.raises(ValueError, match="PCD"):
        load_scan(tmp_path / "garbage.pcd")
    (tmp_path / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
                                        "property float y\nproperty float z\nend_header\n")
    with pytest.raises(ValueError, match="no"):
        load_scan(tmp_path / "empty.ply")
    # truncated files: Open3D alone would return partial (or, for ASCII PCD, uninitialised) points
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(1).normal(size=(500, 3))))
    for name, kw in (("bin.pcd", {}), ("ascii.pcd", {"write_ascii": True}), ("cmp.pcd", {"compressed": True}),
                     ("bin.ply", {}), ("ascii.ply", {"write_ascii": True})):
        f = tmp_path / name
        assert o3d.io.write_point_cloud(str(f), pc, **kw)
        assert len(load_scan(f)) == 500                      # intact: reads
        data = f.read_bytes()
        f.write_bytes(data[: len(data) * 2 // 3])
        with pytest.raises(ValueError, match="truncated|PLY|PCD"):
            load_scan(f)
    (tmp_path / "noxyz.pcd").write_text("# .PCD v0.7\nFIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                                        "WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n")
    with pytest.raises(ValueError, match="x, y, z"):
        load_scan(tmp_path / "noxyz.pcd")
    (tmp_path / "scan.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="unknown scan format"):
        load_scan(tmp_path / "scan.txt")


def test_cli_accepts(scan_files, tmp_path, capsys):
    truth, _, files = scan_files
    out = tmp_path / "r.json"
    init = truth + np.array([0.3, -0.3, 0.0, 0.1])
    rc = localize_cli(["corridor", str(files["corridor.pcd"]), "--init", *map(str, init),
                       "--lidar-height", str(LIDAR_HEIGHT), "--json", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "pose x=" in printed and "fitness=" in printed and "accepted" in printed
    doc = json.loads(out.read_text())
    assert doc["accepted"] is True and doc["reason"] == "ok"
    np.testing.assert_allclose(doc["pose_xyzyaw"][:3], truth[:3], atol=0.05)
    assert np.array(doc["pose"]).shape == (4, 4) and np.array(doc["covariance"]).shape == (6, 6)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_cli_reads_the_node_parameter_file(scan_files, tmp_path, capsys):
    """``foci localize --config YAML`` reads the node's parameter file (config.load_config): its
    localization.* values apply (a strict max_rmse rejects the scan), options override them."""
    truth, _, files = scan_files
    T = np.eye(4)
    T[2, 3] = LIDAR_HEIGHT
    yaml_file = tmp_path / "planner.yaml"
    yaml_file.write_text("/**:\n  ros__parameters:\n    localization:\n      max_rmse: 0.02\n"
                         f"      lidar_to_base: {T.reshape(-1).tolist()}\n    node:\n      base_frame: body\n")
    args = ["corridor", str(files["corridor.pcd"]), "--init", *map(str, truth), "--config", str(yaml_file)]
    assert localize_cli(args) == 1
    assert "max_rmse 0.02" in capsys.readouterr().out
    assert localize_cli(args + ["--max-rmse", "0.5"]) == 0       # the option overrides the file
    assert "accepted" in capsys.readouterr().out
    # the repository's own parameter file (what the node loads) works as it is
    assert localize_cli(["corridor", str(files["corridor.pcd"]), "--init", *map(str, truth),
                         "--lidar-height", str(LIDAR_HEIGHT), "--config", str(REPO / "config" / "planner.yaml")]) == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    localization:\n      max_rmse: 7.0\n")
    assert localize_cli(["corridor", str(files["corridor.pcd"]), "--config", str(bad)]) == 2
    assert "localization.max_rmse" in capsys.readouterr().err


def test_cli_scene_from_ply(scan_files, tmp_path, capsys):
    truth, _, files = scan_files
    ply = tmp_path / "corridor_splat.ply"
    scenes.write("corridor", ply)
    init = truth + np.array([-0.2, 0.2, 0.0, -0.1])
    rc = localize_cli([str(ply), str(files["corridor.ply"]), "--init", *map(str, init),
                       "--lidar-height", str(LIDAR_HEIGHT)])
    assert rc == 0, capsys.readouterr()
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("pose"))
    vals = dict(kv.split("=") for kv in line.split()[1:5])
    np.testing.assert_allclose([float(vals["x"]), float(vals["y"])], truth[:2], atol=0.05)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_cli_rejects_foreign_scan(scan_files, tmp_path, capsys):
    truth, _, files = scan_files
    out = tmp_path / "r.json"
    rc = localize_cli(["corridor", str(files["pillars.bin"]), "--init", *map(str, truth),
                       "--lidar-height", str(LIDAR_HEIGHT), "--json", str(out)])
    assert rc == 1
    assert "REJECTED" in capsys.readouterr().out
    assert json.loads(out.read_text())["accepted"] is False


def test_cli_bad_input(scan_files, tmp_path, capsys):
    _, _, files = scan_files
    (tmp_path / "bad.pcd").write_bytes(b"junk")
    cases = [
        ["corridor", str(tmp_path / "bad.pcd")],
        ["corridor", str(tmp_path / "nope.bin")],
        ["no_such_scene", str(files["corridor.bin"])],
        [str(tmp_path / "nope.ply"), str(files["corridor.bin"])],
        ["corridor", str(files["corridor.bin"]), "--max-rmse", "-1"],
        ["corridor"],                                   # argparse error
    ]
    for argv in cases:
        assert localize_cli(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err and "error" in err[-1], argv


# ----------------------------------------------------------------------------- import hygiene
@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_core_imports_without_open3d_or_kiss_icp():
    code = ("import sys, foci_ros.localization, foci_ros.scans, foci_ros.tools.lidar_sim; "
            "bad = [m for m in ('open3d', 'kiss_icp') if m in sys.modules]; "
            "assert not bad, bad")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert hasattr(loc_mod, "MapLocalizer")


def test_one_localization_config_validated_like_every_group():
    # the node's parameters and the localizer's config are the same dataclass: a flat-name update
    # goes through the parameter specs, then the group's cross-field rules
    cfg = FociConfig().updated({"localization.max_rmse": 0.05})
    assert isinstance(cfg.localization, LocalizationConfig) and cfg.localization.max_rmse == 0.05
    with pytest.raises(ConfigError, match="min_range"):
        FociConfig().updated({"localization.min_range": 40.0})
    with pytest.raises(ConfigError, match="rigid"):
        FociConfig().updated({"localization.lidar_to_base": [2.0] + [0.0] * 15})
    with pytest.raises(ConfigError, match="coarse_correspondences"):
        FociConfig().updated({"localization.coarse_correspondences": [1.0, -1.0]})


# ----------------------------------------------------------------------------- real scans (KITTI)
#: what a KITTI (Velodyne HDL-64, 120k points, 80 m) user sets; everything else is the default
KITTI_CFG = dict(max_range=80.0, odom_voxel_size=1.0)


def points_scene(points: np.ndarray, sigma: float = 0.05):
    """A point-cloud map: one isotropic Gaussian (sigma metres) per point, opacity 1."""
    from foci_ros.splat import GaussianScene
    n = len(points)
    return GaussianScene(points, np.full((n, 3), sigma), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), np.ones(n))


@pytest.fixture(scope="module")
def kitti():
    if not KITTI.is_dir():
        pytest.skip(f"real data not found at {KITTI}")
    scans = [load_scan(KITTI / f"{i:06d}.bin") for i in range(4)]
    loc = MapLocalizer(points_scene(scans[0]), LocalizationConfig(use_odometry=False, **KITTI_CFG))
    return scans, loc


@pytest.fixture(scope="module")
def kiss_odometry(kitti):
    """KISS-ICP's own frame-to-frame odometry on the four scans, as (4, 4) poses of scans 0-3 in
    scan 0's frame.

    Its default 100 m range, at the voxel size the map ICP subsamples the scan with (0.25 m).
    Measured: KISS-ICP's own result depends on its voxel by up to 5 cm on these four scans (scan 2
    at 1.392 / 1.413 / 1.431 m forward with 0.25 / 0.5 / 1 m voxels; its adaptive threshold is
    still at its start value after so few scans); the dataset's reference is ~0.69 m per frame."""
    from foci_ros.tools.bench_localization import kiss_reference
    scans, _ = kitti
    return kiss_reference(scans)


@pytest.mark.slow
def test_kitti_scans_accepted_and_match_kiss_icp_odometry(kitti, kiss_odometry):
    """Real Velodyne scans 1-3 against a map made of scan 0, each from identity: accepted by the
    gate, and their forward motion within 5 cm of KISS-ICP's own frame-to-frame odometry."""
    scans, loc = kitti
    for i in (1, 2, 3):
        loc.reset()
        loc.set_pose(np.zeros(4))
        r = loc.update(scans[i])
        assert r.accepted, (i, r.reason)
        ref = kiss_odometry[i]
        assert abs(r.pose[0, 3] - ref[0, 3]) < 0.05, (i, r.pose[0, 3], ref[0, 3])
        assert np.linalg.norm(r.pose[:2, 3] - ref[:2, 3]) < 0.05
        e_t, e_r = pose_error(r.pose, ref)
        assert e_r < 0.5, (i, e_r)
        # the README's reference motion: ~0.69 m per frame forward
        assert 0.6 * i < r.pose[0, 3] < 0.75 * i
        # the gate's quantities on real data: well inside the defaults, independent of noise
        ev = loc.last_evaluation
        assert ev["fitness"] > 0.8 and ev["rmse_ratio"] < 0.4 and ev["conditioning"] > 0.05, ev


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_kitti_tracking_with_robot_odometry(kitti, kiss_odometry):
    """The robot's own odometry as the prediction (``odom_pose``): KISS-ICP is not run,
    map_to_odom is the correction between the map pose and that odometry."""
    scans, loc = kitti
    loc.reset()
    loc.set_pose(np.zeros(4))
    drift = xyzyaw_to_matrix([0.0, 0.0, 0.0, math.radians(0.5)])     # odometry with a yaw bias
    odom = np.eye(4)
    for i in range(4):
        if i:
            step = np.linalg.inv(kiss_odometry[i - 1]) @ kiss_odometry[i]
            odom = odom @ step @ drift
        r = loc.update(scans[i], odom_pose=odom)
        assert r.accepted, (i, r.reason)
        np.testing.assert_allclose(r.odom_pose, odom)
        np.testing.assert_allclose(loc.map_to_odom @ odom, r.pose, atol=1e-9)
        assert np.linalg.norm(r.pose[:2, 3] - kiss_odometry[i][:2, 3]) < 0.05
    # the correction absorbed the odometry's 1.5 degrees of yaw drift
    assert abs(math.degrees(matrix_to_xyzyaw(loc.map_to_odom)[3]) + 1.5) < 0.3


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_kitti_foreign_scan_rejected(kitti):
    """A real indoor scan (ScanNet room) against the KITTI street map: rejected, with the reason."""
    scans, loc = kitti
    room = np.fromfile(REAL / "scannet_scene0000_00.bin", dtype="<f4").reshape(-1, 6)[:, :3].astype(float)
    room = room - np.array([4.2, 4.3, 1.7])       # sensor-centred, as a scan would be
    loc.reset()
    loc.set_pose(np.zeros(4))
    r = loc.update(room)
    assert not r.accepted
    # the coarse stages slide it metres into the street: poor RMSE, and far from the seed
    assert "inlier_rmse" in r.reason or "fitness" in r.reason, r.reason
    assert r.fitness < 0.5 or r.inlier_rmse / 0.5 > 0.5


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("name", ["corridor", "pillars", "hall"])
def test_simulated_indoor_scan_against_the_kitti_map_rejected_on_quality(kitti, builtin_scene, name):
    """A built-in scene's scan against the KITTI street map: the coarse stages find a fit with up
    to 0.67 fitness, but its RMSE / gate distance (0.47-0.49) or fitness fails -- not only the
    seed-distance check (measured: the corridor scan passed fitness and a 0.5 RMSE bound)."""
    scans, loc = kitti
    b = builtin_scene(name)
    sim = LidarSimulator(b.mesh_vertices, b.mesh_triangles)
    loc.reset()
    loc.set_pose(np.zeros(4))
    r = loc.update(scan_at(sim, b.start, seed=1))
    assert not r.accepted
    assert "inlier_rmse" in r.reason or "fitness" in r.reason, r.reason


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("seed", [[0.0, 3.0, 0.0, 0.5], [10.0, -4.0, 0.0, 2.0], [5.0, 0.0, 0.0, 0.0]])
def test_kitti_scan_in_the_wrong_place_rejected(kitti, seed):
    """Scan 2 seeded metres away from where it was taken: whatever ICP converges to is rejected,
    with the reason (poor fitness / RMSE, or too far from the seed)."""
    scans, loc = kitti
    loc.reset()
    loc.set_pose(np.array(seed))
    r = loc.update(scans[2])
    assert not r.accepted, (seed, r.pose_xyzyaw)
    assert any(k in r.reason for k in ("fitness", "inlier_rmse", "disagrees with the seed")), r.reason
    np.testing.assert_allclose(r.pose_xyzyaw, seed, atol=1e-9)     # the estimate stays the seed


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_single_wall_is_degenerate(corridor):
    """A scan that sees one wall only (the corridor's end wall at x = -4, no floor) fits the map
    perfectly but leaves two translations and a rotation free: rejected as degenerate."""
    b, sim = corridor
    pose = np.array([-3.0, -0.5, scenes.PLANNING_HEIGHT, math.pi])
    T = xyzyaw_to_matrix(pose) @ T_BASE_LIDAR
    pts = scan_at(sim, pose, seed=3)
    world = pts @ T[:3, :3].T + T[:3, 3]
    wall = pts[(world[:, 0] < -3.9) & (world[:, 2] > 0.1) & (np.abs(world[:, 1]) < 2.3)]
    assert len(wall) > 500
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC))
    loc.set_pose(pose)
    r = loc.update(wall)
    assert not r.accepted
    assert "degenerate" in r.reason, r.reason
    assert r.conditioning < 1e-3
    assert r.fitness > 0.9               # the fit itself is fine: only the conditioning fails
    # the floor alone leaves the horizontal motion free: rejected too (the unconstrained ICP
    # slides off, or the conditioning says so)
    floor = pts[world[:, 2] < 0.05]
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC))   # fresh KISS-ICP
    loc.set_pose(pose)
    r = loc.update(floor)
    assert not r.accepted, r.reason
    # the full scan from the same pose is well conditioned and accepted
    loc = MapLocalizer(b.scene, LocalizationConfig(lidar_to_base=EXTRINSIC))
    loc.set_pose(pose)
    r = loc.update(pts)
    assert r.accepted, r.reason
    assert r.conditioning > 2 * LocalizationConfig().min_conditioning


def test_prediction_disagreement_rejected(pillars):
    """While tracking, an alignment far from the (robot odometry) prediction is rejected: the
    odometry says 2 m, the scan and map say 0.2 m."""
    b, sim = pillars
    cfg = LocalizationConfig(lidar_to_base=EXTRINSIC, max_prediction_translation=0.3)
    loc = MapLocalizer(b.scene, cfg)
    poses = drive(b.start, n=3)
    loc.set_pose(poses[0])
    odom = [xyzyaw_to_matrix(p) for p in poses]
    for k in range(2):
        assert loc.update(scan_at(sim, poses[k], seed=k), odom_pose=odom[k]).accepted
    m2o = loc.map_to_odom
    jump = odom[2].copy()
    jump[0, 3] += 0.45     # within the ICP's 0.5 m reach, beyond the 0.3 m agreement bound
    r = loc.update(scan_at(sim, poses[2], seed=2), odom_pose=jump)
    assert not r.accepted and "disagrees with the prediction" in r.reason, r.reason
    np.testing.assert_array_equal(loc.map_to_odom, m2o)


@pytest.mark.slow
def test_bench_kitti_stage(kitti):
    """The benchmark's real-scan stage runs every prediction mode, accepts every scan, and stays
    within 5 cm of KISS-ICP's odometry (its times are reported, not asserted)."""
    from foci_ros.tools.bench_localization import run_kitti
    rows = run_kitti(KITTI, repeats=1)
    assert [r["prediction"] for r in rows] == ["robot", "kiss", "none", "identity"]
    for r in rows:
        assert r["scans"] == 3 and r["accepted"] == 3, r
        assert r["max_err_m"] < 0.05, r
        assert r["icp_points_mean"] <= LocalizationConfig().max_icp_points
        assert r["median_ms"] > 0 and r["cpu_median_ms"] > 0


@pytest.mark.slow
def test_cli_kitti_pair_from_identity(kitti, kiss_odometry, tmp_path, capsys):
    """The reference trial: `foci localize MAP SCAN --init 0 0 0 0` with real Velodyne scans (the
    map a point file, Gaussians from its points) is accepted, at KISS-ICP's forward motion."""
    out = tmp_path / "r.json"
    rc = localize_cli([str(KITTI / "000000.bin"), str(KITTI / "000002.bin"), "--init", "0", "0", "0", "0",
                       "--json", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    doc = json.loads(out.read_text())
    assert doc["accepted"] and doc["reason"] == "ok"
    assert abs(doc["pose_xyzyaw"][0] - kiss_odometry[2][0, 3]) < 0.05, doc["pose_xyzyaw"]


def test_gate_reuse_of_the_last_icp_query_matches_a_fresh_one(kitti):
    """evaluate(reuse_last_query=True) after a converged Gauss-Newton ICP gives the quantities of
    a fresh query at the final pose (it used the query before the last sub-millimetre step)."""
    from foci_ros.registration import voxel_subsample as vs
    scans, loc = kitti
    target = loc._map
    src = scans[1][vs(scans[1], 0.25)][::5]
    T = target.align(src, xyzyaw_to_matrix([0.65, 0.0, 0.0, 0.0]), stats=False)[0]
    assert target._last_query is not None and target._last_query[0] is src      # converged
    reused = target.evaluate(src, T, reuse_last_query=True)
    fresh = target.evaluate(src, T)
    assert abs(reused["fitness"] - fresh["fitness"]) < 0.005
    assert abs(reused["inlier_rmse"] - fresh["inlier_rmse"]) < 0.002
    assert reused["conditioning"] == pytest.approx(fresh["conditioning"], rel=0.02)
    # other points (or no converged ICP) get a fresh query
    other = src[::2].copy()
    np.testing.assert_allclose(target.evaluate(other, T, reuse_last_query=True)["fitness"],
                               target.evaluate(other, T)["fitness"])
