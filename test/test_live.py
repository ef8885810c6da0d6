"""The live obstacle layer (foci_ros.live) from synthetic scans, and the simulated live world
(foci_ros.tools.live_sim): obstacles in the simulated LiDAR and the true-world check."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from foci_ros.config import ConfigError, FociConfig, LiveConfig
from foci_ros import live, live_kernels, live_rays
from foci_ros.live import (LiveLayer, StaticExplainer, beam_misses, beam_misses_reference,
                           beam_misses_sampled, pack_keys, unpack_keys)
from foci_ros.robot import anymal
from foci_ros.tools import live_sim

V = 0.1  # voxel edge of the synthetic tests


def flat_map(pit: bool = False, wall_x: float = 4.0) -> SimpleNamespace:
    """Floor z = 0 over [-5, 5]^2 (or z = -1 for x < -3 with ``pit``) and a wall x = wall_x, 2 m
    high, as flat Gaussians on a 0.1 m grid (sigma 0.03 m in plane, 4 mm normal)."""
    g = np.arange(-5.0, 5.0 + 1e-9, 0.1)
    fx, fy = np.meshgrid(g, g, indexing="ij")
    floor = np.column_stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)])
    if pit:
        floor[floor[:, 0] < -3.0, 2] = -1.0
    wy, wz = np.meshgrid(g, np.arange(0.05, 2.0, 0.1), indexing="ij")
    wall = np.column_stack([np.full(wy.size, wall_x), wy.ravel(), wz.ravel()])
    means = np.vstack([floor, wall])
    cov = np.zeros((len(means), 3, 3))
    cov[:len(floor)] = np.diag([0.03 ** 2, 0.03 ** 2, 0.004 ** 2])
    cov[len(floor):] = np.diag([0.004 ** 2, 0.03 ** 2, 0.03 ** 2])
    return SimpleNamespace(means=means, covariances=cov, opacities=np.ones(len(means)))


@pytest.fixture(scope="module")
def flat():
    return flat_map()


def layer_of(static, **cfg) -> LiveLayer:
    base = dict(voxel_size=V, min_hits=3, max_hits=10, decay_time=5.0, max_unexplained_fraction=1.0)
    base.update(cfg)
    return LiveLayer(static, LiveConfig(**base))


ORIGIN = np.array([0.05, 0.05, 1.05])
CELL = np.array([20, 0, 10])                   # voxel [2.0, 2.1] x [0, 0.1] x [1.0, 1.1]
CENTRE = (CELL + 0.5) * V
KEY = int(pack_keys(CELL[None])[0])


def beams_through(n: int, rng: np.random.Generator, cell=CELL, origin=ORIGIN, wall_x: float = 4.0) -> np.ndarray:
    """n returns on the wall x = wall_x whose beams from origin cross the voxel's inner part."""
    target = (cell + 0.5) * V + rng.uniform(-0.3, 0.3, (n, 3)) * V
    d = target - origin
    t = (wall_x - origin[0]) / d[:, 0]
    return origin + t[:, None] * d


# ----------------------------------------------------------------------------- keys, config
def test_keys_round_trip_and_order():
    rng = np.random.default_rng(0)
    ijk = rng.integers(-(1 << 20), 1 << 20, (1000, 3))
    np.testing.assert_array_equal(unpack_keys(pack_keys(ijk)), ijk)
    lex = np.lexsort((ijk[:, 2], ijk[:, 1], ijk[:, 0]))
    np.testing.assert_array_equal(np.argsort(pack_keys(ijk), kind="stable"), lex)


@pytest.mark.parametrize("values, match", [
    ({"live.min_hits": 5, "live.max_hits": 4}, "max_hits"),
    ({"live.min_range": 20.0, "live.max_range": 10.0}, "min_range"),
    ({"live.ground_height": 2.5}, "max_height"),
    ({"live.shape": "blob"}, "one of"),
    ({"live.voxel_size": 0.0}, "below the minimum"),
])
def test_live_config_is_validated(values, match):
    with pytest.raises(ConfigError, match=match):
        FociConfig().updated(values)
    with pytest.raises(ConfigError):
        LiveLayer(flat_map(), LiveConfig(**{k.split(".")[1]: v for k, v in values.items()}))


# ----------------------------------------------------------------------------- the static map
def test_explained_grid_equals_the_per_gaussian_reference():
    rng = np.random.default_rng(1)
    n = 40
    means = rng.uniform(-1.7, 1.7, (n, 3))                 # spans several tiles, negative coordinates
    sig = rng.uniform(0.004, 0.06, (n, 3))
    sig[:5] = rng.uniform(0.08, 0.15, (5, 3))              # a few large ones (not the 4^3 stencil)
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    cov = np.einsum("nab,nb,ncb->nac", q, sig ** 2, q)
    op = np.ones(n)
    op[:3] = 0.05                                          # faint: not map
    ex = StaticExplainer(means, cov, op, distance=0.1, min_opacity=0.3)
    pts = means[rng.integers(0, n, 1000)] + rng.normal(size=(1000, 3)) * 0.12
    got = ex.explained(pts)
    np.testing.assert_array_equal(got, ex.reference_explained(pts))
    assert 0.2 < got.mean() < 0.9                          # both outcomes exercised
    # faint Gaussians explain nothing: points at their means (far from the others) stay unexplained
    far = [i for i in range(3) if np.min(np.linalg.norm(means[3:] - means[i], axis=1)) > 1.0]
    assert not ex.explained(means[far]).any()


