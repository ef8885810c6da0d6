"""foci inspect: statistics, ground, suggested transform and free poses of a raw capture."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from foci_ros.check import ClearanceChecker
from foci_ros.config import FociConfig
from foci_ros.robot import anymal
from foci_ros.ply import save_ply
from foci_ros.splat import GaussianScene
from foci_ros.tools import inspect as ins
from foci_ros.tools.capture import apply_transform

# ../shared beside the checkout (the main one), else the machine's shared data (worktrees)
REAL = next((p for p in (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real",
                         Path("/work/shared/data/real")) if p.is_dir()), Path("/nonexistent"))


@pytest.fixture(scope="module")
def corridor_ply(tmp_path_factory, builtin_scene):
    p = tmp_path_factory.mktemp("ins") / "corridor.ply"
    save_ply(builtin_scene("corridor").scene, p)
    return p


@pytest.mark.slow
def test_inspect_a_map_frame_scene(corridor_ply, tmp_path, builtin_scene):
    png, js = tmp_path / "c.png", tmp_path / "c.json"
    assert ins.main([str(corridor_ply), "--plot", str(png), "--json", str(js)]) == 0
    assert png.stat().st_size > 10_000
    rep = json.loads(js.read_text())
    sc = builtin_scene("corridor").scene
    assert rep["n_gaussians"] == len(sc)
    assert rep["ground"]["up_axis"] == "+z" and rep["ground"]["tilt_deg"] < 0.1
    t = np.asarray(rep["suggested"]["scene.transform"]).reshape(4, 4)
    np.testing.assert_allclose(t[:3, :3], np.eye(3), atol=1e-3)
    assert abs(t[2, 3]) < 0.02
    fp = rep["free_poses"]
    assert 0 < fp["n_free_every_yaw"] <= fp["n_free_some_yaw"] < fp["n_grid"]
    # the listed poses really are free by the independent check, and no pose inside the cross wall is
    poses = np.asarray(fp["poses"])
    mapped = apply_transform(sc, t, rep["suggested"]["scene.scale"])
    chk = ClearanceChecker(mapped, anymal(), min_opacity=ins.obstacle_opacity(FociConfig()))
    assert chk.check(poses).clearances.min() > -2e-3  # poses are rounded to 1 mm in the JSON
    assert not np.any((np.abs(poses[:, 0]) < 0.1) & (np.abs(poses[:, 1]) > 0.6))


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_inspect_refuses_a_capture_without_ground(tmp_path, capsys):
    rng = np.random.default_rng(0)
    n = 3000
    sc = GaussianScene(rng.normal(size=(n, 3)), np.full((n, 3), 0.02), np.tile([1.0, 0, 0, 0], (n, 1)),
                       np.full(n, 0.9))
    p = tmp_path / "blob.ply"
    save_ply(sc, p)
    js = tmp_path / "b.json"
    assert ins.main([str(p), "--json", str(js)]) == 1
    assert "no ground plane" in json.loads(js.read_text())["error"]
    assert "no ground plane" in capsys.readouterr().out


@pytest.mark.parametrize("extra, needle", [
    (["--plot", "x.jpg"], ".png"),
    (["--scale", "0"], "--scale"),
    (["--scale", "1", "--scale-from", "0", "0", "0", "1", "0", "0", "1"], "not both"),
])
def test_cli_errors(corridor_ply, capsys, extra, needle):
    assert ins.main([str(corridor_ply), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_missing_file(tmp_path, capsys):
    assert ins.main([str(tmp_path / "none.ply")]) == 2
    assert "none.ply" in capsys.readouterr().err


@pytest.mark.skipif(not (REAL / "garden.3dgs.ply").is_file(), reason="real data missing")
@pytest.mark.slow
def test_real_garden(tmp_path):
    rep, usable = ins.inspect(str(REAL / "garden.3dgs.ply"), FociConfig(), scale=0.41,
                              log=lambda s: None)
    assert usable and rep["ground"]["up_axis"] == "-y" and rep["ground"]["up_auto"]
    assert rep["n_gaussians"] == 70284
    assert rep["opacity"]["p50"] == pytest.approx(0.24, abs=0.02)  # the README's median opacity
    # at a metric scale (table top ~1.2 m across) the cropped capture holds no pose for ANYmal
    assert rep["free_poses"]["n_free_some_yaw"] == 0


@pytest.mark.slow
def test_printed_prepare_line_runs(tmp_path, capsys, builtin_scene):
    """The "prepare with" line of a y-down capture parses and runs as printed (``--up=-y``)."""
    import shlex

    from foci_ros.artifacts import add_artifacts
    from foci_ros.tools import prepare as prep

    art = add_artifacts(builtin_scene("corridor"), seed=1, tilt_deg=3.0, scale=0.2)
    raw = tmp_path / "raw.ply"
    save_ply(art.file_scene, raw)
    assert ins.main([str(raw), "--scale", "5"]) == 0
    line = [ln for ln in capsys.readouterr().out.splitlines() if "prepare with" in ln][0]
    argv = shlex.split(line.split("foci prepare", 1)[1])
    assert argv[:2] == [str(raw), "OUT.ply"] and "--up=-y" in argv
    argv[1] = str(tmp_path / "out.ply")
    js = tmp_path / "p.json"
    assert prep.main([*argv, "--outliers", "none", "--json", str(js)]) == 0
    rep = json.loads(js.read_text())
    assert rep["ground"]["up_axis"] == "-y" and not rep["ground"]["up_auto"] and rep["scale"] == 5.0


def test_plan_without_poses_points_to_inspect(corridor_ply, capsys):
    from foci_ros.tools.commands import plan_main

    assert plan_main([str(corridor_ply)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--start and --goal" in err[0] and "foci inspect" in err[0]


@pytest.fixture(scope="module")
def prepared_corridor(tmp_path_factory, builtin_scene):
    """The corridor as a y-down, tilted, x0.2 capture, prepared into the map frame."""
    from foci_ros.artifacts import add_artifacts
    from foci_ros.tools import prepare as prep

    art = add_artifacts(builtin_scene("corridor"), seed=1, tilt_deg=3.0, scale=0.2)
    d = tmp_path_factory.mktemp("prep")
    raw = d / "raw.ply"
    save_ply(art.file_scene, raw)
    rep = prep.prepare(str(raw), str(d / "map.ply"), level=True, scale=5.0, log=lambda s: None)
    return rep


@pytest.mark.slow
def test_inspect_takes_a_prepared_map_as_it_is(prepared_corridor, capsys):
    """No re-estimate, no flip: the free poses are in the map frame the planner loads (OUT.yaml)."""
    from foci_ros.config import load_config
    from foci_ros.maps import load_configured

    out = prepared_corridor["output"]
    rep, ok = ins.inspect(out, FociConfig())
    assert ok and rep["prepared"].startswith("its PLY header") and rep["ground"]["up_axis"] == "+z"
    np.testing.assert_array_equal(np.asarray(rep["suggested"]["scene.transform"]).reshape(4, 4), np.eye(4))
    text = capsys.readouterr().out
    assert "prepared map" in text and "prepare with" not in text
    cfg = load_config(prepared_corridor["yaml"])
    scene, _ = load_configured(cfg.scene)
    poses = np.asarray(rep["free_poses"]["poses"])
    assert len(poses) > 10
    chk = ClearanceChecker(scene, anymal(), min_opacity=ins.obstacle_opacity(cfg))
    assert chk.check(poses).clearances.min() > -2e-3      # free for the planner's own check
    # the same with only OUT.yaml beside it (the PLY rewritten without its header mark)
    from foci_ros.ply import load_ply
    from foci_ros.tools.prepare import prepared_reason
    bare = load_ply(out)
    save_ply(bare, out)
    assert prepared_reason(out).startswith("map.yaml beside it")
    rep2, ok2 = ins.inspect(out, FociConfig(), log=lambda s: None)
    assert ok2 and rep2["prepared"] and rep2["free_poses"]["n_free_some_yaw"] == rep["free_poses"]["n_free_some_yaw"]


@pytest.mark.slow
def test_non_metric_capture_is_named(tmp_path, capsys):
    """A room captured in file units of 1/10 m (ceiling 0.26 units up): the free poses would be in
    file units taken as metres: inspect says the scale does not look metric, and why."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from rooms import room, to_file

    pts = to_file(room(seed=5, density=120.0)[0], "-y", scale=0.1)
    n = len(pts)
    p = tmp_path / "small.ply"
    save_ply(GaussianScene(pts, np.full((n, 3), 0.001), np.tile([1.0, 0, 0, 0], (n, 1)), np.full(n, 0.9)), p)
    js = tmp_path / "s.json"
    assert ins.main([str(p), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "does not look metric" in out
    warn = json.loads(js.read_text())["scale_warning"]
    assert "floor to ceiling is 0.26 m" in warn
    # at the right scale the same capture passes
    assert ins.main([str(p), "--json", str(js), "--scale", "10"]) == 0
    assert "scale_warning" not in json.loads(js.read_text())
