"""Initial guess: shortest path on a voxel grid of Gaussian means (FOCI paper, "Initial Guess").

The occupancy grid is built once per scene from the Gaussian means and reused for every query:

* **2D** (legged robots, ``planar_height`` given): an ``(nx, ny)`` grid of columns; a column is
  *occupied* if it holds a mean whose z lies inside ``z_band`` (the body's vertical extent, so
  floor Gaussians at z = 0 do not block) or, with covariances given (extent occupancy), if its
  centre column ``{(cx, cy)} x z_band`` meets a Gaussian's k-sigma ellipsoid
  ``(x - mu)^T Sigma^-1 (x - mu) <= k^2`` (k = the clearance check's ``sigma_extent``): large and
  flat Gaussians block every column they reach, not only the one holding their mean.
* **3D** (flying robots): an ``(nx, ny, nz)`` grid; a voxel is occupied if it holds a mean or
  (extent occupancy) its centre lies in a k-sigma ellipsoid.

The extent test lives in :mod:`foci_ros.extents`.

Cells within ``inflation_radius`` (Euclidean, metres, between cell centres) of an occupied cell
are *blocked*. The free cells form a graph (8-connected in 2D, 26-connected in 3D, no corner
cutting past blocked cells) that is built with the grid; a query runs
:func:`scipy.sparse.csgraph.dijkstra` from the start cell, walks the predecessors back, shortcuts
the staircase with exact line-of-sight tests on the blocked grid and resamples the polyline.

All coordinates are metres in the map frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import product

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from .extents import column_reaches_band, mark_extents, mark_extents_warp
from .geometry import wrap_angle as wrap
from .result_codes import ResultCode

__all__ = [
    "GuessError", "GridTooLargeError", "OccupancyGrid", "build_occupancy", "mark_occupancy", "mapped_ground",
    "overlay_occupancy", "plan_path",
    "path_yaw", "path_length", "resample_polyline",
]

#: Error codes a :class:`GuessError` can carry.
GUESS_ERROR_CODES = (ResultCode.START_OUTSIDE_MAP, ResultCode.GOAL_OUTSIDE_MAP, ResultCode.START_OCCUPIED,
                     ResultCode.GOAL_OCCUPIED, ResultCode.NO_VALID_PATH, ResultCode.UNKNOWN)


class GuessError(ValueError):
    """The initial guess cannot be computed; ``code`` says why (see :data:`GUESS_ERROR_CODES`)."""

    def __init__(self, code: ResultCode, message: str) -> None:
        code = ResultCode.parse(code)
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class GridTooLargeError(GuessError):
    """The occupancy grid would exceed ``max_cells`` (a configuration error, code ``UNKNOWN``:
    Nav2 has no code for it; the message says "grid too large")."""

    def __init__(self, message: str) -> None:
        super().__init__(ResultCode.UNKNOWN, f"grid too large: {message}")


@dataclass
class OccupancyGrid:
    """Voxel occupancy of a scene, with the free-cell graph used by :func:`plan_path`.

    Attributes:
        origin: (3,) float64, metres, map frame: the corner of voxel (0, 0[, 0]) (the minimum
            corner). In 2D, ``origin[2]`` is ``z_band[0]``.
        voxel_size: edge length of a cell, metres.
        occupied: bool (nx, ny) in 2D or (nx, ny, nz) in 3D: cells holding a mean (or, with
            extent occupancy, reached by a k-sigma ellipsoid).
        blocked: bool, same shape: occupied cells dilated by ``inflation_radius``.
        inflation_radius: metres.
        planar_height: base height of a legged robot, metres (None in 3D).
        z_band: (zmin, zmax) metres: the z range whose means count in 2D (None in 3D).
    """

    origin: np.ndarray
    voxel_size: float
    occupied: np.ndarray
    blocked: np.ndarray
    inflation_radius: float
    planar_height: float | None = None
    z_band: tuple[float, float] | None = None
    #: bool (nx, ny) in 2D, or None: cells blocked because no ground is mapped under them
    unmapped: np.ndarray | None = None
    # ---- caches built once by build_occupancy (not part of the public contract)
    _node_of_cell: np.ndarray = field(default=None, repr=False)   # flat cell -> node id or -1
    _cell_of_node: np.ndarray = field(default=None, repr=False)   # node id -> flat cell
    _graph: csr_matrix = field(default=None, repr=False)          # symmetric, weights in metres
    _component: np.ndarray = field(default=None, repr=False)      # node id -> component label

    # ------------------------------------------------------------------ geometry
    @property
    def ndim(self) -> int:
        """2 for a planar (legged) grid, 3 for a volumetric one."""
        return self.occupied.ndim

    @property
    def shape(self) -> tuple[int, ...]:
        """Grid shape ``(nx, ny)`` or ``(nx, ny, nz)``."""
        return tuple(self.occupied.shape)

    @property
    def n_cells(self) -> int:
        """Total number of cells."""
        return int(self.occupied.size)

    @property
    def n_free(self) -> int:
        """Number of free (not blocked) cells = nodes of the search graph."""
        return int(len(self._cell_of_node))

    @property
    def upper(self) -> np.ndarray:
        """(ndim,) float64: maximum corner of the grid in the map frame, metres."""
        return self.origin[: self.ndim] + self.voxel_size * np.asarray(self.shape, dtype=np.float64)

    def contains(self, xyz: np.ndarray) -> bool:
        """True if the point ``(3,)`` (metres, map frame) lies inside the grid (x, y only in 2D)."""
        p = np.asarray(xyz, dtype=np.float64).reshape(3)[: self.ndim]
        return bool(np.all(p >= self.origin[: self.ndim]) and np.all(p < self.upper))

    def cell_of(self, xyz: np.ndarray) -> tuple[int, ...]:
        """Integer cell index of a point ``(3,)`` (clamped to the grid)."""
        p = np.asarray(xyz, dtype=np.float64).reshape(3)[: self.ndim]
        idx = np.floor((p - self.origin[: self.ndim]) / self.voxel_size).astype(np.int64)
        return tuple(int(v) for v in np.clip(idx, 0, np.asarray(self.shape) - 1))

    def cell_centres(self, cells: np.ndarray) -> np.ndarray:
        """Centres ``(K, ndim)`` float64, metres, of integer cells ``(K, ndim)``."""
        return self.origin[: self.ndim] + (np.asarray(cells, dtype=np.float64) + 0.5) * self.voxel_size

    def segments_clear(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Exact line-of-sight test of segments against the blocked grid.

        Args:
            a, b: (K, ndim) float64 segment end points, metres, map frame (x, y in 2D).
        Returns:
            (K,) bool: True where every cell the open segment passes through is free and inside
            the grid (cells touched only at a single corner point are ignored).
        """
        return _segments_clear(self.blocked, self.origin[: self.ndim], self.voxel_size,
                               np.atleast_2d(a), np.atleast_2d(b))