def test_explained_means_within_distance_of_the_ellipsoid():
    # one sphere sigma 0.1 m: its 2-sigma surface has radius ~0.2 m; distance 0.1 m, grid 0.05 m
    ex = StaticExplainer(np.array([[0.013, -0.021, 1.0]]), np.eye(3)[None] * 0.01, np.ones(1), distance=0.1)
    rng = np.random.default_rng(2)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    c = np.array([0.013, -0.021, 1.0])
    assert ex.explained(c + u * 0.2).all()                  # on the ellipsoid
    # the grid (0.05 m) resolves the distance to within 0.05 sqrt 3 (+ 0.05 of widening):
    assert ex.explained(c + u * (0.2 + 0.1 - 0.087)).all()
    assert not ex.explained(c + u * (0.2 + 0.1 + 0.087 + 0.05)).any()


def test_ground_follows_the_mapped_terrain():
    ex = StaticExplainer(**{k: getattr(flat_map(pit=True), k) for k in ("means", "covariances", "opacities")},
                         distance=0.1, ground_cell=0.5)
    g = ex.ground(np.array([[-4.0, 0.0], [0.0, 0.0], [50.0, 50.0]]))
    np.testing.assert_allclose(g, [-1.0, 0.0, 0.0])         # the pit, the floor, outside: nearest column
    high = StaticExplainer(np.array([[0.0, 0.0, 0.5]]), np.eye(3)[None] * 1e-4, np.ones(1), distance=0.1)
    assert high.ground(np.zeros((1, 2)))[0] == 0.0          # never above the planning floor


# ----------------------------------------------------------------------------- free-space clearing
def test_beam_misses_equal_brute_force():
    rng = np.random.default_rng(3)
    o = np.array([0.33, -0.21, 0.7])
    pts = o + rng.normal(size=(3000, 3)) * np.array([3.0, 3.0, 0.8])
    pts[:40] = o + rng.normal(size=(40, 3)) * 0.2           # inside min_range / margin
    pts[40:45] = np.nan
    pts[45:48] = np.inf
    cells = np.floor((o + rng.normal(size=(300, 3)) * np.array([2.0, 2.0, 0.6])) / V).astype(np.int64)
    extra = [np.floor(o / V), np.floor((o + [0, 0, 0.5]) / V), np.floor((o - [0, 0, 0.5]) / V),
             np.floor((o + [-1.5, 0.02, 0]) / V), np.floor((o + [-1.5, -0.02, 0]) / V)]  # origin, poles, wrap
    cells = np.unique(np.vstack([cells, np.array(extra, dtype=np.int64)]), axis=0)
    got = beam_misses(o, pts, cells, V, min_range=0.3)
    ref = beam_misses_reference(o, pts, cells, V, min_range=0.3)
    np.testing.assert_array_equal(got, ref)
    assert (ref > 0).sum() > 50


def test_beam_misses_sampled_on_axis_rays():
    o = np.array([0.05, 0.05, 0.05])
    pts = np.array([[3.05, 0.05, 0.05], [3.05, 0.06, 0.04]])
    cells = np.array([[k, 0, 0] for k in range(0, 35)])
    exact = beam_misses(o, pts, cells, V)
    np.testing.assert_array_equal(exact[:29], 2)             # through 0..2.9 m (the return 3.05, margin 0.1)
    np.testing.assert_array_equal(exact[29:], 0)             # the return's voxel and one before it
    sampled = beam_misses_sampled(o, pts, cells, V)          # approximate at the margin: voxel 29
    np.testing.assert_array_equal(np.delete(sampled, 29), np.delete(exact, 29))


# ----------------------------------------------------------------------------- Warp kernels vs numpy
needs_warp = pytest.mark.skipif(not live.warp_available()[0], reason="Warp CPU kernels do not build here")


def random_scan(rng, o, n=4000):
    pts = o + rng.normal(size=(n, 3)) * np.array([3.0, 3.0, 0.8])
    pts[:30] = o + rng.normal(size=(30, 3)) * 0.2               # within min_range
    pts[30:35] = np.nan
    pts[35:38] = np.inf
    pts[38:60] = o + rng.normal(size=(22, 3)) * 30.0            # beyond max_range, outside the map
    return pts.astype(np.float32)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@needs_warp
def test_warp_classification_equals_numpy():
    rng = np.random.default_rng(12)
    o = np.array([0.33, -0.21, 0.75])
    pts = random_scan(rng, o)
    cfg = LiveConfig(ground_height=0.2, max_range=6.0, min_range=0.5)
    cells = np.floor((o + rng.normal(size=(200, 3)) * np.array([2.0, 2.0, 0.6])) / 0.1).astype(np.int64)
    wanted = live_rays._wanted_bins(live_rays._cell_bin_ranges(o, cells * 0.1 + 0.05, 0.0866))
    static = flat_map(pit=True)
    args = (static.means, static.covariances, static.opacities)
    ref_ex = StaticExplainer(*args, distance=0.1)
    f_ref, b_ref = live_rays.classify_points(pts, o, cfg, ref_ex, wanted, 0.1)
    wp_ex = StaticExplainer(*args, distance=0.1)
    f, b = live_kernels._classify_warp(pts, o, cfg, wp_ex, wanted, 0.1, live_kernels._WarpBuffers())   # builds its tiles
    np.testing.assert_array_equal(f, f_ref)
    np.testing.assert_array_equal(b, b_ref)
    assert {0, 1, 2, 3} <= set(np.unique(f).tolist()) and (b >= 0).sum() > 100
    assert wp_ex.n_tiles_built == ref_ex.n_tiles_built > 0
    f2, b2 = live_kernels._classify_warp(pts, o, cfg, wp_ex, None, 0.1, live_kernels._WarpBuffers())
    np.testing.assert_array_equal(f2, f_ref)
    assert (b2 == -1).all()


