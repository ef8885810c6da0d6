"""World: the static scene plus layers of extra Gaussians that the cost, the A* grid and the
check all see; a layer equals the same Gaussians in the static scene, and removing it gives the
static results back exactly."""
import numpy as np
import pytest

from foci_ros.config import FociConfig
from foci_ros.guess import plan_path
from foci_ros.planner import Planner
from foci_ros.robot import load_robot
from foci_ros.splat import GaussianScene
from foci_ros.world import World
from test_planner import _wall_scene


def _blob(centre, n=40, seed=3, spread=0.15, scale=0.04):
    """n small Gaussians around ``centre`` (float32-exact, as a GaussianScene stores them); the
    last 5 are fainter than check.min_opacity (no obstacles)."""
    rng = np.random.default_rng(seed)
    means = np.asarray(centre) + rng.uniform(-spread, spread, (n, 3))
    q = rng.normal(size=(n, 4))
    opac = np.r_[rng.uniform(0.5, 1.0, n - 5), np.full(5, 0.2)]
    return GaussianScene(means, rng.uniform(0.5, 1.5, (n, 3)) * scale, q, opac, name="blob")


def _merged(scene, extra):
    return GaussianScene(np.r_[scene.means, extra.means], np.r_[scene.scales, extra.scales],
                         np.r_[scene.rotations, extra.rotations], np.r_[scene.opacities, extra.opacities])


@pytest.fixture(scope="module")
def worlds():
    cfg = FociConfig()
    robot = load_robot(cfg.robot.model_file)
    static = _wall_scene(faint_at_start=False)
    blob = _blob([3.0, -1.5, 0.55])
    layered = World(static, robot, cfg)
    merged = World(_merged(static, blob), robot, cfg)
    return static, blob, layered, merged


def _set(world, blob, name="live"):
    world.set_layer(name, blob.means, blob.covariances, blob.opacities)


def _probe(world):
    """What the three consumers answer near the blob: cost, A* grid and path, check."""
    pts = np.array([[3.0 + dx, -1.5 + dy, 0.55, yaw] for dx in (-0.6, -0.2, 0.0, 0.3)
                    for dy in (-0.4, 0.0, 0.25) for yaw in (0.0, 1.0)])
    value, grad = world.cost.evaluate(pts)
    poses = np.c_[np.linspace(1.8, 4.4, 60), np.full(60, -1.5), np.full(60, 0.55), np.zeros(60)]
    rep = world.check(poses)
    path = plan_path(world.grid, np.array([1.9, -1.5, 0.55]), np.array([4.3, -1.5, 0.55]))
    return {"per_point": world.cost.per_point(pts), "value": value, "grad": grad,
            "occupied": world.grid.occupied.copy(), "blocked": world.grid.blocked.copy(), "path": path,
            "clearances": rep.clearances, "min_clearance": rep.min_clearance_m,
            "worst": rep.worst_gaussian, "free": rep.collision_free, "margin": world.checker.search_margin}


def test_a_layer_is_seen_like_the_same_gaussians_in_the_scene(worlds):
    static, blob, world, merged = worlds
    before = _probe(world)
    _set(world, blob)
    try:
        got, want = _probe(world), _probe(merged)
        n = len(static)
        # cost: the same sum over pairs (another summation order)
        assert got["value"] > before["value"] + 1e-3
        np.testing.assert_allclose(got["per_point"], want["per_point"], rtol=1e-10, atol=1e-300)
        np.testing.assert_allclose(got["grad"], want["grad"], rtol=1e-9, atol=1e-12)
        # A* grid: the same cells, so the same path around the blob
        assert (got["occupied"] & ~before["occupied"]).any()
        np.testing.assert_array_equal(got["occupied"], want["occupied"])
        np.testing.assert_array_equal(got["blocked"], want["blocked"])
        np.testing.assert_array_equal(got["path"], want["path"])
        assert np.abs(got["path"][:, 1] + 1.5).max() > 0.2 > np.abs(before["path"][:, 1] + 1.5).max()
        # check: exact where it matters (below the search margin), the worst Gaussian by world index
        assert before["free"] and not got["free"]
        assert got["min_clearance"] == pytest.approx(want["min_clearance"], abs=1e-9) and got["worst"] == want["worst"] >= n
        low = want["clearances"] < want["margin"]
        np.testing.assert_allclose(got["clearances"][low], want["clearances"][low], rtol=0, atol=1e-8)  # covariances: float64 from scales vs given
        assert np.all(got["clearances"][~low] >= want["margin"])
        # footprint (world indices), the grid without cleared Gaussians, the cleared cost
        pose = np.array([3.0, -1.5, 0.55, 0.0])
        idx, clr = world.footprint(pose)
        idx_m, clr_m = merged.footprint(pose)
        np.testing.assert_array_equal(np.sort(idx), np.sort(idx_m))
        np.testing.assert_allclose(np.sort(clr), np.sort(clr_m), atol=0)
        assert len(idx) and idx.min() >= n                   # only layer Gaussians there
        np.testing.assert_array_equal(world.opacities[idx], merged.opacities[idx])
        np.testing.assert_array_equal(world.guess_grid(idx).occupied, merged.guess_grid(idx).occupied)
        np.testing.assert_array_equal(world.guess_grid(idx).blocked, merged.guess_grid(idx).blocked)
        pts = np.tile(pose, (6, 1))
        world.set_cost_clearing(idx, 3)
        merged.set_cost_clearing(idx, 3)
        got_c, want_c = world.cost.per_point(pts), merged.cost.per_point(pts)
        np.testing.assert_allclose(got_c, want_c, rtol=1e-10, atol=1e-300)
        assert got_c[3] > 0 and np.all(got_c[:3] < got_c[3])  # the first 3 ignore them
    finally:
        world.set_cost_clearing(None)
        merged.set_cost_clearing(None)
        world.remove_layer("live")


