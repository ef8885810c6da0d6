"""Tests for foci_ros.splat and foci_ros.ply: PLY I/O, validation, transforms and the data model
(and the quaternion helpers of foci_ros.geometry they use)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from foci_ros.geometry import quat_to_rotmat
from foci_ros.ply import load_ply, save_ply
from foci_ros.ply_header import read_ply_header
from foci_ros.splat import GaussianScene, SplatError, covariances_from, flat_surface_rotation

ROOT = Path(__file__).resolve().parents[1]

FORMATS = {
    "binary_little_endian": "<",
    "binary_big_endian": ">",
    "ascii": None,
}
SPLAT_FIELDS = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]


# ---------------------------------------------------------------------------
# helpers: an independent PLY writer (does not use plyfile or save_ply)
# ---------------------------------------------------------------------------


def make_ply(fields: dict[str, np.ndarray], fmt: str = "binary_little_endian",
             types: dict[str, str] | None = None, count: int | None = None,
             extra_header: tuple[str, ...] = ()) -> bytes:
    """Raw PLY bytes with one vertex element holding ``fields`` (float32 unless ``types``)."""
    types = types or {}
    names = list(fields)
    n = len(next(iter(fields.values()))) if fields else 0
    np_types = {"float": "f4", "double": "f8", "int": "i4", "uchar": "u1"}
    lines = ["ply", f"format {fmt} 1.0", *extra_header,
             f"element vertex {n if count is None else count}"]
    lines += [f"property {types.get(k, 'float')} {k}" for k in names]
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode("ascii")
    if fmt == "ascii":
        rows = []
        for i in range(n):
            rows.append(" ".join(repr(float(fields[k][i])) if types.get(k, "float") in
                                 ("float", "double") else str(int(fields[k][i])) for k in names))
        return head + ("\n".join(rows) + ("\n" if rows else "")).encode("ascii")
    bo = FORMATS[fmt]
    dt = np.dtype([(k, bo + np_types[types.get(k, "float")]) for k in names])
    arr = np.zeros(n, dtype=dt)
    for k in names:
        arr[k] = fields[k]
    return head + arr.tobytes()


def splat_fields(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random INRIA-layout raw fields (log scales, logit opacity, unnormalised quats)."""
    rng = np.random.default_rng(seed)
    f = {k: np.zeros(n, np.float32) for k in SPLAT_FIELDS}
    for i, k in enumerate("xyz"):
        f[k] = rng.uniform(-5, 5, n).astype(np.float32)
    f["opacity"] = rng.normal(0, 3, n).astype(np.float32)
    for i in range(3):
        f[f"scale_{i}"] = rng.uniform(-7, 0, n).astype(np.float32)
    q = rng.normal(size=(n, 4)) * rng.uniform(0.2, 3.0, (n, 1))
    for i in range(4):
        f[f"rot_{i}"] = q[:, i].astype(np.float32)
    return f


def random_scene(n: int = 200, seed: int = 1) -> GaussianScene:
    rng = np.random.default_rng(seed)
    return GaussianScene(
        means=rng.uniform(-10, 10, (n, 3)),
        scales=np.exp(rng.uniform(-6, 0.5, (n, 3))),
        rotations=rng.normal(size=(n, 4)),
        opacities=rng.uniform(0, 1, n),
        name="rand",
    )


def write(tmp_path: Path, data: bytes, name: str = "s.ply") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


