"""The live world: the LiDAR's live obstacle layer feeding a planner's :class:`~foci_ros.world.World`,
and the executing trajectory re-checked after every change (ROS-free).

One :class:`LiveWorld` per World (a new map gets a new one). The planner node calls
:meth:`LiveWorld.on_scan` from its scan callback with every scan localization accepted; the
benchmark (``foci bench --live``) calls the same method from its simulated loop. What an update
does, in this order:

1. **Layer.** :meth:`foci_ros.live.LiveLayer.update` with the scan in the map frame, the sensor
   origin and the base pose (self filter); a time jump back (> :data:`TIME_JUMP_S`) clears the
   layer first, a slightly older scan is dropped.
2. **Re-check.** When the obstacles changed, the executing trajectory (registered with
   :meth:`set_executing` by whoever publishes it) is checked from now on against the live
   obstacles alone, with their own clearance checker (KD-tree, ~1 ms for 1200 poses and a few
   hundred voxels): the static scene did not change, and the trajectory passed the check against
   it when it was published. A collision sets :attr:`react` (an Event the replanning loop waits
   on) and is returned as a :class:`Collision`.
3. **World, staged.** The new obstacle set is staged for the World. The World's lock is held by
   a running plan (up to ``planning.time_budget``) or replan, and a scan must not wait for it, so
   the scan thread applies the staged set only when the lock is free at once
   (``acquire(blocking=False)``); otherwise the planning thread applies it before its next query
   (:meth:`apply_pending`, the follower does at the start of every step). A running query keeps
   the world it started with; what it produces passes :meth:`gate` (the live obstacles of now,
   staged ones included) before it is published, and a running tick replan is canceled through
   :attr:`react` when the new obstacles touch the executing trajectory.

Times are seconds on the caller's clock (the scan stamps'); poses map frame [x, y, z, yaw].
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .check import ClearanceChecker
from .config import FociConfig
from .live import LiveChanges, LiveGaussians, LiveLayer, StaticExplainer, _empty_gaussians, pack_keys, unpack_keys
from .world import World

__all__ = ["LiveWorld", "ScanUpdate", "Collision", "TIME_JUMP_S", "held_to"]

#: a scan this much older than the last one is a time jump (a restarted simulation, a looped
#: bag): the layer is cleared; a less old one is out of order and dropped, seconds
TIME_JUMP_S = 1.0
#: tiles of the explained grid built per slice by the background builder (~2-6 ms each)
_TILES_PER_SLICE = 8


@dataclass
class Collision:
    """The first sample of a trajectory that the live obstacles (or the world) collide with.

    Attributes:
        time: absolute time of the sample, seconds (caller's clock).
        pose: (4,) [x, y, z, yaw], map frame.
        clearance_m: the box clearance there, metres (<= check.min_clearance).
    """
    time: float
    pose: np.ndarray
    clearance_m: float


@dataclass
class ScanUpdate:
    """What one :meth:`LiveWorld.on_scan` did.

    Attributes:
        changes: the layer's change report (``accepted``, ``reason``, ``removed_ids``, ...).
        collision: the executing trajectory's first collision with the live obstacles (None: it
            is clear, nothing executes, or nothing changed).
        applied: the new obstacles went into the World now (False: staged, or no change).
        layer_time_s: the layer update; recheck_time_s: the re-check; world_time_s: the World
            update when applied here (0 when staged); seconds, wall.
    """
    changes: LiveChanges
    collision: Collision | None = None
    applied: bool = False
    layer_time_s: float = 0.0
    recheck_time_s: float = 0.0
    world_time_s: float = 0.0

    @property
    def time_s(self) -> float:
        """Layer update + re-check, seconds (the reaction's share before any replan)."""
        return self.layer_time_s + self.recheck_time_s


@dataclass
class _Executing:
    times: np.ndarray            # (S,) absolute seconds
    poses: np.ndarray            # (S, 4) densified
    label: str = ""
    min_clearance: float | None = None   # the clearance it was accepted with (None: check.min_clearance)


@dataclass
class _Counters:
    scans: int = 0
    accepted: int = 0
    rejected: int = 0
    changed: int = 0
    applied_by_scan: int = 0
    applied_by_planner: int = 0
    collisions: int = 0
    time_jumps: int = 0
    last_reason: str = "no scan yet"
    last_update_s: float = 0.0
    last_recheck_s: float = 0.0
    last_world_s: float = 0.0
    times: list = field(default_factory=list)   # recent layer + re-check seconds


class LiveWorld:
    """The live layer of one World, its staging into the World and the re-check (module doc).

    Args:
        world: the planner's world (static scene indices line up with the layer's map).
        config: ``live`` (the layer), ``check`` (ellipsoid size, opacity, min clearance) and
            ``robot`` are read.
        backend: the layer's kernels ("auto", "warp", "numpy").
        prepare: build the explained grid's tiles in a background thread, nearest to the last
            scan's origin first (else the first scans that reach a tile build it: 0.15-0.4 s on
            the first scan).
        name: the World layer's name.
        static: a prebuilt explained grid of ``world.scene`` (shared between layers of one map,
            as the benchmark's runs do), else one is built.

    Thread-safety: :meth:`on_scan`, :meth:`clear` and the queries may come from different
    threads (the scan callback, a clear service, the planning thread).
    """

    def __init__(self, world: World, config: FociConfig, *, backend: str = "auto", prepare: bool = True,
                 name: str = "live", static: StaticExplainer | None = None) -> None:
        self.world = world
        self.config = config
        self.name = name
        self.layer = LiveLayer(static if static is not None else world.scene, config.live,
                               sigma_extent=config.check.sigma_extent,
                               min_opacity=world.obstacle_opacity, floor_z=0.0, robot=world.robot,
                               backend=backend)
        self._lock = threading.RLock()             # the layer, the staged set, the executing
        #: set when an update finds the executing trajectory colliding (the replanning loop
        #: waits on it; whoever reacts clears it)
        self.react = threading.Event()
        self._pending: LiveGaussians | None = None
        self._obstacles: LiveGaussians = self.layer.obstacles()
        self._checker: ClearanceChecker | None = None
        self._executing: _Executing | None = None
        #: counts obstacle removals (a shorter way may have opened): the follower compares it
        self.removals = 0
        #: counts changes of the obstacle set
        self.changes = 0
        self.counters = _Counters()
        self._origin: np.ndarray | None = None
        self._closed = False
        self._builder: threading.Thread | None = None
        if prepare and self.layer.static.unbuilt_tiles():
            self._builder = threading.Thread(target=self._prepare_tiles, name="foci-live-tiles", daemon=True)
            self._builder.start()

    # ------------------------------------------------------------------ background tiles
    def _prepare_tiles(self) -> None:
        static = self.layer.static
        while not self._closed:
            with self._lock:
                left = static.prepare_step(_TILES_PER_SLICE, near=self._origin)
            if left == 0:
                return
            time.sleep(0.0)                          # let a waiting scan take the lock

    def close(self) -> None:
        """Stop the background tile builder (the layer stays usable)."""
        self._closed = True
        b = self._builder
        if b is not None and b is not threading.current_thread():
            b.join(timeout=5.0)

    @property
    def tiles_ready(self) -> bool:
        """Every tile of the explained grid is built."""
        return self.layer.static.unbuilt_tiles() == 0

    # ------------------------------------------------------------------ scans
    def on_scan(self, points: np.ndarray, origin: np.ndarray, stamp: float,
                base_pose: np.ndarray | None = None, now: float | None = None, apply: bool = True) -> ScanUpdate:
        """Insert one accepted scan; re-check, stage and (when the World is free) apply.

        Args:
            points: (P, 3) metres, map frame (the scan placed with the accepted pose).
            origin: (3,) sensor origin, map frame.
            stamp: scan time, seconds.
            base_pose: (4,) [x, y, z, yaw] of the base at the scan (the self filter), or None.
            now: the time from which the executing trajectory is re-checked (default: stamp).
            apply: False: stage only. For a caller on the planning thread (a simulation): the
                World's lock is reentrant, so a solve running on that thread would not keep the
                change out.
        Raises:
            ValueError: malformed input (the layer is unchanged).
        """
        c = self.counters
        t0 = time.perf_counter()
        with self._lock:
            self._origin = np.asarray(origin, dtype=np.float64).reshape(-1)[:3].copy()
            last = self.layer.last_stamp
            c.scans += 1
            if last is not None and stamp < last:
                if last - stamp <= TIME_JUMP_S:
                    c.rejected += 1
                    c.last_reason = f"scan {last - stamp:.3f} s older than the last one: dropped"
                    return ScanUpdate(LiveChanges(float(stamp), False, c.last_reason, np.zeros(0, np.int64),
                                                  _empty_gaussians()))
                c.time_jumps += 1
                self._note_change(self.layer.clear(stamp))
            ch = self.layer.update(points, origin, stamp, base_pose=base_pose)
            t_layer = time.perf_counter() - t0
            c.accepted += int(ch.accepted)
            c.rejected += int(not ch.accepted)
            c.last_reason = ch.reason
            collision = None
            t1 = time.perf_counter()
            if ch.changed:
                self._note_change(ch)
                collision = self._recheck(stamp if now is None else now)
            t_check = time.perf_counter() - t1
        up = ScanUpdate(ch, collision, layer_time_s=t_layer, recheck_time_s=t_check)
        c.last_update_s, c.last_recheck_s = t_layer, t_check
        c.times = (c.times + [up.time_s])[-50:]
        if collision is not None:
            c.collisions += 1
            self.react.set()
        if ch.changed and apply:
            t2 = time.perf_counter()
            up.applied = self.apply_pending(blocking=False)
            if up.applied:
                c.applied_by_scan += 1
                up.world_time_s = time.perf_counter() - t2
        return up

    def _note_change(self, ch: LiveChanges) -> None:
        """A new obstacle set (under the lock): stage it, rebuild the re-check's checker."""
        self._obstacles = self._with_shadows(self.layer.obstacles())
        self._pending = self._obstacles
        self._checker = self._make_checker(self._obstacles)
        self.changes += 1
        if len(ch.removed_ids):
            self.removals += 1

    def _with_shadows(self, g: LiveGaussians) -> LiveGaussians:
        """The obstacle voxels plus their shadows: the voxels up to ``live.shadow_depth`` behind
        each one, seen from the last scan's origin (horizontally), that the layer does not hold.
        A scan sees an obstacle's near faces only; its depth is unknown, and a plan that clips
        the unseen back corner of a box meets it a moment later (measured: 5-18 cm into boxes
        seen from 3-7 m). Shadow voxels have the id -1."""
        depth = self.config.live.shadow_depth
        o = self._origin
        if depth <= 0 or len(g) == 0 or o is None:
            return g
        v = self.config.live.voxel_size
        d = g.means[:, :2].astype(np.float64) - o[:2]
        dist = np.linalg.norm(d, axis=1)
        ok = dist > 1e-3
        u = np.zeros_like(d)
        u[ok] = d[ok] / dist[ok, None]
        steps = np.arange(1, int(round(depth / v)) + 1) * v
        cand = np.repeat(g.means[ok].astype(np.float64), len(steps), axis=0)
        cand[:, :2] += (u[ok][:, None, :] * steps[None, :, None]).reshape(-1, 2)
        keys = pack_keys(np.floor(cand / v).astype(np.int64))
        keys = np.setdiff1d(np.unique(keys), g.ids)
        if len(keys) == 0:
            return g
        means = ((unpack_keys(keys) + 0.5) * v).astype(np.float32)
        cov = np.broadcast_to(np.eye(3) * self.layer._cell_sigma ** 2, (len(keys), 3, 3))   # "cell" Gaussians
        return LiveGaussians(np.r_[g.ids, np.full(len(keys), -1, np.int64)], np.vstack([g.means, means]),
                             np.concatenate([g.covariances, cov]).astype(np.float32),
                             np.r_[g.opacities, np.ones(len(keys), np.float32)])

    def _make_checker(self, g: LiveGaussians) -> ClearanceChecker | None:
        if len(g) == 0:
            return None
        cc = self.config.check
        return ClearanceChecker(g, self.world.robot, sigma_extent=cc.sigma_extent,
                                min_opacity=self.world.obstacle_opacity,
                                min_clearance=self.world.checker.min_clearance,
                                search_margin=self.world.checker.min_clearance + 0.05, brute_force_max=16)

    def clear(self, stamp: float | None = None) -> int:
        """Drop every live obstacle (an operator's clear); returns how many there were. The World
        gets the empty layer now or before the next query."""
        with self._lock:
            n = self.layer.size()
            self._note_change(self.layer.clear(stamp))
        self.apply_pending(blocking=False)
        return n

    # ------------------------------------------------------------------ the World
    def apply_pending(self, blocking: bool = True) -> bool:
        """Put the staged obstacle set into the World (``blocking``: wait for the World's lock, as
        the planning thread does between queries; else only if it is free now). True when applied."""
        if self._pending is None:
            return False
        if not self.world.lock.acquire(blocking=blocking):
            return False
        try:
            with self._lock:
                g, self._pending = self._pending, None
            if g is None:
                return False
            t0 = time.perf_counter()
            self.world.set_layer(self.name, g.means, g.covariances, g.opacities)
            self.counters.last_world_s = time.perf_counter() - t0
            if blocking:
                self.counters.applied_by_planner += 1
            return True
        finally:
            self.world.lock.release()

    @property
    def pending(self) -> bool:
        """A staged obstacle set waits for the World."""
        return self._pending is not None

    # ------------------------------------------------------------------ trajectories
    def set_executing(self, times: np.ndarray | None, poses: np.ndarray | None = None,
                      label: str = "", min_clearance: float | None = None) -> None:
        """Register what the robot executes now: (S,) absolute times, (S, 4) poses, map frame
        (densified to ``check.sample_spacing`` here); None: nothing (an empty Path).
        ``min_clearance``: the clearance it was accepted with, metres (:func:`held_to`; a narrow
        plan's ``check.narrow_min_clearance``); the re-check holds it to that, not more."""
        if times is None or poses is None or len(times) == 0:
            with self._lock:
                self._executing = None
            return
        ex = _dense(np.asarray(times, dtype=np.float64), np.asarray(poses, dtype=np.float64),
                    self.config.check.sample_spacing, label)
        ex.min_clearance = min_clearance
        with self._lock:
            self._executing = ex

    def executing(self) -> tuple[np.ndarray, np.ndarray, str] | None:
        """(times (S,), poses (S, 4), label) of the registered trajectory, or None."""
        with self._lock:
            ex = self._executing
        return None if ex is None else (ex.times, ex.poses, ex.label)

    def collision(self, now: float) -> Collision | None:
        """The registered trajectory's first collision with the live obstacles from ``now`` on."""
        with self._lock:
            return self._recheck(now)

    def _recheck(self, now: float) -> Collision | None:
        ex, chk = self._executing, self._checker
        if ex is None or chk is None:
            return None
        return _first_collision(chk, ex.times, ex.poses, now, ex.min_clearance)

    def gate(self, times: np.ndarray, poses: np.ndarray, min_clearance: float | None = None) -> Collision | None:
        """The first collision of a trajectory about to be published ((S,) times, (S, 4) poses)
        with the live obstacles of now (staged ones included); None: it may be published.
        ``min_clearance``: the clearance the planner accepted it with (:func:`held_to`), metres;
        None: ``check.min_clearance``."""
        with self._lock:
            chk = self._checker
        if chk is None or len(times) == 0:
            return None
        ex = _dense(np.asarray(times, float), np.asarray(poses, float), self.config.check.sample_spacing, "")
        return _first_collision(chk, ex.times, ex.poses, -math.inf, min_clearance)

    # ------------------------------------------------------------------ what to show
    def obstacles(self) -> LiveGaussians:
        """The live obstacles now (voxel Gaussians, map frame; their shadows included, id -1)."""
        with self._lock:
            return self._obstacles

    def cloud(self) -> np.ndarray:
        """(L, 3) float32 obstacle means, map frame (the ``live_obstacles`` cloud)."""
        return self.obstacles().means

    def stats(self, now: float | None = None) -> dict:
        """Key/values for /diagnostics: the layer's size and ages, counters, last timings."""
        c = self.counters
        with self._lock:
            s = self.layer.stats(now)
        times = np.array(c.times) if c.times else np.zeros(1)
        return {"live_obstacles": s["obstacles"], "live_cells": s["cells"],
                "live_age_max_s": round(s["age_max_s"], 2), "live_age_median_s": round(s["age_median_s"], 2),
                "live_scans": c.scans, "live_scans_rejected": c.rejected, "live_last": c.last_reason,
                "live_update_ms": round(1e3 * float(np.median(times)), 2),
                "live_world_update_ms": round(1e3 * c.last_world_s, 2),
                "live_staged": self.pending, "live_collisions": c.collisions,
                "live_tiles_left": self.layer.static.unbuilt_tiles(), "live_backend": self.layer.backend}


def _dense(times: np.ndarray, poses: np.ndarray, spacing: float, label: str) -> _Executing:
    """Poses (S, 4) at times (S,) with linearly interpolated ones inserted so that neighbours are
    at most ``spacing`` metres and 3 degrees apart (:func:`foci_ros.check.densify`'s rule), the
    times interpolated with the same weights."""
    if len(times) < 2:
        return _Executing(times.copy(), poses.copy(), label)
    step = np.diff(poses, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(step[:, :3], axis=1) / spacing - 1e-9),
                   np.ceil(np.abs(step[:, 3]) / math.radians(3.0) - 1e-9))
    n = np.maximum(n.astype(np.int64), 1)
    seg = np.repeat(np.arange(len(step)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    out_p = np.vstack([poses[seg] + frac[:, None] * step[seg], poses[-1:]])
    out_t = np.r_[times[seg] + frac * np.diff(times)[seg], times[-1]]
    return _Executing(out_t, out_p, label)


def held_to(config, plan) -> float | None:
    """The clearance a published trajectory was accepted with, metres: a narrow plan's
    ``check.narrow_min_clearance`` (:attr:`PlanResult.narrow_ok`: the margin did not fit, the
    body does), else None (``check.min_clearance``). The live gate and re-check hold a
    trajectory to it: stricter, they refuse or re-plan every narrow way the planner finds."""
    return float(config.check.narrow_min_clearance) if getattr(plan, "narrow_ok", False) else None


def _first_collision(chk: ClearanceChecker, times: np.ndarray, poses: np.ndarray,
                     now: float, min_clearance: float | None = None) -> Collision | None:
    sel = np.flatnonzero(times >= now - 1e-9)
    if len(sel) == 0:
        return None
    rep = chk.check(poses[sel])
    thr = chk.min_clearance if min_clearance is None else min(float(min_clearance), chk.min_clearance)
    bad = np.flatnonzero(rep.clearances <= thr)
    if len(bad) == 0:
        return None
    k = int(sel[bad[0]])
    return Collision(float(times[k]), poses[k].copy(), float(rep.clearances[bad[0]]))