# ---------------------------------------------------------------------------------- building
def build_occupancy(means: np.ndarray, opacities: np.ndarray, *, voxel_size: float,
                    inflation_radius: float, min_opacity: float = 0.0,
                    planar_height: float | None = None, z_band: tuple[float, float] | None = None,
                    max_cells: int = 20_000_000, margin: float = 1.0,
                    covariances: np.ndarray | None = None, sigma_extent: float = 2.0,
                    exclude: np.ndarray | None = None,
                    ground_radius: float | None = None,
                    ground_reach: np.ndarray | None = None) -> OccupancyGrid:
    """Build the occupancy grid (and its search graph) of a scene once.

    Args:
        means: (N, 3) float, metres, map frame: Gaussian centres.
        opacities: (N,) float in [0, 1]; means below ``min_opacity`` are ignored entirely.
        voxel_size: cell edge, metres.
        inflation_radius: cells whose centre is within this Euclidean distance (metres) of an
            occupied cell's centre are blocked. The planner passes the robot's half width plus
            ``GuessConfig.inflation`` (the robot may turn to pass a gap narrower than its length).
        min_opacity: opacity threshold.
        planar_height: base height (metres) of a legged robot -> 2D grid; None -> 3D grid.
        z_band: (zmin, zmax) metres, 2D only: only means with z inside count as obstacles.
            Defaults to ``planar_height +- 0.35``.
        max_cells: refuse grids with more cells (raises :class:`GridTooLargeError`).
        margin: free border added around the bounds of the (opacity-filtered) means, metres.
        covariances: (N, 3, 3) float, m^2, map frame, or None. Given: extent occupancy (see the
            module doc): every cell whose centre (column) a k-sigma ellipsoid reaches is occupied.
            None: only the cells holding a mean.
        sigma_extent: k, the ellipsoid size in std devs (the clearance check's).
        exclude: (N,) bool or int indices of Gaussians left out of the occupancy (e.g. those
            cleared from the robot's footprint); the grid's extent still covers them.
        ground_radius: metres, 2D only, or None: cells whose centre lies farther than this from
            every mapped ground Gaussian (:func:`mapped_ground`) are blocked (not inflated): a
            scan's empty surroundings are unknown, not free. None: they are free.
        ground_reach: (N,) metres or None: positive for the walkable surface, mapped ground at
            any height that far around its mean (:func:`mapped_ground`; it may also be in
            ``exclude``: no obstacle, but the floor).
    Returns:
        The grid; its extent covers all kept means (x, y only in 2D) plus ``margin``.
    Raises:
        ValueError: bad arguments or no mean passes the opacity filter.
        GridTooLargeError: the grid would have more than ``max_cells`` cells.
    """
    means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    opac = np.asarray(opacities, dtype=np.float64).reshape(-1)
    if len(opac) != len(means):
        raise ValueError(f"{len(means)} means but {len(opac)} opacities")
    if not (voxel_size > 0 and math.isfinite(voxel_size)):
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    if inflation_radius < 0 or margin < 0:
        raise ValueError("inflation_radius and margin must be non-negative")
    keep = (opac >= min_opacity) & np.all(np.isfinite(means), axis=1)
    pts = means[keep]
    if len(pts) == 0:
        raise ValueError("no Gaussian passes the opacity filter: cannot size the occupancy grid")
    if not sigma_extent > 0:
        raise ValueError(f"sigma_extent must be positive, got {sigma_extent}")
    use = _without(keep, exclude)

    planar = planar_height is not None
    ndim = 2 if planar else 3
    if planar:
        if z_band is None:
            z_band = (float(planar_height) - 0.35, float(planar_height) + 0.35)
        z_band = (float(z_band[0]), float(z_band[1]))
        if not z_band[0] <= z_band[1]:
            raise ValueError(f"z_band must be (zmin, zmax) with zmin <= zmax, got {z_band}")
    lo = pts[:, :ndim].min(axis=0) - margin
    hi = pts[:, :ndim].max(axis=0) + margin
    shape = np.maximum(np.ceil((hi - lo) / voxel_size).astype(np.int64), 1)
    n_cells = int(np.prod(shape))
    if n_cells > max_cells:
        raise GridTooLargeError(f"grid of {'x'.join(map(str, shape))} = {n_cells} cells at voxel "
                                f"{voxel_size} m exceeds max_cells = {max_cells}")

    origin = np.array([lo[0], lo[1], z_band[0]]) if planar else lo.copy()
    cov = None
    if covariances is not None:
        cov = np.asarray(covariances).reshape(-1, 3, 3)
        if len(cov) != len(means):
            raise ValueError(f"{len(means)} means but {len(cov)} covariances")
    occupied = np.zeros(tuple(shape), dtype=bool)
    mark_occupancy(occupied, lo, float(voxel_size), means, use, z_band=z_band if planar else None,
                   covariances=cov, sigma_extent=float(sigma_extent))

    if occupied.any():
        dist = ndimage.distance_transform_edt(~occupied, sampling=voxel_size)
        blocked = dist <= inflation_radius + 1e-9 * voxel_size
    else:
        blocked = occupied.copy()

    unmapped = None
    if planar and ground_radius is not None:
        # the ground counts whether or not it is an obstacle (terrain and cleared cells are mapped)
        unmapped = ~mapped_ground(means, keep, lo, float(voxel_size), occupied.shape,
                                  float(ground_radius), ground_reach=ground_reach)
        blocked = blocked | unmapped
    grid = OccupancyGrid(origin=origin, voxel_size=float(voxel_size), occupied=occupied,
                         blocked=blocked, inflation_radius=float(inflation_radius),
                         planar_height=None if planar_height is None else float(planar_height),
                         z_band=z_band if planar else None, unmapped=unmapped)
    _build_graph(grid)
    return grid


