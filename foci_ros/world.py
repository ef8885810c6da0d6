"""The world a planner plans in: the static scene and named layers of extra Gaussians.

Three consumers read the world, and :class:`World` owns what each reads:

* the overlap cost (:attr:`World.cost`, what the optimiser evaluates): the static
  :class:`~foci_ros.collision.OverlapField` plus one small field over every layer Gaussian;
* the A* occupancy (:attr:`World.grid`, :meth:`World.guess_grid`): the static grid with the
  layers' cells added, and the grid without the Gaussians cleared from a start footprint;
* the independent check (:meth:`World.check`, :meth:`World.footprint`): the static
  :class:`~foci_ros.check.ClearanceChecker` plus one over the layer Gaussians, the smaller
  clearance of the two per sample.

What counts as an obstacle is decided here once, the same for the three consumers: Gaussians
at least ``max(scene.min_opacity, check.min_opacity)`` opaque that are not terrain. For a legged
robot the terrain is the walkable surface (:mod:`foci_ros.terrain`: flat, up-facing Gaussians at
or below the ground, however large); the cost also leaves out what the legs step over
(``collision.step_height``) and what the robot's Gaussians, which stay at the planning height,
never reach within the cull tolerance; it merges the small opaque Gaussians of each
``collision.merge_size`` cube (:mod:`foci_ros.merge`) and grows the robot's Gaussians by the
margin the check asks for (``check.min_clearance``, :func:`padded_robot`). The check gathers
only the Gaussians that can come within its search margin of the body band.

The static structures are built once in the constructor. :meth:`World.set_layer` (and
:meth:`World.remove_layer`) change a layer without touching them:

* cost: the layer field is rebuilt over the layer Gaussians only (its cull grid covers just
  them); an evaluation is the sum of two kernel launches. Appending to the static cull grid
  instead would rewrite its whole cell list (and re-upload it) on every change;
* occupancy: :func:`foci_ros.guess.overlay_occupancy` marks the layer Gaussians' cells on a copy
  of the static grid and inflates them in a window around those cells (the blocked mask of a
  union is the union of the masks); the free-cell graph is rebuilt from the blocked mask (a CSR
  graph with global component labels has no cheaper correct edit); built on first use after a
  change (only full plans and cold replans read the grid: 15 ms per change in the hall);
* check: a second checker over the layer Gaussians (a KD-tree cannot take new points; a few
  hundred Gaussians are checked by brute force anyway).

Removing every layer gives back the static structures themselves (bit-identical results).

Gaussian indices (``worst_gaussian``, footprints, the ``cleared`` sets): ``0 .. N - 1`` are the
static scene's kept Gaussians (:attr:`World.scene`), then every layer's Gaussians in the order
the layers were first set, each in the order given. Layer indices change when an earlier layer
changes size; :attr:`World.version` counts changes (caches key on it).

Thread-safety: :attr:`World.lock` (reentrant) is held by every layer change and by the
planner and replanner for a whole query, so a change waits for the running query.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from .check import ClearanceChecker, ClearanceReport
from .collision import OverlapField
from .config import FociConfig
from .guess import OccupancyGrid, build_occupancy, overlay_occupancy
from .cost import LayeredCost, cost_gaussians, in_cost, padded_robot
from .merge import split_gaussians
from .optimizer import position_dims
from .robot import RobotModel
from .splat import GaussianScene
from .terrain import HeightMap, classify_terrain, ground_candidates, surface_height_map

__all__ = ["World", "LayeredCost", "CheckTimeout", "padded_robot"]

#: config groups whose values the world's structures are built from
STRUCTURE_GROUPS = ("scene", "robot", "collision", "guess", "check")


@dataclass
class _Gaussians:
    """Gaussians as the checker reads them: ``means`` (L, 3) metres, ``covariances`` (L, 3, 3)
    m^2, ``opacities`` (L,), map frame, float64."""
    means: np.ndarray
    covariances: np.ndarray
    opacities: np.ndarray

    def __len__(self) -> int:
        return len(self.means)


class CheckTimeout(RuntimeError):
    """A clearance check ran past its deadline before it reached a verdict."""


class World:
    """The static scene, its layers and every structure the planner reads from them.

    Args:
        scene: the static splat (map frame); Gaussians below ``scene.min_opacity`` are dropped.
        robot: the robot model (its Gaussians enter the cost, its box the check).
        config: ``scene``, ``robot``, ``collision``, ``guess`` and ``check`` are read here.
    Raises:
        ValueError: no Gaussian above ``scene.min_opacity``; GridTooLargeError (a ValueError)
            when the A* grid would be too large.
    """

    def __init__(self, scene: GaussianScene, robot: RobotModel, config: FociConfig) -> None:
        t0 = time.perf_counter()
        cfg = config
        self.config = config
        self.robot = robot
        self.lock = threading.RLock()
        #: counts layer changes (caches of derived data key on it)
        self.version = 0
        keep = scene.opacities >= cfg.scene.min_opacity
        #: the kept static Gaussians (indices 0 .. N - 1 of the world)
        self.scene = scene.subset(keep) if not np.all(keep) else scene
        if len(self.scene) == 0:
            raise ValueError("no Gaussians above scene.min_opacity")
        #: Gaussians fainter than this are no obstacles for the cost, the A* grid or the check
        self.obstacle_opacity = max(cfg.scene.min_opacity, cfg.check.min_opacity)
        covs = self.scene.covariances
        #: the margin the check asks for (``check.min_clearance``) and the cost's robot padding
        self.margin = cfg.check.min_clearance
        self.padding = self.margin if cfg.collision.robot_padding < 0 else cfg.collision.robot_padding
        #: the robot whose Gaussians the cost evaluates (the robot padded by ``padding``)
        self.cost_robot = padded_robot(robot, self.padding)
        h = cfg.robot.planning_height
        #: (z_lo, z_hi) metres: the body box's height band (legged robots; None otherwise)
        self.body_band = None
        if cfg.robot.legged:
            self.body_band = (h + robot.box_offset[2] - robot.box_size[2] / 2,
                              h + robot.box_offset[2] + robot.box_size[2] / 2)
        #: the walkable surface (legged robots with ``scene.terrain``; None otherwise)
        self.surface: HeightMap | None = None
        if cfg.robot.legged and cfg.scene.terrain:
            cand = ground_candidates(self.scene.means, covs, self.scene.opacities,
                                     min_opacity=self.obstacle_opacity, flatness=cfg.scene.terrain_flatness,
                                     max_tilt_deg=cfg.scene.terrain_max_tilt,
                                     max_offset=max(cfg.collision.step_height, 0.0))
            self.surface = surface_height_map(self.scene.means, cand, cell=cfg.scene.terrain_cell, min_count=5)
        #: (N,) bool: the static Gaussians that belong to the walkable surface (no obstacles)
        self.terrain_mask = self._terrain(self.scene.means, covs)
        #: (N,) metres: how far around its mean a terrain Gaussian is ground (its 1-sigma minor
        #: half-axis in x, y; 0 for every other Gaussian)
        self.ground_reach = np.zeros(len(self.scene.means))
        if self.terrain_mask.any():
            cxy = np.asarray(covs, dtype=np.float64)[self.terrain_mask][:, :2, :2]
            self.ground_reach[self.terrain_mask] = np.sqrt(np.maximum(np.linalg.eigvalsh(cxy)[:, 0], 1e-12))
        #: (N,) float32: the opacities the cost and the check see (terrain 0: never an obstacle)
        self.obstacle_opacities = np.where(self.terrain_mask, np.float32(0), self.scene.opacities)
        #: the static Gaussians in the overlap cost (all but the terrain under a legged robot)
        self.field_mask = self._in_field(self.scene.means, covs, self.obstacle_opacities)
        #: the static overlap field (small opaque Gaussians merged, see :mod:`foci_ros.merge`)
        self.overlap, self._field_members = self._static_field(covs)
        #: what the optimiser evaluates: the static field plus the layers'
        self.cost = LayeredCost(self.overlap)
        self._extent = cfg.guess.occupancy == "extent"
        band = self.body_band
        self._grid_kw = dict(
            voxel_size=cfg.guess.voxel_size,
            inflation_radius=robot.half_width + cfg.guess.inflation,
            min_opacity=self.obstacle_opacity,
            planar_height=h if cfg.robot.legged else None,
            z_band=(band[0] - 0.05, band[1] + 0.05) if band is not None else None,
            max_cells=cfg.guess.max_cells, sigma_extent=cfg.check.sigma_extent,
            covariances=covs if self._extent else None,
            ground_radius=cfg.guess.ground_radius if cfg.robot.legged and cfg.guess.unmapped == "blocked" else None,
            ground_reach=self.ground_reach)
        #: the static A* occupancy grid
        self._terrain_idx = np.flatnonzero(self.terrain_mask)
        self.static_grid = build_occupancy(self.scene.means, self.scene.opacities,
                                           exclude=self._terrain_idx if len(self._terrain_idx) else None,
                                           **self._grid_kw)
        self._grid = self.static_grid
        #: the smallest clearance of a :meth:`check` is exact below this (the checker's search
        #: margin); every per-pose clearance below :attr:`first_margin`
        self.search_margin = max(0.5, self.margin + 0.05)
        self.first_margin = min(self.margin + 0.1, self.search_margin)
        #: the static scene's clearance checker (what :meth:`check` adds the layers to): the
        #: Gaussians that can come within the search margin of the body
        self.checker = ClearanceChecker(self._checked(self.scene.means, covs, self.obstacle_opacities),
                                        robot, sigma_extent=cfg.check.sigma_extent,
                                        min_opacity=self.obstacle_opacity, min_clearance=self.margin,
                                        search_margin=self.search_margin)
        lo, hi = self.scene.bounds()
        #: (lo (3,), hi (3,)) metres, map frame: the static scene's bounding box (the map)
        self.bounds = (np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
        # layers: name -> (means (L, 3), covariances (L, 3, 3), opacities (L,)), float64
        self._layers: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._layer = _Gaussians(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0))
        self._layer_mask = np.zeros(0, dtype=bool)       # layer Gaussians in the layer field
        self._layer_obstacle = np.zeros(0)               # layer opacities as obstacles (terrain 0)
        self._layer_checker: ClearanceChecker | None = None
        self._opacities = self.scene.opacities
        self._static_cleared: tuple = ((), self.static_grid)  # (static indices, grid without them)
        self._cleared_grid: tuple = (None, self.static_grid)  # ((version, indices), grid)
        self._check_rates: list[float] = []            # seconds per pose of recent checks
        #: seconds the constructor took; seconds the last layer change took
        self.setup_time_s = time.perf_counter() - t0
        self.update_time_s = 0.0

    # ------------------------------------------------------------------ construction helpers
    def _terrain(self, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
        """(N,) bool: the Gaussians of the walkable surface (none without a surface)."""
        if self.surface is None:
            return np.zeros(len(means), dtype=bool)
        sc = self.config.scene
        return classify_terrain(means, covs, self.surface, flatness=sc.terrain_flatness,
                                max_tilt_deg=sc.terrain_max_tilt, tolerance=sc.terrain_tolerance,
                                body_bottom=self.body_band[0], sigma_extent=self.config.check.sigma_extent)

    def _checked(self, means: np.ndarray, covs: np.ndarray, opacities: np.ndarray) -> _Gaussians:
        """The Gaussians as the checker gets them: for a legged robot, those whose
        ``check.sigma_extent`` ellipsoid stays farther than the search margin below or above the
        body band get opacity 0 (their gap to the box exceeds the margin in z alone, so their
        clearance is above it: not a pair the checker needs to judge)."""
        opac = np.asarray(opacities, dtype=np.float64)
        band = self.body_band
        if band is not None and len(means):
            k = self.config.check.sigma_extent
            ext = k * np.sqrt(np.maximum(covs[:, 2, 2], 0.0))
            z = means[:, 2]
            far = (z + ext < band[0] - self.search_margin) | (z - ext > band[1] + self.search_margin)
            opac = np.where(far, 0.0, opac)
        return _Gaussians(means, covs, opac)

    def _in_field(self, means: np.ndarray, covs: np.ndarray, opacities: np.ndarray) -> np.ndarray:
        """(N,) bool: the Gaussians that enter the overlap cost (:func:`~foci_ros.cost.in_cost`;
        ``opacities`` are 0 for terrain)."""
        cfg = self.config
        return in_cost(means, covs, opacities, obstacle_opacity=self.obstacle_opacity,
                       legged=cfg.robot.legged, step_height=cfg.collision.step_height,
                       tolerance=cfg.collision.tolerance, planning_height=cfg.robot.planning_height,
                       robot=self.cost_robot)

    def _field(self, means: np.ndarray, covs: np.ndarray, opacities: np.ndarray,
               weights: np.ndarray | None = None) -> OverlapField:
        cc = self.config.collision
        return OverlapField(means, covs, self.cost_robot, tolerance=cc.tolerance, device=cc.device,
                            measure=cc.measure, opacities=opacities, weights=weights)

    def _static_field(self, covs: np.ndarray) -> tuple[OverlapField, tuple[np.ndarray, np.ndarray]]:
        """The static field and its members: (static indices (P,), field indices (P,)), the
        field Gaussians each static Gaussian went into (:func:`~foci_ros.cost.cost_gaussians`)."""
        cfg = self.config
        fm = np.flatnonzero(self.field_mask)
        m, c, o, w, (src, out) = cost_gaussians(
            self.scene.means[fm], covs[fm], self.scene.opacities[fm], measure=cfg.collision.measure,
            merge_size=cfg.collision.merge_size, merge_counts=cfg.collision.merge_counts,
            sigma_extent=cfg.check.sigma_extent, faint_below=cfg.check.footprint_max_opacity)
        #: the static field's own Gaussians (means (M, 3), covariances (M, 3, 3), opacities (M,),
        #: weights (M,) or None): what a brute-force reference of the cost sums over
        self.field_gaussians = (np.asarray(m), np.asarray(c), np.asarray(o), w)
        return self._field(m, c, o, w), (fm[src], out)

    def compatible(self, config: FociConfig) -> bool:
        """Whether ``config`` has the values this world was built from (its structure groups)."""
        return all(getattr(config, g) == getattr(self.config, g) for g in STRUCTURE_GROUPS)

    # ------------------------------------------------------------------ what the planner reads
    @property
    def n_static(self) -> int:
        """N, the static Gaussians (world indices 0 .. N - 1)."""
        return len(self.scene)

    @property
    def n_gaussians(self) -> int:
        """Static plus layer Gaussians."""
        return self.n_static + len(self._layer)

    @property
    def opacities(self) -> np.ndarray:
        """(n_gaussians,) float32 opacities by world index (the precision a scene stores)."""
        return self._opacities

    @property
    def grid(self) -> OccupancyGrid:
        """The A* occupancy grid of the static scene and the layers (the layers' overlay is
        built on first use after a change: only full plans and cold replans read it, and a
        live layer changes at the scan rate)."""
        grid = self._grid
        if grid is None:
            with self.lock:
                if self._grid is None:
                    self._grid = self._overlay(self.static_grid)
                grid = self._grid
        return grid

    @property
    def layer_sizes(self) -> dict[str, int]:
        """Gaussians per layer, in index order."""
        return {name: len(m) for name, (m, _, _) in self._layers.items()}

    def _split(self, idx: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """World indices -> (static indices, layer-local indices)."""
        if idx is None:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        n = self.n_static
        return idx[idx < n], idx[idx >= n] - n

    def check(self, poses: np.ndarray, ignore: np.ndarray | None = None, ignore_distance: float = 0.0, *,
              deadline: float | None = None) -> ClearanceReport:
        """:meth:`ClearanceChecker.check` against the static scene and every layer.

        The decision and every clearance below :attr:`first_margin` (``check.min_clearance``
        + 0.1 m) come from a check that only gathers the Gaussians within that margin (most of
        a dense capture's pairs are farther); a trajectory that keeps more than that margin is
        checked again with twice the margin, and so on up to :attr:`search_margin`, so the
        reported smallest clearance is exact below :attr:`search_margin` as with one check.

        Args:
            poses: (S, 4) [x, y, z, yaw] metres / rad, map frame, densely sampled.
            ignore: world indices of Gaussians ignored near ``poses[0]`` (footprint clearing).
            ignore_distance: metres, see :meth:`ClearanceChecker.check`.
            deadline: ``time.perf_counter()`` seconds; None = no limit.
        Returns:
            The report; ``worst_gaussian`` is a world index. The collision decision uses the
            static checker's ``min_clearance``. When the deadline passes after the decision, the
            smallest clearance is reported as the margin it is known to exceed.
        Raises:
            CheckTimeout: the deadline passed before the decision.
        """
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
        margin = self.first_margin
        t0 = time.perf_counter()
        with self.lock:
            while True:
                rep = self._check_within(poses, ignore, ignore_distance, margin, deadline)
                if rep.min_clearance_m < margin or margin >= self.search_margin:
                    break
                if deadline is not None and time.perf_counter() > deadline:
                    rep.min_clearance_m = margin
                    break
                margin = min(2.0 * margin, self.search_margin)
            if len(poses) >= 32:
                self._check_rates.append((time.perf_counter() - t0) / len(poses))
                del self._check_rates[:-16]
        return rep

    def check_time(self, n_poses: int) -> float:
        """Seconds a :meth:`check` of ``n_poses`` poses is expected to take here: the slowest
        per-pose time of the last 16 checks of at least 32 poses (1 ms per pose before any)."""
        rate = max(self._check_rates) if self._check_rates else 1e-3
        return rate * max(int(n_poses), 0)

    #: poses per checker call (bounds the work between two deadline tests)
    CHECK_CHUNK = 64

    def _check_within(self, poses: np.ndarray, ignore: np.ndarray | None, ignore_distance: float,
                      margin: float, deadline: float | None) -> ClearanceReport:
        """One check with search margin ``margin``, in chunks of poses (the leading run within
        ``ignore_distance`` of the start, where the footprint clearing applies, stays whole)."""
        n = len(poses)
        lead = n
        use_ignore = ignore is not None and len(ignore) > 0 and ignore_distance > 0
        if use_ignore and n:
            c = self.checker.box_centres(poses)
            far = np.flatnonzero(np.linalg.norm(c[:, :2] - c[0, :2], axis=1) > ignore_distance)
            lead = int(far[0]) if len(far) else n
        elif n:
            lead = min(n, self.CHECK_CHUNK)
        bounds = [0, lead] + list(range(lead + self.CHECK_CHUNK, n, self.CHECK_CHUNK)) + [n]
        bounds = sorted(set(b for b in bounds if 0 <= b <= n))
        parts = []
        saved = self.checker.search_margin
        try:
            self.checker.search_margin = margin
            for a, b in zip(bounds[:-1], bounds[1:]):
                if deadline is not None and time.perf_counter() > deadline:
                    raise CheckTimeout(f"the check of {n} poses did not finish in time ({a} done)")
                first = a == 0 and use_ignore
                parts.append((a, self._check_chunk(poses[a:b], ignore if first else None,
                                                   ignore_distance if first else 0.0)))
        finally:
            self.checker.search_margin = saved
        if not parts:
            return self._check_chunk(poses, None, 0.0)
        clear = np.concatenate([p.clearances for _, p in parts])
        off, worst = min(parts, key=lambda ap: ap[1].min_clearance_m)
        min_c = float(clear.min())
        return ClearanceReport(collision_free=bool(min_c > self.checker.min_clearance), min_clearance_m=min_c,
                               worst_sample=worst.worst_sample + off if worst.worst_sample >= 0 else -1,
                               worst_pose=worst.worst_pose, worst_gaussian=worst.worst_gaussian,
                               clearances=clear, n_samples=n, n_ignored=parts[0][1].n_ignored)

    def _check_chunk(self, poses: np.ndarray, ignore: np.ndarray | None,
                     ignore_distance: float) -> ClearanceReport:
        """The static and the layer checker on the same poses (the static one's search margin)."""
        lc = self._layer_checker
        if lc is None:
            return self.checker.check(poses, ignore, ignore_distance)
        st, ly = self._split(ignore)
        rep = self.checker.check(poses, st, ignore_distance)
        lc.min_clearance, lc.search_margin = self.checker.min_clearance, self.checker.search_margin
        lrep = lc.check(poses, ly, ignore_distance)
        clear = np.minimum(rep.clearances, lrep.clearances)
        min_c = float(clear.min()) if len(clear) else float("inf")
        worst = rep
        if lrep.min_clearance_m < rep.min_clearance_m:
            worst = lrep
            if lrep.worst_gaussian >= 0:
                worst = ClearanceReport(**{**lrep.__dict__, "worst_gaussian": lrep.worst_gaussian + self.n_static})
        return ClearanceReport(collision_free=bool(min_c > self.checker.min_clearance), min_clearance_m=min_c,
                               worst_sample=worst.worst_sample, worst_pose=worst.worst_pose,
                               worst_gaussian=worst.worst_gaussian, clearances=clear,
                               n_samples=rep.n_samples, n_ignored=rep.n_ignored + lrep.n_ignored)

    def static_clearances(self, poses: np.ndarray) -> np.ndarray:
        """(S,) box clearances at ``poses`` (S, 4) against the static scene alone, metres (the
        static part of :meth:`check`, ignoring nothing: it never changes, so a caller may keep it
        across layer changes)."""
        return self.checker.check(poses).clearances

    def layer_clearances(self, poses: np.ndarray) -> np.ndarray:
        """(S,) box clearances at ``poses`` (S, 4) against the layers alone, metres (+inf without
        layer Gaussians); ``min(static_clearances, layer_clearances)`` is :meth:`check`'s."""
        lc = self._layer_checker
        if lc is None:
            return np.full(len(poses), np.inf)
        lc.min_clearance, lc.search_margin = self.checker.min_clearance, self.checker.search_margin
        return lc.check(poses).clearances

    def footprint(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussians the box overlaps at ``pose`` (4,): (world indices (G,), clearances (G,)
        metres), deepest first (see :meth:`ClearanceChecker.footprint`)."""
        idx, clr = self.checker.footprint(pose)
        lc = self._layer_checker
        if lc is None:
            return idx, clr
        lc.min_clearance = self.checker.min_clearance
        lidx, lclr = lc.footprint(pose)
        idx, clr = np.r_[idx, lidx + self.n_static], np.r_[clr, lclr]
        order = np.argsort(clr, kind="stable")
        return idx[order], clr[order]

    def guess_grid(self, cleared: np.ndarray) -> OccupancyGrid:
        """The A* grid without the Gaussians ``cleared`` (world indices; cached for the last
        set): the start of a plan whose footprint was cleared must not be occupied by them."""
        cleared = np.asarray(cleared, dtype=np.int64).reshape(-1)
        if len(cleared) == 0:
            return self.grid
        key = (self.version, tuple(cleared.tolist()))
        if self._cleared_grid[0] != key:
            st, ly = self._split(cleared)
            base = self.static_grid
            if len(st):
                skey = tuple(st.tolist())
                if self._static_cleared[0] != skey:
                    self._static_cleared = (skey, build_occupancy(self.scene.means, self.scene.opacities,
                                                                  exclude=np.union1d(st, self._terrain_idx),
                                                                  **self._grid_kw))
                base = self._static_cleared[1]
            self._cleared_grid = (key, self._overlay(base, exclude=ly))
        return self._cleared_grid[1]

    def guess_grid_avoiding(self, cleared: np.ndarray, avoid: np.ndarray, radius: float) -> OccupancyGrid:
        """:meth:`guess_grid` with the Gaussians ``avoid`` (world indices) grown by ``radius``
        metres along each axis of their ``check.sigma_extent`` ellipsoid: a guess that keeps
        farther from what a trajectory came too close to (in a gap too narrow for the margin
        it takes another way)."""
        grid = self.guess_grid(cleared)
        idx = np.unique(np.asarray(avoid, dtype=np.int64).reshape(-1))
        if len(idx) == 0 or radius <= 0:
            return grid
        st, ly = self._split(idx)
        means = np.r_[self.scene.means[st].astype(np.float64), self._layer.means[ly]]
        covs = np.r_[self.scene.covariances[st].astype(np.float64), self._layer.covariances[ly]]
        k = self.config.check.sigma_extent
        ev, vec = np.linalg.eigh(covs)
        grown = (k * np.sqrt(np.maximum(ev, 0.0)) + radius) / k
        covs = np.einsum("nab,nb,ncb->nac", vec, grown ** 2, vec)
        return overlay_occupancy(grid, means, np.ones(len(means)), covariances=covs if self._extent else None,
                                 sigma_extent=k)

    def obstacles(self, cleared: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """The Gaussians the A* grid marks, static then layers (row = world index): (means (M, 3)
        float64 metres, covariances (M, 3, 3) m^2 or None with ``guess.occupancy: means``, use (M,)
        bool: at least ``obstacle_opacity``, not terrain and not in ``cleared`` (world indices)), map frame."""
        lay = self._layer
        means = np.vstack([self.scene.means, lay.means]).astype(np.float64)
        covs = np.concatenate([self.scene.covariances, lay.covariances]) if self._extent else None
        use = self.opacities >= self.obstacle_opacity
        use[self._terrain_idx] = False                      # the walkable surface is no obstacle
        if cleared is not None and len(cleared):
            use[np.asarray(cleared, dtype=np.int64)] = False
        return means, covs, use

    def ground(self) -> tuple[np.ndarray, np.ndarray]:
        """The mapped ground of the ``guess.unmapped`` test, static then layers (row = world
        index): (use (M,) bool: opaque enough, reach (M,) metres: the terrain's 1-sigma minor
        half-axis in x, y, 0 elsewhere) for :func:`foci_ros.guess.mapped_ground`."""
        reach = np.zeros(len(self.opacities))
        reach[:len(self.ground_reach)] = self.ground_reach
        return self.opacities >= self.obstacle_opacity, reach

    def set_cost_clearing(self, cleared: np.ndarray | None, n_near: int = 0) -> None:
        """Footprint clearing in the cost: the Gaussians ``cleared`` (world indices) do not count
        for the first ``n_near`` collision samples of every later evaluation (None: none)."""
        if cleared is None or len(cleared) == 0:
            self.overlap.set_cleared(None)
            if self.cost.layer is not None:
                self.cost.layer.set_cleared(None)
            return
        st, ly = self._split(cleared)
        src, out = self._field_members
        self.overlap.set_cleared(np.unique(out[np.isin(src, st)]), n_near)
        if self.cost.layer is not None:
            pos = np.cumsum(self._layer_mask) - 1      # layer index -> layer field index
            self.cost.layer.set_cleared(pos[ly[self._layer_mask[ly]]], n_near)

    def set_emphasis(self, indices: np.ndarray | None, weight: float = 0.0) -> None:
        """Weigh the Gaussians ``indices`` (world indices) ``weight`` times more in the cost, on
        top of their share in the static or layer field (None or empty: no emphasis). The planner
        emphasises the Gaussians a trajectory's check found too close, so the next attempt keeps
        away from exactly those: one thin needle next to a densely covered wall weighs as much in
        the check as the wall, far less in the cost. A peak-measure field (the integral measure
        has no weights)."""
        idx = np.unique(np.asarray(indices if indices is not None else [], dtype=np.int64).reshape(-1))
        if len(idx) == 0 or weight <= 0:
            self.cost.emphasis = None
            return
        st, ly = self._split(idx)
        means = np.r_[self.scene.means[st].astype(np.float64), self._layer.means[ly]]
        covs = np.r_[self.scene.covariances[st].astype(np.float64), self._layer.covariances[ly]]
        cc = self.config.collision
        if cc.merge_size > 0:
            means, covs, _ = split_gaussians(means, covs, cc.merge_size, self.config.check.sigma_extent)
        self.cost.emphasis = OverlapField(means, covs, self.cost_robot, tolerance=cc.tolerance, device=cc.device,
                                          measure="peak", weights=np.full(len(means), float(weight)))

    def offenders(self, poses: np.ndarray, clearances: np.ndarray, limit: float,
                  ignore: np.ndarray | None = None, every: int = 4) -> np.ndarray:
        """World indices of the Gaussians within ``limit`` metres of the box at the poses whose
        clearance is below ``limit`` (every ``every``-th of them, and the worst one), without
        ``ignore``: what a trajectory came too close to.

        Args:
            poses: (S, 4) the checked poses; clearances: (S,) their clearances, metres.
        """
        low = np.flatnonzero(np.asarray(clearances) < limit)
        if len(low) == 0:
            return np.zeros(0, dtype=np.int64)
        pick = np.union1d(low[::max(1, every)], [low[np.argmin(np.asarray(clearances)[low])]])
        saved = self.checker.min_clearance
        found = []
        try:
            self.checker.min_clearance = limit
            if self._layer_checker is not None:
                self._layer_checker.min_clearance = limit
            for i in pick:
                found.append(self.footprint(poses[i])[0])
        finally:
            self.checker.min_clearance = saved
            if self._layer_checker is not None:
                self._layer_checker.min_clearance = saved
        out = np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=np.int64)
        if ignore is not None and len(ignore):
            out = np.setdiff1d(out, ignore)
        return out

    # ------------------------------------------------------------------ free poses
    def start_footprint(self, start: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Footprint clearing at the start pose (4,), map frame.

        Returns (world indices of the cleared Gaussians, possibly empty; "") when the start is
        free or every Gaussian in its box is fainter than ``check.footprint_max_opacity``, else
        (None, the START_OCCUPIED message with the box clearance).
        """
        cc = self.config.check
        rep = self.check(start[None])
        if rep.collision_free:
            return np.zeros(0, dtype=np.int64), ""
        msg = f"start pose {np.round(start, 3).tolist()} collides (box clearance {rep.min_clearance_m:.3f} m)"
        idx, _ = self.footprint(start)
        if cc.footprint_distance <= 0 or len(idx) == 0:
            return None, msg
        opaque = int(np.count_nonzero(self.opacities[idx] >= cc.footprint_max_opacity))
        if opaque:
            return None, (f"{msg}: {opaque} of the {len(idx)} Gaussians in the footprint have "
                          f"opacity >= check.footprint_max_opacity = {cc.footprint_max_opacity}")
        return np.sort(idx), ""

    def free_goal(self, goal: np.ndarray, start: np.ndarray, cleared: np.ndarray,
                  radius: float) -> tuple[np.ndarray | None, float, str]:
        """The goal (4,) if its box is free, else the nearest free pose with the same yaw within
        ``radius`` metres (``goal.search_radius``; rings ``check.sample_spacing`` apart), inside
        the map: (pose, shift metres, ""); (None, 0, GOAL_OCCUPIED message with the clearance)
        when there is none. A goal near the start is judged with the start's footprint clearing
        ``cleared`` (world indices; the check of start -> goal)."""
        cfg = self.config
        if len(cleared):
            rep = self.check(np.vstack([start, goal]), ignore=cleared,
                             ignore_distance=cfg.check.footprint_distance)
            clr = float(rep.clearances[1])
        else:
            clr = self.check(goal[None]).min_clearance_m
        if clr > self.checker.min_clearance:
            return goal, 0.0, ""
        msg = f"goal pose collides (box clearance {clr:.3f} m)"
        step = min(cfg.check.sample_spacing, max(radius, 1e-9))
        cands, dist = [], []
        for r in np.arange(step, radius + 1e-9, step):
            n = max(8, int(math.ceil(2 * math.pi * r / step)))
            a = np.arange(n) * (2 * math.pi / n)
            ring = np.repeat(goal[None], n, axis=0)
            ring[:, 0] += r * np.cos(a)
            ring[:, 1] += r * np.sin(a)
            cands.append(ring)
            dist.append(np.full(n, r))
        if not cands:
            return None, 0.0, msg
        cands, dist = np.vstack(cands), np.concatenate(dist)
        inside = np.array([self.in_bounds(c) for c in cands])
        clr = self.check(cands).clearances if inside.any() else np.full(len(cands), -np.inf)
        ok = inside & (clr > self.checker.min_clearance)
        if not ok.any():
            return None, 0.0, f"{msg}; no free pose within goal.search_radius = {radius} m"
        best = np.flatnonzero(ok & (dist == dist[ok].min()))
        best = int(best[np.argmax(clr[best])])
        return cands[best], float(dist[best]), ""

    def in_bounds(self, xyz: np.ndarray, margin: float = 0.0) -> bool:
        """Whether a map-frame point (3,) lies inside the static scene's bounding box (x, y for
        legged robots) grown by ``margin`` metres."""
        lo, hi = self.bounds
        d = position_dims(self.config.robot.legged)
        return bool(np.all(xyz[d] >= lo[d] - margin) and np.all(xyz[d] <= hi[d] + margin))

    # ------------------------------------------------------------------ layers
    def set_layer(self, name: str, means: np.ndarray, covariances: np.ndarray,
                  opacities: np.ndarray) -> None:
        """Set (replace) layer ``name``: extra Gaussians the cost, the A* grid and the check see
        like the static ones (same opacity and step-height rules).

        Args:
            name: the layer's name (a new name is appended after the existing layers).
            means: (L, 3) metres, map frame. covariances: (L, 3, 3) m^2, symmetric positive
                semi-definite. opacities: (L,) in [0, 1]. L = 0 removes the layer.
        Raises:
            ValueError: malformed input (nothing changes).

        Only the layer structures are rebuilt (see the module doc); Gaussians outside the static
        grid's extent are not in the A* grid (the map ends there), but in the cost and check.
        """
        m = np.asarray(means, dtype=np.float64)
        c = np.asarray(covariances, dtype=np.float64)
        o = np.asarray(opacities, dtype=np.float64)
        if m.ndim != 2 or m.shape[1] != 3:
            raise ValueError(f"layer '{name}': means must be (L, 3), got {m.shape}")
        n = len(m)
        if c.shape != (n, 3, 3) or o.shape != (n,):
            raise ValueError(f"layer '{name}': {n} means need covariances (L, 3, 3) and opacities (L,), "
                             f"got {c.shape} and {o.shape}")
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(c)) and np.all(np.isfinite(o))):
            raise ValueError(f"layer '{name}': non-finite values")
        if np.any((o < 0) | (o > 1)):
            raise ValueError(f"layer '{name}': opacities outside [0, 1]")
        if n:
            scale = np.abs(c).max(axis=(1, 2)) + 1e-300
            if np.any(np.abs(c - c.transpose(0, 2, 1)).max(axis=(1, 2)) > 1e-9 * scale):
                raise ValueError(f"layer '{name}': covariances are not symmetric")
            if np.any(np.linalg.eigvalsh(c)[:, 0] < -1e-9 * scale):
                raise ValueError(f"layer '{name}': covariances are not positive semi-definite")
        with self.lock:
            t0 = time.perf_counter()
            if n:
                self._layers[name] = (m.copy(), c.copy(), o.copy())
            elif self._layers.pop(name, None) is None:
                return
            self._rebuild_layers()
            self.update_time_s = time.perf_counter() - t0

    def remove_layer(self, name: str) -> bool:
        """Remove layer ``name``; False when there is none."""
        with self.lock:
            if name not in self._layers:
                return False
            t0 = time.perf_counter()
            del self._layers[name]
            self._rebuild_layers()
            self.update_time_s = time.perf_counter() - t0
            return True

    def _rebuild_layers(self) -> None:
        """Rebuild the layer structures from ``_layers`` (the static ones stay as they are)."""
        parts = list(self._layers.values())
        if parts:
            lay = _Gaussians(np.vstack([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                             np.concatenate([p[2] for p in parts]))
        else:
            lay = _Gaussians(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0))
        self._layer = lay
        # what the A* grid and the check see of the layer (terrain: opacity 0)
        self._layer_obstacle = np.where(self._terrain(lay.means, lay.covariances), 0.0, lay.opacities)
        self._layer_mask = mask = self._in_field(lay.means, lay.covariances, self._layer_obstacle)
        self.cost.layer = (self._field(lay.means[mask], lay.covariances[mask], lay.opacities[mask])
                           if mask.any() else None)
        cc = self.config.check
        checker = None
        if len(lay):
            # KD-tree buckets from 16 Gaussians on: brute force over a few hundred live voxels
            # cost 48 ms for a 1200-pose check, the tree 1 ms (measured, hall)
            checker = ClearanceChecker(self._checked(lay.means, lay.covariances, self._layer_obstacle),
                                       self.robot, sigma_extent=cc.sigma_extent,
                                       min_opacity=self.obstacle_opacity,
                                       min_clearance=self.checker.min_clearance,
                                       search_margin=self.search_margin, brute_force_max=16)
        self._layer_checker = checker if checker is not None and checker.n_gaussians else None
        self._opacities = np.r_[self.scene.opacities, lay.opacities.astype(np.float32)]
        self._grid = None if len(lay) else self.static_grid     # the overlay: on first use (grid)
        self.version += 1

    def _overlay(self, base: OccupancyGrid, exclude: np.ndarray | None = None) -> OccupancyGrid:
        """``base`` with the layer Gaussians (but ``exclude``, layer-local indices) added."""
        lay = self._layer
        if len(lay) == 0:
            return base
        ex = np.flatnonzero(self._layer_obstacle < self.obstacle_opacity)  # faint or terrain
        if exclude is not None and len(exclude):
            ex = np.union1d(ex, np.asarray(exclude, dtype=np.int64))
        return overlay_occupancy(base, lay.means, lay.opacities, min_opacity=self.obstacle_opacity,
                                 covariances=lay.covariances if self._extent else None,
                                 sigma_extent=self.config.check.sigma_extent,
                                 exclude=ex if len(ex) else None)
