"""``foci eval --quick``: table columns, JSON rows, and every success re-checked independently."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from foci_ros.tools import evaluation as ev
from foci_ros.tools.eval_common import GOAL_TOLERANCE_M, setup_scene
from foci_ros.tools.eval_methods import yaw_rate_at_speed
from foci_ros.tools.eval_queries import MIN_QUERY_DISTANCE_M, POSE_MARGIN_M, sample_queries
from foci_ros.check import ClearanceChecker, densify
from foci_ros.config import FociConfig
from foci_ros.robot import anymal
from foci_ros.world import World

ROW_KEYS = {"scene", "method", "query", "start", "goal", "success", "solve_time_s",
            "path_length_m", "min_clearance_m", "max_yaw_rate_rps", "code", "message", "poses",
            "path_length_rel", "goal_error_m", "claimed_success"}
TABLE_COLUMNS = ["scene", "method", "success", "solve time [s] (median)", "RRT* first solution [s]",
                 "path length / scene diagonal", "min safety distance [m]", "max yaw rate [rad/s]"]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """Run ``foci eval --quick`` once (1 corridor + 2 pillars queries, RRT* same + 2 s)."""
    out = tmp_path_factory.mktemp("eval")
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = ev.eval_cli(["--quick", "--json", str(out / "eval.json"), "--report", str(out)])
    return rc, buf.getvalue(), json.loads((out / "eval.json").read_text()), out


@pytest.mark.slow
def test_quick_cli_table_and_json(quick_run):
    rc, stdout, rows, out = quick_run
    assert rc == 0
    header = next(line for line in stdout.splitlines() if line.startswith("| scene |"))
    assert [c.strip() for c in header.strip("|").split("|")] == TABLE_COLUMNS
    assert "total wall time" in stdout
    assert isinstance(rows, list)
    methods = {"foci", "fixed_orientation", "astar", "rrtstar_same", "rrtstar_2s"}
    assert {r["method"] for r in rows} == methods
    assert len(rows) == 3 * len(methods)
    assert {(r["scene"], r["query"]) for r in rows} == {("corridor", 0), ("pillars", 0), ("pillars", 1)}
    for r in rows:
        assert ROW_KEYS <= set(r), ROW_KEYS - set(r)
        assert isinstance(r["success"], bool)
        assert r["solve_time_s"] >= 0
        if r["success"]:
            assert r["claimed_success"]
            assert r["min_clearance_m"] > 0 and r["path_length_m"] > 0
    # the re-check below is only meaningful with successes of the optimiser and of A*
    for m in ("foci", "astar"):
        assert any(r["success"] for r in rows if r["method"] == m), m
    assert (out / "eval_corridor.png").stat().st_size < 200_000
    assert (out / "eval_pillars.png").stat().st_size < 200_000


@pytest.mark.slow
def test_successes_pass_an_independent_recheck(quick_run, builtin_scene):
    """Re-check every successful path with a fresh checker built here, not the evaluation's."""
    _, _, rows, _ = quick_run
    cfg = FociConfig()
    checkers, obstacles = {}, {}
    for name in ("corridor", "pillars"):
        sc = builtin_scene(name).scene
        checkers[name] = ClearanceChecker(sc, anymal(), sigma_extent=cfg.check.sigma_extent,
                                          min_opacity=cfg.scene.min_opacity,
                                          min_clearance=cfg.check.min_clearance)
        world = World(sc, anymal(), cfg)                # its kept Gaussians, terrain marked
        obstacles[name] = ClearanceChecker(world.scene.subset(~world.terrain_mask), anymal(), sigma_extent=cfg.check.sigma_extent,
                                           min_opacity=max(cfg.scene.min_opacity, cfg.check.min_opacity),
                                           min_clearance=cfg.check.min_clearance)
    n_checked = 0
    for r in rows:
        if not r["success"]:
            continue
        poses = np.asarray(r["poses"], dtype=np.float64)
        assert poses.ndim == 2 and poses.shape[1] == 4 and len(poses) >= 2
        np.testing.assert_allclose(poses[0, :2], r["start"][:2], atol=1e-3)
        assert np.hypot(*(poses[-1, :2] - np.asarray(r["goal"][:2]))) <= GOAL_TOLERANCE_M
        assert np.allclose(poses[:, 2], cfg.robot.planning_height)
        dense = densify(poses, 0.05, math.radians(3))
        rep = checkers[r["scene"]].check(dense)              # every Gaussian, the floor included
        # the margin, or where the planner said it does not fit, check.narrow_min_clearance
        need = cfg.check.min_clearance if r["kept_margin"] else cfg.check.narrow_min_clearance
        assert rep.min_clearance_m >= need - 1e-9, (r["scene"], r["query"], r["method"], rep.min_clearance_m)
        assert r["kept_margin"] == rep.collision_free
        # the judge leaves the floor out (terrain): over the same obstacles the same clearance
        assert rep.min_clearance_m <= r["min_clearance_m"] + 2e-3
        assert obstacles[r["scene"]].check(dense).min_clearance_m == pytest.approx(r["min_clearance_m"], abs=2e-3)
        n_checked += 1
    assert n_checked >= 4


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_queries_are_free_far_apart_and_through_the_door(builtin_scene):
    cfg = FociConfig()
    setup = setup_scene("corridor", builtin_scene("corridor").scene, cfg)
    qs = sample_queries(setup, 4, seed=3)
    assert len(qs) == 4
    again = sample_queries(setup, 4, seed=3)
    for a, b in zip(qs, again):
        np.testing.assert_array_equal(a.start, b.start)
        np.testing.assert_array_equal(a.goal, b.goal)
    for q in qs:
        assert np.hypot(*(q.goal[:2] - q.start[:2])) >= MIN_QUERY_DISTANCE_M
        assert q.start[0] * q.goal[0] < 0  # opposite sides of the cross wall at x = 0
        for p in (q.start, q.goal):
            assert p[2] == cfg.robot.planning_height
            assert setup.checker.check(p[None]).min_clearance_m >= POSE_MARGIN_M
    # the fixed-orientation planner is judged with the same (real) body box
    np.testing.assert_allclose(setup.fixed.checker.box_half, [0.5, 0.25, 0.15])
    assert setup.fixed.robot.n_gaussians == 1