#: Mapped ground: a Gaussian whose mean lies within this height of z = 0, metres (``foci
#: inspect``'s free poses use the same test).
GROUND_BAND_M = 0.2


def mapped_ground(means: np.ndarray, use: np.ndarray, lo: np.ndarray, voxel: float,
                  shape: tuple[int, int], radius: float, *,
                  ground_reach: np.ndarray | None = None) -> np.ndarray:
    """Bool (nx, ny): cells of a 2D grid (minimum corner ``lo`` (2,), ``voxel`` metres) whose
    centre lies within ``radius`` metres of a ground Gaussian: one of ``use`` ((N,) bool) whose
    mean (``means`` (N, 3) metres, map frame) is within :data:`GROUND_BAND_M` of z = 0, or whose
    ``ground_reach`` ((N,) metres) is positive: the walkable surface at any height
    (:mod:`foci_ros.terrain`), ground that far around its mean (a big flat Gaussian of a capture's
    ground covers metres). Distances between cell centres (the ground's cell counts as its
    position: within half a cell); reaches are rounded down to 0.25 m, 0.5 m, 1 m, 2 m or 4 m."""
    means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    use = np.asarray(use, dtype=bool).reshape(-1)
    reach = (np.zeros(len(means)) if ground_reach is None else
             np.nan_to_num(np.asarray(ground_reach, dtype=np.float64).reshape(-1)))
    floor = use & ((np.abs(means[:, 2]) <= GROUND_BAND_M) | (reach > 0))
    levels = np.array([0.0, 0.25, 0.5, 1.0, 2.0, 4.0])
    level = np.searchsorted(levels, np.maximum(reach, 0.0), side="right") - 1
    out = np.zeros(shape, dtype=bool)
    for k in np.unique(level[floor]):
        sel = floor & (level == k)
        idx = np.floor((means[sel, :2] - np.asarray(lo, dtype=np.float64)[:2]) / voxel).astype(np.int64)
        idx = idx[np.all((idx >= 0) & (idx < np.asarray(shape)), axis=1)]
        if len(idx) == 0:
            continue
        cells = np.zeros(shape, dtype=bool)
        cells[tuple(idx.T)] = True
        out |= ndimage.distance_transform_edt(~cells, sampling=voxel) <= radius + levels[k] + 1e-9
    return out


