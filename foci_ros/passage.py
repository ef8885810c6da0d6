"""Narrow passages: an initial guess over (x, y, yaw) for a legged robot's body box.

The voxel A* of :mod:`foci_ros.guess` inflates the obstacles by the robot's half width plus a
margin, on a coarse grid: a passage narrower than ``2 (half_width + inflation)`` (plus up to a
cell of rounding) is closed to it, although the body passes it turned along the passage. This
module searches where the body itself fits:

* **body-height occupancy** at a fine voxel (:func:`passage_occupancy`, the same column test as
  the A* grid: a cell is occupied when a mean in the body's z band lies in it or a k-sigma
  ellipsoid reaches its centre column), in a window around the query;
* **configuration space** (:func:`configuration_space`): for each of ``n_yaw`` yaws the cells
  where the body's footprint rectangle (``box_size`` x, y around ``box_offset``) holds an
  occupied cell centre, one FFT convolution per distinct footprint;
* **lattice search** (:func:`lattice_path`): Dijkstra over the free (cell, yaw) nodes, moving to a
  neighbour cell at the same yaw (cost: the distance, more for walking sideways) or turning one
  yaw step in place (cost ``turn_radius`` x the angle); the node path is shortcut by straight
  segments in (x, y, yaw) that stay free;
* **bottleneck** (:func:`bottleneck`): when no path exists, the largest half width h such that
  start and goal are joined by cells at least h from every occupied cell (the widest route), and
  where along it the passage is narrowest: the reason given for NO_VALID_PATH.

All coordinates are metres (map frame), yaws radians. Cells are indexed ``[ix, iy]``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .geometry import wrap_angle
from .guess import GuessError, greedy_shortcut, mapped_ground, mark_occupancy
from .spline import fit_control_points
from .result_codes import ResultCode

__all__ = ["PassageGrid", "PassageResult", "Bottleneck", "passage_occupancy", "configuration_space",
           "lattice_path", "corridor_path", "bottleneck", "local_half_width", "plan_passage",
           "turning_length", "fit_turning", "grid_clearance", "clearance_along"]


@dataclass
class PassageGrid:
    """Fine body-height occupancy of a window of the map.

    Attributes:
        origin: (2,) float64, metres, map frame: the minimum corner of cell (0, 0).
        voxel: cell edge, metres.
        occupied: bool (nx, ny): cells an obstacle reaches at body height.
    """
    origin: np.ndarray
    voxel: float
    occupied: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.occupied.shape)

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """(K, 2) int64 cells of points (K, 2) (not clamped)."""
        return np.floor((np.asarray(xy, dtype=np.float64).reshape(-1, 2) - self.origin) / self.voxel).astype(np.int64)

    def centres(self, cells: np.ndarray) -> np.ndarray:
        """(K, 2) metres: centres of cells (K, 2)."""
        return self.origin + (np.asarray(cells, dtype=np.float64).reshape(-1, 2) + 0.5) * self.voxel

    def inside(self, cells: np.ndarray) -> np.ndarray:
        """(K,) bool: cells (K, 2) inside the window."""
        c = np.asarray(cells).reshape(-1, 2)
        return np.all((c >= 0) & (c < np.asarray(self.shape)), axis=1)


@dataclass
class Bottleneck:
    """The widest route's narrowest place between two points.

    Attributes:
        half_width: metres: the largest h such that start and goal are joined through cells whose
            centre lies at least h (minus half a cell: the surface lies inside the occupied cell)
            from every occupied cell centre; 0 when they are in different free regions.
        xy: (2,) metres, map frame: where that route is narrowest (NaN when not connected at all).
        connected: whether any free route joins them.
    """
    half_width: float
    xy: np.ndarray
    connected: bool


# ---------------------------------------------------------------------------------- occupancy
def passage_occupancy(means: np.ndarray, covariances: np.ndarray | None, use: np.ndarray, *,
                      lo: np.ndarray, hi: np.ndarray, voxel: float, z_band: tuple[float, float],
                      sigma_extent: float) -> PassageGrid:
    """Body-height occupancy of the window [lo, hi] (x, y) at ``voxel``.

    Args:
        means: (N, 3) metres, map frame. covariances: (N, 3, 3) m^2 (extent occupancy) or None
            (mean cells only). use: (N,) bool: the Gaussians that are obstacles.
        lo, hi: (2,) metres: the window. voxel: metres. z_band: (zmin, zmax) metres: the body's
            vertical extent. sigma_extent: k of the k-sigma ellipsoids.
    Returns:
        The grid; Gaussians outside the window mark nothing.
    """
    lo = np.asarray(lo, dtype=np.float64).reshape(2)
    hi = np.asarray(hi, dtype=np.float64).reshape(2)
    shape = np.maximum(np.ceil((hi - lo) / voxel).astype(np.int64), 1)
    occ = np.zeros(tuple(shape), dtype=bool)
    means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    use = np.asarray(use, dtype=bool).reshape(-1).copy()
    # only Gaussians that can reach the window (their k-sigma box in x, y)
    if covariances is not None:
        cov = np.asarray(covariances).reshape(-1, 3, 3)
        reach = sigma_extent * np.sqrt(np.maximum(np.stack([cov[:, 0, 0], cov[:, 1, 1]], 1), 0.0))
    else:
        cov, reach = None, np.zeros((len(means), 2))
    top = lo + shape * voxel
    use &= np.all((means[:, :2] + reach >= lo) & (means[:, :2] - reach <= top), axis=1)
    idx = np.flatnonzero(use)
    if len(idx):
        mark_occupancy(occ, lo, float(voxel), means[idx], np.ones(len(idx), dtype=bool), z_band=z_band,
                       covariances=None if cov is None else cov[idx], sigma_extent=float(sigma_extent),
                       clip=False)
    return PassageGrid(origin=lo, voxel=float(voxel), occupied=occ)


def footprint_kernel(yaw: float, voxel: float, box_size: np.ndarray, box_offset: np.ndarray) -> np.ndarray:
    """Bool (2r+1, 2r+1) kernel: cell offsets (from the base cell) whose centre lies in the body's
    footprint rectangle at ``yaw``, reflected (the kernel of the dilation that gives the
    configuration-space obstacle). Centre element = offset (0, 0)."""
    half = 0.5 * np.asarray(box_size[:2], dtype=np.float64)
    off = np.asarray(box_offset[:2], dtype=np.float64)
    r = int(math.ceil((np.linalg.norm(half) + np.linalg.norm(off)) / voxel)) + 1
    d = np.arange(-r, r + 1) * voxel
    gx, gy = np.meshgrid(d, d, indexing="ij")
    c, s = math.cos(yaw), math.sin(yaw)
    # an obstacle at base + p is inside the box when R(-yaw) p - offset lies in the half extents;
    # the convolution needs the reflected set: p -> -p
    px, py = -gx, -gy
    bx = c * px + s * py - off[0]
    by = -s * px + c * py - off[1]
    return (np.abs(bx) <= half[0] + 1e-9) & (np.abs(by) <= half[1] + 1e-9)


def configuration_space(grid: PassageGrid, n_yaw: int, box_size: np.ndarray,
                        box_offset: np.ndarray) -> np.ndarray:
    """(n_yaw, nx, ny) bool: base cells where the footprint at yaw ``2 pi k / n_yaw`` holds an
    occupied cell centre. A footprint symmetric under a half turn (zero x, y offset) is convolved
    once per pair of opposite yaws."""
    from scipy.signal import fftconvolve   # here: scipy.signal costs 30 MB and 0.1 s to import
    occ = grid.occupied.astype(np.float32)
    out = np.zeros((n_yaw,) + grid.shape, dtype=bool)
    symmetric = n_yaw % 2 == 0 and np.allclose(np.asarray(box_offset[:2]), 0.0)
    count = n_yaw // 2 if symmetric else n_yaw
    if not grid.occupied.any():
        return out
    for k in range(count):
        ker = footprint_kernel(2 * math.pi * k / n_yaw, grid.voxel, box_size, box_offset)
        blocked = fftconvolve(occ, ker.astype(np.float32), mode="same") > 0.5
        out[k] = blocked
        if symmetric:
            out[k + n_yaw // 2] = blocked
    return out


# ---------------------------------------------------------------------------------- bottleneck
def clearance_field(grid: PassageGrid) -> np.ndarray:
    """(nx, ny) metres: distance from each cell centre to the nearest occupied cell centre minus
    half a cell (the obstacle's surface lies inside that cell); +inf without obstacles."""
    if not grid.occupied.any():
        return np.full(grid.shape, np.inf)
    d = ndimage.distance_transform_edt(~grid.occupied, sampling=grid.voxel)
    return np.where(grid.occupied, 0.0, d - 0.5 * grid.voxel)


def bottleneck(grid: PassageGrid, start_xy: np.ndarray, goal_xy: np.ndarray,
               clearance: np.ndarray | None = None) -> Bottleneck:
    """The widest route from ``start_xy`` to ``goal_xy`` (2,) through the window and where it is
    narrowest (see :class:`Bottleneck`). Both points must lie in the window.

    The half width is found by bisection over the clearance values (connected components of the
    cells at least that clear, 8-connected); the place is the cell at the threshold nearest to
    both parts the route falls into just above it.
    """
    d = clearance_field(grid) if clearance is None else clearance
    cs, cg = grid.cell_of(start_xy)[0], grid.cell_of(goal_xy)[0]
    eight = np.ones((3, 3), dtype=bool)
    top = min(d[tuple(cs)], d[tuple(cg)])
    nan = np.full(2, np.nan)
    if not top > 0:
        return Bottleneck(0.0, nan, False)

    def joined(t: float) -> tuple[bool, np.ndarray]:
        lab, _ = ndimage.label(d >= t, structure=eight)
        a, b = lab[tuple(cs)], lab[tuple(cg)]
        return bool(a and a == b), lab

    vals = np.unique(d[(d > 0) & (d <= top)])
    ok, _ = joined(float(vals[0]))
    if not ok:
        return Bottleneck(0.0, nan, False)
    lo_i, hi_i = 0, len(vals) - 1           # vals[lo_i] joins; find the largest that does
    if joined(float(vals[hi_i]))[0]:
        lo_i = hi_i
    while hi_i - lo_i > 1:
        mid = (lo_i + hi_i) // 2
        if joined(float(vals[mid]))[0]:
            lo_i = mid
        else:
            hi_i = mid
    t = float(vals[lo_i])
    _, lab = joined(t)
    comp = lab == lab[tuple(cs)]
    if lo_i == len(vals) - 1:               # joined up to the end points' own clearance
        cell = cs if d[tuple(cs)] <= d[tuple(cg)] else cg
        return Bottleneck(t, grid.centres(cell)[0], True)
    above = ndimage.label(d > t, structure=eight)[0]
    a = above == above[tuple(cs)] if above[tuple(cs)] else np.zeros_like(comp)
    b = above == above[tuple(cg)] if above[tuple(cg)] else np.zeros_like(comp)
    cand = comp & (d <= t + 1e-12)
    if not (a.any() and b.any() and cand.any()):
        cells = np.argwhere(cand)
        return Bottleneck(t, grid.centres(cells[0])[0] if len(cells) else nan, True)
    da = ndimage.distance_transform_edt(~a)
    db = ndimage.distance_transform_edt(~b)
    score = np.where(cand, da + db, np.inf)
    cell = np.unravel_index(int(np.argmin(score)), score.shape)
    return Bottleneck(t, grid.centres(np.array(cell))[0], True)


def grid_clearance(grid) -> np.ndarray:
    """Distance (metres) from each cell centre of an :class:`~foci_ros.guess.OccupancyGrid` to the
    nearest occupied cell centre ((nx, ny) or (nx, ny, nz); +inf without obstacles)."""
    if not grid.occupied.any():
        return np.full(grid.shape, np.inf)
    return ndimage.distance_transform_edt(~grid.occupied, sampling=grid.voxel_size)


def clearance_along(grid, dist: np.ndarray, path: np.ndarray) -> float:
    """Smallest clearance of a path ((P, 3) metres, map frame) on ``grid``: :func:`grid_clearance`
    ``dist`` at its points' cells minus half a cell (surfaces lie inside occupied cells), metres."""
    cells = np.array([grid.cell_of(p) for p in np.asarray(path, dtype=np.float64).reshape(-1, 3)])
    return float(dist[tuple(cells.T)].min()) - 0.5 * grid.voxel_size


# ---------------------------------------------------------------------------------- lattice
def _moves() -> list[tuple[int, int]]:
    return [(1, 0), (0, 1), (1, 1), (1, -1)]


def slack_field(free: np.ndarray, voxel: float) -> np.ndarray:
    """(n_yaw, nx, ny) metres: for each node, the distance to the nearest blocked cell at the same
    yaw (how far the body may shift before touching)."""
    out = np.zeros(free.shape)
    done: dict[bytes, np.ndarray] = {}
    for k in range(free.shape[0]):
        key = np.packbits(free[k]).tobytes()
        if key not in done:
            done[key] = (ndimage.distance_transform_edt(free[k], sampling=voxel) if not free[k].all()
                         else np.full(free[k].shape, np.inf))
        out[k] = done[key]
    return out


def node_weight(slack: np.ndarray, scale: float, weight: float) -> np.ndarray:
    """Cost factor of a node: 1 in the open, up to ``1 + weight`` where its slack is 0 (paths keep
    to the middle of a passage and to the yaw it is widest at)."""
    return 1.0 + weight * np.clip(1.0 - slack / scale, 0.0, 1.0)


def _build_lattice(free: np.ndarray, voxel: float, turn_radius: float, lateral: float,
                   weight: np.ndarray | None = None):
    """Graph over the free (k, ix, iy) nodes: translations at fixed yaw and one-step turns; an
    edge costs its length times the mean of its nodes' ``weight`` ((n_yaw, nx, ny), default 1)."""
    n_yaw, nx, ny = free.shape
    n = free.size
    node_of = np.full(n, -1, dtype=np.int64)
    cells = np.flatnonzero(free.ravel())
    node_of[cells] = np.arange(len(cells))
    node_grid = node_of.reshape(free.shape)
    rows, cols, w = [], [], []
    yaws = 2 * math.pi * np.arange(n_yaw) / n_yaw
    for dx, dy in _moves():
        # cells c and c + (dx, dy), both free, at every yaw; diagonal moves need both corners free
        xs_a = slice(max(-dx, 0), nx - max(dx, 0))
        xs_b = slice(max(dx, 0), nx - max(-dx, 0))
        ys_a = slice(max(-dy, 0), ny - max(dy, 0))
        ys_b = slice(max(dy, 0), ny - max(-dy, 0))
        ok = free[:, xs_a, ys_a] & free[:, xs_b, ys_b]
        if dx and dy:
            ok &= free[:, xs_b, ys_a] & free[:, xs_a, ys_b]
        heading = math.atan2(dy, dx)
        side = np.abs(np.sin(heading - yaws))                   # 0 along the body, 1 sideways
        cost = voxel * math.hypot(dx, dy) * (1.0 + lateral * side)
        k, i, j = np.nonzero(ok)
        a = node_grid[:, xs_a, ys_a][k, i, j]
        b = node_grid[:, xs_b, ys_b][k, i, j]
        c = cost[k]
        if weight is not None:
            c = c * 0.5 * (weight[:, xs_a, ys_a][k, i, j] + weight[:, xs_b, ys_b][k, i, j])
        rows += [a, b]
        cols += [b, a]
        w += [c, c]
    # turning one yaw step in place (the yaw axis wraps)
    ok = free & np.roll(free, -1, axis=0)
    k, i, j = np.nonzero(ok)
    a = node_grid[k, i, j]
    b = node_grid[(k + 1) % n_yaw, i, j]
    c = np.full(len(a), turn_radius * 2 * math.pi / n_yaw)
    if weight is not None:
        c = c * 0.5 * (weight[k, i, j] + weight[(k + 1) % n_yaw, i, j])
    rows += [a, b]
    cols += [b, a]
    w += [c, c]
    m = len(cells)
    graph = csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(m, m))
    return graph, node_of, cells