@needs_warp
def test_warp_misses_equal_numpy_and_brute_force():
    rng = np.random.default_rng(13)
    o = np.array([0.33, -0.21, 0.7])
    pts = random_scan(rng, o, 3000).astype(np.float64)
    cells = np.unique(np.floor((o + rng.normal(size=(300, 3)) * np.array([2.0, 2.0, 0.6])) / V).astype(np.int64),
                      axis=0)
    ranges = live_rays._cell_bin_ranges(o, cells * V + 0.05, 0.5 * math.sqrt(3) * V)
    wanted = live_rays._wanted_bins(ranges)
    _, bins = live_rays.classify_points(pts.astype(np.float32), o, LiveConfig(min_range=0.3), StaticExplainer(
        np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), distance=0.1), wanted, V)
    beams = live_rays._SortedBeams.of(pts.astype(np.float32), o, bins, V)
    got = live_kernels._misses_warp(o, cells, V, ranges, beams)
    np.testing.assert_array_equal(got, live_rays._misses_numpy(o, cells, V, ranges, beams))
    ref = beam_misses_reference(o, pts.astype(np.float32), cells, V, min_range=0.3)
    np.testing.assert_array_equal(got, ref)
    assert (ref > 0).sum() > 50


@needs_warp
def test_warp_and_numpy_layers_report_the_same_changes(flat):
    rng = np.random.default_rng(14)
    layers = [layer_of(flat, decay_time=0.8), LiveLayer(flat, LiveConfig(
        voxel_size=V, min_hits=3, max_hits=10, decay_time=0.8, max_unexplained_fraction=1.0), backend="numpy")]
    assert [la.backend for la in layers] == ["warp", "numpy"]
    for k in range(25):
        blobs = rng.uniform([1.0, -2.0, 0.4], [3.5, 2.0, 1.8], (rng.integers(0, 6), 3))
        scan = [b + rng.normal(size=(rng.integers(1, 5), 3)) * 0.03 for b in blobs]
        scan.append(beams_through(int(rng.integers(0, 30)), rng,
                                  cell=np.floor(rng.uniform([1.0, -2.0, 0.4], [3.5, 2.0, 1.8]) / V).astype(int)))
        scan = np.vstack(scan)
        a, b = (la.update(scan, ORIGIN, 0.1 * k) for la in layers)
        np.testing.assert_array_equal(a.added.ids, b.added.ids)
        np.testing.assert_array_equal(a.removed_ids, b.removed_ids)
        np.testing.assert_array_equal(layers[0].evidence, layers[1].evidence)


# ----------------------------------------------------------------------------- the layer
def test_hits_accumulate_to_an_obstacle_after_min_hits(flat):
    layer = layer_of(flat)
    for k in range(3):
        ch = layer.update(CENTRE[None] + 0.01 * k, ORIGIN, 0.1 * k)
        assert ch.accepted and ch.n_evidence == 1
        if k < 2:
            assert not ch.changed and layer.size() == 0 and layer.n_cells == 1
    assert list(ch.added.ids) == [KEY] and len(ch.removed_ids) == 0
    np.testing.assert_allclose(ch.added.means[0], CENTRE, atol=1e-6)   # shape = cell
    assert ch.added.opacities[0] == 1.0
    ob = layer.obstacles()
    assert list(ob.ids) == [KEY] and np.allclose(layer.cloud(), CENTRE[None], atol=1e-6)


def test_cell_gaussian_circumscribes_its_voxel(flat):
    layer = layer_of(flat, min_hits=1)
    g = layer.update(CENTRE[None], ORIGIN, 0.0).added
    corners = CELL * V + V * np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    d = corners - g.means[0]
    q = np.einsum("ni,ij,nj->n", d, np.linalg.inv(g.covariances[0].astype(np.float64)), d)
    np.testing.assert_allclose(q, 4.0, rtol=1e-5)            # every corner on the 2-sigma sphere


def test_beams_passing_through_clear_it_one_evidence_each(flat):
    rng = np.random.default_rng(4)
    layer = layer_of(flat)
    for k in range(3):
        layer.update(np.repeat(CENTRE[None], 2, axis=0), ORIGIN, 0.1 * k)      # evidence 6
    assert layer.size() == 1
    ch = layer.update(beams_through(5, rng), ORIGIN, 0.3)                     # 6 - 5 = 1: still one
    assert not ch.changed and layer.size() == 1 and layer.evidence[0] == 1
    ch = layer.update(beams_through(1, rng), ORIGIN, 0.4)
    assert list(ch.removed_ids) == [KEY] and len(ch.added) == 0 and ch.n_cleared == 1
    assert layer.size() == 0 and layer.n_cells == 0


def test_a_voxel_hit_in_the_scan_is_not_cleared_by_it(flat):
    rng = np.random.default_rng(5)
    layer = layer_of(flat)
    for k in range(3):
        layer.update(CENTRE[None], ORIGIN, 0.1 * k)
    scan = np.vstack([CENTRE[None], beams_through(20, rng)])                  # a hit and 20 beams
    ch = layer.update(scan, ORIGIN, 0.3)
    assert not ch.changed and layer.evidence[0] == 4


