"""``foci eval``'s queries: start/goal pairs sampled free, the same for every method.

Deterministic from (seed, scene name); poses ``(4,)`` ``[x, y, z, yaw]`` (metres, rad, map frame)
at the planning height.
"""
from __future__ import annotations

import math
import zlib
from typing import Any

import numpy as np
from scipy import ndimage

from ..guess import build_occupancy
from .eval_common import Query, SceneSetup

__all__ = ["POSE_MARGIN_M", "MIN_QUERY_DISTANCE_M", "sample_queries"]

#: Minimum box clearance of a sampled start / goal pose, metres.
POSE_MARGIN_M = 0.15
#: Minimum start-goal distance (x, y), metres.
MIN_QUERY_DISTANCE_M = 3.0


def _free_component(setup: SceneSetup, voxel: float = 0.1) -> tuple[Any, np.ndarray]:
    """Largest connected free region of a body-height occupancy slice.

    The slice counts the means inside the body box's z band, inflated by the robot's half width.
    The synthetic scenes' obstacles are hollow (only their surfaces carry Gaussians), so a pose
    inside a machine box can pass the clearance check; restricting queries to the largest free
    region excludes such enclosed pockets.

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
    labels, n = ndimage.label(~grid.blocked)
    if n == 0:
        return grid, np.zeros_like(grid.blocked)
    # the region outside the scene's bounds (the grid's free margin) is not eligible
    lo, hi = p.bounds
    centres_x = grid.origin[0] + (np.arange(grid.shape[0]) + 0.5) * voxel
    centres_y = grid.origin[1] + (np.arange(grid.shape[1]) + 0.5) * voxel
    inside = ((centres_x[:, None] > lo[0]) & (centres_x[:, None] < hi[0])
              & (centres_y[None, :] > lo[1]) & (centres_y[None, :] < hi[1]))
    counts = np.bincount(labels[inside].ravel(), minlength=n + 1)
    counts[0] = 0
    return grid, labels == int(np.argmax(counts))


def sample_queries(setup: SceneSetup, n: int, seed: int, *, margin: float = POSE_MARGIN_M,
                   min_distance: float = MIN_QUERY_DISTANCE_M, max_tries: int = 200_000) -> list[Query]:
    """Sample ``n`` start/goal pairs in free space, deterministically from (seed, scene name).

    A pose (x, y uniform in the scene's bounds, z the planning height, yaw uniform) is free if
    the independent clearance check gives its box at least ``margin`` metres and it lies in the
    largest connected free region (see :func:`_free_component`). The goal is at least
    ``min_distance`` metres (x, y) from the start; in the corridor, start and goal lie on
    opposite sides of the cross wall (x = 0), so every corridor query goes through the doorway.

    Raises:
        RuntimeError: if fewer than ``n`` pairs are found in ``max_tries`` pose samples.
    """
    rng = np.random.default_rng([int(seed), zlib.crc32(setup.name.encode())])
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