def test_yaw_rate_at_nominal_speed_and_budget_parsing():
    # 1 m straight while turning 0.5 rad at 0.7 m/s -> 0.35 rad/s
    poses = np.array([[0, 0, 0.55, 0.0], [1, 0, 0.55, 0.5], [2, 0, 0.55, 0.5]])
    assert yaw_rate_at_speed(poses, 0.7) == pytest.approx(0.35)
    assert yaw_rate_at_speed(np.array([[0, 0, 0.55, 0], [0, 0, 0.55, 1.0]]), 0.7) == math.inf
    assert ev.parse_budgets(["same", "60"]) == ["same", 60.0]
    assert ev.rrt_method_name("same") == "rrtstar_same"
    assert ev.rrt_method_name(60.0) == "rrtstar_60s"
    with pytest.raises(ValueError):
        ev.parse_budgets(["-1"])


# ------------------------------------------------------------ --scene mode (prepared captures, point maps)
@pytest.fixture(scope="module")
def prepared_corridor(tmp_path_factory, builtin_scene):
    from foci_ros.artifacts import add_artifacts
    from foci_ros.ply import save_ply
    from foci_ros.tools.prepare import prepare

    d = tmp_path_factory.mktemp("evs")
    save_ply(add_artifacts(builtin_scene("corridor"), seed=0).file_scene, d / "raw.ply")
    return prepare(str(d / "raw.ply"), str(d / "corridor_art.ply"), level=True, scale=5.0,
                   outliers="none", log=lambda s: None)


