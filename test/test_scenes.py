"""Tests for foci_ros.scenes: the built-in synthetic Gaussian scenes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from foci_ros import scenes
from foci_ros.scenes import (
    DOOR_WIDTH,
    NAMES,
    PLANNING_HEIGHT,
    TARGET_COUNTS,
    WALL_HEIGHT,
    WALL_THICKNESS,
    BuiltinScene,
    build,
    extra_queries,
)
from foci_ros.ply import load_ply

MIN_OPACITY = 0.1  # the planner's default floater filter
ROBOT_HALF = (0.5, 0.25)  # ANYmal body box half length / half width, metres
TOL = 1e-4  # metres: float32 rounding allowance for "touching" surfaces


@pytest.fixture(scope="module")
def built() -> dict[str, BuiltinScene]:
    return {name: build(name, seed=0) for name in NAMES}


def solid(b: BuiltinScene) -> np.ndarray:
    """Mask of the non-floater Gaussians."""
    return b.scene.opacities > MIN_OPACITY


def aabb_2sigma(b: BuiltinScene) -> tuple[np.ndarray, np.ndarray]:
    """Exact axis-aligned bounds of every Gaussian's 2-sigma ellipsoid."""
    m = b.scene.means.astype(np.float64)
    ext = 2.0 * np.sqrt(np.diagonal(b.scene.covariances, axis1=1, axis2=2).astype(np.float64))
    return m - ext, m + ext


def box_clearance(b: BuiltinScene, pose: np.ndarray, zlo: float = 0.2,
                  zhi: float = 1.0) -> float:
    """Horizontal distance from the robot's body rectangle at ``pose`` to the nearest
    non-floater Gaussian mean with ``zlo <= z <= zhi``."""
    m = b.scene.means.astype(np.float64)
    sel = solid(b) & (m[:, 2] >= zlo) & (m[:, 2] <= zhi)
    d = m[sel, :2] - pose[:2]
    c, s = np.cos(pose[3]), np.sin(pose[3])
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    gx = np.maximum(np.abs(lx) - ROBOT_HALF[0], 0.0)
    gy = np.maximum(np.abs(ly) - ROBOT_HALF[1], 0.0)
    return float(np.min(np.hypot(gx, gy)))


def horizontal_distance(b: BuiltinScene, xy: np.ndarray, zlo: float, zhi: float) -> float:
    m = b.scene.means.astype(np.float64)
    sel = solid(b) & (m[:, 2] >= zlo) & (m[:, 2] <= zhi)
    return float(np.min(np.hypot(m[sel, 0] - xy[0], m[sel, 1] - xy[1])))