def test_beams_ending_in_or_just_before_the_voxel_do_not_clear_it(flat):
    layer = layer_of(flat)
    for k in range(3):
        layer.update(CENTRE[None], ORIGIN, 0.1 * k)
    d = CENTRE - ORIGIN
    short = ORIGIN + d * (np.linalg.norm(d) - 0.5 * V) / np.linalg.norm(d) + np.array([0, 0, 0.2])
    grazing = CENTRE + np.array([0.12, 0.0, 0.0])             # the next voxel: within the margin
    ch = layer.update(np.vstack([short, grazing + [0, 0, 0.5]]), ORIGIN, 0.3)
    assert not ch.changed and layer.evidence[layer.keys == KEY][0] == 3


def test_decay_after_the_decay_time(flat):
    layer = layer_of(flat, decay_time=2.0)
    for k in range(3):
        layer.update(CENTRE[None], ORIGIN, 0.1 * k)
    empty = np.zeros((0, 3))
    assert not layer.update(empty, ORIGIN, 0.2 + 1.99).changed
    ch = layer.update(empty, ORIGIN, 0.2 + 2.01)
    assert list(ch.removed_ids) == [KEY] and ch.n_decayed == 1 and layer.n_cells == 0


def test_ground_band_height_band_and_range_add_nothing():
    static = flat_map(pit=True)
    layer = layer_of(static, min_hits=1, ground_height=0.2, max_height=2.0, max_range=10.0, min_range=0.5)
    o = np.array([0.0, 0.0, 0.75])
    free = np.array([[1.0, 1.0, 0.1], [1.5, -1.0, 0.19],      # the leg band over the floor
                     [-4.0, 0.5, -0.85],                       # over the pit's floor
                     [2.0, 2.0, 2.3],                          # above max_height
                     [0.2, 0.1, 0.8],                          # inside min_range
                     [9.5, 3.5, 1.0]])                         # beyond max_range (10.1 m)
    ch = layer.update(free, o, 0.0)
    assert ch.n_evidence == 0 and layer.n_cells == 0
    seen = np.array([[1.0, 1.0, 0.25], [-4.0, 0.5, -0.7], [2.0, 2.0, 1.9]])
    ch = layer.update(seen, o, 0.1)
    assert ch.n_evidence == 3 and layer.size() == 3


def test_points_the_static_map_explains_add_nothing(flat):
    rng = np.random.default_rng(6)
    layer = layer_of(flat, min_hits=1, ground_height=0.0)
    i = rng.integers(0, len(flat.means), 5000)
    on_map = flat.means[i] + rng.normal(size=(5000, 3)) * np.sqrt(np.einsum("nii->ni", flat.covariances[i]))
    on_map = on_map[np.linalg.norm(on_map - ORIGIN, axis=1) < 10.0]
    ch = layer.update(on_map, ORIGIN, 0.0)
    assert ch.n_evidence == 0 and layer.n_cells == 0
    off = np.array([[3.7, 0.0, 1.0], [2.0, -1.0, 0.4]])      # 0.3 m before the wall, 0.4 m above the floor
    assert layer.update(off, ORIGIN, 0.1).n_evidence == 2


def test_change_reports_replay_to_the_layer_exactly(flat):
    rng = np.random.default_rng(7)
    layer = layer_of(flat, decay_time=0.8)
    state: set[int] = set()
    t = 0.0
    for k in range(60):
        t += 0.1
        blobs = rng.uniform([1.0, -2.0, 0.4], [3.5, 2.0, 1.8], (rng.integers(0, 6), 3))
        scan = [b + rng.normal(size=(rng.integers(1, 5), 3)) * 0.03 for b in blobs]
        scan.append(beams_through(int(rng.integers(0, 30)), rng,
                                  cell=np.floor(rng.uniform([1.0, -2.0, 0.4], [3.5, 2.0, 1.8]) / V).astype(int)))
        ch = layer.update(np.vstack(scan), ORIGIN, t)
        removed, added = set(ch.removed_ids.tolist()), set(ch.added.ids.tolist())
        assert removed <= state and not (added & (state - removed))
        state = (state - removed) | added
        assert state == set(layer.obstacles().ids.tolist())
    assert layer.size() > 0 and state


def test_rejected_and_bad_scans_leave_the_layer_unchanged(flat):
    rng = np.random.default_rng(8)
    gate = layer_of(flat, max_unexplained_fraction=0.5)
    wall = beams_through(100, rng)                           # explained by the wall
    gate.update(np.vstack([wall, CENTRE[None]]), ORIGIN, 0.0)
    assert gate.n_cells == 1
    junk = rng.uniform([1, -2, 0.5], [3, 2, 1.8], (500, 3))   # all unexplained
    ch = gate.update(np.vstack([wall, junk]), ORIGIN, 0.5)
    assert not ch.accepted and "max_unexplained_fraction" in ch.reason and not ch.changed
    assert gate.n_cells == 1 and ch.unexplained_fraction == pytest.approx(500 / 600)
    layer = layer_of(flat)
    for k in range(3):
        layer.update(CENTRE[None], ORIGIN, 0.1 * k)
    before = layer.keys.copy(), layer.evidence.copy()
    for bad in (dict(points=np.zeros((4, 2)), origin=ORIGIN, stamp=0.6),
                dict(points=CENTRE[None], origin=[0.0, np.nan, 1.0], stamp=0.6),
                dict(points=CENTRE[None], origin=ORIGIN, stamp=0.1),          # older than the last
                dict(points=CENTRE[None], origin=ORIGIN, stamp=math.inf)):
        with pytest.raises(ValueError):
            layer.update(**bad)
    np.testing.assert_array_equal(layer.keys, before[0])
    np.testing.assert_array_equal(layer.evidence, before[1])
    nan_rows = np.vstack([CENTRE[None], np.full((3, 3), np.nan), np.full((1, 3), np.inf)])
    ch = layer.update(nan_rows, ORIGIN, 0.7)
    assert ch.accepted and ch.n_points == 1 and layer.evidence[0] == 4
    ch = layer.clear()
    assert list(ch.removed_ids) == [KEY] and layer.size() == 0 and layer.n_cells == 0