@pytest.mark.slow
def test_scene_mode_samples_far_pairs_and_judges_every_measure(prepared_corridor, tmp_path, capsys):
    from foci_ros.tools.eval_scene import measures_available

    js = tmp_path / "rows.json"
    measures = list(measures_available())
    args = ["--scene", prepared_corridor["output"], "--config", prepared_corridor["yaml"],
            "--queries", "2", "--json", str(js)] + (["--measures", *measures] if measures else [])
    assert ev.eval_cli(args) == 0
    out = capsys.readouterr().out
    assert "| corridor_art.ply | foci |" in out
    rows = json.loads(js.read_text())
    methods = {r["method"] for r in rows}
    assert "foci" in methods and "astar" in methods and len(methods) == max(1, len(measures)) + 1
    diag = rows[0]["scene_diagonal_m"]
    for r in rows:
        assert math.hypot(r["goal"][0] - r["start"][0], r["goal"][1] - r["start"][1]) >= diag / 3
        if r["success"]:
            assert r["collision_free"] and r["goal_error_m"] <= GOAL_TOLERANCE_M
    assert len({(r["query"], tuple(r["start"])) for r in rows}) == 2  # same queries for every method
    for r in rows:
        if r["method"].startswith("foci"):
            if r["collision_free"] or not r["poses"]:
                assert r["offender"] is None
            else:  # the offender is the Gaussian of the judged path's smallest clearance
                assert r["offender"]["clearance_m"] == pytest.approx(r["min_clearance_m"], abs=1e-9)
                assert r["offender"]["class"] in ("faint", "big", "surface")
    assert "colliding final trajectories" in out
    # queries over the prepared room's floor, each judged for whether the body fits between them
    assert all(r["over_ground"] for r in rows) and all(isinstance(r["admits_body"], bool) for r in rows)
    assert "| corridor_art.ply | foci | 2/2 |" in out and "free space admits the body" in out


def room_scan(with_far_blob: bool = True):
    """A scanned room as users bring them: a 6 x 4 m floor (flat Gaussians at z = 0) inside 1.2 m
    walls, a wall splitting off a closed 1 m strip at x > 5, and (``with_far_blob``) a box of stray
    points 5 m away with nothing under it: the bounding box holds far more empty space than room,
    and that space is one large free region."""
    from foci_ros.splat import GaussianScene, flat_surface_rotation
    from foci_ros.tools.bench_passage import box_surface
    gx, gy = np.meshgrid(np.arange(0.05, 6.0, 0.1), np.arange(0.05, 4.0, 0.1), indexing="ij")
    floor = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, -0.006)])
    parts = [(floor, np.tile([0.03, 0.03, 0.003], (len(floor), 1)),
              flat_surface_rotation(np.tile([0.0, 0.0, 1.0], (len(floor), 1))))]
    boxes = [([-0.1, -0.1, 0], [6.1, 0.0, 1.2]), ([-0.1, 4.0, 0], [6.1, 4.1, 1.2]),
             ([-0.1, 0.0, 0], [0.0, 4.0, 1.2]), ([6.0, 0.0, 0], [6.1, 4.0, 1.2]),
             ([4.95, 0.0, 0], [5.05, 4.0, 1.2])]
    if with_far_blob:
        boxes.append(([11.0, 9.0, 0.3], [11.5, 9.5, 0.8]))
    parts += [box_surface(lo, hi) for lo, hi in boxes]
    m, sc, q = (np.vstack([p[i] for p in parts]) for i in range(3))
    return GaussianScene(m, sc, q, np.full(len(m), 0.9), name="room scan")