# ---------------------------------------------------------------------------
# round trips
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_round_trip(tmp_path: Path, fmt: str) -> None:
    scene = random_scene()
    # include the opacity extremes that get clipped before the logit
    scene.opacities[:3] = [0.0, 1.0, 0.5]
    p = tmp_path / "rt.ply"
    save_ply(scene, p, binary=fmt != "ascii", byte_order=FORMATS[fmt] or "<")
    n, names, got_fmt = read_ply_header(p)
    assert (n, got_fmt) == (len(scene), fmt)
    assert names == SPLAT_FIELDS
    s2 = load_ply(p)
    assert s2.name == "rt"
    for a in ("means", "scales", "rotations", "opacities"):
        assert getattr(s2, a).dtype == np.float32
    # EXACT: means and rotations are stored as float32 verbatim.
    np.testing.assert_array_equal(s2.means, scene.means)
    np.testing.assert_array_equal(s2.rotations, scene.rotations)
    # APPROXIMATE: scales/opacities go through a float32 log / logit (rtol 1e-6);
    # opacities 0 and 1 are clipped to [1e-6, 1 - 1e-6] first.
    np.testing.assert_allclose(s2.scales, scene.scales, rtol=1e-6)
    np.testing.assert_allclose(s2.opacities[3:], scene.opacities[3:], rtol=1e-6)
    np.testing.assert_allclose(s2.opacities[:3], [1e-6, 1 - 1e-6, 0.5], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(s2.covariances, scene.covariances, rtol=1e-5, atol=1e-12)
    # EXACT: a scene that came from a file is a fixed point of save -> load
    # (the stored float32 log/logit values reproduce it bit for bit).
    p3 = tmp_path / "rt3.ply"
    save_ply(s2, p3, binary=fmt != "ascii", byte_order=FORMATS[fmt] or "<")
    s3 = load_ply(p3)
    for a in ("means", "scales", "rotations", "opacities", "covariances"):
        np.testing.assert_array_equal(getattr(s3, a), getattr(s2, a))


def test_file_fields_round_trip_exact(tmp_path: Path) -> None:
    """EXACT: load -> save reproduces the loaded scene from the file's float32 fields."""
    f = splat_fields(500, seed=3)
    s1 = load_ply(write(tmp_path, make_ply(f)))
    save_ply(s1, tmp_path / "b.ply")
    s2 = load_ply(tmp_path / "b.ply")
    for a in ("means", "scales", "rotations", "opacities"):
        np.testing.assert_array_equal(getattr(s2, a), getattr(s1, a))
    # and the decoding itself: exp / sigmoid / normalisation in float64, cast once
    np.testing.assert_array_equal(
        s1.scales[:, 1], np.exp(f["scale_1"].astype(np.float64)).astype(np.float32))
    np.testing.assert_array_equal(
        s1.opacities, (1 / (1 + np.exp(-f["opacity"].astype(np.float64)))).astype(np.float32))
    q = np.stack([f[f"rot_{i}"] for i in range(4)], 1).astype(np.float64)
    np.testing.assert_allclose(s1.rotations, q / np.linalg.norm(q, axis=1, keepdims=True),
                               rtol=0, atol=1e-7)


def test_same_data_in_all_formats(tmp_path: Path) -> None:
    f = splat_fields(50, seed=4)
    scenes = [load_ply(write(tmp_path, make_ply(f, fmt), fmt + ".ply")) for fmt in FORMATS]
    for s in scenes[1:]:
        for a in ("means", "scales", "rotations", "opacities"):
            np.testing.assert_array_equal(getattr(s, a), getattr(scenes[0], a))


def test_crlf_header_and_comments(tmp_path: Path) -> None:
    f = splat_fields(5)
    data = make_ply(f, "ascii", extra_header=("comment hello", "obj_info x"))
    data = data.replace(b"\n", b"\r\n")
    s = load_ply(write(tmp_path, data))
    assert len(s) == 5


def test_long_header(tmp_path: Path) -> None:
    f = splat_fields(3)
    comments = tuple(f"comment {'c' * 100} {i}" for i in range(300))  # ~30 kB header
    s = load_ply(write(tmp_path, make_ply(f, extra_header=comments)))
    assert len(s) == 3
    huge = tuple(f"comment {'c' * 1000}" for i in range(1100))  # > 1 MiB header
    with pytest.raises(SplatError, match="no 'end_header' line within the first 1048576 bytes"):
        load_ply(write(tmp_path, make_ply(f, extra_header=huge)))


def test_point_only_ply(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-1, 1, (7, 3))
    fields = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
              "red": np.full(7, 200), "green": np.zeros(7), "blue": np.zeros(7)}
    types = {"red": "uchar", "green": "uchar", "blue": "uchar"}
    for fmt in FORMATS:
        s = load_ply(write(tmp_path, make_ply(fields, fmt, types)), default_sigma=0.02)
        np.testing.assert_array_equal(s.means, xyz.astype(np.float32))
        np.testing.assert_array_equal(s.scales, np.full((7, 3), 0.02, np.float32))
        np.testing.assert_array_equal(s.opacities, np.ones(7, np.float32))
        np.testing.assert_array_equal(s.rotations, np.tile([1, 0, 0, 0], (7, 1)))
        np.testing.assert_allclose(s.covariances, np.tile(np.eye(3) * 0.02 ** 2, (7, 1, 1)),
                                   rtol=1e-6)
    s = load_ply(write(tmp_path, make_ply(fields, types=types)))
    assert np.all(s.scales == np.float32(0.05))