def point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distances ``(P, T)`` from points ``(P, 3)`` to triangles ``(T, 3, 3)``."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # distance to the plane where the projection falls inside, else to the edges
    d_plane = np.einsum("ptk,tk->pt", p[:, None, :] - a[None], n)
    proj = p[:, None, :] - d_plane[..., None] * n[None]

    def inside_edge(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.einsum("ptk,tk->pt", np.cross(v - u, proj - u[None]), n) >= 0

    inside = inside_edge(a, b) & inside_edge(b, c) & inside_edge(c, a)

    def seg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        e = v - u
        t = np.clip(np.einsum("ptk,tk->pt", p[:, None, :] - u[None], e)
                    / np.sum(e * e, axis=1), 0.0, 1.0)
        q = u[None] + t[..., None] * e[None]
        return np.linalg.norm(p[:, None, :] - q, axis=2)

    d_edge = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return np.where(inside, np.abs(d_plane), d_edge)


# ---------------------------------------------------------------------------


def test_unknown_name() -> None:
    with pytest.raises(ValueError):
        build("nope")
    with pytest.raises(ValueError):
        extra_queries("nope")


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("name", NAMES)
def test_deterministic_for_a_seed(name: str, built: dict[str, BuiltinScene]) -> None:
    a, b = built[name], build(name, seed=0)
    for attr in ("means", "scales", "rotations", "opacities"):
        np.testing.assert_array_equal(getattr(a.scene, attr), getattr(b.scene, attr))
    np.testing.assert_array_equal(a.mesh_vertices, b.mesh_vertices)
    np.testing.assert_array_equal(a.mesh_triangles, b.mesh_triangles)
    np.testing.assert_array_equal(a.start, b.start)
    np.testing.assert_array_equal(a.goal, b.goal)
    assert a.description == b.description
    c = build(name, seed=1)
    assert len(c.scene) != len(a.scene) or not np.array_equal(c.scene.means, a.scene.means)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_counts_within_10_percent(name: str, seed: int, built: dict[str, BuiltinScene]) -> None:
    b = built[name] if seed == 0 else build(name, seed)
    target = TARGET_COUNTS[name]
    assert abs(len(b.scene) - target) <= 0.1 * target, (len(b.scene), target)
    floaters = np.count_nonzero(~solid(b))
    assert 0.005 * len(b.scene) <= floaters <= 0.02 * len(b.scene)
    assert np.all(b.scene.opacities[~solid(b)] >= 0.02)
    assert np.all(b.scene.opacities[solid(b)] >= 0.6)


@pytest.mark.parametrize("name", NAMES)
def test_start_goal_free_and_at_planning_height(name: str,
                                                built: dict[str, BuiltinScene]) -> None:
    b = built[name]
    for pose in (b.start, b.goal):
        assert pose.shape == (4,) and pose.dtype == np.float64
        assert pose[2] == PLANNING_HEIGHT
        # the simple check: no solid Gaussian mean within 0.55 m horizontally
        assert horizontal_distance(b, pose[:2], 0.2, 1.0) > 0.55
        # and the body box (1.0 x 0.5 m at the pose's yaw) keeps > 0.3 m
        clearance = box_clearance(b, pose)
        assert clearance > (1.0 if name == "hall" else 0.3), clearance
    assert np.linalg.norm(b.goal[:2] - b.start[:2]) > 2.5


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("name", NAMES)
def test_extra_queries_in_free_space(name: str, built: dict[str, BuiltinScene]) -> None:
    qs = extra_queries(name)
    assert len(qs) >= (5 if name == "pillars" else 1)
    for seed in (0, 1):
        b = built[name] if seed == 0 else build(name, seed)
        for start, goal in qs:
            for pose in (start, goal):
                assert pose.shape == (4,) and pose[2] == PLANNING_HEIGHT
                assert horizontal_distance(b, pose[:2], 0.2, 1.0) > 0.55
                assert box_clearance(b, pose) > 0.3
                if name == "pillars":  # >= 0.9 m from every pillar surface and wall
                    assert horizontal_distance(b, pose[:2], 0.02, WALL_HEIGHT) >= 0.9


def test_corridor_layout(built: dict[str, BuiltinScene]) -> None:
    b = built["corridor"]
    s, g = b.start, b.goal
    # start/goal 1.5 m either side of the cross wall (x = 0), centred on the doorway,
    # yaw parallel to the wall (the wall runs along y)
    np.testing.assert_allclose([s[0], g[0]], [-1.5, 1.5])
    np.testing.assert_allclose([s[1], g[1]], [0.0, 0.0])
    for yaw in (s[3], g[3]):
        assert abs(np.cos(yaw)) < 1e-9  # yaw = +-pi/2
    assert WALL_THICKNESS == pytest.approx(0.2) and DOOR_WIDTH == pytest.approx(0.8)


def test_corridor_doorway_band_is_free(built: dict[str, BuiltinScene]) -> None:
    b = built["corridor"]
    lo, hi = aabb_2sigma(b)
    sel = solid(b)
    half = DOOR_WIDTH / 2
    # the doorway's free band between the jambs, through the wall and a little beyond
    band_lo = np.array([-0.5, -half + TOL, 0.01])
    band_hi = np.array([0.5, half - TOL, WALL_HEIGHT + 0.5])
    hits = sel & np.all(hi > band_lo, axis=1) & np.all(lo < band_hi, axis=1)
    assert not hits.any(), b.scene.means[hits][:5]
    # ... and it is not wider than 0.8 m: both jambs are covered right up to |y| = 0.4
    m = b.scene.means
    for sign in (-1, 1):
        jamb = sel & (np.abs(m[:, 0]) <= WALL_THICKNESS / 2) & (np.abs(m[:, 1] - sign * half)
                                                               < 0.03) & (m[:, 2] > 0.2)
        assert np.count_nonzero(jamb) > 20
        reach = hi[jamb, 1].max() if sign < 0 else lo[jamb, 1].min()
        assert abs(abs(reach) - half) < 0.01


def test_corridor_cross_wall_has_no_other_gap(built: dict[str, BuiltinScene]) -> None:
    b = built["corridor"]
    m = b.scene.means
    wall = solid(b) & (np.abs(m[:, 0]) <= WALL_THICKNESS / 2 + TOL) & (m[:, 2] > 0.2) & (
        m[:, 2] < 1.0)
    ys = m[wall, 1]
    for y0 in np.arange(-2.5, 2.5, 0.1):
        if -DOOR_WIDTH / 2 - 0.1 < y0 < DOOR_WIDTH / 2:
            continue
        assert np.any((ys >= y0) & (ys < y0 + 0.1)), y0
    # the room is closed: side walls cover the whole perimeter at robot height
    lo, hi = b.scene.bounds()
    assert lo[0] < -4.0 and hi[0] > 4.0 and lo[1] < -2.5 and hi[1] > 2.5


def test_pillars_layout(built: dict[str, BuiltinScene]) -> None:
    b = built["pillars"]
    m = b.scene.means.astype(np.float64)
    inner = solid(b) & (np.abs(m[:, 0]) < 9.8) & (np.abs(m[:, 1]) < 5.8) & (m[:, 2] > 0.02)
    pts = m[inner, :2]
    tree = cKDTree(pts)
    pairs = tree.query_pairs(0.5, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(pts), len(pts)))
    n, lab = connected_components(graph, directed=False)
    assert 20 <= n <= 30, n
    # >= 1.6 m between pillar surfaces (means lie inside the pillars)
    for k in range(n):
        other = cKDTree(pts[lab != k])
        d, _ = other.query(pts[lab == k])
        assert d.min() >= 1.6, (k, d.min())
        r = np.linalg.norm(pts[lab == k] - pts[lab == k].mean(0), axis=1)
        assert 0.15 < r.max() < 0.36
    # the straight start-goal line is blocked (some pillar within the body half width)
    s, g = b.start[:2], b.goal[:2]
    e = (g - s) / np.linalg.norm(g - s)
    t = np.clip((pts - s) @ e, 0, np.linalg.norm(g - s))
    d_line = np.linalg.norm(pts - (s + t[:, None] * e), axis=1)
    assert np.count_nonzero(d_line < ROBOT_HALF[1]) > 10


