"""The world a planner plans in: the static scene and named layers of extra Gaussians.

Three consumers read the world, and :class:`World` owns what each reads:

* the overlap cost (:attr:`World.cost`, what the optimiser evaluates): the static
  :class:`~foci_ros.collision.OverlapField` plus one small field over every layer Gaussian;
* the A* occupancy (:attr:`World.grid`, :meth:`World.guess_grid`): the static grid with the
  layers' cells added, and the grid without the Gaussians cleared from a start footprint;
* the independent check (:meth:`World.check`, :meth:`World.footprint`): the static
  :class:`~foci_ros.check.ClearanceChecker` plus one over the layer Gaussians, the smaller
  clearance of the two per sample.

The static structures are built once in the constructor. :meth:`World.set_layer` (and
:meth:`World.remove_layer`) change a layer without touching them:

* cost: the layer field is rebuilt over the layer Gaussians only (its cull grid covers just
  them); an evaluation is the sum of two kernel launches. Appending to the static cull grid
  instead would rewrite its whole cell list (and re-upload it) on every change;
* occupancy: :func:`foci_ros.guess.overlay_occupancy` marks the layer Gaussians' cells on a copy
  of the static grid and inflates them in a window around those cells (the blocked mask of a
  union is the union of the masks); the free-cell graph is rebuilt from the blocked mask (a CSR
  graph with global component labels has no cheaper correct edit);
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
from .collision import EvalStats, OverlapField
from .config import FociConfig
from .guess import OccupancyGrid, build_occupancy, overlay_occupancy
from .optimizer import position_dims
from .robot import RobotModel
from .splat import GaussianScene

__all__ = ["World", "LayeredCost"]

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


class LayeredCost:
    """The overlap cost of the static field plus an optional layer field (the interface of
    :class:`~foci_ros.collision.OverlapField` the optimiser uses: ``evaluate``, ``per_point``,
    ``stats``, ``device``)."""

    def __init__(self, static: OverlapField) -> None:
        self.static = static
        #: the field over the layer Gaussians (None: no layer Gaussian is an obstacle)
        self.layer: OverlapField | None = None
        self.stats = EvalStats()

    @property
    def device(self) -> str:
        return self.static.device

    def evaluate(self, points: np.ndarray, gradient: bool = True) -> tuple[float, np.ndarray | None]:
        """Cost of the robot at ``points`` (K, 4) [x, y, z, yaw] (map frame) and its (K, 4)
        gradient (None unless ``gradient``): the sum of both fields."""
        t0 = time.perf_counter()
        value, grad = self.static.evaluate(points, gradient)
        if self.layer is not None:
            v2, g2 = self.layer.evaluate(points, gradient)
            value += v2
            if gradient:
                grad = grad + g2
        self.stats.evaluations += 1
        self.stats.gradient_evaluations += int(gradient)
        self.stats.time_s += time.perf_counter() - t0
        return value, grad

    def per_point(self, points: np.ndarray) -> np.ndarray:
        """(K,) cost of each point separately."""
        out = self.static.per_point(points)
        if self.layer is not None:
            out = out + self.layer.per_point(points)
        return out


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
        #: the static Gaussians in the overlap cost (all but the terrain under a legged robot)
        self.field_mask = self._in_field(self.scene.means, covs, self.scene.opacities)
        fm = self.field_mask
        #: the static overlap field
        self.overlap = self._field(self.scene.means[fm], covs[fm], self.scene.opacities[fm])
        #: what the optimiser evaluates: the static field plus the layers'
        self.cost = LayeredCost(self.overlap)
        h = cfg.robot.planning_height
        z_lo = h + robot.box_offset[2] - robot.box_size[2] / 2
        z_hi = h + robot.box_offset[2] + robot.box_size[2] / 2
        self._extent = cfg.guess.occupancy == "extent"
        self._grid_kw = dict(
            voxel_size=cfg.guess.voxel_size,
            inflation_radius=robot.half_width + cfg.guess.inflation,
            min_opacity=self.obstacle_opacity,
            planar_height=h if cfg.robot.legged else None,
            z_band=(z_lo - 0.05, z_hi + 0.05) if cfg.robot.legged else None,
            max_cells=cfg.guess.max_cells, sigma_extent=cfg.check.sigma_extent,
            covariances=covs if self._extent else None,
            ground_radius=cfg.guess.ground_radius if cfg.robot.legged and cfg.guess.unmapped == "blocked" else None)
        #: the static A* occupancy grid
        self.static_grid = build_occupancy(self.scene.means, self.scene.opacities, **self._grid_kw)
        self._grid = self.static_grid
        #: the static scene's clearance checker (what :meth:`check` adds the layers to)
        self.checker = ClearanceChecker(self.scene, robot, sigma_extent=cfg.check.sigma_extent,
                                        min_opacity=self.obstacle_opacity,
                                        min_clearance=cfg.check.min_clearance)
        lo, hi = self.scene.bounds()
        #: (lo (3,), hi (3,)) metres, map frame: the static scene's bounding box (the map)
        self.bounds = (np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
        # layers: name -> (means (L, 3), covariances (L, 3, 3), opacities (L,)), float64
        self._layers: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._layer = _Gaussians(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0))
        self._layer_mask = np.zeros(0, dtype=bool)       # layer Gaussians in the layer field
        self._layer_checker: ClearanceChecker | None = None
        self._opacities = self.scene.opacities
        self._static_cleared: tuple = ((), self.static_grid)  # (static indices, grid without them)
        self._cleared_grid: tuple = (None, self.static_grid)  # ((version, indices), grid)
        #: seconds the constructor took; seconds the last layer change took
        self.setup_time_s = time.perf_counter() - t0
        self.update_time_s = 0.0

    # ------------------------------------------------------------------ construction helpers
    def _in_field(self, means: np.ndarray, covs: np.ndarray, opacities: np.ndarray) -> np.ndarray:
        """(N,) bool: the Gaussians that enter the overlap cost (obstacle opacity and, for a
        legged robot, a top above ``collision.step_height``: terrain it walks on is no cost)."""
        cfg = self.config
        mask = np.ones(len(means), dtype=bool)
        if cfg.robot.legged and cfg.collision.step_height >= 0:
            top = means[:, 2] + 3.0 * np.sqrt(np.maximum(covs[:, 2, 2], 0.0))
            mask = top >= cfg.collision.step_height
        return mask & (opacities >= self.obstacle_opacity)

    def _field(self, means: np.ndarray, covs: np.ndarray, opacities: np.ndarray) -> OverlapField:
        cc = self.config.collision
        return OverlapField(means, covs, self.robot, tolerance=cc.tolerance, device=cc.device,
                            measure=cc.measure, opacities=opacities)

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
        """The A* occupancy grid of the static scene and the layers."""
        return self._grid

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

    def check(self, poses: np.ndarray, ignore: np.ndarray | None = None,
              ignore_distance: float = 0.0) -> ClearanceReport:
        """:meth:`ClearanceChecker.check` against the static scene and every layer.

        Args:
            poses: (S, 4) [x, y, z, yaw] metres / rad, map frame, densely sampled.
            ignore: world indices of Gaussians ignored near ``poses[0]`` (footprint clearing).
            ignore_distance: metres, see :meth:`ClearanceChecker.check`.
        Returns:
            The report; ``worst_gaussian`` is a world index. The collision decision uses the
            static checker's ``min_clearance``.
        """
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
            return self._grid
        key = (self.version, tuple(cleared.tolist()))
        if self._cleared_grid[0] != key:
            st, ly = self._split(cleared)
            base = self.static_grid
            if len(st):
                skey = tuple(st.tolist())
                if self._static_cleared[0] != skey:
                    self._static_cleared = (skey, build_occupancy(self.scene.means, self.scene.opacities,
                                                                  exclude=st, **self._grid_kw))
                base = self._static_cleared[1]
            self._cleared_grid = (key, self._overlay(base, exclude=ly))
        return self._cleared_grid[1]

    def obstacles(self, cleared: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """The Gaussians the A* grid marks, static then layers (row = world index): (means (M, 3)
        float64 metres, covariances (M, 3, 3) m^2 or None with ``guess.occupancy: means``, use (M,)
        bool: at least ``obstacle_opacity`` and not in ``cleared`` (world indices)), map frame."""
        lay = self._layer
        means = np.vstack([self.scene.means, lay.means]).astype(np.float64)
        covs = np.concatenate([self.scene.covariances, lay.covariances]) if self._extent else None
        use = self.opacities >= self.obstacle_opacity
        if cleared is not None and len(cleared):
            use[np.asarray(cleared, dtype=np.int64)] = False
        return means, covs, use

    def set_cost_clearing(self, cleared: np.ndarray | None, n_near: int = 0) -> None:
        """Footprint clearing in the cost: the Gaussians ``cleared`` (world indices) do not count
        for the first ``n_near`` collision samples of every later evaluation (None: none)."""
        if cleared is None or len(cleared) == 0:
            self.overlap.set_cleared(None)
            if self.cost.layer is not None:
                self.cost.layer.set_cleared(None)
            return
        st, ly = self._split(cleared)
        for field, mask, idx in ((self.overlap, self.field_mask, st),
                                 (self.cost.layer, self._layer_mask, ly)):
            if field is None:
                continue
            pos = np.cumsum(mask) - 1              # index -> field index
            field.set_cleared(pos[idx[mask[idx]]], n_near)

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
        msg = f"start pose collides (box clearance {rep.min_clearance_m:.3f} m)"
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
        self._layer_mask = mask = self._in_field(lay.means, lay.covariances, lay.opacities)
        self.cost.layer = (self._field(lay.means[mask], lay.covariances[mask], lay.opacities[mask])
                           if mask.any() else None)
        cc = self.config.check
        checker = None
        if len(lay):
            checker = ClearanceChecker(lay, self.robot, sigma_extent=cc.sigma_extent,
                                       min_opacity=self.obstacle_opacity,
                                       min_clearance=self.checker.min_clearance)
        self._layer_checker = checker if checker is not None and checker.n_gaussians else None
        self._opacities = np.r_[self.scene.opacities, lay.opacities.astype(np.float32)]
        self._grid = self._overlay(self.static_grid)
        self.version += 1

    def _overlay(self, base: OccupancyGrid, exclude: np.ndarray | None = None) -> OccupancyGrid:
        """``base`` with the layer Gaussians (but ``exclude``, layer-local indices) added."""
        lay = self._layer
        if len(lay) == 0:
            return base
        return overlay_occupancy(base, lay.means, lay.opacities, min_opacity=self.obstacle_opacity,
                                 covariances=lay.covariances if self._extent else None,
                                 sigma_extent=self.config.check.sigma_extent,
                                 exclude=None if exclude is None or len(exclude) == 0 else exclude)