def test_points_shape_gaussian_and_its_refresh(flat):
    rng = np.random.default_rng(9)
    layer = layer_of(flat, shape="points", min_hits=3, min_sigma=0.02)
    face = np.column_stack([np.full(30, 2.05), rng.uniform(0.0, 0.1, 30), rng.uniform(1.0, 1.1, 30)])
    ch = layer.update(face, ORIGIN, 0.0)
    g = ch.added
    assert list(g.ids) == [KEY]
    np.testing.assert_allclose(g.means[0], face.mean(axis=0), atol=1e-5)
    w = np.linalg.eigvalsh(g.covariances[0].astype(np.float64))
    assert w.min() == pytest.approx(0.02 ** 2, rel=1e-3)     # the face's normal: floored
    assert w[1] + w[2] == pytest.approx(np.var(face[:, 1]) + np.var(face[:, 2]), rel=1e-4)  # in-plane spread
    same = layer.update(face + rng.normal(size=face.shape) * 1e-3, ORIGIN, 0.1)
    assert not same.changed                                   # nothing moved: no refresh
    moved = np.column_stack([np.full(200, 2.09), rng.uniform(0.0, 0.1, 200), rng.uniform(1.0, 1.1, 200)])
    ch = layer.update(moved, ORIGIN, 0.2)
    assert list(ch.removed_ids) == [KEY] and list(ch.added.ids) == [KEY]   # refreshed: in both
    assert ch.added.means[0][0] > g.means[0][0] + 0.025


def test_the_robot_itself_is_no_obstacle(flat):
    layer = LiveLayer(flat, LiveConfig(min_hits=1, self_margin=0.1, max_unexplained_fraction=1.0), robot=anymal())
    pose = np.array([1.0, 1.0, 0.55, 0.5])
    o = pose[:3] + [0.0, 0.0, 0.2]
    c, s = math.cos(0.5), math.sin(0.5)
    legs = np.array([[x * c - y * s + 1.0, x * s + y * c + 1.0, z] for x in (-0.55, 0.55) for y in (-0.3, 0.3)
                     for z in (0.3, 0.6, 0.75)])                  # under / at the body box, inside 0.1 m
    outside = np.array([[1.0 + 0.8 * c, 1.0 + 0.8 * s, 0.5]])  # 0.3 m ahead of the box
    ch = layer.update(np.vstack([legs, outside]), o, 0.0, base_pose=pose)
    assert ch.n_evidence == 1 and layer.size() == 1
    assert layer_of(flat, min_hits=1).update(legs, o, 0.0).n_evidence == len(legs)   # without the filter
    with pytest.raises(ValueError):
        layer.update(legs, o, 0.1, base_pose=[1.0, np.nan, 0.0, 0.0])


def test_voxels_where_the_robot_stands_are_dropped(flat):
    """A person who stood where the robot now is leaves voxels there (the blind zone keeps them
    until decay): the robot's own footprint holds nothing else, so they go."""
    layer = LiveLayer(flat, LiveConfig(min_hits=1, self_margin=0.1, max_unexplained_fraction=1.0), robot=anymal())
    person = np.array([[2.0 + dx, 1.0 + dy, z] for dx in (-0.05, 0.05) for dy in (-0.05, 0.05)
                       for z in (0.45, 0.65)])
    far = np.array([[2.0, -1.5, 0.6]])
    o = np.array([0.0, 1.0, 0.75])
    layer.update(np.vstack([person, far]), o, 0.0, base_pose=np.array([0.0, 1.0, 0.55, 0.0]))
    assert layer.size() == 9                                  # 8 voxels of the person, 1 far away
    ch = layer.update(far, o + [2.0, 0.0, 0.0], 0.1, base_pose=np.array([2.0, 1.0, 0.55, 0.0]))  # stands there now
    assert layer.size() == 1 and len(ch.removed_ids) == 8
    np.testing.assert_allclose(layer.cloud()[0][:2], [2.05, -1.45], atol=1e-5)

def test_an_empty_map_explains_nothing():
    empty = SimpleNamespace(means=np.zeros((0, 3)), covariances=np.zeros((0, 3, 3)), opacities=np.zeros(0))
    layer = layer_of(empty, min_hits=1)
    ch = layer.update(np.array([[1.0, 0.0, 0.1], [1.0, 0.0, 1.0]]), np.array([0.0, 0.0, 0.75]), 0.0)
    assert ch.n_evidence == 1 and layer.size() == 1           # the ground band: the floor z = 0