def test_point_only_with_empty_face_element(tmp_path: Path) -> None:
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 0\n"
            b"property list uchar int vertex_indices\nend_header\n")
    data = head + np.arange(6, dtype="<f4").tobytes()
    s = load_ply(write(tmp_path, data))
    np.testing.assert_array_equal(s.means, np.arange(6, dtype=np.float32).reshape(2, 3))


# ---------------------------------------------------------------------------
# malformed input -> SplatError with a useful message
# ---------------------------------------------------------------------------


def test_partial_gaussian_fields(tmp_path: Path) -> None:
    f = splat_fields(4)
    for k in ("rot_0", "rot_1", "rot_2", "rot_3"):
        del f[k]
    with pytest.raises(SplatError, match=r"missing \['rot_0', 'rot_1', 'rot_2', 'rot_3'\]"):
        load_ply(write(tmp_path, make_ply(f)))
    g = {k: v for k, v in splat_fields(4).items() if k in ("x", "y", "z", "opacity")}
    with pytest.raises(SplatError, match="partial Gaussian fields.*scale_0"):
        load_ply(write(tmp_path, make_ply(g)))


def test_missing_position_field(tmp_path: Path) -> None:
    f = splat_fields(4)
    del f["y"]
    with pytest.raises(SplatError, match=r"position fields \['y'\]"):
        load_ply(write(tmp_path, make_ply(f)))


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_nan_in_named_field(tmp_path: Path, fmt: str) -> None:
    f = splat_fields(10)
    f["scale_1"][[1, 4, 7]] = np.nan
    f["x"][2] = np.inf
    with pytest.raises(SplatError, match=r"non-finite.*x: 1, scale_1: 3"):
        load_ply(write(tmp_path, make_ply(f, fmt)))


def test_zero_quaternions(tmp_path: Path) -> None:
    f = splat_fields(10)
    for i in range(4):
        f[f"rot_{i}"][[0, 5, 9]] = 0.0
    with pytest.raises(SplatError, match="3 zero quaternions"):
        load_ply(write(tmp_path, make_ply(f)))


def test_scale_overflow(tmp_path: Path) -> None:
    f = splat_fields(10)
    f["scale_2"][[0, 1]] = 200.0  # exp(200) overflows float32
    with pytest.raises(SplatError, match="scale_2: 2"):
        load_ply(write(tmp_path, make_ply(f)))


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_truncated_file(tmp_path: Path, fmt: str) -> None:
    data = make_ply(splat_fields(20), fmt)
    with pytest.raises(SplatError, match="truncated|cannot parse"):
        load_ply(write(tmp_path, data[: len(data) - 40]))
    head_end = data.index(b"end_header")
    with pytest.raises(SplatError, match="truncated or malformed header"):
        load_ply(write(tmp_path, data[:head_end + 5]))


def test_truncated_binary_names_sizes(tmp_path: Path) -> None:
    data = make_ply(splat_fields(20))
    with pytest.raises(SplatError, match="truncated file: the header declares 20 vertices"):
        load_ply(write(tmp_path, data[:-1]))


def test_too_many_vertices_checked_from_header(tmp_path: Path, monkeypatch) -> None:
    import plyfile

    def boom(*a, **k):  # the data must not be read at all
        raise AssertionError("PlyData.read called")

    monkeypatch.setattr(plyfile.PlyData, "read", staticmethod(boom))
    head = make_ply({k: np.zeros(0) for k in SPLAT_FIELDS}, count=10 ** 9)
    p = write(tmp_path, head)
    assert read_ply_header(p)[0] == 10 ** 9
    with pytest.raises(SplatError, match="1000000000 vertices, more than max_gaussians=5000000"):
        load_ply(p)
    small = write(tmp_path, make_ply(splat_fields(10)), "small.ply")
    with pytest.raises(SplatError, match="max_gaussians=5"):
        load_ply(small, max_gaussians=5)
    # a header that lies about the count (no max_gaussians hit) is caught by the size check
    with pytest.raises(SplatError, match="truncated"):
        load_ply(p, max_gaussians=10 ** 10)


def test_list_property_for_x(tmp_path: Path) -> None:
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\n"
            b"property list uchar float x\nproperty float y\nproperty float z\nend_header\n")
    row = np.array([1], "u1").tobytes() + np.array([1, 2, 3], "<f4").tobytes()
    with pytest.raises(SplatError, match=r"\['x'\] are list properties"):
        load_ply(write(tmp_path, head + row + row))