def _without(use: np.ndarray, exclude: np.ndarray | None) -> np.ndarray:
    """A copy of the (N,) bool mask ``use`` without ``exclude`` ((N,) bool or int indices)."""
    use = use.copy()
    if exclude is not None:
        ex = np.asarray(exclude)
        if ex.dtype == bool:
            use &= ~ex.reshape(-1)
        else:
            use[ex.astype(np.int64)] = False
    return use


def mark_occupancy(occupied: np.ndarray, lo: np.ndarray, voxel_size: float, means: np.ndarray,
                   use: np.ndarray, *, z_band: tuple[float, float] | None,
                   covariances: np.ndarray | None = None, sigma_extent: float = 2.0,
                   clip: bool = True) -> None:
    """Mark (in place) the cells the Gaussians ``use`` occupy (see the module doc).

    Args:
        occupied: bool (nx, ny) with ``z_band`` (2D) or (nx, ny, nz) without (3D).
        lo: (ndim,) float64 grid minimum corner, metres, map frame. voxel_size: metres.
        means: (N, 3) float64 metres, map frame. use: (N,) bool, the Gaussians that count.
        z_band: (zmin, zmax) metres in 2D (only means inside mark their cell), None in 3D.
        covariances: (N, 3, 3) m^2 for extent occupancy, None for mean cells only.
        sigma_extent: k of the extent test.
        clip: a mean outside the grid marks the border cell (the grid was sized to hold every
            mean); False: it marks nothing (Gaussians added to a grid sized for others).
    """
    shape = np.asarray(occupied.shape)
    planar = z_band is not None

    def mark_cells(pts: np.ndarray) -> None:
        idx = np.floor((pts - lo) / voxel_size).astype(np.int64)
        if clip:
            idx = np.clip(idx, 0, shape - 1)
        else:
            idx = idx[np.all((idx >= 0) & (idx < shape), axis=1)]
        if len(idx):
            occupied[tuple(idx.T)] = True

    used = means[use]
    obstacle = used[(used[:, 2] >= z_band[0]) & (used[:, 2] <= z_band[1])][:, :2] if planar else used
    mark_cells(obstacle)
    if covariances is None:
        return
    cov = covariances
    idx = np.flatnonzero(use)
    if planar:   # one Warp launch; the numpy mark_extents is its reference
        try:
            mark_extents_warp(occupied, lo, float(voxel_size), means, cov, float(sigma_extent), z_band, use)
        except Exception:  # noqa: BLE001 - Warp cannot compile CPU kernels here (no warp-clang)
            mark_extents(occupied, lo, float(voxel_size), means[idx], cov[idx], float(sigma_extent), z_band)
        # a sliver thinner than a cell (a rail, a bar) reaches no cell centre: mark the cell
        # of its mean when the ellipsoid meets the band in the mean's own column, even if the
        # mean itself lies above or below the band
        reach = means[idx][column_reaches_band(means[idx], cov[idx], z_band, float(sigma_extent))]
        mark_cells(reach[:, :2])
    else:
        mark_extents(occupied, lo, float(voxel_size), means[idx], cov[idx], float(sigma_extent), None)


def overlay_occupancy(grid: OccupancyGrid, means: np.ndarray, opacities: np.ndarray, *,
                      min_opacity: float = 0.0, covariances: np.ndarray | None = None,
                      sigma_extent: float = 2.0, exclude: np.ndarray | None = None) -> OccupancyGrid:
    """``grid`` with more Gaussians as obstacles, updated only around the cells they occupy.

    The result equals :func:`build_occupancy` of both sets of Gaussians on ``grid``'s extent:
    the new Gaussians are marked (as in :func:`build_occupancy`; those outside the grid mark
    nothing), the inflation is computed in a window around their cells only (a cell is blocked
    when it is within ``inflation_radius`` of an occupied cell of either set, so the blocked
    mask is the union of the two sets' masks), and the free-cell graph is rebuilt from the new
    blocked mask (vectorised over the cells; no Gaussian is touched again). ``grid`` itself is
    not changed.

    Args:
        grid: from :func:`build_occupancy` (or an earlier overlay).
        means: (L, 3) metres, map frame. opacities: (L,) in [0, 1]; below ``min_opacity`` ignored.
        covariances: (L, 3, 3) m^2 when ``grid`` uses extent occupancy, else None.
        sigma_extent: k of the extent test. exclude: (L,) bool or int indices left out.
    Returns:
        A new grid (``grid`` itself when no cell changes).
    """
    means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    opac = np.asarray(opacities, dtype=np.float64).reshape(-1)
    if len(opac) != len(means):
        raise ValueError(f"{len(means)} means but {len(opac)} opacities")
    use = _without((opac >= min_opacity) & np.all(np.isfinite(means), axis=1), exclude)
    cov = None if covariances is None else np.asarray(covariances).reshape(-1, 3, 3)
    extra = np.zeros(grid.shape, dtype=bool)
    if use.any():
        mark_occupancy(extra, grid.origin[: grid.ndim], grid.voxel_size, means, use, z_band=grid.z_band,
                       covariances=cov, sigma_extent=sigma_extent, clip=False)
    if not (extra & ~grid.occupied).any():
        return grid
    v = grid.voxel_size
    reach = int(math.ceil(grid.inflation_radius / v)) + 1
    cells = np.argwhere(extra)
    lo = np.maximum(cells.min(axis=0) - reach, 0)
    hi = np.minimum(cells.max(axis=0) + reach + 1, grid.shape)
    win = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
    dist = ndimage.distance_transform_edt(~extra[win], sampling=v)
    blocked = grid.blocked.copy()
    blocked[win] |= dist <= grid.inflation_radius + 1e-9 * v
    out = OccupancyGrid(origin=grid.origin.copy(), voxel_size=v, occupied=grid.occupied | extra,
                        blocked=blocked, inflation_radius=grid.inflation_radius,
                        planar_height=grid.planar_height, z_band=grid.z_band, unmapped=grid.unmapped)
    _build_graph(out)
    return out