def ellipsoid_points(b: BuiltinScene, idx: np.ndarray, k: float = 2.0) -> np.ndarray:
    """Points ``(len(idx), D, 3)`` on the k-sigma ellipsoids (Fibonacci directions + axes)."""
    d = 256
    i = np.arange(d) + 0.5
    phi = np.arccos(1 - 2 * i / d)
    th = np.pi * (1 + 5 ** 0.5) * i
    dirs = np.concatenate([np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi),
                                     np.cos(phi)], 1), np.eye(3), -np.eye(3)])
    from foci_ros.geometry import quat_to_rotmat

    r = quat_to_rotmat(b.scene.rotations[idx])
    s = b.scene.scales[idx].astype(np.float64)
    local = k * dirs[None, :, :] * s[:, None, :]
    return b.scene.means[idx].astype(np.float64)[:, None, :] + np.einsum("nij,ndj->ndi", r, local)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_pillar_gaussians_inside_cylinders(built: dict[str, BuiltinScene]) -> None:
    """Every pillar Gaussian's 2-sigma ellipsoid lies inside its (mesh) cylinder."""
    b = built["pillars"]
    v = b.mesh_vertices
    ring = v[(np.abs(v[:, 2]) < 1e-9) & (np.abs(v[:, 0]) < 9.9) & (np.abs(v[:, 1]) < 5.9)]
    pairs = cKDTree(ring[:, :2]).query_pairs(1.0, output_type="ndarray")
    n, lab = connected_components(coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                                             shape=(len(ring), len(ring))), directed=False)
    centres = np.stack([ring[lab == k, :2].mean(0) for k in range(n)])
    radii = np.array([np.linalg.norm(ring[lab == k, :2] - centres[k], axis=1).mean()
                      for k in range(n)])
    m = b.scene.means.astype(np.float64)
    idx = np.flatnonzero(solid(b) & (np.abs(m[:, 0]) < 9.8) & (np.abs(m[:, 1]) < 5.8)
                         & (m[:, 2] > 0.02))
    _, owner = cKDTree(centres).query(m[idx, :2])
    pts = ellipsoid_points(b, idx)
    rad = np.linalg.norm(pts[:, :, :2] - centres[owner][:, None, :], axis=2).max(axis=1)
    assert np.all(rad <= radii[owner] + TOL), (rad - radii[owner]).max()
    assert np.all(pts[:, :, 2].max(axis=1) <= WALL_HEIGHT + TOL)
    # and they really cover the surface: side Gaussians sit just inside it
    side = np.abs(b.scene.normals()[idx, 2]) < 0.1
    depth = radii[owner][side] - np.linalg.norm(m[idx][side, :2] - centres[owner][side], axis=1)
    assert depth.min() > 0 and depth.max() < 0.05