@pytest.mark.slow
def test_queries_over_mapped_ground_lie_in_the_room():
    from foci_ros.tools.eval_queries import ground_test, queries_over_ground
    from foci_ros.tools.eval_scene import _setup, admits_body
    st = _setup("room", room_scan(), FociConfig())
    old = sample_queries(st, 4, seed=1, min_distance=1.0, max_tries=20_000)
    assert queries_over_ground(st, old) < len(old)      # the bounding-box sampler leaves the room
    qs = sample_queries(st, 4, seed=1, min_distance=2.0, max_tries=20_000, over_ground=True)
    again = sample_queries(st, 4, seed=1, min_distance=2.0, max_tries=20_000, over_ground=True)
    assert len(qs) == 4 and queries_over_ground(st, qs) == 4
    test = ground_test(st)
    for q, q2 in zip(qs, again):
        np.testing.assert_array_equal(q.start, q2.start)
        np.testing.assert_array_equal(q.goal, q2.goal)
        assert np.hypot(*(q.goal[:2] - q.start[:2])) >= 2.0
        for p in (q.start, q.goal):
            # on the floor of the main room (x < 4.95: the strip behind the wall is a separate
            # region), the box clear by the margin
            assert 0.0 < p[0] < 4.95 and 0.0 < p[1] < 4.0 and test(p[None, :2])[0]
            assert st.checker.check(p[None]).min_clearance_m >= POSE_MARGIN_M
        assert admits_body(st, q)
    # a goal in the walled-off strip: the free space does not admit the body between them
    from foci_ros.tools.eval_common import Query
    shut = Query("room", 0, qs[0].start, np.array([5.5, 2.0, qs[0].start[2], math.pi / 2]))
    assert not admits_body(st, shut)


@pytest.mark.slow
def test_over_ground_sampler_refuses_a_map_without_floor():
    from foci_ros.tools.eval_scene import _setup
    sc = room_scan()
    keep = sc.means[:, 2] > 0.25            # no Gaussian near z = 0: nothing maps the ground
    st = _setup("walls", sc.subset(keep), FociConfig())
    with pytest.raises(RuntimeError, match="mapped ground"):
        sample_queries(st, 2, seed=0, over_ground=True, max_tries=2000)


def test_offender_classes(builtin_scene):
    from foci_ros.tools.eval_scene import _setup, offender
    from foci_ros.splat import GaussianScene

    base = builtin_scene("corridor").scene
    n = len(base)
    extra = GaussianScene(np.array([[2.0, 1.0, 0.55], [-2.0, -1.0, 0.55]]),
                          np.array([[0.05, 0.05, 0.05], [0.6, 0.3, 0.005]]),
                          np.tile([1.0, 0, 0, 0], (2, 1)), np.array([0.4, 0.9]))
    sc = GaussianScene(np.vstack([base.means, extra.means]), np.vstack([base.scales, extra.scales]),
                       np.vstack([base.rotations, extra.rotations]),
                       np.concatenate([base.opacities, extra.opacities]))
    st = _setup("c", sc, FociConfig())
    assert offender(st, [[2.0, 1.0, 0.55, 0.0]])["class"] == "faint"
    assert offender(st, [[-2.0, -1.0, 0.55, 0.0]])["class"] == "big"
    assert offender(st, [[0.0, 2.0, 0.55, 0.0]])["class"] == "surface"  # inside the cross wall
    assert offender(st, np.zeros((0, 4))) is None
    assert n + 2 == len(st.foci.scene) + int(np.sum(sc.opacities < FociConfig().scene.min_opacity))


@pytest.mark.parametrize("extra, needle", [
    (["--queries", "0"], "at least 1"),
    (["--measures", "nonsense"], "nonsense"),
    (["corridor"], "not both"),
])
@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_scene_mode_errors(prepared_corridor, capsys, extra, needle):
    assert ev.eval_cli(["--scene", prepared_corridor["output"], *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1] and err[-1].startswith("foci eval: error:")


def test_scene_mode_missing_file(tmp_path, capsys):
    assert ev.eval_cli(["--scene", str(tmp_path / "none.ply")]) == 2
    assert "none.ply" in capsys.readouterr().err
