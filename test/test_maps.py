"""Point-cloud maps (LiDAR / RGB-D points as Gaussians with kNN covariances) and the
config-driven loader."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from foci_ros.config import load_config
from foci_ros.maps import is_point_map, knn_gaussians, load_configured
from foci_ros.geometry import quat_to_rotmat
from foci_ros.splat import SplatError

# ../shared beside the checkout (the main one), else the machine's shared data (worktrees)
REAL = next((p for p in (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real",
                         Path("/work/shared/data/real")) if p.is_dir()), Path("/nonexistent"))


def _plane(n=4000, noise=0.001, seed=0):
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
    normal = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    a = np.cross(normal, [1.0, 0, 0]); a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    pts = u[:, None] * a + v[:, None] * b + rng.normal(0, noise, n)[:, None] * normal + [1.0, 2.0, 0.5]
    return pts, normal


def test_knn_covariances_are_flat_along_a_plane_with_the_floor():
    pts, normal = _plane()
    sig, quat = knn_gaussians(pts, k=12, min_sigma=0.01)
    r = quat_to_rotmat(quat)
    smallest = r[np.arange(len(pts)), :, np.argmin(sig, axis=1)]
    assert np.median(np.abs(smallest @ normal)) > 0.99
    assert np.allclose(sig.min(axis=1), 0.01)             # noise 1 mm < floor: the floor holds
    assert np.median(np.sort(sig, axis=1)[:, 1]) > 0.02    # tangent sigmas ~ the point spacing


def test_knn_without_floor_matches_the_sample_covariance():
    pts, _ = _plane(noise=0.02)
    sig, quat = knn_gaussians(pts, k=10, min_sigma=1e-6)
    from scipy.spatial import cKDTree
    _, idx = cKDTree(pts).query(pts[5:6], k=10)
    nb = pts[idx[0]] - pts[idx[0]].mean(axis=0)
    r = quat_to_rotmat(quat[5])
    np.testing.assert_allclose(r @ np.diag(sig[5] ** 2) @ r.T, nb.T @ nb / 10, atol=1e-9)
    assert np.linalg.det(quat_to_rotmat(quat)).min() > 0.99


@pytest.mark.parametrize("ext", [".npy", ".bin", ".ply", ".pcd"])
def test_point_files_load_as_knn_gaussians(tmp_path, ext):
    pts, normal = _plane(n=2000)
    p = tmp_path / f"map{ext}"
    if ext == ".npy":
        np.save(p, pts)
    elif ext == ".bin":
        np.column_stack([pts, np.zeros(len(pts))]).astype("<f4").tofile(p)
    elif ext == ".pcd":
        head = (f"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(pts)}\n"
                f"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA ascii\n")
        p.write_text(head + "\n".join(f"{x:.7f} {y:.7f} {z:.7f}" for x, y, z in pts) + "\n")
    else:
        import plyfile
        arr = np.zeros(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
        for i, k in enumerate("xyz"):
            arr[k] = pts[:, i]
        plyfile.PlyData([plyfile.PlyElement.describe(arr, "vertex")]).write(str(p))
    assert is_point_map(p)
    cfg = load_config(None, {"scene.scale": 2.0})
    sc, built = load_configured(cfg.scene, str(p))
    assert built is None and len(sc) == len(pts)
    np.testing.assert_allclose(sc.means, 2.0 * pts, atol=1e-5)
    assert np.median(np.abs(sc.normals() @ normal)) > 0.99
    assert np.allclose(sc.scales.min(axis=1), cfg.scene.min_sigma, rtol=1e-5)


def test_knn_zero_keeps_the_isotropic_point_ply(tmp_path):
    import plyfile
    pts, _ = _plane(n=500)
    arr = np.zeros(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    for i, k in enumerate("xyz"):
        arr[k] = pts[:, i]
    p = tmp_path / "m.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(arr, "vertex")]).write(str(p))
    sc, _ = load_configured(load_config(None, {"scene.knn": 0}).scene, str(p))
    assert np.allclose(sc.scales, 0.05)


def test_splat_ply_is_not_a_point_map(tmp_path, builtin_scene):
    from foci_ros.ply import save_ply
    p = tmp_path / "s.ply"
    save_ply(builtin_scene("corridor").scene.subset(np.arange(100)), p)
    assert not is_point_map(p)


def test_bad_bin_layout_size_is_a_clear_error(tmp_path):
    p = tmp_path / "x.bin"
    np.zeros(10 * 4, dtype="<f4").tofile(p)  # 160 bytes: 10 KITTI records, not 24-byte ones
    with pytest.raises(SplatError, match="scannet"):
        load_configured(load_config(None, {"scene.point_layout": "scannet"}).scene, str(p))


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.skipif(not (REAL / "scannet_scene0000_00.bin").is_file(), reason="real data missing")
def test_real_scannet_room():
    cfg = load_config(None, {"scene.point_layout": "scannet"})
    sc, _ = load_configured(cfg.scene, str(REAL / "scannet_scene0000_00.bin"))
    assert len(sc) == 40684
    lo, hi = sc.bounds()
    np.testing.assert_allclose(lo, [0, 0, 0], atol=0.05)
    np.testing.assert_allclose(hi, [8.4, 8.7, 3.0], atol=0.1)
    # floor points (z < 0.05) get Gaussians whose thin axis is vertical
    floor = sc.means[:, 2] < 0.05
    assert np.median(np.abs(sc.normals()[floor, 2])) > 0.9