def _end_nodes(free: np.ndarray, node_of: np.ndarray, grid: PassageGrid, pose: np.ndarray,
               radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Lattice nodes a pose (x, y, yaw) connects to: its own node if free, else the free nodes
    within ``radius`` metres and one yaw step, with their distances (metres)."""
    n_yaw = free.shape[0]
    step = 2 * math.pi / n_yaw
    k0 = int(round(pose[2] / step)) % n_yaw
    c = grid.cell_of(pose[:2])[0]
    if grid.inside(c[None])[0] and free[k0, c[0], c[1]]:
        return np.array([node_of[np.ravel_multi_index((k0, c[0], c[1]), free.shape)]]), np.zeros(1)
    r = int(math.ceil(radius / grid.voxel))
    ii, jj = np.meshgrid(np.arange(c[0] - r, c[0] + r + 1), np.arange(c[1] - r, c[1] + r + 1), indexing="ij")
    cand = np.column_stack([ii.ravel(), jj.ravel()])
    cand = cand[grid.inside(cand)]
    dist = np.linalg.norm(grid.centres(cand) - pose[:2], axis=1)
    cand, dist = cand[dist <= radius], dist[dist <= radius]
    nodes, dists = [], []
    for dk in (0, -1, 1):
        k = (k0 + dk) % n_yaw
        ok = free[k, cand[:, 0], cand[:, 1]]
        nodes.append(node_of[np.ravel_multi_index((np.full(ok.sum(), k), cand[ok, 0], cand[ok, 1]), free.shape)])
        dists.append(dist[ok] + abs(dk) * 1e-3)
    return np.concatenate(nodes), np.concatenate(dists)


def _free_along(free: np.ndarray, grid: PassageGrid, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) bool: straight segments a -> b ((K, 3) x, y, unwrapped yaw) free in the lattice,
    sampled every half cell and half yaw step."""
    n_yaw = free.shape[0]
    step = 2 * math.pi / n_yaw
    d = b - a
    n = np.maximum(np.ceil(np.maximum(np.linalg.norm(d[:, :2], axis=1) / (0.5 * grid.voxel),
                                      np.abs(d[:, 2]) / (0.5 * step))).astype(np.int64), 1)
    seg = np.repeat(np.arange(len(a)), n + 1)
    t = (np.arange(int((n + 1).sum())) - np.repeat(np.cumsum(n + 1) - (n + 1), n + 1)) / np.repeat(n, n + 1)
    p = a[seg] + t[:, None] * d[seg]
    c = grid.cell_of(p[:, :2])
    inside = grid.inside(c)
    k = np.floor(p[:, 2] / step).astype(np.int64)
    cc = np.clip(c, 0, np.asarray(grid.shape) - 1)
    # a yaw between two lattice yaws is free when both are (the footprint sweeps between them)
    ok = inside & free[k % n_yaw, cc[:, 0], cc[:, 1]] & free[(k + 1) % n_yaw, cc[:, 0], cc[:, 1]]
    bad = np.zeros(len(a), dtype=bool)
    bad[seg[~ok]] = True
    return ~bad


def _shortcut(free: np.ndarray, grid: PassageGrid, pts: np.ndarray, window: int = 64) -> np.ndarray:
    """Greedy shortcutting of a lattice path (P, 3) by free straight segments in (x, y, yaw)."""
    return greedy_shortcut(pts, lambda a, b: _free_along(free, grid, a, b), window)


def lattice_path(free: np.ndarray, grid: PassageGrid, start: np.ndarray, goal: np.ndarray, *,
                 turn_radius: float = 0.5, lateral: float = 1.0,
                 snap_radius: float = 0.15, weight: np.ndarray | None = None) -> np.ndarray | None:
    """Shortest (x, y, yaw) path through the free lattice nodes, shortcut.

    Args:
        free: (n_yaw, nx, ny) bool: free nodes (yaw k = 2 pi k / n_yaw).
        grid: the window the cells index.
        start, goal: (3,) x, y metres and yaw radians.
        turn_radius: metres per radian of turning in place (the cost of a turn).
        lateral: extra cost per metre of walking sideways (|sin| of the heading off the body axis).
        snap_radius: metres: an end whose own node is not free joins free nodes this close.
        weight: (n_yaw, nx, ny) cost factors of the nodes (:func:`node_weight`), None: 1.
    Returns:
        (P, 3) float64 [x, y, yaw], yaw unwrapped from ``start[2]``; ``path[0] == start``, the
        last row is the goal position with the yaw on the branch the path arrives at (within half
        a yaw step of the goal yaw + 2 pi k). None when the lattice joins no start node to a goal
        node.
    """
    n_yaw = free.shape[0]
    step = 2 * math.pi / n_yaw
    graph, node_of, cells = _build_lattice(free, grid.voxel, turn_radius, lateral, weight)
    s_nodes, s_d = _end_nodes(free, node_of, grid, start, snap_radius)
    g_nodes, g_d = _end_nodes(free, node_of, grid, goal, snap_radius)
    if len(s_nodes) == 0 or len(g_nodes) == 0:
        return None
    # one run from every start node (the nearest start node wins; snapping distances are a cell)
    dist, pred, _ = dijkstra(graph, directed=True, indices=s_nodes, return_predecessors=True,
                               min_only=True)
    total = dist[g_nodes] + g_d
    if not np.isfinite(total).any():
        return None
    g = int(g_nodes[int(np.argmin(total))])
    nodes = [g]
    while pred[nodes[-1]] >= 0:
        nodes.append(int(pred[nodes[-1]]))
    nodes.reverse()
    flat = cells[np.asarray(nodes)]
    k, i, j = np.unravel_index(flat, free.shape)
    xy = grid.centres(np.column_stack([i, j]))
    dk = np.diff(k)
    dk = (dk + n_yaw // 2) % n_yaw - n_yaw // 2                 # +-1 per turn step, 0 otherwise
    k0 = k[0] * step
    yaw0 = float(start[2])
    base = yaw0 + float(wrap_angle(k0 - yaw0))                    # the start node's yaw near start
    yaw = base + np.concatenate([[0.0], np.cumsum(dk) * step])
    pts = np.column_stack([xy, yaw])
    pts = np.vstack([np.r_[start[:2], yaw0], pts])
    gy = float(goal[2])
    gy = gy + 2 * math.pi * round((pts[-1, 2] - gy) / (2 * math.pi))
    pts = np.vstack([pts, np.r_[goal[:2], gy]])
    inner = _shortcut(free, grid, pts[1:-1])
    return np.vstack([pts[:1], inner, pts[-1:]])


def _turn_relax(cost: np.ndarray, ok: np.ndarray, step_cost: float) -> tuple[np.ndarray, np.ndarray]:
    """Turning in place on a cycle of yaws: (best cost (K,), signed steps taken (K,)) where a turn
    passes only yaws with ``ok`` (K,) bool, each step costing ``step_cost``."""
    n = len(cost)
    best = np.where(ok, cost, np.inf)
    steps = np.zeros(n, dtype=np.int64)
    for direction in (1, -1):
        val, st = best.copy(), steps.copy()
        for _ in range(2):
            for t in range(n):
                k = (t * direction) % n
                prev = (k - direction) % n
                if ok[k] and ok[prev] and val[prev] + step_cost < val[k]:
                    val[k] = val[prev] + step_cost
                    st[k] = st[prev] + direction
        better = val < best
        best[better], steps[better] = val[better], st[better]
    return best, steps


def corridor_path(free: np.ndarray, grid: PassageGrid, start: np.ndarray, goal: np.ndarray, *,
                  turn_radius: float = 0.5, lateral: float = 1.0, snap_radius: float = 0.15,
                  weight: np.ndarray | None = None) -> np.ndarray | None:
    """(x, y, yaw) path: the shortest route through cells where the body fits at some yaw, then
    the yaws along it by dynamic programming (moving at a yaw that is free at the next cell,
    turning in place through free yaws). None when no route exists or no yaw sequence fits it.
    Arguments and result as :func:`lattice_path`."""
    n_yaw = free.shape[0]
    step = 2 * math.pi / n_yaw
    some = free.any(axis=0)
    w2 = None if weight is None else np.where(free, weight, np.inf).min(axis=0)[None]
    graph, node_of, cells = _build_lattice(some[None], grid.voxel, turn_radius, 0.0, w2)
    ends = []
    for pose in (start, goal):
        c = grid.cell_of(pose[:2])[0]
        if grid.inside(c[None])[0] and some[c[0], c[1]]:
            ends.append(np.array([node_of[np.ravel_multi_index((0, c[0], c[1]), (1,) + some.shape)]]))
            continue
        r = int(math.ceil(snap_radius / grid.voxel))
        ii, jj = np.meshgrid(np.arange(c[0] - r, c[0] + r + 1), np.arange(c[1] - r, c[1] + r + 1), indexing="ij")
        cand = np.column_stack([ii.ravel(), jj.ravel()])
        cand = cand[grid.inside(cand)]
        cand = cand[some[cand[:, 0], cand[:, 1]]]
        ends.append(node_of[np.ravel_multi_index((np.zeros(len(cand), dtype=np.int64), cand[:, 0], cand[:, 1]),
                                                 (1,) + some.shape)])
    if len(ends[0]) == 0 or len(ends[1]) == 0:
        return None
    dist, pred, _ = dijkstra(graph, directed=True, indices=ends[0], return_predecessors=True, min_only=True)
    if not np.isfinite(dist[ends[1]]).any():
        return None
    node = int(ends[1][int(np.argmin(dist[ends[1]]))])
    nodes = [node]
    while pred[nodes[-1]] >= 0:
        nodes.append(int(pred[nodes[-1]]))
    nodes.reverse()
    _, ci, cj = np.unravel_index(cells[np.asarray(nodes)], (1,) + some.shape)
    xy = grid.centres(np.column_stack([ci, cj]))
    yaws = step * np.arange(n_yaw)
    tc = turn_radius * step
    k0 = int(round(start[2] / step)) % n_yaw
    cost = np.full(n_yaw, np.inf)
    cost[[(k0 - 1) % n_yaw, (k0 + 1) % n_yaw]] = tc   # the start yaw rounds to a lattice yaw
    cost[k0] = 0.0
    cost, st = _turn_relax(cost, free[:, ci[0], cj[0]], tc)
    origin = [np.arange(n_yaw) - st]             # yaw before the turn at point i (unwrapped index)
    for i in range(1, len(xy)):
        d = xy[i] - xy[i - 1]
        heading = math.atan2(d[1], d[0])
        f = free[:, ci[i], cj[i]]
        mv = np.linalg.norm(d) * (1.0 + lateral * np.abs(np.sin(heading - yaws)))
        if weight is not None:
            mv = mv * 0.5 * (weight[:, ci[i - 1], cj[i - 1]] + weight[:, ci[i], cj[i]])
        cost = np.where(f, cost + mv, np.inf)
        cost, st = _turn_relax(cost, f, tc)
        origin.append(np.arange(n_yaw) - st)
        if not np.isfinite(cost).any():
            return None
    kg = int(round(goal[2] / step)) % n_yaw
    near = [kg, (kg - 1) % n_yaw, (kg + 1) % n_yaw]          # the goal yaw rounds to one of these
    kg = near[int(np.argmin(cost[near] + tc * np.array([0.0, 1.0, 1.0])))]
    if not np.isfinite(cost[kg]):
        return None
    # back track: at point i the path arrives at yaw index origin[i][k] and turns to k
    seq = []
    k = kg
    for i in range(len(xy) - 1, -1, -1):
        o = int(origin[i][k])
        seq.append((i, o, k))
        k = o % n_yaw
    seq.reverse()
    yaw0 = float(start[2])
    cur = yaw0 + float(wrap_angle((seq[0][1] % n_yaw) * step - yaw0))
    pts = [np.r_[start[:2], yaw0]]
    for i, o, k in seq:
        pts.append(np.r_[xy[i], cur])
        turn = k - o if abs(k - o) < n_yaw else 0
        if turn:
            cur = cur + turn * step
            pts.append(np.r_[xy[i], cur])
    pts = np.array(pts)
    gy = float(goal[2])
    gy = gy + 2 * math.pi * round((pts[-1, 2] - gy) / (2 * math.pi))
    pts = np.vstack([pts, np.r_[goal[:2], gy]])
    inner = _shortcut(free, grid, pts[1:-1])
    return np.vstack([pts[:1], inner, pts[-1:]])


# ---------------------------------------------------------------------------------- the guess
@dataclass
class PassageResult:
    """A passage search's answer.

    Attributes:
        poses: (P, 3) float64 [x, y, yaw] (metres, rad, map frame; yaw unwrapped from the start's),
            consecutive poses at most ``spacing`` metres and ``yaw_step`` rad apart; the first is
            the start, the last the goal position at the goal yaw + 2 pi k.
        method: "route" (route where the body fits at some yaw, yaws by dynamic programming) or
            "lattice" (Dijkstra over cells x yaws).
        voxel: the cell edge used, metres.
        narrowest: free half-width (metres) of the narrowest place along the way (its clearance
            from the nearest obstacle on either side), and where: (half_width, x, y).
    """
    poses: np.ndarray
    method: str
    voxel: float
    narrowest: tuple[float, float, float]


def local_half_width(grid: PassageGrid, xy: np.ndarray) -> float:
    """Free half-width at ``xy`` (2,): half the gap between the nearest occupied cell and the
    nearest one on the opposite side (minus half a cell each: surfaces lie inside occupied cells);
    the one-sided clearance where nothing lies opposite within twice that distance. Metres."""
    occ = np.argwhere(grid.occupied)
    if len(occ) == 0:
        return float("inf")
    c = np.asarray(xy, dtype=np.float64).reshape(2)
    rel = grid.centres(occ) - c
    dist = np.linalg.norm(rel, axis=1)
    j = int(np.argmin(dist))
    d1 = float(dist[j])
    opposite = (rel @ rel[j] < 0) & (dist <= 2.0 * d1 + 2.0 * grid.voxel)
    if not opposite.any():
        return d1 - 0.5 * grid.voxel
    d2 = float(dist[opposite].min())
    return 0.5 * (d1 + d2) - 0.5 * grid.voxel


def _narrowest(grid: PassageGrid, poses: np.ndarray) -> tuple[float, float, float]:
    """(free half-width, x, y) at the pose of the path closest to an occupied cell."""
    d = clearance_field(grid)
    c = np.clip(grid.cell_of(poses[:, :2]), 0, np.asarray(grid.shape) - 1)
    i = int(np.argmin(d[c[:, 0], c[:, 1]]))
    return local_half_width(grid, poses[i, :2]), float(poses[i, 0]), float(poses[i, 1])


def resample_poses(poses: np.ndarray, spacing: float, yaw_step: float) -> np.ndarray:
    """Insert poses (x, y, yaw) (P, 3) so consecutive ones are at most ``spacing`` metres and
    ``yaw_step`` rad apart (vertices kept exactly)."""
    poses = np.asarray(poses, dtype=np.float64)
    if len(poses) < 2:
        return poses.copy()
    d = np.diff(poses, axis=0)
    n = np.maximum(np.ceil(np.maximum(np.linalg.norm(d[:, :2], axis=1) / spacing,
                                      np.abs(d[:, 2]) / yaw_step) - 1e-9).astype(np.int64), 1)
    sid = np.repeat(np.arange(len(d)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    return np.vstack([poses[sid] + frac[:, None] * d[sid], poses[-1:]])


def plan_passage(means: np.ndarray, covariances: np.ndarray | None, use: np.ndarray, start: np.ndarray,
                 goal: np.ndarray, *, box_size: np.ndarray, box_offset: np.ndarray,
                 z_band: tuple[float, float], sigma_extent: float, voxel: float, n_yaw: int,
                 margin: float, bounds: tuple[np.ndarray, np.ndarray], max_nodes: int,
                 spacing: float = 0.1, turn_radius: float = 0.5, lateral: float = 1.0,
                 slack_scale: float = 0.2, slack_weight: float = 2.0,
                 ground_radius: float | None = None,
                 ground: tuple[np.ndarray, np.ndarray] | None = None) -> PassageResult:
    """The (x, y, yaw) guess from ``start`` to ``goal`` ((3,) x, y metres, yaw rad) for the body box.

    The window is the box around start and goal grown by ``margin`` metres, clipped to
    ``bounds`` ((2,), (2,) metres: the map); the voxel is coarsened (x 1.5 at a time) while the
    lattice would exceed ``max_nodes`` nodes (cells x yaws). The route through cells where the body
    fits at some yaw with yaws by dynamic programming is tried first (:func:`corridor_path`), the
    full lattice (:func:`lattice_path`) when no yaw sequence fits that route. Nodes cost more the
    less the body may shift at their yaw (:func:`node_weight` with ``slack_scale`` metres and
    ``slack_weight``): the path keeps to the middle of a passage and to the yaw along it.

    Args:
        means, covariances, use: the obstacles (see :func:`passage_occupancy`).
        box_size, box_offset: (3,) metres: the body box (base frame).
        z_band: (zmin, zmax) metres: the body's vertical extent. sigma_extent: k.
        voxel: metres. n_yaw: yaws per full turn. margin: metres.
        spacing: metres between the returned poses (and ``2 pi / n_yaw / 2`` rad).
        turn_radius, lateral: see :func:`lattice_path`.
        ground_radius: metres or None: the base stays over mapped ground
            (:func:`foci_ros.guess.mapped_ground`); None: anywhere.
        ground: (use (N,) bool, reach (N,) metres): the ground Gaussians
            (:meth:`foci_ros.world.World.ground`: terrain, which is no obstacle, included); None:
            those of ``use`` near z = 0.
    Returns:
        The result (see :class:`PassageResult`).
    Raises:
        GuessError: NO_VALID_PATH with the reason: the narrowest free half-width of the widest
            route and where, against the body's half width; or, when the width suffices, that no
            sequence of yaws gets the body through.
    """
    s, g = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    ends_lo, ends_hi = np.minimum(s[:2], g[:2]), np.maximum(s[:2], g[:2])
    lo = np.minimum(np.maximum(ends_lo - margin, bounds[0][:2]), ends_lo - voxel)
    hi = np.maximum(np.minimum(ends_hi + margin, bounds[1][:2]), ends_hi + voxel)
    v = float(voxel)
    while np.prod(np.ceil((hi - lo) / v)) * n_yaw > max_nodes:
        v *= 1.5
    grid = passage_occupancy(means, covariances, use, lo=lo, hi=hi, voxel=v, z_band=z_band,
                             sigma_extent=sigma_extent)
    free = ~configuration_space(grid, n_yaw, box_size, box_offset)
    mapped = None
    if ground_radius is not None:
        g_use, g_reach = (use, None) if ground is None else ground
        mapped = mapped_ground(means, g_use, grid.origin, v, grid.shape, ground_radius, ground_reach=g_reach)
        free &= mapped[None]
    weight = node_weight(slack_field(free, v), slack_scale, slack_weight) if slack_weight > 0 else None
    kw = dict(turn_radius=turn_radius, lateral=lateral, snap_radius=max(1.5 * v, 0.1), weight=weight)
    for method, search in (("route", corridor_path), ("lattice", lattice_path)):
        path = search(free, grid, s, g, **kw)
        if path is not None:
            poses = resample_poses(path, spacing, math.pi / n_yaw)
            return PassageResult(poses, method, v, _narrowest(grid, poses))
    half = 0.5 * float(box_size[1])
    clearance = clearance_field(grid)
    if mapped is not None:
        clearance = np.where(mapped, clearance, 0.0)
    b = bottleneck(grid, s[:2], g[:2], clearance)
    size = f"{float(box_size[0]):g} x {float(box_size[1]):g} m"
    within = f"within {margin:g} m of start and goal, grid {v:.3g} m"
    if not b.connected:
        over = " over mapped ground" if mapped is not None else ""
        raise GuessError(ResultCode.NO_VALID_PATH, f"start and goal are not connected{over} at body height: "
                         f"obstacles{' or unmapped space' if over else ''} separate them ({within})")
    width = local_half_width(grid, b.xy)
    at = f"at ({b.xy[0]:.2f}, {b.xy[1]:.2f})"
    if width < half - 0.5 * v:
        raise GuessError(ResultCode.NO_VALID_PATH, f"no passage wide enough for the body: narrowest free "
                         f"half-width {width:.2f} m {at} < body half-width {half:.2f} m (the widest "
                         f"route {within})")
    if width < half + 0.5 * v:
        raise GuessError(ResultCode.NO_VALID_PATH, f"the narrowest place of the widest route is about as wide "
                         f"as the body: free half-width {width:.2f} m {at}, body half-width {half:.2f} m, "
                         f"within the grid's {0.5 * v:.3g} m: too tight to plan through ({within}; a "
                         f"finer guess.passage_voxel may pass it)")
    raise GuessError(ResultCode.NO_VALID_PATH, f"the passages admit the body's width (narrowest free half-width "
                     f"{width:.2f} m {at} >= {half:.2f} m) but no sequence of {n_yaw} yaws gets the "
                     f"{size} body through ({within})")


# ---------------------------------------------------------------------------------- its timing
def turning_length(path: np.ndarray, yaw: np.ndarray, yaw_metric: float) -> float:
    """Length of a guess that turns in place, metres: per segment sqrt(d_xy^2 + (m d_yaw)^2)
    with m = ``yaw_metric`` metres per radian (path (P, >= 2) metres, yaw (P,) rad)."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return 0.0
    d = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    return float(np.sum(np.hypot(d, yaw_metric * np.diff(np.asarray(yaw, dtype=np.float64)))))


def fit_turning(path: np.ndarray, yaw: np.ndarray, n_control: int, start: np.ndarray, end: np.ndarray,
                start_derivative: np.ndarray, yaw_metric: float) -> np.ndarray:
    """(H, 4) control points [x, y, z, yaw] fitted to a legged robot's guess whose progress counts
    turning as well as travel (:func:`turning_length`): a turn in place takes progress, hence time,
    as a walk of ``yaw_metric`` metres per radian would. The least-squares fit of
    :func:`foci_ros.spline.fit_control_points` parameterises by the length of its first three
    columns, so it is given [x, y, m yaw, z] (z is constant for a legged robot) and the columns
    are put back. ``start``, ``end``, ``start_derivative``: (4,) [x, y, z, yaw] as for that fit
    (start and end pose, d/ds at the start); the end is at rest."""
    m = float(yaw_metric)
    path = np.asarray(path, dtype=np.float64)
    pts = np.column_stack([path[:, 0], path[:, 1], m * np.asarray(yaw, dtype=np.float64), path[:, 2]])

    def swap(v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        return np.array([v[0], v[1], m * v[3], v[2]])

    c = fit_control_points(pts, n_control, start=swap(start), end=swap(end),
                           start_derivative=swap(start_derivative), end_rest=True)
    return np.column_stack([c[:, 0], c[:, 1], c[:, 3], c[:, 2] / m])
