"""The up axis by evidence (foci_ros.tools.capture.rank_up_axes): rooms have a floor AND a ceiling."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from foci_ros.tools import capture
from foci_ros.tools.capture import CaptureError, MIN_UP_MARGIN, estimate_ground

from rooms import FRAMES, corridor_tile, room, to_file

REAL = next((p for p in (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real",
                         Path("/work/shared/data/real")) if p.is_dir()), Path("/nonexistent"))
EXTRA = Path("/work/data_extra")
# every test here fits planes to thousands of points (about 1-10 s each)
pytestmark = pytest.mark.slow


def _ground(points, **kw):
    return estimate_ground(points, np.ones(len(points)), **kw)


@pytest.mark.parametrize("up, floor_seen", [("+z", 1.0), ("+y", 0.4), ("-y", 0.4), ("-x", 1.0)])
def test_room_with_floor_and_ceiling(up, floor_seen):
    """A furnished room in the file frame of ARKit (+y), COLMAP (-y), ... With floor_seen 0.4 the
    ceiling holds twice the floor's points (a phone scan sees less floor than ceiling): the largest
    plane is the ceiling, and the old rule took it for the ground."""
    pts, cams = room(seed=3, floor_seen=floor_seen, density=150.0)
    p = to_file(pts, up)
    est = _ground(p)
    assert est.up_axis == up and est.up_auto
    # the floor, not the ceiling: 2.6 m below the ceiling, along the found normal
    up_vec = capture.axis_vector(up)
    floor_h = float(to_file(np.zeros((1, 3)), up)[0] @ up_vec)
    assert est.normal @ up_vec > 0.999 and abs(est.height - floor_h) < 0.03
    ru = est.runner_up
    assert ru is not None and ru.axis != up
    chosen = est.candidates[0]
    assert chosen.axis == up and chosen.score - ru.score >= MIN_UP_MARGIN
    # the camera path on one side of the room agrees (sensor height, path) and so does the scale
    est2 = _ground(p, sensors=to_file(cams, up), metres_per_unit=1.0)
    assert est2.up_axis == up
    assert "sensor height" in est2.candidates[0].terms and "camera path" in est2.candidates[0].terms


def test_corridor_tile_walls_outnumber_the_floor():
    """A 1.4 m corridor tile, y down, the two walls (2.5 m high) holding more Gaussians than the
    floor (1.4 m wide), no ceiling: the largest plane is a wall."""
    pts = to_file(corridor_tile(), "-y")
    # with the scale known the walls, 1.4 m apart, are no floor and ceiling
    est = _ground(pts, metres_per_unit=1.0)
    assert est.up_axis == "-y"
    # without it the capture is refused, naming the right axis among the two to try
    with pytest.raises(CaptureError, match=r"unclear.*try --up=(-y|\+z) or --up=(-y|\+z)"):
        _ground(pts)


def test_a_corridor_with_a_ceiling_is_told_apart_by_its_cameras(tmp_path):
    """A corridor tile with floor AND ceiling and no scale: its box cross-section alone cannot tell
    walls from floor (the geometry alone picks a wall). The cameras.json of the 3DGS training,
    upright cameras walking along it, settles it."""
    from foci_ros.splat import GaussianScene
    from foci_ros.ply import save_ply
    from foci_ros.tools.inspect import inspect
    from foci_ros.config import FociConfig

    pts = to_file(corridor_tile(ceiling=True), "-y", scale=0.3)          # COLMAP: y down, not metric
    n = len(pts)
    ply = tmp_path / "point_cloud.ply"
    save_ply(GaussianScene(pts, np.full((n, 3), 0.004), np.tile([1.0, 0, 0, 0], (n, 1)), np.full(n, 0.9)), ply)
    assert _ground(pts).up_axis != "-y"                                   # the geometry alone is wrong
    cams = []
    r = FRAMES["-y"]
    for x in np.linspace(0.5, 5.5, 12):
        # camera-to-world in the map frame (OpenCV axes: x right, y down, z forward along +x)
        c2w_map = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        pos = to_file(np.array([[x, 0.7, 1.5]]), "-y", scale=0.3)[0]
        cams.append({"id": len(cams), "img_name": f"{len(cams):04d}", "width": 100, "height": 100,
                     "position": pos.tolist(), "rotation": (r @ c2w_map).tolist(), "fx": 50.0, "fy": 50.0})
    (tmp_path / "cameras.json").write_text(json.dumps(cams))
    rep, ok = inspect(str(ply), FociConfig(), log=lambda s: None)
    assert ok and rep["ground"]["up_axis"] == "-y"
    terms = rep["ground"]["candidates"][0]["terms"]
    assert terms["camera up"] > 3.9 and any("cameras.json" in e for e in rep["evidence"])


def test_a_blob_is_refused_naming_what_to_try():
    rng = np.random.default_rng(0)
    with pytest.raises(CaptureError, match=r"no ground plane.*try --up=[+-][xyz] or --up=[+-][xyz]"):
        _ground(rng.normal(size=(3000, 3)))


def test_a_given_axis_is_used_and_the_evidence_still_reported():
    pts = to_file(room(seed=1, density=120.0)[0], "+y")
    est = _ground(pts, up="+x")                      # a wall: the user asked for it
    assert est.up_axis == "+x" and not est.up_auto
    assert any("evidence ranks +y" in n for n in est.notes)
    # an axis without any plane at its end is refused, naming what the evidence ranks first
    tube = to_file(corridor_tile(), "+z")             # open at both ends of its length (x)
    with pytest.raises(CaptureError, match=r"no ground plane.*try --up=\+z"):
        _ground(tube, up="+x", metres_per_unit=1.0)


def test_inspect_reports_the_runner_up(tmp_path, capsys):
    from foci_ros.tools.inspect import main

    pts = to_file(room(seed=2, floor_seen=0.5, density=120.0)[0], "+y")
    f = tmp_path / "room.npy"
    np.save(f, pts)
    js = tmp_path / "r.json"
    assert main([str(f), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "up axis       +y (by evidence)" in out and "runner-up" in out
    rep = json.loads(js.read_text())
    ru = rep["ground"]["runner_up"]
    assert ru["axis"] != "+y" and ru["score"] < rep["ground"]["candidates"][0]["score"] - MIN_UP_MARGIN + 1e-9
    # the origin of this file lies inside the room: taken as the sensor
    assert any("sensor" in e for e in rep["evidence"])


# real captures: (file, truth, notes); the truth is the frame the data set documents or the
# scene shows (floor, road, table foot at the bottom)
REAL_CAPTURES = [
    (REAL / "garden.3dgs.ply", "-y"),
    (REAL / "scannet_scene0000_00.bin", "+z"),
    (REAL / "kitti" / "000000.bin", "+z"),
    (EXTRA / "truck" / "truck.3dgs.ply", "-y"),
    (EXTRA / "mmdet3d" / "sunrgbd_000017.bin", "+z"),
    (EXTRA / "mmdet3d" / "nuscenes_lidar_top.pcd.bin", "+z"),
    (EXTRA / "mmdet3d" / "kitti_000008.bin", "+z"),
    (EXTRA / "livox" / "room.pcd", "+z"),
    (EXTRA / "pcl" / "room_scan1.pcd", "+z"),
    (EXTRA / "pcl" / "room_scan2.pcd", "+z"),
    (EXTRA / "libpointmatcher" / "cloud.00000.vtk", "+z"),
]


@pytest.mark.parametrize("path, truth", REAL_CAPTURES, ids=[p.name for p, _ in REAL_CAPTURES])
def test_real_captures(path, truth):
    """What inspect and prepare decide (the same evidence: sensors, cameras, scale)."""
    if not path.is_file():
        pytest.skip(f"{path} not fetched (docs/own_splat.md: real indoor data)")
    from foci_ros.maps import is_point_map
    from foci_ros.scans import load_scan
    from foci_ros.ply import load_ply

    point_map = is_point_map(path)
    if point_map:
        means, opac = load_scan(path), None
    else:
        sc = load_ply(path)
        means, opac = sc.means, sc.opacities
    opac = np.ones(len(means)) if opac is None else opac
    ev = capture.gather_evidence(str(path), means[opac >= 0.3], point_map=point_map)
    est = estimate_ground(means, opac, sensors=ev.sensors, camera_up=ev.camera_up,
                          metres_per_unit=ev.metres_per_unit)
    assert est.up_axis == truth
    ru = est.runner_up
    assert ru is not None and (not ru.valid or est.candidates[0].score - ru.score >= MIN_UP_MARGIN)