def test_unknown_property_type(tmp_path: Path) -> None:
    data = make_ply(splat_fields(2)).replace(b"property float y", b"property quux y")
    with pytest.raises(SplatError, match="malformed header line"):
        load_ply(write(tmp_path, data))


def test_absurd_coordinates(tmp_path: Path) -> None:
    f = splat_fields(10)
    f["y"][[3, 4]] = 2e5
    with pytest.raises(SplatError, match="2 of 10 Gaussians have absurd coordinates"):
        load_ply(write(tmp_path, make_ply(f)))
    g = splat_fields(10)
    g["x"][0] = 5e4  # fine in the file, absurd after scaling
    p = write(tmp_path, make_ply(g), "g.ply")
    load_ply(p)
    with pytest.raises(SplatError, match="absurd coordinates"):
        load_ply(p, scale=10.0)


def test_missing_file_and_not_ply(tmp_path: Path) -> None:
    with pytest.raises(SplatError, match="file not found"):
        load_ply(tmp_path / "nope.ply")
    with pytest.raises(SplatError, match="file not found"):
        read_ply_header(tmp_path / "nope.ply")
    with pytest.raises(SplatError, match="cannot read"):
        load_ply(tmp_path)  # a directory
    with pytest.raises(SplatError, match="not a PLY"):
        load_ply(write(tmp_path, b"\x89PNG\r\n garbage"))
    with pytest.raises(SplatError, match="not a PLY"):
        load_ply(write(tmp_path, b""))


def test_no_vertex_element(tmp_path: Path) -> None:
    data = b"ply\nformat ascii 1.0\nelement face 1\nproperty float a\nend_header\n1\n"
    with pytest.raises(SplatError, match="no 'vertex' element"):
        load_ply(write(tmp_path, data))
    with pytest.raises(SplatError, match="0 rows"):
        load_ply(write(tmp_path, make_ply({k: np.zeros(0) for k in "xyz"})))


def test_bad_arguments(tmp_path: Path) -> None:
    p = write(tmp_path, make_ply(splat_fields(3)))
    shear = np.eye(4)
    shear[0, 1] = 0.5
    with pytest.raises(ValueError, match="shear"):
        load_ply(p, transform=shear)
    mirror = np.diag([-1.0, 1, 1, 1])
    with pytest.raises(ValueError, match="reflection"):
        load_ply(p, transform=mirror)
    with pytest.raises(ValueError):
        load_ply(p, scale=0.0)
    with pytest.raises(ValueError):
        load_ply(p, crop_min=[0, 0])


# ---------------------------------------------------------------------------
# maths: covariances, normals, transforms, filters
# ---------------------------------------------------------------------------


def test_covariance_against_scipy() -> None:
    scene = random_scene(300, seed=5)
    q = scene.rotations.astype(np.float64)
    r = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy is scalar-last
    s2 = scene.scales.astype(np.float64) ** 2
    expect = np.stack([r[i] @ np.diag(s2[i]) @ r[i].T for i in range(len(q))])
    np.testing.assert_allclose(scene.covariances, expect, rtol=1e-5, atol=1e-12)
    assert scene.covariances.dtype == np.float32
    np.testing.assert_allclose(quat_to_rotmat(q), r, atol=1e-12)
    np.testing.assert_allclose(covariances_from(scene.scales, q), expect, rtol=1e-12, atol=1e-18)


def test_flat_surface_rotation() -> None:
    rng = np.random.default_rng(0)
    n = rng.normal(size=(100, 3))
    ang = rng.uniform(0, np.pi, 100)
    rq = quat_to_rotmat(flat_surface_rotation(n, ang))
    np.testing.assert_allclose(rq[:, :, 2], n / np.linalg.norm(n, axis=1, keepdims=True),
                               atol=1e-12)


def test_normals_unit_and_smallest_axis() -> None:
    scene = random_scene(400, seed=6)
    nrm = scene.normals().astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
    cov = scene.covariances.astype(np.float64)
    smin = scene.scales.astype(np.float64).min(axis=1)
    # eigenvector of the smallest eigenvalue: Sigma n = s_min^2 n
    np.testing.assert_allclose(np.einsum("nij,nj->ni", cov, nrm), (smin ** 2)[:, None] * nrm,
                               rtol=0, atol=1e-5 * np.max(scene.scales) ** 2)
    evals, evecs = np.linalg.eigh(cov)
    np.testing.assert_allclose(np.abs(np.sum(evecs[:, :, 0] * nrm, axis=1)), 1.0, atol=1e-3)


