"""Point files as users have them: .bin record layouts (KITTI 4, nuScenes 5, ScanNet 6 float32),
.npz, legacy .vtk, and a clear refusal naming the formats for anything else."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from foci_ros.config import load_config
from foci_ros.maps import is_point_map, load_configured
from foci_ros.scans import detect_bin_layout, load_scan
from foci_ros.splat import SplatError

# ../shared beside the checkout (the main one), else the machine's shared data (worktrees)
REAL = next((p for p in (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real",
                         Path("/work/shared/data/real")) if p.is_dir()), Path("/nonexistent"))
EXTRA = Path("/work/data_extra")
N = 600  # a multiple of 60: N records of 4, 5 or 6 float32 fill a size divisible by 16, 20 AND 24


def _xyz(n=N, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-20, 40, n), rng.uniform(-30, 30, n), rng.uniform(-2, 5, n)])


def _write(path: Path, cols: list[np.ndarray]) -> Path:
    np.column_stack(cols).astype("<f4").tofile(path)
    return path


@pytest.fixture
def bins(tmp_path):
    """One file per layout, all the same size class (divisible by every record size)."""
    rng = np.random.default_rng(1)
    xyz = _xyz()
    return xyz, {
        "kitti": _write(tmp_path / "k.bin", [xyz, rng.uniform(0, 1, N)]),
        "nuscenes": _write(tmp_path / "n.bin", [xyz, rng.integers(0, 256, N), rng.integers(0, 32, N)]),
        "scannet": _write(tmp_path / "s.bin", [xyz, rng.integers(0, 256, (N, 3))]),
    }


@pytest.mark.parametrize("layout", ["kitti", "nuscenes", "scannet"])
def test_bin_layout_detected_from_the_values_not_the_size(bins, layout):
    xyz, files = bins
    f = files[layout]
    assert f.stat().st_size % 16 == f.stat().st_size % 20 == f.stat().st_size % 24 == 0
    assert detect_bin_layout(f)[0] == layout
    np.testing.assert_allclose(load_scan(f), xyz.astype(np.float32), rtol=0, atol=0)
    # the map loader (scene.point_layout: auto) reads the same points
    sc, _ = load_configured(load_config(None, {"scene.knn": 0}).scene, str(f))
    assert len(sc) == N


@pytest.mark.parametrize("layout, wrong", [("nuscenes", "kitti"), ("scannet", "kitti"),
                                           ("kitti", "scannet"), ("kitti", "nuscenes")])
def test_a_wrong_given_layout_is_refused_naming_the_right_one(bins, layout, wrong):
    _, files = bins
    with pytest.raises(ValueError, match=f"reads as {layout}.*scene.point_layout: {layout}"):
        load_scan(files[layout], layout=wrong)
    # the map loader says the same in one line (SplatError)
    with pytest.raises(SplatError, match=f"scene.point_layout: {layout}"):
        load_configured(load_config(None, {"scene.point_layout": wrong}).scene, str(files[layout]))


def test_an_unclear_bin_is_refused_naming_the_parameter(tmp_path):
    rng = np.random.default_rng(2)
    # 4 columns whose 4th is neither an intensity in [0, 1] nor integers: no layout fits
    f = _write(tmp_path / "odd.bin", [_xyz(), rng.normal(0, 50, N)])
    with pytest.raises(ValueError, match="cannot tell.*scene.point_layout"):
        load_scan(f)
    # x y z only: never guessed, read when given
    g = _write(tmp_path / "xyz.bin", [_xyz(n=N + 1)])
    with pytest.raises(ValueError, match="scene.point_layout"):
        load_scan(g)
    assert load_scan(g, layout="xyz").shape == (N + 1, 3)


def test_no_return_rows_are_dropped(tmp_path):
    xyz = _xyz()
    xyz[::7] = 0.0                                   # a Livox / Ouster driver's beams without a return
    f = _write(tmp_path / "z.bin", [xyz, np.full(N, 0.5)])
    assert len(load_scan(f)) == N - len(xyz[::7])


@pytest.mark.parametrize("name, layout, n", [
    ("scannet_scene0000_00.bin", "scannet", 40684), ("kitti/000000.bin", "kitti", 124668)])
def test_real_bins(name, layout, n):
    f = REAL / name
    if not f.is_file():
        pytest.skip("real data missing")
    assert detect_bin_layout(f)[0] == layout
    assert len(load_scan(f)) == n


@pytest.mark.skipif(not (EXTRA / "mmdet3d" / "nuscenes_lidar_top.pcd.bin").is_file(),
                    reason="nuScenes sample not fetched (docs/own_splat.md says how)")
def test_real_nuscenes_bin():
    f = EXTRA / "mmdet3d" / "nuscenes_lidar_top.pcd.bin"
    assert detect_bin_layout(f)[0] == "nuscenes"
    pts = load_scan(f)
    assert len(pts) == 34688 and np.abs(pts).max() < 110   # not 43,360 "points" out to 255 m


def test_npz(tmp_path):
    xyz = _xyz()
    np.savez(tmp_path / "one.npz", cloud=np.column_stack([xyz, np.ones(N)]))
    np.testing.assert_allclose(load_scan(tmp_path / "one.npz"), xyz)
    np.savez(tmp_path / "named.npz", points=xyz, colors=np.ones((N, 3)))
    np.testing.assert_allclose(load_scan(tmp_path / "named.npz"), xyz)
    np.savez(tmp_path / "two.npz", a=xyz, b=xyz)
    with pytest.raises(ValueError, match=r"one \(N, >=3\).*a \(600, 3\)"):
        load_scan(tmp_path / "two.npz")
    assert is_point_map(tmp_path / "one.npz")
    sc, _ = load_configured(load_config(None, {"scene.knn": 0}).scene, str(tmp_path / "one.npz"))
    assert len(sc) == N


def _vtk(path: Path, pts: np.ndarray, binary: bool, typ: str = "float") -> Path:
    head = (f"# vtk DataFile Version 3.0\nwritten by a test\n{'BINARY' if binary else 'ASCII'}\n"
            f"DATASET POLYDATA\nPOINTS {len(pts)} {typ}\n").encode()
    if binary:
        body = pts.astype(">f4" if typ == "float" else ">f8").tobytes()
    else:
        body = "\n".join(" ".join(f"{v:.9g}" for v in row) for row in pts).encode()
    tail = f"\nVERTICES {len(pts)} {2 * len(pts)}\n".encode() + b"".join(f"1 {i}\n".encode()
                                                                        for i in range(len(pts)))
    path.write_bytes(head + body + tail)
    return path


@pytest.mark.parametrize("binary, typ", [(False, "float"), (True, "float"), (True, "double")])
def test_legacy_vtk(tmp_path, binary, typ):
    xyz = _xyz(n=50)
    f = _vtk(tmp_path / "c.vtk", xyz, binary, typ)
    want = xyz.astype(np.float32) if typ == "float" else xyz
    np.testing.assert_allclose(load_scan(f), want, rtol=1e-7 if not binary else 0, atol=1e-6 if not binary else 0)
    assert is_point_map(f)
    data = f.read_bytes()
    cut = data.find(b"VERTICES") // 2
    (tmp_path / "t.vtk").write_bytes(data[:cut])
    with pytest.raises(ValueError, match="truncated|malformed"):
        load_scan(tmp_path / "t.vtk")
    (tmp_path / "x.vtk").write_text('<?xml version="1.0"?>\n<VTKFile type="PolyData">\n\n\n\n')
    with pytest.raises(ValueError, match="legacy VTK"):
        load_scan(tmp_path / "x.vtk")


@pytest.mark.skipif(not (EXTRA / "libpointmatcher" / "cloud.00000.vtk").is_file(),
                    reason="libpointmatcher sample not fetched (docs/own_splat.md says how)")
def test_real_libpointmatcher_vtk():
    assert load_scan(EXTRA / "libpointmatcher" / "cloud.00000.vtk").shape == (24989, 3)


def test_unknown_formats_are_refused_naming_what_is_read(tmp_path, capsys):
    f = tmp_path / "scan.las"
    f.write_bytes(b"LASF" + b"\x00" * 200)
    with pytest.raises(SplatError) as err:
        load_configured(load_config(None, {}).scene, str(f))
    msg = str(err.value)
    assert "ply' magic" not in msg and "unknown map format" in msg
    for ext in (".ply", ".pcd", ".bin", ".npy", ".npz", ".vtk"):
        assert ext in msg
    # a PLY under another name is still a PLY
    from foci_ros.splat import GaussianScene
    from foci_ros.ply import save_ply
    g = tmp_path / "splat.dat"
    save_ply(GaussianScene(_xyz(n=10), np.full((10, 3), 0.1), np.tile([1.0, 0, 0, 0], (10, 1)), np.ones(10)), g)
    assert len(load_configured(load_config(None, {}).scene, str(g))[0]) == 10
    # the CLI says it in one line
    from foci_ros.tools.inspect import main as inspect_main
    assert inspect_main([str(f)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "unknown map format" in lines[0] and ".vtk" in lines[0]
