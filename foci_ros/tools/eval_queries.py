"""``foci eval``'s queries: start/goal pairs sampled free, the same for every method.

Deterministic from (seed, scene name); poses ``(4,)`` ``[x, y, z, yaw]`` (metres, rad, map frame)
at the planning height.

Two samplers: the built-in suite's draws x, y uniformly in the scene's bounds (the synthetic rooms
are floored wall to wall); the one for maps users bring (``over_ground``) draws from the free-pose
grid of ``foci inspect`` (:func:`foci_ros.tools.inspect.free_poses`: free at some yaw, mapped ground
under it), so that a query lies in the rooms a scan mapped, not in the empty space around it
(nothing is known there; a room scan's largest free region is usually that outside).
"""
from __future__ import annotations

import math
import zlib
from typing import Any

import numpy as np
from scipy import ndimage

from ..guess import build_occupancy
from .eval_common import Query, SceneSetup

__all__ = ["POSE_MARGIN_M", "MIN_QUERY_DISTANCE_M", "sample_queries", "ground_test", "ground_cells",
           "queries_over_ground"]

#: Minimum box clearance of a sampled start / goal pose, metres.
POSE_MARGIN_M = 0.15
#: Minimum start-goal distance (x, y), metres.
MIN_QUERY_DISTANCE_M = 3.0


def ground_test(setup: SceneSetup):
    """The test ``foci inspect`` applies for mapped ground: ``f(xy (K, 2)) -> (K,) bool``, True
    where an obstacle-opaque Gaussian within 0.2 m of z = 0 lies within ``GROUND_RADIUS_M`` (x, y)."""
    from scipy.spatial import cKDTree

    from .inspect import GROUND_RADIUS_M, obstacle_opacity
    sc = setup.foci.scene
    kept = sc.opacities >= obstacle_opacity(setup.foci.config)
    floor = sc.means[kept & (np.abs(sc.means[:, 2]) <= 0.2), :2].astype(np.float64)
    if len(floor) == 0:
        return lambda xy: np.zeros(len(np.atleast_2d(xy)), dtype=bool)
    tree = cKDTree(floor)

    def test(xy: np.ndarray) -> np.ndarray:
        d, _ = tree.query(np.atleast_2d(np.asarray(xy, dtype=np.float64))[:, :2], k=1,
                          distance_upper_bound=GROUND_RADIUS_M)
        return np.isfinite(d)
    return test


def ground_cells(setup: SceneSetup) -> tuple[np.ndarray, float]:
    """(xy (C, 2) metres, cell edge metres): centres of the cells queries over mapped ground are
    drawn from (see :func:`_sample_over_ground`), computed once per setup (kept in ``setup.extra``)."""
    if "ground_cells" not in setup.extra:
        grid, region = _free_component(setup, ground=ground_test(setup))
        setup.extra["ground_cells"] = (grid.cell_centres(np.argwhere(region)), float(grid.voxel_size))
    return setup.extra["ground_cells"]


def queries_over_ground(setup: SceneSetup, queries: list[Query]) -> int:
    """How many queries have mapped ground (:func:`ground_test`) under both start and goal."""
    if not queries:
        return 0
    test = ground_test(setup)
    ok = test(np.array([q.start[:2] for q in queries])) & test(np.array([q.goal[:2] for q in queries]))
    return int(ok.sum())