def test_transform_similarity(tmp_path: Path) -> None:
    f = splat_fields(100, seed=7)
    p = write(tmp_path, make_ply(f))
    base = load_ply(p)
    rot = Rotation.from_euler("zyx", [0.7, -0.3, 1.1]).as_matrix()
    c, k, t = 2.0, 0.25, np.array([1.0, -2.0, 0.5])
    T = np.eye(4)
    T[:3, :3] = c * rot
    T[:3, 3] = t
    s = load_ply(p, transform=T, scale=k)
    m0 = base.means.astype(np.float64)
    np.testing.assert_allclose(s.means, (c * k) * m0 @ rot.T + t, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(s.scales, base.scales * (c * k), rtol=1e-6)
    cov = (c * k) ** 2 * np.einsum("ij,njk,lk->nil", rot, base.covariances.astype(np.float64),
                                   rot)
    np.testing.assert_allclose(s.covariances, cov, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(s.rotations.astype(np.float64), axis=1), 1.0,
                               atol=1e-6)
    # normals rotate with the scene (up to sign)
    dots = np.abs(np.sum(s.normals() * (base.normals() @ rot.T), axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-4)
    # scale alone
    s2 = load_ply(p, scale=3.0)
    np.testing.assert_allclose(s2.means, base.means * 3.0, rtol=1e-6)
    np.testing.assert_array_equal(s2.rotations, base.rotations)


def test_filters(tmp_path: Path) -> None:
    f = splat_fields(300, seed=8)
    p = write(tmp_path, make_ply(f))
    base = load_ply(p)
    s = load_ply(p, min_opacity=0.3)
    assert len(s) == np.count_nonzero(base.opacities >= 0.3) > 0
    assert s.opacities.min() >= 0.3
    s = load_ply(p, max_scale=0.2)
    assert len(s) == np.count_nonzero(base.scales.max(1) <= 0.2) > 0
    lo, hi = np.array([-2.0, -1, -3]), np.array([3.0, 4, 2])
    s = load_ply(p, crop_min=lo, crop_max=hi)
    inside = np.all((base.means >= lo) & (base.means <= hi), axis=1)
    np.testing.assert_array_equal(s.means, base.means[inside])
    # crop is applied in the map frame, i.e. after the transform
    T = np.eye(4)
    T[:3, 3] = [100.0, 0, 0]
    s = load_ply(p, transform=T, crop_min=lo + [100, 0, 0], crop_max=hi + [100, 0, 0])
    assert len(s) == np.count_nonzero(inside)
    with pytest.raises(SplatError, match=r"no Gaussians left after filtering \(of 300 "
                                         r"Gaussians: min_opacity=0\.9 removed \d+, "
                                         r"crop box removed \d+\)"):
        load_ply(p, min_opacity=0.9, crop_min=[4.9, 4.9, 4.9])


def test_scene_model() -> None:
    scene = random_scene(50)
    assert len(scene) == 50
    lo, hi = scene.bounds()
    np.testing.assert_array_equal(lo, scene.means.min(0))
    lo2, hi2 = scene.bounds(n_sigma=2.0)
    assert np.all(lo2 <= lo) and np.all(hi2 >= hi)
    np.testing.assert_array_equal(scene.max_sigma(), scene.scales.max(1))
    sub = scene.subset(scene.opacities > 0.5)
    assert len(sub) == np.count_nonzero(scene.opacities > 0.5)
    np.testing.assert_array_equal(sub.covariances, scene.covariances[scene.opacities > 0.5])
    sub = scene.subset([3, 1])
    np.testing.assert_array_equal(sub.means, scene.means[[3, 1]])
    assert "n=50" in repr(scene)
    with pytest.raises(SplatError, match="shape"):
        GaussianScene(np.zeros((3, 3)), np.ones((2, 3)), np.tile([1, 0, 0, 0], (3, 1)),
                      np.ones(3))
    with pytest.raises(SplatError, match="non-positive"):
        GaussianScene(np.zeros((1, 3)), np.zeros((1, 3)), [[1, 0, 0, 0]], [1.0])
    with pytest.raises(SplatError, match="1 zero quaternions"):
        GaussianScene(np.zeros((1, 3)), np.ones((1, 3)), [[0, 0, 0, 0]], [1.0])
    with pytest.raises(SplatError, match="outside"):
        GaussianScene(np.zeros((1, 3)), np.ones((1, 3)), [[1, 0, 0, 0]], [1.5])
    with pytest.raises(SplatError, match="non-finite"):
        GaussianScene(np.full((1, 3), np.nan), np.ones((1, 3)), [[1, 0, 0, 0]], [1.0])


def test_core_imports_without_ros_or_open3d() -> None:
    code = ("import sys; import foci_ros.splat, foci_ros.ply, foci_ros.ply_header, foci_ros.scenes; "
            "bad = [m for m in ('rclpy', 'open3d') if m in sys.modules]; "
            "assert not bad, bad")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=ROOT)


# ---------------------------------------------------------------------------
# robustness: every prefix, and random mutations -> only SplatError, never NaN
# ---------------------------------------------------------------------------


def _check_loaded(s: GaussianScene) -> None:
    for a in ("means", "scales", "rotations", "opacities", "covariances"):
        arr = getattr(s, a)
        assert arr.dtype == np.float32
        assert np.all(np.isfinite(arr)), a
        assert arr.shape[0] == len(s)
    assert np.all(s.scales > 0)
    assert np.all((s.opacities >= 0) & (s.opacities <= 1))
    np.testing.assert_allclose(np.linalg.norm(s.rotations.astype(np.float64), axis=1), 1.0,
                               atol=1e-5)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("fmt", list(FORMATS))
def test_every_prefix(tmp_path: Path, fmt: str) -> None:
    data = make_ply(splat_fields(3), fmt)
    p = tmp_path / "p.ply"
    for cut in range(len(data)):
        p.write_bytes(data[:cut])
        try:
            _check_loaded(load_ply(p))  # ASCII: a cut in the last number can still parse
        except SplatError:
            pass
    p.write_bytes(data)
    _check_loaded(load_ply(p))


_MUTATION = st.one_of(
    st.tuples(st.just("flip"), st.floats(0, 1), st.integers(0, 255)),
    st.tuples(st.just("cut"), st.floats(0, 1), st.just(0)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.integers(0, 255)),
    st.tuples(st.just("delete"), st.floats(0, 1), st.integers(1, 16)),
    st.tuples(st.just("count"), st.floats(0, 1), st.integers(-3, 2 ** 40)),
    st.tuples(st.just("type"), st.floats(0, 1), st.sampled_from(
        ["double", "uchar", "int", "list uchar float", "char", "bogus"])),
)


def _mutate(data: bytes, muts: list) -> bytes:
    b = bytearray(data)
    for kind, frac, val in muts:
        pos = int(frac * max(len(b) - 1, 0))
        if kind == "flip" and b:
            b[pos] = val
        elif kind == "cut":
            del b[pos:]
        elif kind == "insert":
            b[pos:pos] = bytes([val])
        elif kind == "delete":
            del b[pos:pos + val]
        elif kind == "count":
            if frac < 0.2:  # "element vertex 1_5" style oddities
                b = bytearray(bytes(b).replace(b"element vertex ", b"element vertex %d_" % val, 1))
            else:
                b = bytearray(re.sub(rb"element vertex \d+", b"element vertex %d" % val, bytes(b),
                                     count=1))
        elif kind == "type":
            props = [m.start() for m in re.finditer(rb"property float ", bytes(b))]
            if props:
                at = props[int(frac * (len(props) - 1))]
                b[at:at + len(b"property float ")] = b"property " + val.encode() + b" "
    return bytes(b)


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(
    fmt=st.sampled_from(list(FORMATS)),
    n=st.integers(1, 5),
    point_only=st.booleans(),
    values=st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), min_size=0,
                    max_size=8),
    muts=st.lists(_MUTATION, max_size=4),
)
@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_fuzz_only_splat_error(fmt: str, n: int, point_only: bool, values: list[float],
                               muts: list) -> None:
    f = splat_fields(n, seed=n)
    if point_only:
        f = {k: f[k] for k in "xyz"}
    keys = list(f)
    for i, v in enumerate(values):  # sprinkle special values into random fields
        f[keys[(i * 7) % len(keys)]][i % n] = v
    data = _mutate(make_ply(f, fmt), muts)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.ply"
        p.write_bytes(data)
        try:
            s = load_ply(p, max_gaussians=1000)
        except SplatError:
            return
        _check_loaded(s)