def test_max_cells_keeps_the_nearest(flat):
    layer = layer_of(flat, min_hits=1, max_cells=3)
    pts = np.array([[1.05, 0.05, 1.05], [1.55, 0.05, 1.05], [2.05, 0.05, 1.05], [3.05, 0.05, 1.05]])
    ch = layer.update(pts, ORIGIN, 0.0)
    assert layer.n_cells == 3 and len(ch.added) == 3
    np.testing.assert_allclose(np.sort(layer.cloud()[:, 0]), [1.05, 1.55, 2.05], atol=1e-5)


def test_stats_report_ages(flat):
    layer = layer_of(flat, min_hits=1)
    layer.update(CENTRE[None], ORIGIN, 1.0)
    layer.update(np.array([[1.05, 0.05, 1.05], CENTRE]), ORIGIN, 3.0)
    st = layer.stats()
    assert st["obstacles"] == 2 and st["cells"] == 2
    assert st["age_max_s"] == pytest.approx(2.0) and st["age_min_s"] == pytest.approx(0.0)


# ----------------------------------------------------------------------------- opened doors
def door_map():
    """flat_map plus a door: flat Gaussians in the plane x = 2 (|y| <= 0.2, z in [0.8, 1.2])."""
    base = flat_map()
    gy, gz = np.meshgrid(np.arange(-0.2, 0.201, 0.1), np.arange(0.8, 1.201, 0.1), indexing="ij")
    door = np.column_stack([np.full(gy.size, 2.0), gy.ravel(), gz.ravel()])
    cov = np.tile(np.diag([0.004 ** 2, 0.03 ** 2, 0.03 ** 2]), (len(door), 1, 1))
    return SimpleNamespace(means=np.vstack([base.means, door]), covariances=np.vstack([base.covariances, cov]),
                           opacities=np.ones(len(base.means) + len(door))), np.arange(len(base.means),
                                                                                     len(base.means) + len(door))


def beams_to_wall(origin, y_range, z_range, n=60):
    """A dense fan of returns on the wall x = 4 through the given window of the plane x = 2."""
    y, z = np.meshgrid(np.linspace(*y_range, n), np.linspace(*z_range, n), indexing="ij")
    target = np.column_stack([np.full(y.size, 2.0), y.ravel(), z.ravel()])
    d = target - origin
    return origin + ((4.0 - origin[0]) / d[:, 0])[:, None] * d


@pytest.mark.parametrize("backend", ["numpy", pytest.param("warp", marks=needs_warp)])
def test_an_opened_door_is_removed_and_restored(backend):
    static, door = door_map()
    layer = LiveLayer(static, LiveConfig(remove_static=True, remove_scans=3, max_unexplained_fraction=1.0),
                      backend=backend)
    o = np.array([0.05, 0.0, 1.0])
    through = beams_to_wall(o, (-0.3, 0.3), (0.7, 1.3))
    removed: set[int] = set()
    for k in range(3):
        ch = layer.update(through, o, 0.1 * k)
        assert not len(ch.static_restored)
        removed |= set(ch.static_removed.tolist())
        if k < 2:
            assert not removed                                    # not before remove_scans scans
    assert removed == set(door.tolist())                          # the door, nothing of the wall
    np.testing.assert_array_equal(np.sort(layer.removed_static()), door)
    assert layer.size() == 0                                      # the wall behind explains the returns
    gy, gz = np.meshgrid(np.linspace(-0.22, 0.22, 60), np.linspace(0.78, 1.22, 60), indexing="ij")
    closed = np.column_stack([np.full(gy.size, 2.0), gy.ravel(), gz.ravel()])
    ch = layer.update(closed, o, 0.5)                             # the door is back: returns on it
    assert set(ch.static_restored.tolist()) == set(door.tolist()) and len(layer.removed_static()) == 0
    for k in range(2):
        layer.update(through, o, 0.6 + 0.1 * k)
    assert layer.clear().static_restored.tolist() == []          # counting again from 0: none yet


@needs_warp
def test_warp_seen_through_equals_numpy():
    static, door = door_map()
    layer = LiveLayer(static, LiveConfig(remove_static=True), backend="numpy")
    rng = np.random.default_rng(17)
    o = np.array([0.05, 0.0, 1.0])
    pts = np.vstack([beams_to_wall(o, (-0.5, 0.5), (0.5, 1.5), 40),
                     static.means[rng.integers(0, len(static.means), 3000)]]).astype(np.float32)
    _, bins = live_rays.classify_points(pts, o, layer.config, layer.static, live_kernels._ALL_BINS, V)
    beams = live_rays._SortedBeams.of(pts, o, bins, V)
    args = (o, layer._st_means, layer._st_core, layer._st_near, beams, V, 0.5, 10.0, 4.0)
    ref = live_rays.seen_through_numpy(*args)
    np.testing.assert_array_equal(live_kernels._seen_through_warp(*args, live_kernels._WarpBuffers()), ref)
    assert (ref == live_rays.SEEN_THROUGH).sum() > 10 and (ref == live_rays.SEEN_HIT).sum() > 100


# ----------------------------------------------------------------------------- the simulated world
@pytest.fixture(scope="module")
def corridor_sim(builtin_scene):
    b = builtin_scene("corridor")
    return b, live_sim.LiveLidar(b.mesh_vertices, b.mesh_triangles)


def test_obstacle_timeline_and_motion():
    p = live_sim.person((0.0, 1.0), velocity=(1.0, 0.0), t_on=2.0, t_off=5.0)
    assert not p.present(1.9) and p.present(2.0) and not p.present(5.0)
    np.testing.assert_allclose(p.centre_xy(3.5), [1.5, 1.0])
    with pytest.raises(ValueError):
        live_sim.Obstacle("cone", (0, 0), (1, 1, 1))