def _free_component(setup: SceneSetup, voxel: float = 0.1, ground=None) -> tuple[Any, np.ndarray]:
    """Largest connected free region of a body-height occupancy slice.

    The slice counts the means inside the body box's z band, inflated by the robot's half width.
    The synthetic scenes' obstacles are hollow (only their surfaces carry Gaussians), so a pose
    inside a machine box can pass the clearance check; restricting queries to the largest free
    region excludes such enclosed pockets.

    ``ground`` (a :func:`ground_test`): the regions are those of the free cells over mapped
    ground (connected over the floor, not through a scan's unmapped surroundings); the largest wins.

    Returns:
        (grid, mask): the OccupancyGrid and a bool mask of its cells in the largest region.
    """
    p = setup.foci
    cfg = p.config
    h = cfg.robot.planning_height
    z_lo = h + p.robot.box_offset[2] - p.robot.box_size[2] / 2
    z_hi = h + p.robot.box_offset[2] + p.robot.box_size[2] / 2
    grid = build_occupancy(p.scene.means, p.scene.opacities, voxel_size=voxel,
                           inflation_radius=p.robot.half_width, min_opacity=cfg.scene.min_opacity,
                           planar_height=h, z_band=(z_lo - 0.05, z_hi + 0.05),
                           max_cells=cfg.guess.max_cells)
    # the region outside the scene's bounds (the grid's free margin) is not eligible
    lo, hi = p.bounds
    centres_x = grid.origin[0] + (np.arange(grid.shape[0]) + 0.5) * voxel
    centres_y = grid.origin[1] + (np.arange(grid.shape[1]) + 0.5) * voxel
    inside = ((centres_x[:, None] > lo[0]) & (centres_x[:, None] < hi[0])
              & (centres_y[None, :] > lo[1]) & (centres_y[None, :] < hi[1]))
    free = ~grid.blocked
    if ground is not None:
        cx, cy = np.meshgrid(centres_x, centres_y, indexing="ij")
        inside = inside & ground(np.column_stack([cx.ravel(), cy.ravel()])).reshape(inside.shape)
        free = free & inside
    labels, n = ndimage.label(free)
    if n == 0:
        return grid, np.zeros_like(grid.blocked)
    counts = np.bincount(labels[inside].ravel(), minlength=n + 1)
    counts[0] = 0
    return grid, labels == int(np.argmax(counts))


def sample_queries(setup: SceneSetup, n: int, seed: int, *, margin: float = POSE_MARGIN_M,
                   min_distance: float = MIN_QUERY_DISTANCE_M, max_tries: int = 200_000,
                   over_ground: bool = False) -> list[Query]:
    """Sample ``n`` start/goal pairs in free space, deterministically from (seed, scene name).

    A pose (x, y uniform in the scene's bounds, z the planning height, yaw uniform) is free if
    the independent clearance check gives its box at least ``margin`` metres and it lies in the
    largest connected free region (see :func:`_free_component`). The goal is at least
    ``min_distance`` metres (x, y) from the start; in the corridor, start and goal lie on
    opposite sides of the cross wall (x = 0), so every corridor query goes through the doorway.

    ``over_ground``: the maps users bring (:func:`_sample_over_ground`): x, y uniform over the
    free region's cells that have mapped ground under them, as ``foci inspect``'s free poses must.

    Raises:
        RuntimeError: if fewer than ``n`` pairs are found in ``max_tries`` pose samples.
    """
    rng = np.random.default_rng([int(seed), zlib.crc32(setup.name.encode())])
    if over_ground:
        return _sample_over_ground(setup, n, rng, margin, min_distance, max_tries)
    grid, region = _free_component(setup)
    lo, hi = setup.foci.bounds
    h = setup.height
    # a kept mean within the box's smallest half extent of its centre is inside the box: such a
    # pose fails the exact check anyway (same draws, same result; dense captures check slowly)
    from scipy.spatial import cKDTree
    chk = setup.checker
    r_in = float(np.min(chk.box_half))
    tree = cKDTree(chk.means) if len(chk.means) else None

    def draw() -> np.ndarray | None:
        p = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), h,
                      rng.uniform(-math.pi, math.pi)])
        if not grid.contains(p[:3]) or not region[grid.cell_of(p[:3])]:
            return None
        if tree is not None and math.isfinite(
                tree.query(chk.box_centres(p[None])[0], k=1, distance_upper_bound=r_in)[0]):
            return None
        if setup.checker.check(p[None]).min_clearance_m < margin:
            return None
        return p

    out: list[Query] = []
    tries = 0
    while len(out) < n:
        start = None
        while start is None:
            tries += 1
            if tries > max_tries:
                raise RuntimeError(f"{setup.name}: found only {len(out)} of {n} free queries")
            start = draw()
        goal = None
        for _ in range(2000):
            tries += 1
            g = draw()
            if g is None or np.hypot(*(g[:2] - start[:2])) < min_distance:
                continue
            if setup.corridor_wall_x is not None and \
                    (g[0] - setup.corridor_wall_x) * (start[0] - setup.corridor_wall_x) >= 0:
                continue
            goal = g
            break
        if goal is not None:
            out.append(Query(setup.name, len(out), start, goal))
    return out


