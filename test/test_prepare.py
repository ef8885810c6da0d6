"""foci prepare: a raw capture -> map-frame PLY + parameter YAMLs."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from foci_ros.artifacts import add_artifacts
from foci_ros.config import load_config
from foci_ros.maps import load_configured
from foci_ros.ply import load_ply, save_ply
from foci_ros.splat import GaussianScene
from foci_ros.tools import prepare as prep
from foci_ros.tools.capture import CaptureError

# ../shared beside the checkout (the main one), else the machine's shared data (worktrees)
REAL = next((p for p in (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real",
                         Path("/work/shared/data/real")) if p.is_dir()), Path("/nonexistent"))


@pytest.fixture(scope="module")
def corridor_capture(tmp_path_factory, builtin_scene):
    """The corridor as a capture: y down, x0.2, tilted 3 degrees, with artifacts."""
    art = add_artifacts(builtin_scene("corridor"), seed=1, tilt_deg=3.0, scale=0.2)
    path = tmp_path_factory.mktemp("cap") / "corridor_capture.ply"
    save_ply(art.file_scene, path)
    return art, path


def _to_file(art, p_map):
    m = art.map_to_file
    return m[:3, :3] @ np.asarray(p_map, float) + m[:3, 3]


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_recovers_rotated_scaled_tilted_scene(corridor_capture, tmp_path):
    art, raw = corridor_capture
    # scale from two file-frame points 6 m apart in the map (the room's long axis)
    a, b = _to_file(art, [-3.0, 0.0, 0.0]), _to_file(art, [3.0, 0.0, 0.0])
    rep = prep.prepare(str(raw), str(tmp_path / "out.ply"), level=True,
                       scale_from=[*a, *b, 6.0], outliers="none", log=lambda s: None)
    assert rep["ground"]["up_axis"] == "-y"
    assert rep["levelled_deg"] == pytest.approx(3.0, abs=1.0)
    # composite map -> file -> prepared map: a yaw rotation, unit scale, ground at z = 0
    t = np.asarray(rep["transform"])
    comp = rep["scale"] * t[:3, :3] @ art.map_to_file[:3, :3]
    s = np.cbrt(np.linalg.det(comp))
    assert s == pytest.approx(1.0, rel=0.01)
    up = comp[:, 2] / s
    assert math.degrees(math.acos(np.clip(up[2], -1, 1))) < 1.0
    # the floor (clean-scene floor Gaussians sit 2 sigma_n, ~1 cm, below z = 0) lands at z ~ 0
    out = load_ply(tmp_path / "out.ply")
    p0 = rep["scale"] * (t[:3, :3] @ _to_file(art, [1.0, 1.0, 0.0])) + t[:3, 3]
    assert abs(p0[2]) < 0.03
    assert len(out) == rep["n_output"]


def test_without_level_the_tilt_stays(corridor_capture, tmp_path):
    art, raw = corridor_capture
    rep = prep.prepare(str(raw), str(tmp_path / "o.ply"), scale=5.0, outliers="none",
                       log=lambda s: None)
    comp = rep["scale"] * np.asarray(rep["transform"])[:3, :3] @ art.map_to_file[:3, :3]
    tilt = math.degrees(math.acos(np.clip(comp[2, 2] / np.cbrt(np.linalg.det(comp)), -1, 1)))
    assert tilt == pytest.approx(3.0, abs=0.5)
    assert rep["levelled_deg"] == 0.0


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_raw_yaml_reproduces_prepared_ply(corridor_capture, tmp_path):
    _, raw = corridor_capture
    out = tmp_path / "p.ply"
    rep = prep.prepare(str(raw), str(out), level=True, scale=5.0, outliers="none",
                       crop=[-100, -100, -1.0, 100, 100, 1.5], log=lambda s: None)
    assert rep["steps"][0]["removed"] == int(np.sum(load_ply(raw).opacities < 0.1))
    crop = next(s for s in rep["steps"] if s["step"] == "crop")
    assert crop["removed"] > 0  # the wall tops above 1.5 m
    prepared, _ = load_configured(load_config(rep["yaml"]).scene)
    from_raw, _ = load_configured(load_config(rep["raw_yaml"]).scene)
    assert len(prepared) == len(from_raw) == rep["n_output"]
    np.testing.assert_allclose(from_raw.means, prepared.means, atol=2e-5)
    np.testing.assert_allclose(from_raw.covariances, prepared.covariances, atol=1e-6)
    text = Path(rep["yaml"]).read_text()
    assert text.splitlines()[-1].strip() and "/**:" in text and "ros__parameters:" in text


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_outlier_step_removes_isolated_gaussians(corridor_capture, tmp_path):
    _, raw = corridor_capture
    rep = prep.prepare(str(raw), str(tmp_path / "s.ply"), scale=5.0, log=lambda s: None)
    step = next(s for s in rep["steps"] if s["step"] == "outliers")
    assert step["removed"] > 0 and step["left"] == rep["n_output"]


def _blob(tmp_path, opacity: float, name: str) -> Path:
    rng = np.random.default_rng(0)
    n = 5000
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    sc = GaussianScene(rng.normal(size=(n, 3)), np.full((n, 3), 0.02), q, np.full(n, opacity))
    p = tmp_path / name
    save_ply(sc, p)
    return p


def test_refuses_a_capture_without_ground(tmp_path, capsys):
    src = _blob(tmp_path, 0.8, "blob.ply")
    assert prep.main([str(src), str(tmp_path / "o.ply")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "refused" in err[0] and "no ground plane" in err[0]
    assert not (tmp_path / "o.ply").exists() and not (tmp_path / "o.yaml").exists()


def test_refuses_an_almost_all_faint_capture(tmp_path, capsys):
    src = _blob(tmp_path, 0.05, "faint.ply")
    assert prep.main([str(src), str(tmp_path / "o.ply")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "faint" in err[0]
    with pytest.raises(CaptureError):
        prep.prepare(str(src), str(tmp_path / "o.ply"), log=lambda s: None)


@pytest.mark.parametrize("extra, needle", [
    (["--scale", "2", "--scale-from", "0", "0", "0", "1", "0", "0", "1"], "not both"),
    (["--scale", "-1"], "--scale"),
    (["--crop", "0", "0", "0", "-1", "1", "1"], "--crop"),
    (["--scale-from", "1", "1", "1", "1", "1", "1", "2"], "coincide"),
    (["--scale-from", "0", "0", "0", "1", "0", "0", "0"], "positive"),
    (["--neighbours", "0"], "--neighbours"),
    (["--min-opacity", "2"], "--min-opacity"),
])
def test_cli_errors_are_one_line(corridor_capture, tmp_path, capsys, extra, needle):
    _, raw = corridor_capture
    assert prep.main([str(raw), str(tmp_path / "x.ply"), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "x.ply").exists()


def test_cli_file_errors(corridor_capture, tmp_path, capsys):
    _, raw = corridor_capture
    assert prep.main([str(tmp_path / "missing.ply"), str(tmp_path / "x.ply")]) == 2
    assert prep.main([str(raw), str(tmp_path / "x.txt")]) == 2
    assert prep.main([str(raw), str(raw)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "x.txt" in err[1] and "overwrite" in err[2]
    with pytest.raises(SystemExit):
        prep.main([str(raw), str(tmp_path / "x.ply"), "--up", "up"])


@pytest.mark.slow
def test_up_axis_with_a_leading_minus(corridor_capture, tmp_path):
    """``--up -y`` (space, as the docs write it) is the given axis, the same as ``--up=-y``;
    argparse alone read ``-y`` as an option and stopped with "expected one argument"."""
    import json
    _, raw = corridor_capture
    reps = []
    for i, up in enumerate((["--up", "-y"], ["--up=-y"])):
        js = tmp_path / f"r{i}.json"
        assert prep.main([str(raw), str(tmp_path / f"u{i}.ply"), *up, "--scale", "5", "--outliers", "none",
                          "--json", str(js)]) == 0
        reps.append(json.loads(js.read_text()))
    for rep in reps:
        assert rep["ground"]["up_axis"] == "-y" and rep["ground"]["up_auto"] is False
    assert reps[0]["transform"] == reps[1]["transform"]
    # a given axis really is used: +x is no up axis of this capture, so it is refused
    assert prep.main([str(raw), str(tmp_path / "x.ply"), "--up", "+x", "--scale", "5"]) == 2
    assert not (tmp_path / "x.ply").exists()


@pytest.mark.skipif(not (REAL / "garden.3dgs.ply").is_file(), reason="real data missing")
@pytest.mark.slow
def test_real_garden_is_y_down(tmp_path):
    rep = prep.prepare(str(REAL / "garden.3dgs.ply"), str(tmp_path / "g.ply"), level=True,
                       scale=0.41, log=lambda s: None)
    assert rep["ground"]["up_axis"] == "-y"
    g = load_ply(tmp_path / "g.ply")
    # the plant on the table is above the ground in the prepared frame, the table feet at z ~ 0
    assert np.percentile(g.means[:, 2], 99) > 0.5 and abs(np.percentile(g.means[:, 2], 1)) < 0.1


@pytest.mark.slow
def test_json_report_and_unwritable_json(corridor_capture, tmp_path, capsys):
    import json
    _, raw = corridor_capture
    js = tmp_path / "r.json"
    assert prep.main([str(raw), str(tmp_path / "a.ply"), "--scale", "5", "--json", str(js)]) == 0
    rep = json.loads(js.read_text())
    assert [s["step"] for s in rep["steps"]] == ["opacity", "max-scale", "outliers"]
    assert rep["n_output"] == rep["steps"][-1]["left"]
    capsys.readouterr()
    assert prep.main([str(raw), str(tmp_path / "b.ply"), "--json", str(tmp_path / "no" / "r.json")]) == 2
    assert "r.json" in capsys.readouterr().err


def _point_ply(path: Path, pts: np.ndarray) -> Path:
    """A point-only PLY (x, y, z float32), as phone-LiDAR apps export."""
    import plyfile

    arr = np.zeros(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    arr["x"], arr["y"], arr["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    plyfile.PlyData([plyfile.PlyElement.describe(arr, "vertex")]).write(str(path))
    return path


@pytest.fixture(scope="module")
def phone_scan(tmp_path_factory):
    """A furnished room as a phone-LiDAR point PLY: y up (ARKit), metres, a crop-worthy stray point."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from rooms import room, to_file

    pts = to_file(room(seed=4, density=120.0)[0], "+y")
    return _point_ply(tmp_path_factory.mktemp("phone") / "scan.ply", pts)