def test_removing_the_layer_gives_the_static_results_back_exactly(worlds):
    _, blob, world, _ = worlds
    before = _probe(world)
    v = world.version
    _set(world, blob)
    _set(world, _blob([0.0, 1.5, 0.55], seed=5), name="other")
    assert world.layer_sizes == {"live": len(blob), "other": 40} and world.version == v + 2
    assert world.remove_layer("live") and not world.remove_layer("live")
    world.set_layer("other", np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0))  # empty: removed
    assert world.layer_sizes == {} and world.version == v + 4
    assert world.grid is world.static_grid and world.cost.layer is None
    after = _probe(world)
    for key, val in before.items():
        np.testing.assert_array_equal(after[key], val, err_msg=key)


@pytest.mark.parametrize("bad, why", [
    (dict(means=np.zeros((2, 2))), "means must be"),
    (dict(opacities=np.ones(3)), "covariances"),
    (dict(means=np.full((2, 3), np.nan)), "non-finite"),
    (dict(opacities=np.array([0.5, 1.5])), "outside"),
    (dict(covariances=np.array([np.diag([1e-2, 1e-2, -1e-2])] * 2)), "positive semi-definite"),
    (dict(covariances=np.array([[[1e-2, 1e-3, 0], [0, 1e-2, 0], [0, 0, 1e-2]]] * 2)), "symmetric"),
])
def test_a_bad_layer_is_refused_and_changes_nothing(worlds, bad, why):
    _, blob, world, _ = worlds
    _set(world, blob)
    try:
        v, grid = world.version, world.grid
        args = dict(means=np.zeros((2, 3)), covariances=np.array([np.eye(3) * 1e-2] * 2),
                    opacities=np.array([0.5, 0.6]))
        args.update(bad)
        with pytest.raises(ValueError, match=why):
            world.set_layer("live", **args)
        assert world.version == v and world.grid is grid and world.layer_sizes == {"live": len(blob)}
    finally:
        world.remove_layer("live")


@pytest.mark.slow
def test_the_planner_plans_around_a_layer_and_back(worlds):
    static, blob, _, merged = worlds
    planner = Planner(static, FociConfig())
    start, goal = np.array([1.9, -1.5, 0.55, 0.0]), np.array([4.3, -1.5, 0.55, 0.0])
    r0 = planner.plan(start, goal)
    assert r0.success, r0.message
    assert not merged.check(r0.poses[:, 1:5]).collision_free      # straight through the blob
    _set(planner.world, blob)
    r1 = planner.plan(start, goal)
    assert r1.success, r1.message
    assert merged.check(r1.poses[:, 1:5]).collision_free           # around it
    assert planner.world.remove_layer("live")
    r2 = planner.plan(start, goal)
    assert r2.success
    np.testing.assert_allclose(r2.poses, r0.poses, atol=1e-9)


def test_a_planner_takes_a_world_built_for_its_config(worlds):
    static, _, world, _ = worlds
    p = Planner(world)
    assert p.world is world and p.grid is world.grid and p.config is world.config
    other = FociConfig()
    other.guess.voxel_size = 0.3
    with pytest.raises(ValueError, match="other scene"):
        Planner(world, other)
    with pytest.raises(ValueError, match="own robot"):
        Planner(world, robot=load_robot(world.config.robot.model_file))
    with pytest.raises(ValueError, match="new Planner"):
        p.update_config(other)
    faster = FociConfig()
    faster.limits.max_velocity = 0.5
    p.update_config(faster)
    assert p.config is faster and p.optimizer.config is faster