@pytest.mark.parametrize("ob", [live_sim.box((1.5, 0.3), yaw=0.4), live_sim.person((1.5, 0.3))])
def test_ray_intersections_match_marching(ob):
    rng = np.random.default_rng(10)
    o = np.array([0.0, 0.0, 0.75])
    d = np.array([1.5, 0.3, 0.0]) + rng.normal(size=(400, 3)) * np.array([0.3, 0.4, 0.6]) - o
    d[:, 2] += 0.75 - 0.1
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = ob.ray_distance(o, d, 0.0)
    ts = np.arange(0.0, 4.0, 0.002)
    x = o + ts[None, :, None] * d[:, None, :]                 # (R, T, 3)
    c = ob.centre_xy(0.0)
    if ob.kind == "box":
        cy, sy = math.cos(ob.yaw), math.sin(ob.yaw)
        rel = x[..., :2] - c
        inside = ((np.abs(cy * rel[..., 0] + sy * rel[..., 1]) <= ob.size[0] / 2)
                  & (np.abs(-sy * rel[..., 0] + cy * rel[..., 1]) <= ob.size[1] / 2))
    else:
        inside = np.linalg.norm(x[..., :2] - c, axis=-1) <= ob.radius
    inside &= (x[..., 2] >= 0.0) & (x[..., 2] <= ob.height)
    first = np.where(inside.any(axis=1), ts[np.argmax(inside, axis=1)], np.inf)
    hit = np.isfinite(first)
    assert 50 < hit.sum() < 390
    np.testing.assert_array_equal(np.isfinite(got), hit)
    np.testing.assert_allclose(got[hit], first[hit], atol=0.003)


def test_simulated_scan_sees_a_box_and_not_the_scene_behind_it(corridor_sim):
    from foci_ros.localization import xyzyaw_to_matrix
    from foci_ros.tools.lidar_sim import beam_directions

    b, sim = corridor_sim
    ob = live_sim.box((-1.5, 1.5), t_on=1.0)
    sim.obstacles = [ob]
    try:
        pts, o, lab = sim.scan_map(b.start, 1.0, range_noise_std=0.0)
        T = xyzyaw_to_matrix(b.start)
        T[2, 3] += live_sim.LIDAR_HEIGHT
        dirs = beam_directions()
        sim.time = 0.5
        t_before = sim.cast(T, dirs)                            # no box yet
        sim.time = 1.0
        t_box = sim.cast(T, dirs)
        hit = sim._labels == 0
    finally:
        sim.obstacles = []
    assert (lab == 0).sum() > 300
    on = pts[lab == 0]
    half = np.array([0.2, 0.3, 0.6])
    rel = np.abs(on - [-1.5, 1.5, 0.6])
    assert (rel <= half + 1e-5).all()                          # on the box ...
    assert (np.abs(rel - half).min(axis=1) < 1e-5).all()       # ... on its faces
    # the rays that reach the box before the scene end on it; the scene behind is not returned
    to_box = ob.ray_distance(T[:3, 3], dirs @ T[:3, :3].T, 1.0)
    behind = to_box < t_before
    np.testing.assert_array_equal(hit, behind)
    np.testing.assert_allclose(t_box[hit], to_box[hit])
    assert (t_box[hit] < t_before[hit]).all()
    np.testing.assert_array_equal(t_box[~hit], t_before[~hit])  # the rest of the scene unchanged


@pytest.mark.slow
def test_obstacle_clearance_is_exact():
    robot = anymal()
    rng = np.random.default_rng(11)
    for ob in (live_sim.box((0.0, 0.0), yaw=0.5), live_sim.person((0.0, 0.0))):
        poses = np.column_stack([rng.uniform(-1.5, 1.5, (120, 2)), np.full(120, 0.55), rng.uniform(-3, 3, 120)])
        got = ob.clearance(poses, robot, 0.0)
        # brute force: distance from the obstacle's surface points to each robot box
        sp = ob.surface_points(0.0, spacing=0.015)
        cy, sy = np.cos(poses[:, 3]), np.sin(poses[:, 3])
        rel = sp[None] - poses[:, None, :3]
        lx = cy[:, None] * rel[..., 0] + sy[:, None] * rel[..., 1]
        ly = -sy[:, None] * rel[..., 0] + cy[:, None] * rel[..., 1]
        q = np.stack([np.abs(lx) - 0.5, np.abs(ly) - 0.25, np.abs(rel[..., 2]) - 0.15], axis=-1)
        out = np.linalg.norm(np.maximum(q, 0), axis=-1).min(axis=1)
        inside = (q.max(axis=-1) < 0).any(axis=1)
        sure = np.abs(got) > 0.015                             # sampling: 1.5 cm
        np.testing.assert_array_equal((got > 0)[sure], ~inside[sure])
        sep = got > 0
        assert (got[sep] <= out[sep] + 1e-9).all() and (out[sep] - got[sep]).max() < 0.011
        assert 10 < sep.sum() < 110