def test_point_ply_prepared_map_is_the_raw_map(phone_scan, tmp_path):
    """OUT.yaml (the written PLY) and OUT.raw.yaml (the raw points + transform) load the SAME
    Gaussians, and they are the kNN Gaussians the planner uses (not 0.05 m spheres)."""
    out = tmp_path / "room.ply"
    rep = prep.prepare(str(phone_scan), str(out), level=True, outliers="none",
                       crop=[-100, -100, -0.5, 100, 100, 2.0], log=lambda s: None)
    assert rep["point_map"] and rep["ground"]["up_axis"] == "+y"
    prepared, _ = load_configured(load_config(rep["yaml"]).scene)
    from_raw, _ = load_configured(load_config(rep["raw_yaml"]).scene)
    assert len(prepared) == len(from_raw) == rep["n_output"]
    np.testing.assert_allclose(prepared.means, from_raw.means, atol=2e-5)
    np.testing.assert_allclose(prepared.covariances, from_raw.covariances, atol=1e-6)
    # kNN Gaussians: flat along the surfaces, floored at scene.min_sigma (0.01 m)
    smin, smax = prepared.scales.min(axis=1), prepared.scales.max(axis=1)
    assert np.all(smin >= 0.01 - 1e-6) and np.median(smax / smin) > 2.0
    assert not np.allclose(prepared.scales, 0.05)
    # the floor is at z = 0 and its Gaussians' thin axis is vertical
    floor = np.abs(prepared.means[:, 2]) < 0.03
    assert floor.sum() > 500 and np.median(np.abs(prepared.normals()[floor, 2])) > 0.9
    raw = Path(rep["raw_yaml"]).read_text()
    assert "knn: 12" in raw and "min_sigma: 0.01" in raw and "point_layout:" in raw


