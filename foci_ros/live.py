"""Live obstacle layer: what the LiDAR sees and the static map does not, as voxel Gaussians.

Each accepted scan (points in the map frame, the sensor origin, the scan time) updates a sparse
voxel layer of edge ``voxel_size``:

* **Evidence.** A point is obstacle evidence when it is within ``max_range`` of the sensor (and
  beyond ``min_range``), higher than ``ground_height`` above the ground under it and lower than
  ``max_height``, and the static map does not explain it: it is farther than ``static_distance``
  from every kept static Gaussian's ``sigma_extent`` ellipsoid (:class:`StaticExplainer`).
  Ground: the lower of the planning floor (map z = ``floor_z``, where a legged robot's planning
  height is measured from) and the lowest kept static Gaussian mean in the point's
  ``ground_cell`` column (the nearest mapped column where a column is empty). On mapped uneven
  terrain (a ramp or a pit below the floor, a KITTI-like map whose road is at z = -1.7) the band
  follows the terrain; unmapped terrain above the floor counts as an obstacle (conservative: the
  legs may not manage it). With a robot model and the scan's base pose, points inside the robot's
  own footprint (body box grown by ``self_margin``, from the ground up) are no evidence either,
  and voxels whose centre lies in that footprint are dropped (the robot stands there).
* **Hits.** Every evidence point adds 1 to its voxel's evidence (capped at ``max_hits``); a voxel
  is an obstacle from ``min_hits`` on, and stays one until its evidence falls to 0.
* **Free-space clearing.** A beam (sensor origin -> return, every return of the scan) passes
  through a voxel when it enters and leaves it at least one voxel before its return (the voxel of
  the return and its grazing neighbours are excluded). A voxel that no return of the scan hits
  loses one evidence per beam that passed through it; at 0 it is dropped. A voxel hit in the scan
  is not cleared by it (as OctoMap: occupied wins), so beams grazing past an obstacle's edge do
  not erode it. Exact ray/voxel slab tests of the beams whose direction can reach each voxel
  (:func:`beam_misses`): the cost grows with the layer, not with the scan's ranges.
* **Decay.** Voxels not hit for ``decay_time`` seconds are dropped.
* **Opened doors** (``remove_static``, off by default: +9-19 ms per scan measured). A kept static
  Gaussian whose own direction bin holds a beam that crosses its 1-sigma core and returns at
  least a voxel beyond it, in ``remove_scans`` scans since the last return near it (inside its
  ellipsoid widened by ``static_distance``), is reported removed; a return near it restores it.
  Points a removed Gaussian would explain still add no evidence (the explained grid keeps it), so
  a closing door comes back as static Gaussians, not as live voxels.
* **Export.** Obstacle voxels become Gaussians of opacity 1 (``shape = "cell"``: isotropic at
  the voxel centre with its ``sigma_extent`` sphere circumscribing the voxel; ``"points"``: mean
  and covariance of the voxel's points, std devs floored at ``min_sigma``).
  :meth:`LiveLayer.update` returns a :class:`LiveChanges` that lists the voxel ids that stopped
  being obstacles (``removed_ids``) and those that became one (``added_*``); a voxel whose
  Gaussian was refreshed (``"points"`` only) is in both: apply ``removed`` first.

Frames and units: map frame, metres, seconds. Voxel ids are int64 packings of the voxel's integer
coordinates ``floor(x / voxel_size)`` (21 bits per axis), stable for the layer's lifetime.

Speed: the per-point pass over the scan (:func:`classify_points`) and the clearing slab tests
(:func:`_misses_numpy`) run as Warp CPU kernels where Warp builds them (``backend = "auto"``),
else in numpy; the two give the same flags, counts and change reports (the tests hold them to it).
Measured on the 2-core CPU (``foci_ros.tools.bench_live``, ~29k-point scans, thread CPU time per
update): static scene ~2.5 ms with Warp (numpy ~5-7 ms); with ~200 live voxels ~5-9 ms.

Modules: this one holds the layer itself (:class:`LiveLayer`, its change report); the static
map's explained grid and ground are in :mod:`foci_ros.live_static`, the beams (direction bins,
clearing, the per-point pass) in :mod:`foci_ros.live_rays`, their Warp kernels in
:mod:`foci_ros.live_kernels`. The names above are re-exported here.

numpy + scipy, Warp optional (no ROS, no Open3D).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .config import LiveConfig
from .live_kernels import (_ALL_BINS, _classify_warp, _misses_warp, _seen_through_warp, _WarpBuffers,
                           warp_available)
from .live_rays import (EVIDENCE, IN_RANGE, SEEN_HIT, SEEN_THROUGH, _cell_bin_ranges, _misses_numpy,
                        _SortedBeams, _wanted_bins, beam_misses, beam_misses_reference, beam_misses_sampled,
                        classify_points, seen_through_numpy)
from .live_static import StaticExplainer, pack_keys, unpack_keys

__all__ = ["LiveLayer", "LiveChanges", "LiveGaussians", "StaticExplainer", "beam_misses",
           "beam_misses_reference", "beam_misses_sampled", "classify_points", "seen_through_numpy",
           "pack_keys", "unpack_keys", "warp_available"]

# ----------------------------------------------------------------------------- the layer
@dataclass
class LiveGaussians:
    """Obstacle voxels as Gaussians (map frame).

    Attributes:
        ids: (L,) int64 voxel ids, sorted.
        means: (L, 3) float32, metres.
        covariances: (L, 3, 3) float32, m^2.
        opacities: (L,) float32 (all 1).
    """

    ids: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    opacities: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


@dataclass
class LiveChanges:
    """What one :meth:`LiveLayer.update` (or :meth:`LiveLayer.clear`) changed.

    Attributes:
        stamp: scan time, seconds.
        accepted: the scan was inserted (False: rejected, the layer is unchanged; see reason).
        reason: "ok" or why the scan was not inserted.
        removed_ids: (R,) int64 voxel ids that are no longer obstacles (or whose Gaussian was
            refreshed: then also in added): apply first.
        added: the voxels that became obstacles (or were refreshed), as Gaussians.
        n_points: returns used (finite, beyond min_range).
        n_evidence: returns that were obstacle evidence.
        n_cleared: voxels dropped by beams passing through them.
        n_decayed: voxels dropped by decay.
        n_cells: voxels held after the update (evidence + obstacles); n_obstacles of them obstacles.
        unexplained_fraction: n_evidence / returns in range (the max_unexplained_fraction gate).
        static_removed, static_restored: (K,) int64 indices into the static map given to the
            layer: Gaussians seen through (``remove_static``) and, later, seen again.
        time_s: wall time of the update, seconds; timings: its parts, seconds: classify (the
            per-point pass: range, ground band, explained test, direction bins), clear (the beams
            through the voxels held before the scan), insert (hits), export (the change report).
    """

    stamp: float
    accepted: bool
    reason: str
    removed_ids: np.ndarray
    added: LiveGaussians
    n_points: int = 0
    n_evidence: int = 0
    n_cleared: int = 0
    n_decayed: int = 0
    n_cells: int = 0
    n_obstacles: int = 0
    unexplained_fraction: float = 0.0
    time_s: float = 0.0
    timings: dict = field(default_factory=dict)
    static_removed: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    static_restored: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def changed(self) -> bool:
        """Some voxel became, or stopped being, an obstacle (or a static Gaussian was removed or
        restored)."""
        return bool(len(self.removed_ids) or len(self.added) or len(self.static_removed)
                    or len(self.static_restored))


def _empty_gaussians() -> LiveGaussians:
    return LiveGaussians(np.zeros(0, np.int64), np.zeros((0, 3), np.float32),
                         np.zeros((0, 3, 3), np.float32), np.zeros(0, np.float32))


class LiveLayer:
    """The live obstacle layer over one static map (see the module doc).

    Args:
        static: the static map: an object with ``means (N, 3)``, ``covariances (N, 3, 3)`` and
            ``opacities (N,)`` (a GaussianScene), metres, map frame; or a prebuilt
            :class:`StaticExplainer`.
        config: the ``live.*`` parameters (validated here).
        sigma_extent: the clearance check's ellipsoid size in std devs (``check.sigma_extent``):
            the static map's ellipsoids for the explained test, and the size the ``cell``
            Gaussians are made for.
        min_opacity: static Gaussians fainter than this are not map (``check.min_opacity``).
        floor_z: the planning floor (map z of the ground a legged robot's planning height is
            measured from), metres.
        backend: "auto" (Warp CPU kernels where they build, else numpy), "warp" or "numpy".
        robot: the :class:`~foci_ros.robot.RobotModel` whose footprint ``update(base_pose=...)``
            removes from the evidence (None: no self filter).
    """

    _STAT_CAP = 64.0         # points remembered per voxel (older ones fade) for shape = points

    def __init__(self, static, config: LiveConfig | None = None, *, sigma_extent: float = 2.0,
                 min_opacity: float = 0.3, floor_z: float = 0.0, backend: str = "auto",
                 robot=None) -> None:
        self.config = config if config is not None else LiveConfig()
        self.config.validate()
        c = self.config
        if backend not in ("auto", "warp", "numpy"):
            raise ValueError(f"backend must be 'auto', 'warp' or 'numpy', got {backend!r}")
        self.backend, self.backend_note = "numpy", ""
        if backend != "numpy":
            ok, why = warp_available()
            if ok:
                self.backend = "warp"
            elif backend == "warp":
                raise RuntimeError(f"the Warp CPU kernels of the live layer do not build here: {why}")
            else:
                self.backend_note = f"numpy (Warp CPU kernels unavailable: {why})"
        self._buffers = _WarpBuffers() if self.backend == "warp" else None
        self._misses = _misses_warp if self.backend == "warp" else _misses_numpy
        self.sigma_extent = float(sigma_extent)
        if isinstance(static, StaticExplainer):
            self.static = static
        else:
            self.static = StaticExplainer(static.means, static.covariances, static.opacities,
                                          distance=c.static_distance, sigma_extent=sigma_extent,
                                          min_opacity=min_opacity, ground_cell=c.ground_cell,
                                          floor_z=floor_z)
        self._cell_sigma = 0.5 * math.sqrt(3.0) * c.voxel_size / self.sigma_extent
        self.robot = robot
        self.last_stamp: float | None = None
        if c.remove_static:
            cov = self.static.covariances
            eye = np.eye(3)
            self._st_means = np.ascontiguousarray(self.static.means)
            self._st_core = np.ascontiguousarray(np.linalg.inv(cov + eye * 1e-12))
            rho = max(c.static_distance, 1e-3) / self.sigma_extent
            self._st_near = np.ascontiguousarray(np.linalg.inv(cov + eye * rho ** 2))
        self._reset()

    def _reset(self) -> None:
        self.keys = np.zeros(0, np.int64)          # sorted voxel ids
        self.evidence = np.zeros(0, np.int64)
        self.last_hit = np.zeros(0)                # seconds
        self.first_seen = np.zeros(0)              # seconds: when it became an obstacle (nan: not yet)
        self.obstacle = np.zeros(0, dtype=bool)
        self._n = np.zeros(0)                      # shape = points: point statistics
        self._sum = np.zeros((0, 3))
        self._sq = np.zeros((0, 6))
        self._exp_mean = np.zeros((0, 3))          # shape = points: the exported Gaussian
        self._exp_cov = np.zeros((0, 3, 3))
        n_st = len(self.static.means) if self.config.remove_static else 0
        self._st_count = np.zeros(n_st, np.int32)  # remove_static: seen-through scans since a return
        self._st_removed = np.zeros(n_st, dtype=bool)

    # -- public API
    def size(self) -> int:
        """Obstacle voxels (exported Gaussians)."""
        return int(np.count_nonzero(self.obstacle))

    @property
    def n_cells(self) -> int:
        """Voxels held (evidence below min_hits included)."""
        return len(self.keys)

    def stats(self, now: float | None = None) -> dict:
        """Diagnostics: voxels, obstacles, and obstacle ages (seconds since each became one, at
        ``now``, default the last scan's time): min / median / max (0 without obstacles)."""
        now = self.last_stamp if now is None else float(now)
        ages = (now - self.first_seen[self.obstacle]) if (now is not None and self.size()) else np.zeros(0)
        return {"cells": self.n_cells, "obstacles": self.size(),
                "age_min_s": float(ages.min()) if len(ages) else 0.0,
                "age_median_s": float(np.median(ages)) if len(ages) else 0.0,
                "age_max_s": float(ages.max()) if len(ages) else 0.0,
                "static_tiles": int(self.static.n_tiles_built)}

    def obstacles(self) -> LiveGaussians:
        """Every obstacle voxel as a Gaussian, sorted by id."""
        return self._gaussians(np.flatnonzero(self.obstacle))

    def cloud(self) -> np.ndarray:
        """(L, 3) float32 obstacle Gaussian means (map frame, metres), for a PointCloud2."""
        return self.obstacles().means

    def clear(self, stamp: float | None = None) -> LiveChanges:
        """Drop every voxel (and restore every removed static Gaussian) and forget the last scan's
        time (after a time jump the next scan may be older); the change report lists what that
        changed."""
        removed = self.keys[self.obstacle].copy()
        restored = self.static.index[self._st_removed]
        self._reset()
        st = float(stamp) if stamp is not None else (self.last_stamp if self.last_stamp is not None else 0.0)
        self.last_stamp = None                  # any later scan is accepted (a time jump back)
        return LiveChanges(st, True, "cleared", removed, _empty_gaussians(), static_restored=restored)

    def removed_static(self) -> np.ndarray:
        """(K,) int64 indices into the static map of the Gaussians removed now (remove_static)."""
        return self.static.index[self._st_removed]

    def update(self, points: np.ndarray, origin: np.ndarray, stamp: float,
               base_pose: np.ndarray | None = None) -> LiveChanges:
        """Insert one accepted scan.

        Args:
            points: (P, 3) float, metres, map frame (non-finite rows are dropped).
            origin: (3,) sensor origin at the scan, metres, map frame.
            stamp: scan time, seconds (not older than the last update's).
            base_pose: (4,) [x, y, z, yaw] of the robot's base at the scan, metres / rad, map frame:
                with a ``robot``, evidence inside its footprint (``live.self_margin``) is dropped.

        Returns:
            The :class:`LiveChanges`. Raises ValueError (the layer unchanged) on bad input.
        """
        t_start = time.perf_counter()
        c = self.config
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3 or not np.issubdtype(pts.dtype, np.number):
            raise ValueError(f"points must be (P, 3), got shape {pts.shape}")
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise ValueError(f"origin must be 3 finite numbers, got {origin!r}")
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise ValueError(f"stamp must be finite, got {stamp}")
        if self.last_stamp is not None and stamp < self.last_stamp:
            raise ValueError(f"scan at {stamp:.3f} s is older than the last update ({self.last_stamp:.3f} s); "
                             "clear() the layer after a time jump")
        if base_pose is not None:
            base_pose = np.asarray(base_pose, dtype=np.float64).reshape(-1)
            if base_pose.shape != (4,) or not np.all(np.isfinite(base_pose)):
                raise ValueError(f"base_pose must be 4 finite numbers [x, y, z, yaw], got {base_pose!r}")
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        pts = np.ascontiguousarray(pts[:, :3], dtype=np.float32)
        v = c.voxel_size
        margin = v
        existing = unpack_keys(self.keys)
        ranges = _cell_bin_ranges(o, existing * v + 0.5 * v, 0.5 * math.sqrt(3.0) * v) if len(existing) else None
        if c.remove_static:
            wanted = _ALL_BINS
        else:
            wanted = _wanted_bins(ranges) if ranges is not None else None
        if self._buffers is not None:
            flags, bins = _classify_warp(pts, o, c, self.static, wanted, margin, self._buffers)
        else:
            flags, bins = classify_points(pts, o, c, self.static, wanted, margin)
        ev = pts[flags == EVIDENCE].astype(np.float64)
        if base_pose is not None and self.robot is not None and len(ev):
            ev = ev[~self._on_robot(ev, base_pose)]
        n_valid = int(np.count_nonzero(flags))
        n_range = int(np.count_nonzero(flags >= IN_RANGE))
        timings["classify"] = time.perf_counter() - t0
        frac = len(ev) / n_range if n_range else 0.0
        if frac > c.max_unexplained_fraction:
            self.last_stamp = stamp
            return LiveChanges(stamp, False, f"{100 * frac:.0f} % of the scan's points in range are not "
                               f"explained by the map (> live.max_unexplained_fraction "
                               f"{c.max_unexplained_fraction:g}): not inserted (localization error?)",
                               np.zeros(0, np.int64), _empty_gaussians(), n_points=n_valid,
                               n_evidence=len(ev), n_cells=self.n_cells, n_obstacles=self.size(),
                               unexplained_fraction=frac, time_s=time.perf_counter() - t_start,
                               timings=timings)
        was_obstacle_keys = self.keys[self.obstacle]
        # -- free-space clearing of the voxels held before this scan that no return hit
        t0 = time.perf_counter()
        hk, inv, hcount = np.unique(pack_keys(np.floor(ev / v).astype(np.int64)), return_inverse=True,
                                    return_counts=True)
        old_keys = self.keys
        old_misses = np.zeros(len(old_keys), np.int64)
        beams = _SortedBeams.of(pts, o, bins, margin) if c.remove_static else None
        if len(old_keys):
            idle = ~np.isin(old_keys, hk, assume_unique=True)
            if idle.any():
                rc, rf, rl = ranges
                keep = idle[rc]
                remap = np.cumsum(idle) - 1
                sub = (remap[rc[keep]], rf[keep], rl[keep])
                beams = beams if beams is not None else _SortedBeams.of(pts, o, bins, margin)
                old_misses[idle] = self._misses(o, existing[idle], v, sub, beams)
        timings["clear"] = time.perf_counter() - t0
        st_removed = st_restored = np.zeros(0, np.int64)
        if c.remove_static:
            t0 = time.perf_counter()
            st_removed, st_restored = self._static_step(o, beams, margin)
            timings["static"] = time.perf_counter() - t0
        # -- hits
        t0 = time.perf_counter()
        self._merge(hk, o, stamp)
        pos = np.searchsorted(self.keys, hk)
        present = (pos < len(self.keys)) & (self.keys[np.minimum(pos, len(self.keys) - 1)] == hk)
        hits = np.zeros(len(self.keys), np.int64)
        hits[pos[present]] = hcount[present]
        misses = np.zeros(len(self.keys), np.int64)
        if len(old_keys):
            misses[np.searchsorted(self.keys, old_keys)] = old_misses
        if c.shape == "points" and len(ev):
            self._accumulate(pos, present, inv, ev)
        timings["insert"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        e = np.minimum(self.evidence + hits - misses, c.max_hits)
        self.evidence = e
        hit = hits > 0
        self.last_hit[hit] = stamp
        cleared = (e <= 0) & ~hit
        if base_pose is not None and self.robot is not None and len(self.keys):
            # where the robot stands nothing else is: voxels inside its footprint (the self
            # filter's prism) are a person who walked on, or the blind zone's remains
            cleared |= self._on_robot((unpack_keys(self.keys) + 0.5) * v, base_pose)
        decayed = ~cleared & (stamp - self.last_hit > c.decay_time)
        newly = ~self.obstacle & (e >= c.min_hits)
        self.obstacle |= newly
        self.first_seen[newly] = stamp
        refreshed = self._refresh(hit) if c.shape == "points" else np.zeros(len(self.keys), dtype=bool)
        keep = ~(cleared | decayed)
        n_cleared, n_decayed = int(cleared.sum()), int(decayed.sum())
        self._select(keep)
        self.last_stamp = stamp
        now_keys = self.keys[self.obstacle]
        removed = np.setdiff1d(was_obstacle_keys, now_keys, assume_unique=True)
        refreshed = refreshed[keep] & self.obstacle
        if refreshed.any():
            removed = np.union1d(removed, np.intersect1d(self.keys[refreshed], was_obstacle_keys,
                                                         assume_unique=True))
        added_idx = np.flatnonzero(self.obstacle & (newly[keep] | refreshed))
        added = self._gaussians(added_idx)
        timings["export"] = time.perf_counter() - t0
        return LiveChanges(stamp, True, "ok", removed, added, n_points=n_valid, n_evidence=len(ev),
                           n_cleared=n_cleared, n_decayed=n_decayed, n_cells=self.n_cells,
                           n_obstacles=self.size(), unexplained_fraction=frac,
                           time_s=time.perf_counter() - t_start, timings=timings,
                           static_removed=st_removed, static_restored=st_restored)

    # -- internals
    def _on_robot(self, p: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """(K,) bool: points inside the robot's footprint prism at ``pose`` (self_margin)."""
        m = self.config.self_margin
        half = 0.5 * np.asarray(self.robot.box_size, dtype=np.float64)
        off = np.asarray(self.robot.box_offset, dtype=np.float64)
        c, s = math.cos(pose[3]), math.sin(pose[3])
        cx = pose[0] + c * off[0] - s * off[1]
        cy = pose[1] + s * off[0] + c * off[1]
        top = pose[2] + off[2] + half[2] + m
        rx, ry = p[:, 0] - cx, p[:, 1] - cy
        lx, ly = c * rx + s * ry, -s * rx + c * ry
        return (np.abs(lx) <= half[0] + m) & (np.abs(ly) <= half[1] + m) & (p[:, 2] <= top)

    def _static_step(self, o: np.ndarray, beams: "_SortedBeams", margin: float) -> tuple[np.ndarray, np.ndarray]:
        """remove_static: count the scans that saw through each static Gaussian since its last
        return; (removed now, restored now) as indices into the static map."""
        c = self.config
        args = (o, self._st_means, self._st_core, self._st_near, beams, margin, c.min_range, c.max_range,
                self.sigma_extent ** 2)
        seen = _seen_through_warp(*args, self._buffers) if self._buffers is not None else seen_through_numpy(*args)
        hit = seen == SEEN_HIT
        restored = self._st_removed & hit
        self._st_removed &= ~hit
        self._st_count[hit] = 0
        self._st_count[seen == SEEN_THROUGH] += 1
        newly = ~self._st_removed & (self._st_count >= c.remove_scans)
        self._st_removed |= newly
        return self.static.index[newly], self.static.index[restored]

    def _arrays(self) -> list[str]:
        return ["keys", "evidence", "last_hit", "first_seen", "obstacle", "_n", "_sum", "_sq",
                "_exp_mean", "_exp_cov"]

    def _select(self, idx: np.ndarray) -> None:
        for name in self._arrays():
            setattr(self, name, getattr(self, name)[idx])

    def _merge(self, hk: np.ndarray, origin: np.ndarray, stamp: float) -> None:
        """Add the voxels of ``hk`` (sorted unique ids) that the layer does not hold yet (at most
        up to max_cells, nearest to the sensor first)."""
        pos = np.searchsorted(self.keys, hk)
        known = (pos < len(self.keys)) & (self.keys[np.minimum(pos, max(len(self.keys) - 1, 0))] == hk) \
            if len(self.keys) else np.zeros(len(hk), dtype=bool)
        new = hk[~known]
        room = self.config.max_cells - len(self.keys)
        if len(new) > room:
            if room <= 0:
                return
            centres = (unpack_keys(new) + 0.5) * self.config.voxel_size
            near = np.argsort(np.linalg.norm(centres - origin, axis=1), kind="stable")[:room]
            new = np.sort(new[near])
        if len(new) == 0:
            return
        n = len(new)
        fresh = {"keys": new, "evidence": np.zeros(n, np.int64), "last_hit": np.full(n, stamp),
                 "first_seen": np.full(n, np.nan), "obstacle": np.zeros(n, dtype=bool),
                 "_n": np.zeros(n), "_sum": np.zeros((n, 3)), "_sq": np.zeros((n, 6)),
                 "_exp_mean": np.zeros((n, 3)), "_exp_cov": np.zeros((n, 3, 3))}
        order = np.argsort(np.concatenate([self.keys, new]), kind="stable")
        for name in self._arrays():
            setattr(self, name, np.concatenate([getattr(self, name), fresh[name]])[order])

    def _accumulate(self, pos: np.ndarray, present: np.ndarray, inv: np.ndarray, ev: np.ndarray) -> None:
        """shape = points: add the evidence points to their voxels' statistics."""
        ok = present[inv]
        cell = pos[inv][ok]
        p = ev[ok]
        m = len(self.keys)
        self._n += np.bincount(cell, minlength=m)
        for a in range(3):
            self._sum[:, a] += np.bincount(cell, p[:, a], minlength=m)
        for col, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            self._sq[:, col] += np.bincount(cell, p[:, a] * p[:, b], minlength=m)
        over = self._n > self._STAT_CAP
        if over.any():
            f = self._STAT_CAP / self._n[over]
            self._n[over] *= f
            self._sum[over] *= f[:, None]
            self._sq[over] *= f[:, None]

    def _moments(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """shape = points: (mean (K, 3), covariance (K, 3, 3)) of the voxels' points, floored."""
        n = np.maximum(self._n[idx], 1e-12)[:, None]
        mean = self._sum[idx] / n
        sq = self._sq[idx] / n
        cov = np.empty((len(idx), 3, 3))
        for col, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            cov[:, a, b] = cov[:, b, a] = sq[:, col] - mean[:, a] * mean[:, b]
        w, vec = np.linalg.eigh(cov)
        w = np.maximum(w, self.config.min_sigma ** 2)
        cov = np.einsum("kab,kb,kcb->kac", vec, w, vec)
        return mean, cov

    def _refresh(self, hit: np.ndarray) -> np.ndarray:
        """shape = points: export the Gaussians of obstacle voxels never exported, and refresh
        those hit in this scan whose export is stale (mean moved > voxel / 4, or the spread
        changed by > 25 %). Returns (K,) bool over the voxels: refreshed (not first exports)."""
        idx = np.flatnonzero(self.obstacle & hit)
        out = np.zeros(len(self.keys), dtype=bool)
        if len(idx) == 0:
            return out
        mean, cov = self._moments(idx)
        scale = np.sqrt(np.einsum("kii->k", cov))
        old = np.sqrt(np.einsum("kii->k", self._exp_cov[idx]))
        new = old == 0
        stale = new | (np.linalg.norm(mean - self._exp_mean[idx], axis=1) > 0.25 * self.config.voxel_size) \
            | (np.abs(scale - old) > 0.25 * np.maximum(old, 1e-12))
        upd = idx[stale]
        self._exp_mean[upd] = mean[stale]
        self._exp_cov[upd] = cov[stale]
        out[upd] = ~new[stale]
        return out

    def _gaussians(self, idx: np.ndarray) -> LiveGaussians:
        idx = np.asarray(idx, dtype=np.int64)
        v = self.config.voxel_size
        if self.config.shape == "points":
            mean, cov = self._exp_mean[idx], self._exp_cov[idx]
        else:
            mean = (unpack_keys(self.keys[idx]) + 0.5) * v
            cov = np.broadcast_to(np.eye(3) * self._cell_sigma ** 2, (len(idx), 3, 3))
        return LiveGaussians(self.keys[idx].copy(), mean.astype(np.float32),
                             np.ascontiguousarray(cov, dtype=np.float32), np.ones(len(idx), np.float32))