def _neighbour_offsets(ndim: int) -> list[tuple[int, ...]]:
    """Half of the 8 / 26 neighbour offsets (one of each +-pair)."""
    out = []
    for off in product((-1, 0, 1), repeat=ndim):
        if any(off) and next(v for v in off if v != 0) > 0:
            out.append(off)
    return out


def _shifted(arr: np.ndarray, off: tuple[int, ...]) -> np.ndarray:
    """View ``arr[c + off]`` over the cells ``c`` for which both c and c + off are inside."""
    return arr[tuple(slice(max(o, 0), arr.shape[a] + min(o, 0)) for a, o in enumerate(off))]


def _base(arr: np.ndarray, off: tuple[int, ...]) -> np.ndarray:
    """View ``arr[c]`` over the same cells as :func:`_shifted` (``c`` such that c + off inside)."""
    return arr[tuple(slice(max(-o, 0), arr.shape[a] + min(-o, 0)) for a, o in enumerate(off))]


def _build_graph(grid: OccupancyGrid) -> None:
    """Free-cell graph: edges between neighbouring free cells, no corner cutting."""
    free = ~grid.blocked
    shape = grid.shape
    n = grid.n_cells
    node_of_cell = np.full(n, -1, dtype=np.int64)
    cell_of_node = np.flatnonzero(free.ravel())
    node_of_cell[cell_of_node] = np.arange(len(cell_of_node))
    node_grid = node_of_cell.reshape(shape)
    rows, cols, weights = [], [], []
    for off in _neighbour_offsets(grid.ndim):
        ok = _base(free, off) & _shifted(free, off)
        # no corner cutting: every intermediate cell of the unit box spanned by the move is free
        nz = [a for a, o in enumerate(off) if o != 0]
        if len(nz) > 1:
            for sub in product((0, 1), repeat=len(nz)):
                if 0 < sum(sub) < len(nz):
                    mid = [0] * grid.ndim
                    for a, s in zip(nz, sub):
                        mid[a] = off[a] * s
                    # cell c + mid, over the cells c for which c + off is inside
                    sl = tuple(slice(max(-o, 0) + m, shape[a] + min(-o, 0) + m)
                               for a, (o, m) in enumerate(zip(off, mid)))
                    ok &= free[sl]
        a = _base(node_grid, off)[ok]
        b = _shifted(node_grid, off)[ok]
        rows += [a, b]
        cols += [b, a]
        w = grid.voxel_size * math.sqrt(sum(o * o for o in off))
        weights += [np.full(len(a), w), np.full(len(a), w)]
    m = len(cell_of_node)
    if rows:
        graph = csr_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(m, m))
    else:
        graph = csr_matrix((m, m))
    _, comp = connected_components(graph, directed=False)
    grid._node_of_cell = node_of_cell
    grid._cell_of_node = cell_of_node
    grid._graph = graph
    grid._component = comp