@pytest.mark.parametrize("name", NAMES)
def test_gaussians_are_flat(name: str, built: dict[str, BuiltinScene]) -> None:
    b = built[name]
    sc = np.sort(b.scene.scales[solid(b)].astype(np.float64), axis=1)
    normal, tangent = sc[:, 0], sc[:, 1:]
    assert np.median(normal) < 0.2 * np.median(tangent)
    assert 0.003 <= normal.min() and normal.max() <= 0.005 + 1e-9
    # floor Gaussians: smallest axis vertical
    m = b.scene.means
    floor = solid(b) & (m[:, 2] < 0)
    nz = np.abs(b.scene.normals()[floor, 2])
    assert np.count_nonzero(floor) > 0.2 * len(m)
    np.testing.assert_allclose(nz, 1.0, atol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_gaussians_stay_inside_the_surfaces(name: str, built: dict[str, BuiltinScene]) -> None:
    """No 2-sigma ellipsoid sticks out past the outer walls, the wall tops or the floor."""
    b = built[name]
    lo, hi = aabb_2sigma(b)
    sel = solid(b)
    vlo, vhi = b.mesh_vertices.min(0), b.mesh_vertices.max(0)
    assert np.all(lo[sel, :2] >= vlo[:2] - TOL)
    assert np.all(hi[sel, :2] <= vhi[:2] + TOL)
    assert np.all(hi[sel, 2] <= WALL_HEIGHT + TOL)
    # nothing reaches above the floor top (z = 0) except what sits on something
    floor = sel & (b.scene.normals()[:, 2] ** 2 > 0.99) & (b.scene.means[:, 2] < 0.05)
    assert np.all(hi[floor, 2] <= TOL)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("name", NAMES)
def test_mesh_matches_scene(name: str, built: dict[str, BuiltinScene]) -> None:
    b = built[name]
    v, t = b.mesh_vertices, b.mesh_triangles
    assert v.dtype == np.float64 and v.ndim == 2 and v.shape[1] == 3 and len(v) > 0
    assert t.dtype == np.int32 and t.ndim == 2 and t.shape[1] == 3 and len(t) > 0
    assert t.min() >= 0 and t.max() < len(v)
    lo, hi = b.scene.bounds()
    np.testing.assert_allclose(v.min(0), lo, atol=0.3)
    np.testing.assert_allclose(v.max(0), hi, atol=0.3)
    # every solid Gaussian lies within a few cm of the mesh (sampled)
    rng = np.random.default_rng(0)
    idx = rng.choice(np.flatnonzero(solid(b)), 600, replace=False)
    d = point_triangle_distance(b.scene.means[idx].astype(np.float64), v[t]).min(axis=1)
    assert d.max() < 0.03, d.max()
    # triangles face outwards: the floor's normals point up
    tri = v[t]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flat = np.all(np.abs(tri[:, :, 2]) < 1e-9, axis=1)
    assert np.any(flat) and np.all(n[flat, 2] > 0)


def test_write_round_trips(tmp_path: Path) -> None:
    p = tmp_path / "corridor.ply"
    b = scenes.write("corridor", p, seed=0)
    s = load_ply(p)
    assert len(s) == len(b.scene)
    np.testing.assert_array_equal(s.means, b.scene.means)
    s = load_ply(p, min_opacity=MIN_OPACITY)
    assert len(s) == np.count_nonzero(b.scene.opacities >= MIN_OPACITY)


# ----------------------------------------------------------------- capture artifacts (real-capture defects)
def test_artifacts_are_opt_in_and_leave_the_clean_scene_alone(built: dict[str, BuiltinScene]) -> None:
    from foci_ros.artifacts import add_artifacts

    clean = built["corridor"]
    before = clean.scene.means.copy()
    art = add_artifacts(clean, seed=0)
    np.testing.assert_array_equal(clean.scene.means, before)
    again = scenes.build("corridor", seed=0)  # build() is unchanged by artifacts (no global state)
    np.testing.assert_array_equal(again.scene.means, clean.scene.means)
    np.testing.assert_array_equal(again.scene.opacities, clean.scene.opacities)
    n = len(clean.scene)
    sc = art.map_scene.scene
    assert len(sc) == n + art.n_floaters + art.n_big
    np.testing.assert_array_equal(sc.means[:n], clean.scene.means)
    fl = slice(n, n + art.n_floaters)
    assert np.all((sc.opacities[fl] >= 0.05) & (sc.opacities[fl] <= 0.3))
    assert np.all((sc.means[fl, 2] >= 0.25) & (sc.means[fl, 2] <= 0.85))
    big = slice(n + art.n_floaters, len(sc))
    assert np.all(sc.scales[big].max(axis=1) <= 1.0) and np.all(sc.scales[big].max(axis=1) >= 0.3)
    assert 2.0 <= art.tilt_deg <= 3.0
    # the file frame: y down, 0.2 units per metre
    m = art.map_to_file
    np.testing.assert_allclose(art.file_scene.means, sc.means @ m[:3, :3].T + m[:3, 3], atol=1e-5)
    up_in_file = m[:3, :3] @ [0, 0, 1.0] / art.scale
    assert up_in_file[1] < -0.99
    np.testing.assert_allclose(art.file_scene.scales, sc.scales * 0.2, rtol=1e-6)


def test_big_flat_artifacts_below_the_ground_reach_the_body() -> None:
    from foci_ros.artifacts import add_artifacts

    art = add_artifacts(scenes.build("pillars"), seed=0)
    sc = art.map_scene.scene
    big = np.arange(len(sc) - art.n_big, len(sc))
    top = sc.means[big, 2] + 2 * np.sqrt(sc.covariances[big, 2, 2])
    below = sc.means[big, 2] < 0
    assert below.sum() >= art.n_big // 2
    assert np.any(below & (top > 0.4))  # some reach the body's height band (box bottom 0.4 m)


def test_scene_cli_artifacts(tmp_path: Path) -> None:
    from foci_ros.artifacts import add_artifacts
    from foci_ros.ply import load_ply
    from foci_ros.tools.commands import scene_main

    out = tmp_path / "c.ply"
    assert scene_main(["corridor", "--artifacts", "--out", str(out)]) == 0
    ref = add_artifacts(scenes.build("corridor"), seed=0).file_scene
    np.testing.assert_allclose(load_ply(out).means, ref.means, atol=1e-6)
    plain = tmp_path / "p.ply"
    assert scene_main(["corridor", "--out", str(plain)]) == 0
    assert len(load_ply(plain)) == len(scenes.build("corridor").scene)