@pytest.mark.slow
def test_true_checker_sees_the_obstacles(builtin_scene):
    b = builtin_scene("corridor")
    robot = anymal()
    ob = live_sim.box((-1.5, 1.0), t_on=1.0)
    chk = live_sim.true_checker(b.scene, robot, [ob], 1.0, sigma_extent=2.0, min_opacity=0.3)
    before = live_sim.true_checker(b.scene, robot, [ob], 0.5, sigma_extent=2.0, min_opacity=0.3)
    into = np.array([[-1.5, 0.2, 0.55, math.pi / 2], [-1.5, 0.5, 0.55, math.pi / 2]])
    assert not chk.check(into).collision_free and before.check(into).collision_free
    for gap in (0.05, 0.2):
        pose = np.array([[-1.5, 1.0 - 0.3 - 0.5 - gap, 0.55, math.pi / 2]])
        rep = chk.check(pose)
        exact = float(ob.clearance(pose, robot, 1.0)[0])
        assert exact == pytest.approx(gap, abs=1e-9)
        assert rep.collision_free and exact - 0.025 < rep.min_clearance_m <= exact + 1e-9


# ----------------------------------------------------------------------------- layer + simulated world
@pytest.mark.slow
def test_layer_sees_a_box_appear_and_clears_it_when_it_goes(builtin_scene):
    b = builtin_scene("corridor")
    sim = live_sim.LiveLidar(b.mesh_vertices, b.mesh_triangles)
    ob = live_sim.box((-1.5, 1.7), t_on=0.15, t_off=0.55)
    sim.obstacles = [ob]
    layer = LiveLayer(b.scene, LiveConfig())
    pose = b.start.copy()
    sizes = []
    for k in range(9):
        t = 0.1 * k
        pts, o, lab = sim.scan_map(pose, t, seed=k)
        layer.update(pts, o, t)
        sizes.append(layer.size())
        if k == 3:
            cells = layer.cloud()
            # the obstacle cells are the box's: every one within a voxel diagonal of its surface
            rel = np.abs(cells - [-1.5, 1.7, 0.6]) - [0.2, 0.3, 0.6]
            assert np.linalg.norm(np.maximum(rel, 0), axis=1).max() < 0.1 * math.sqrt(3)
            # the face it sees is covered: its points (above the leg band) lie in the cell spheres
            face = pts[(lab == 0) & (pts[:, 2] > 0.25)]
            d = np.linalg.norm(face[:, None] - cells[None], axis=2).min(axis=1)
            assert d.max() <= 0.5 * math.sqrt(3) * 0.1 + 1e-6
    assert sizes[0] == 0 and sizes[2] > 20                    # seen from the second scan on
    assert sizes[-1] == 0                                     # cleared once it is gone


@pytest.mark.slow
@pytest.mark.parametrize("name", ["corridor", "pillars", "hall"])
def test_false_obstacle_fraction_of_static_scans(builtin_scene, name):
    b = builtin_scene(name)
    sim = live_sim.LiveLidar(b.mesh_vertices, b.mesh_triangles)
    layer = LiveLayer(b.scene, LiveConfig())
    pose = b.start.copy()
    n_pts = n_false = 0
    for k in range(4):
        pts, o, _ = sim.scan_map(pose, 0.1 * k, seed=k)
        layer.update(pts, o, 0.1 * k)
        keys = pack_keys(np.floor(pts / layer.config.voxel_size).astype(np.int64))
        n_false += int(np.isin(keys, layer.obstacles().ids).sum())
        n_pts += len(pts)
        pose = pose + np.array([0.1 * math.cos(pose[3]), 0.1 * math.sin(pose[3]), 0.0, 0.05])
    assert n_false / n_pts < 0.01                             # loose; the benchmark holds the tight bound


@pytest.mark.slow
def test_layer_benchmark_records(builtin_scene):
    from foci_ros.tools import bench_live

    rows = bench_live.run_scene("corridor", n_scans=12, built=builtin_scene("corridor"))
    static, obst = rows
    assert static["run"] == "static" and obst["run"] == "obstacles" and static["variant"] == "live_layer"
    assert static["false_obstacle_fraction"] == 0.0 and static["obstacles_final"] == 0
    assert obst["detect_scans"] is not None and obst["detect_scans"] <= 1
    assert obst["clear_scans"] is not None and obst["clear_scans"] <= 2
    assert 0 < static["update_median_ms"] and set(static["parts_median_ms"]) >= {"classify", "clear"}


@pytest.mark.slow
def test_bench_live_walk_records():
    """foci bench --live's records: a static walk and one randomized run on the corridor (cut
    short), the keys the benchmark table reads, judged quantities in range."""
    pytest.importorskip("open3d")
    from foci_ros.tools import bench_live_walk as W
    logs = []
    recs = W.bench_live(["corridor"], n_free=1, n_blocked=0, localize=False, max_sim_s=3.0, log=logs.append)
    assert len(recs) == 1
    r = recs[0]
    for key in ("variant", "scene", "runs", "success", "stopped_safely", "colliding_published",
                "reaction_time_s", "reaction_time_p95_s", "false_obstacle_fraction", "update_time_s"):
        assert key in r, key
    assert r["variant"] == "live" and r["scene"] == "corridor" and r["runs"] == 1
    assert 0.0 <= r["false_obstacle_fraction"] <= 0.005          # the static walk
    assert r["update_time_s"] > 0 and r["scan_points"] > 10_000
    assert r["publishes"].get("replan", 0) > 0
    # the judge's narrowing: what the layer had evidence of is a part of what was scanned
    assert 0 <= r["colliding_known"] <= r["colliding_seen"] <= r["colliding_published"] + r["colliding_published_any"]
    assert sum(v[0] for v in r["reaction_by_kind"].values()) == r["reactions"] >= r["reactions_near"]
    assert any("static" in line for line in logs) and any("free" in line for line in logs)
    assert "| corridor | 1 |" in W.markdown_table(recs)