def _sample_over_ground(setup: SceneSetup, n: int, rng: np.random.Generator, margin: float,
                        min_distance: float, max_tries: int, batch: int = 64) -> list[Query]:
    """:func:`sample_queries` over mapped ground.

    The cells: those of the body-height slice (0.1 m, inflated by the half width) in the free
    region with the most ground, each with mapped ground under its centre (:func:`ground_test`,
    the test of ``foci inspect``'s free poses). A pose: a cell drawn uniformly, x, y uniform in
    it, yaw uniform; free when mapped ground lies under it too and the independent check gives
    its box at least ``margin`` metres (checked ``batch`` poses at a time: the exact check of a
    dense capture costs milliseconds a pose). A goal is drawn until one is free at least
    ``min_distance`` metres (x, y) from the start (2000 draws, then a new start).
    """
    from scipy.spatial import cKDTree
    ground = ground_test(setup)
    grid, region = _free_component(setup, ground=ground)
    cells = np.argwhere(region)
    if len(cells) == 0:
        raise RuntimeError(f"{setup.name}: no free cell over mapped ground (the map holds no floor "
                           f"under the body's free space)")
    v, h = grid.voxel_size, setup.height
    chk = setup.checker
    r_in = float(np.min(chk.box_half))
    tree = cKDTree(chk.means) if len(chk.means) else None
    tries = 0

    def free_poses(k: int, near: np.ndarray | None) -> np.ndarray:
        """Up to ``k`` draws, the free ones (F, 4); ``near``: the start, goals must be far from it."""
        nonlocal tries
        tries += k
        c = grid.cell_centres(cells[rng.integers(len(cells), size=k)])
        p = np.column_stack([c + rng.uniform(-0.5 * v, 0.5 * v, (k, 2)), np.full(k, h),
                             rng.uniform(-math.pi, math.pi, k)])
        ok = ground(p[:, :2])
        if near is not None:
            ok &= np.hypot(p[:, 0] - near[0], p[:, 1] - near[1]) >= min_distance
        if tree is not None and ok.any():
            d, _ = tree.query(chk.box_centres(p[ok]), k=1, distance_upper_bound=r_in)
            ok[np.flatnonzero(ok)[np.isfinite(d)]] = False
        if ok.any():
            ok[np.flatnonzero(ok)[chk.check(p[ok]).clearances < margin]] = False
        return p[ok]

    out: list[Query] = []
    while len(out) < n:
        start = None
        while start is None:
            if tries > max_tries:
                raise RuntimeError(f"{setup.name}: found only {len(out)} of {n} free queries over mapped ground")
            got = free_poses(batch, None)
            start = got[0] if len(got) else None
        goal, spent = None, 0
        while goal is None and spent < 2000:
            got = free_poses(batch, start)
            spent += batch
            goal = got[0] if len(got) else None
        if goal is not None:
            out.append(Query(setup.name, len(out), start, goal))
        elif tries > max_tries:
            raise RuntimeError(f"{setup.name}: found only {len(out)} of {n} free queries over mapped ground")
    return out