# ------------------------------------------------------------------------------ line of sight
def _segments_clear(blocked: np.ndarray, origin: np.ndarray, voxel: float,
                    a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vectorised exact voxel traversal (see :meth:`OccupancyGrid.segments_clear`)."""
    k, ndim = a.shape
    if k == 0:
        return np.zeros(0, dtype=bool)
    ga = (a - origin) / voxel  # grid coordinates (cell units)
    gb = (b - origin) / voxel
    ca = np.floor(ga).astype(np.int64)
    cb = np.floor(gb).astype(np.int64)
    counts = np.abs(cb - ca)                      # grid-line crossings per axis
    seg_ids, ts = [np.arange(k), np.arange(k)], [np.zeros(k), np.ones(k)]
    for ax in range(ndim):
        c = counts[:, ax]
        tot = int(c.sum())
        if tot == 0:
            continue
        sid = np.repeat(np.arange(k), c)
        j = np.arange(tot) - np.repeat(np.cumsum(c) - c, c)   # 0 .. c-1 within each segment
        step = np.sign(cb[sid, ax] - ca[sid, ax])
        line = np.where(step > 0, ca[sid, ax] + 1 + j, ca[sid, ax] - j)   # crossed grid line
        denom = gb[sid, ax] - ga[sid, ax]
        ts.append((line - ga[sid, ax]) / denom)
        seg_ids.append(sid)
    sid = np.concatenate(seg_ids)
    t = np.clip(np.concatenate(ts), 0.0, 1.0)
    order = np.lexsort((t, sid))
    sid, t = sid[order], t[order]
    same = sid[1:] == sid[:-1]
    s_mid = sid[:-1][same]
    t_mid = 0.5 * (t[1:] + t[:-1])[same]
    long_enough = (t[1:] - t[:-1])[same] > 1e-9
    s_mid, t_mid = s_mid[long_enough], t_mid[long_enough]
    # the cell of each sub-interval's midpoint; a zero-length segment uses its own cell
    s_mid = np.concatenate([s_mid, np.arange(k)])
    t_mid = np.concatenate([t_mid, np.zeros(k)])
    pts = ga[s_mid] + t_mid[:, None] * (gb[s_mid] - ga[s_mid])
    cells = np.floor(pts).astype(np.int64)
    inside = np.all((cells >= 0) & (cells < np.asarray(blocked.shape)), axis=1)
    bad = ~inside
    cl = np.clip(cells, 0, np.asarray(blocked.shape) - 1)
    bad |= blocked[tuple(cl.T)]
    clear = np.ones(k, dtype=bool)
    clear[s_mid[bad]] = False
    return clear


def _shortcut(grid: OccupancyGrid, pts: np.ndarray, window: int = 48) -> np.ndarray:
    """Greedy line-of-sight shortcutting of a polyline ``(P, ndim)`` on the blocked grid
    (:func:`greedy_shortcut` with :meth:`OccupancyGrid.segments_clear`)."""
    return greedy_shortcut(pts, grid.segments_clear, window)


def greedy_shortcut(pts: np.ndarray, visible, window: int = 48) -> np.ndarray:
    """Greedy shortcutting of a polyline ``pts`` (P, D): from each anchor, jump to the farthest
    later vertex visible from it, ``visible(a (K, D), b (K, D)) -> (K,) bool`` deciding a batch
    of segments (searched in windows of ``window`` vertices, continuing while the window's last
    vertex is visible). A segment that is not visible even to the next vertex (e.g. a start
    inside the inflated zone) is kept. Returns the kept vertices (Q, D)."""
    p = len(pts)
    if p <= 2:
        return pts
    keep = [0]
    i = 0
    while i < p - 1:
        best = i + 1
        lo = i + 1
        while lo < p:
            hi = min(lo + window, p)
            js = np.arange(lo, hi)
            vis = visible(np.repeat(pts[i:i + 1], len(js), axis=0), pts[js])
            if vis.any():
                best = max(best, int(js[np.flatnonzero(vis)[-1]]))
            if not vis[-1]:
                break
            lo = hi
        keep.append(best)
        i = best
    return pts[keep]


def resample_polyline(path: np.ndarray, spacing: float) -> np.ndarray:
    """Insert points so consecutive points are at most ``spacing`` apart (vertices kept exactly).

    Args:
        path: (P, D) float, metres.
        spacing: maximum spacing, metres.
    Returns:
        (Q, D) float64 with Q >= P.
    """
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return path.copy()
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    n = np.maximum(np.ceil(seg / spacing - 1e-9).astype(np.int64), 1)
    sid = np.repeat(np.arange(len(seg)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    out = path[sid] + frac[:, None] * (path[sid + 1] - path[sid])
    return np.vstack([out, path[-1:]])


# ---------------------------------------------------------------------------------- queries
def _endpoint_candidates(grid: OccupancyGrid, xyz: np.ndarray, which: str,
                         occupied_radius: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Graph nodes an end point may connect to, with their straight-line distances (metres).

    A free end cell gives just itself. An end cell in the inflated zone gives the free cells
    within ``inflation_radius + 2 voxels`` that the straight line from the end point reaches
    without crossing an occupied cell. An occupied end cell raises unless ``occupied_radius``
    > 0 (the caller has judged the pose free, e.g. by the box check or footprint clearing):
    then occupied cells within that distance (metres) of the end point are ignored by the
    straight connection and the search reaches that much farther.
    """
    label = "START" if which == "start" else "GOAL"
    if not grid.contains(xyz):
        lo, hi = grid.origin[: grid.ndim], grid.upper
        raise GuessError(ResultCode[f"{label}_OUTSIDE_MAP"],
                         f"{which} {np.round(np.asarray(xyz)[: grid.ndim], 3).tolist()} is outside "
                         f"the map [{np.round(lo, 2).tolist()}, {np.round(hi, 2).tolist()}]")
    cell = grid.cell_of(xyz)
    occ_end = bool(grid.occupied[cell])
    if occ_end and occupied_radius <= 0:
        raise GuessError(ResultCode[f"{label}_OCCUPIED"], f"the {which} cell {cell} holds a Gaussian")
    flat = int(np.ravel_multi_index(cell, grid.shape))
    node = grid._node_of_cell[flat]
    p = np.asarray(xyz, dtype=np.float64).reshape(3)[: grid.ndim]
    if node >= 0:
        return np.array([node]), np.zeros(1)
    reach = grid.inflation_radius + (occupied_radius if occ_end else 0.0)
    r = int(math.ceil(reach / grid.voxel_size)) + 2
    lo = np.maximum(np.asarray(cell) - r, 0)
    hi = np.minimum(np.asarray(cell) + r + 1, grid.shape)
    sl = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
    sub = grid._node_of_cell.reshape(grid.shape)[sl]
    local = np.argwhere(sub >= 0)
    if len(local) == 0:
        raise GuessError(ResultCode.NO_VALID_PATH, f"no free cell near the {which} {np.round(p, 3).tolist()}")
    centres = grid.cell_centres(local + lo)
    # the straight connection must not pass through an occupied cell (e.g. a thin wall)
    occ, occ_lo = grid.occupied[sl], lo
    if occ_end:   # ... except those within occupied_radius of an end judged free by the caller
        near = np.linalg.norm(grid.cell_centres(np.argwhere(occ) + lo) - p, axis=1) <= occupied_radius
        occ = occ.copy()
        occ[tuple(np.argwhere(occ)[near].T)] = False
    ok = _segments_clear(occ, grid.origin[: grid.ndim] + occ_lo * grid.voxel_size, grid.voxel_size,
                         np.repeat(p[None], len(centres), axis=0), centres)
    if not ok.any():
        raise GuessError(ResultCode.NO_VALID_PATH, f"no free cell reachable in a straight line from the "
                         f"{which} {np.round(p, 3).tolist()}")
    nodes = sub[tuple(local[ok].T)]
    dist = np.linalg.norm(centres[ok] - p, axis=1)
    return nodes, dist


def plan_path(grid: OccupancyGrid, start_xyz: np.ndarray, goal_xyz: np.ndarray, *,
              occupied_radius: float = 0.0) -> np.ndarray:
    """Shortest collision-free polyline from start to goal on the occupancy grid.

    Args:
        grid: from :func:`build_occupancy`.
        start_xyz, goal_xyz: (3,) metres, map frame (z is ignored by the search in 2D).
        occupied_radius: metres; > 0 lets an end point lie in an occupied cell (the caller has
            judged the pose free with the box check): occupied cells within this distance of it
            are ignored by its straight connection to the graph.
    Returns:
        (P, 3) float64 polyline, metres, map frame, consecutive points at most ``voxel_size``
        apart; ``path[0]`` is exactly the start and ``path[-1]`` exactly the goal. In 2D the z of
        interior points is interpolated linearly (by arc length) between the start and goal z.
        Past the first / last segment the path never enters a blocked cell. An end point in the
        inflated zone (blocked but not occupied, e.g. the robot close to a wall) is joined by a
        straight segment to a nearby free cell; that segment avoids occupied cells only.
    Raises:
        GuessError: START_OUTSIDE_MAP, GOAL_OUTSIDE_MAP, START_OCCUPIED, GOAL_OCCUPIED, or
            NO_VALID_PATH (start and goal are not connected through free cells).
    """
    start = np.asarray(start_xyz, dtype=np.float64).reshape(3)
    goal = np.asarray(goal_xyz, dtype=np.float64).reshape(3)
    s_nodes, s_dist = _endpoint_candidates(grid, start, "start", occupied_radius)
    g_nodes, g_dist = _endpoint_candidates(grid, goal, "goal", occupied_radius)
    comp = grid._component
    common = np.intersect1d(comp[s_nodes], comp[g_nodes])
    if len(common) == 0:
        raise GuessError(ResultCode.NO_VALID_PATH, "start and goal are not connected through free cells")
    # the component whose nearest start and goal connections are closest overall
    best = min(common, key=lambda c: s_dist[comp[s_nodes] == c].min() + g_dist[comp[g_nodes] == c].min())
    sm, gm = comp[s_nodes] == best, comp[g_nodes] == best
    s_node = int(s_nodes[sm][np.argmin(s_dist[sm])])
    g_node = int(g_nodes[gm][np.argmin(g_dist[gm])])

    if s_node == g_node:
        nodes = [s_node]
    else:
        _, pred = dijkstra(grid._graph, directed=True, indices=s_node, return_predecessors=True)
        if pred[g_node] < 0:
            raise GuessError(ResultCode.NO_VALID_PATH, "start and goal are not connected through free cells")
        nodes = [g_node]
        while nodes[-1] != s_node:
            nodes.append(int(pred[nodes[-1]]))
        nodes.reverse()
    cells = np.array(np.unravel_index(grid._cell_of_node[np.asarray(nodes)], grid.shape)).T
    nd = grid.ndim
    pts = np.vstack([start[:nd], grid.cell_centres(cells), goal[:nd]])
    pts = _shortcut(grid, pts)
    # drop repeated points (start or goal coinciding with a cell centre); keep >= 2 points
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(pts, axis=0)) > 1e-12, axis=1)
    pts = pts[keep]
    if len(pts) == 1:
        pts = np.vstack([pts, pts])
    pts = resample_polyline(pts, grid.voxel_size)
    if nd == 2:
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        frac = s / s[-1] if s[-1] > 0 else np.zeros_like(s)
        z = start[2] + frac * (goal[2] - start[2])
        pts = np.column_stack([pts, z])
    pts[0] = start
    pts[-1] = goal
    return pts