@pytest.mark.slow
def test_point_map_outliers_are_the_only_difference(phone_scan, tmp_path):
    rep = prep.prepare(str(phone_scan), str(tmp_path / "o.ply"), log=lambda s: None)
    prepared, _ = load_configured(load_config(rep["yaml"]).scene)
    from_raw, _ = load_configured(load_config(rep["raw_yaml"]).scene)
    removed = next(s["removed"] for s in rep["steps"] if s["step"] == "outliers")
    assert len(from_raw) == len(prepared) + removed
    # every prepared Gaussian is one of the raw file's, unchanged (kNN fitted before the outlier step)
    from scipy.spatial import cKDTree
    d, j = cKDTree(from_raw.means).query(prepared.means)
    assert d.max() < 2e-5
    np.testing.assert_allclose(prepared.covariances, from_raw.covariances[j], atol=1e-6)


def test_prepared_ply_is_marked(phone_scan, tmp_path):
    rep = prep.prepare(str(phone_scan), str(tmp_path / "m.ply"), outliers="none", log=lambda s: None)
    assert prep.prepared_reason(rep["output"]).startswith("its PLY header")
    assert len(load_ply(rep["output"])) == rep["n_output"]          # still a valid 3DGS PLY
    assert prep.prepared_reason(phone_scan) is None