# ------------------------------------------------------------------------------ path helpers
def path_length(path: np.ndarray) -> float:
    """Length of a polyline ``(P, D)`` in metres (0 for P < 2)."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def path_yaw(path: np.ndarray, start_yaw: float, goal_yaw: float, blend: float = 1.0, *,
             lookahead: float = 0.5, allow_reverse: bool = False) -> np.ndarray:
    """Yaw along a path: the travel direction, blended into the start and goal yaw.

    The heading at arc length s is the direction of the chord ``p(s + lookahead) - p(s -
    lookahead)`` (clamped to the path's ends), so it turns smoothly through polyline corners.
    It is unwrapped (continuous) and shifted by 2 pi k to start within pi of ``start_yaw``. Over
    the first ``blend`` metres the yaw moves from ``start_yaw`` into that heading, over the last
    ``blend`` metres from the heading into ``goal_yaw + 2 pi k`` (k chosen so the goal yaw is
    nearest the final heading), both with a C1 smoothstep; ``blend`` is reduced to half the path
    length on short paths.

    Args:
        path: (P, D) float, metres, map frame; only x, y are used.
        start_yaw, goal_yaw: radians.
        blend: metres.
        lookahead: half chord length of the heading estimate, metres.
        allow_reverse: also consider walking backwards (heading + pi) and use it if it needs
            less total rotation at the ends.
    Returns:
        (P,) float64 radians: ``yaw[0] == start_yaw`` exactly and ``yaw[-1] == goal_yaw + 2 pi k``.
    """
    path = np.asarray(path, dtype=np.float64)
    n = len(path)
    if n == 0:
        return np.zeros(0)
    xy = path[:, :2]
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1) if n > 1 else np.zeros(0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(s[-1])
    if n == 1 or total <= 1e-9:
        g = goal_yaw + 2 * math.pi * round((start_yaw - goal_yaw) / (2 * math.pi))
        out = np.linspace(start_yaw, g, n) if n > 1 else np.array([float(start_yaw)])
        out[0] = start_yaw
        return out
    # points at s -+ lookahead (np.interp clamps at the ends)
    d = min(lookahead, 0.5 * total)
    back = np.column_stack([np.interp(s - d, s, xy[:, 0]), np.interp(s - d, s, xy[:, 1])])
    fwd = np.column_stack([np.interp(s + d, s, xy[:, 0]), np.interp(s + d, s, xy[:, 1])])
    chord = fwd - back
    norm = np.linalg.norm(chord, axis=1)
    valid = norm > 1e-9
    heading = np.arctan2(chord[:, 1], chord[:, 0])
    if not valid.all():  # degenerate chords: take the nearest valid heading
        idx = np.flatnonzero(valid)
        nearest = idx[np.clip(np.searchsorted(idx, np.arange(n)), 0, len(idx) - 1)]
        heading = heading[nearest]
    heading = np.unwrap(heading)

    if allow_reverse:
        cost_fwd = abs(wrap(start_yaw - heading[0])) + abs(wrap(goal_yaw - heading[-1]))
        cost_rev = (abs(wrap(start_yaw - heading[0] - math.pi))
                    + abs(wrap(goal_yaw - heading[-1] - math.pi)))
        if cost_rev < cost_fwd:
            heading = heading + math.pi
    heading = heading + 2 * math.pi * round((start_yaw - heading[0]) / (2 * math.pi))
    goal_u = goal_yaw + 2 * math.pi * round((heading[-1] - goal_yaw) / (2 * math.pi))
    b = max(min(blend, 0.5 * total), 1e-9)
    w_start = 1.0 - _smoothstep(s / b)
    w_goal = _smoothstep((s - (total - b)) / b)
    yaw = heading + w_start * (start_yaw - heading) + w_goal * (goal_u - heading)
    yaw[0] = start_yaw
    yaw[-1] = goal_u
    return yaw
