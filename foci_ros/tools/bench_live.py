"""Benchmark of the live obstacle layer alone (:class:`foci_ros.live.LiveLayer`), per built-in scene.

Simulated LiDAR (32 beams x 900 columns, ~29k returns per scan, 0.2 m above the base, 1 cm range
noise), the robot moving 0.1 m and 2 degrees per scan (10 Hz, 1 m/s) along the localization
benchmark's drive, true poses (the layer's own error, not the localizer's). Two runs per scene:

* ``static``: the scene alone. ``false_obstacle_fraction`` = scan points of the static scene that
  fall in an obstacle voxel after their scan's update, over all points of the run.
* ``obstacles``: a 0.4 x 0.6 x 1.2 m box appearing 3.5 m ahead at t = 0.3 s, a person-sized
  cylinder (r 0.25 m, 1.7 m) crossing the drive 2.5 m ahead at 1 m/s (on the line at t = 1.0 s),
  and a box 1.6 m ahead and 1.2 m aside that disappears at t = 1.0 s (positions re-drawn until
  they are clear of the scene). ``detect_scans``: scans from the first that holds the appearing
  box's points to the first whose layer holds >= 5 of its voxels; ``clear_scans``: scans after the
  vanishing box is gone until at most 10 % of its voxels in the sensor's vertical field of view
  are left (``vanished_cells_left``: those at the end; voxels out of view, the blind zone close to
  the robot, are kept until they decay, as a box there must be); ``stale_cells_max``: obstacle
  voxels more than one voxel diagonal from every present obstacle (a moving person's trail, a
  vanished box's remains, false obstacles), the most over the run, ``stale_body_cells_max`` those
  at heights the robot's body box can meet.

Reported per run: median / p90 wall time of ``update`` and median thread CPU time (less sensitive
to other load on the machine than wall time), the parts (filter, explain, insert, clear, export),
the first scan's time (lazy tiles of the explained grid) and ``prepare`` (all tiles at once).

Method studies on one scene (``--studies``): free-space clearing by exact binned slab tests
(the layer's), by sampling every beam at half a voxel, and by brute force, for one scan against the
layer's voxels; the explained test by the tiled grid vs a KD-tree of the means (distance to the
nearest mean); and the obstacle Gaussian shape (``cell`` vs ``points``): the robot box at poses
between the sensor and the box that the live Gaussians' clearance check passes, with their true
clearance to the box (negative = the check let it collide) and the margin the shape adds.

Real scans (``--kitti DIR``, default ``../shared/data/real/kitti`` when it exists): the layer on
the four KITTI scans over a map made of scan 000000 (:func:`run_kitti_layer`).

Usage::

    .venv/bin/python -m foci_ros.tools.bench_live [--scenes corridor pillars hall] [--scans 20]
        [--quick] [--lazy] [--studies] [--kitti DIR|none] [--json out.json]

:func:`run_live_layer` is the entry point for ``foci bench --live``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from .. import scenes
from ..check import ClearanceChecker
from ..config import LiveConfig
from ..live import LiveLayer, beam_misses, beam_misses_reference, beam_misses_sampled, pack_keys, unpack_keys
from ..robot import anymal
from .bench_machine import cpu_model
from .live_sim import LiveLidar, box, obstacle_clearance, person

#: the real KITTI scans, relative to the repository root (read-only shared data)
KITTI_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "kitti"

STEP_M, STEP_YAW = 0.1, math.radians(2.0)
#: heights that the robot's body box (0.40-0.70 m) can meet through a cell's 2-sigma sphere (0.087 m)
BODY_BAND = (0.40 - 0.09, 0.70 + 0.09)
#: the simulated LiDAR's vertical half field of view, degrees
FOV_DEG = 15.0


def drive(name: str, start: np.ndarray, n: int) -> list[np.ndarray]:
    """Base poses (x, y, z, yaw), one per scan (10 Hz, 1 m/s): the localization benchmark's
    drive (the corridor's in its left half-room), at 0.1 m per scan."""
    if name == "corridor":
        x, y, yaw = -3.2, -1.6, 0.35
    else:
        x, y, yaw = float(start[0]), float(start[1]), float(start[3])
    out = []
    for _ in range(n):
        out.append(np.array([x, y, scenes.PLANNING_HEIGHT, yaw]))
        x, y, yaw = x + STEP_M * math.cos(yaw), y + STEP_M * math.sin(yaw), yaw + STEP_YAW
    return out


def _clear_of_scene(means: np.ndarray, xy: np.ndarray, radius: float) -> bool:
    d = np.linalg.norm(means[:, :2] - xy, axis=1)
    return bool(d[means[:, 2] > 0.1].min() > radius) if len(means) else True


def scenario(built, poses: list[np.ndarray], seed: int = 0) -> tuple[list, dict]:
    """The obstacles of the ``obstacles`` run (see the module doc) and their roles."""
    rng = np.random.default_rng(seed)
    p0 = poses[0]
    h = np.array([math.cos(p0[3]), math.sin(p0[3])])
    n = np.array([-h[1], h[0]])
    means = built.scene.means
    jit = 0.0
    for _ in range(50):
        a = p0[:2] + h * (3.5 + jit) + n * rng.uniform(-0.2, 0.2)
        v = p0[:2] + h * (1.6 + jit) + n * (1.2 + rng.uniform(-0.1, 0.1))
        c = p0[:2] + h * (2.5 + jit)
        if _clear_of_scene(means, a, 0.6) and _clear_of_scene(means, v, 0.6) and _clear_of_scene(means, c, 0.4):
            break
        jit = rng.uniform(-0.8, 0.3)
    yaw = float(p0[3])
    appear = box(a, yaw=yaw, t_on=0.3)
    vanish = box(v, yaw=yaw, t_off=1.0)
    walker = person(c - n * 1.0, velocity=tuple(n * 1.0), t_ref=0.0)  # on the line at t = 1.0 s
    return [appear, walker, vanish], {"appear": 0, "person": 1, "vanish": 2}


def _near_surface(cells: np.ndarray, ob, t: float, tol: float) -> np.ndarray:
    """(L,) bool: cell centres within ``tol`` of the obstacle (inside counts) at time t."""
    if not ob.present(t) or len(cells) == 0:
        return np.zeros(len(cells), dtype=bool)
    c = ob.centre_xy(t)
    z = np.clip(cells[:, 2], ob.base_z, ob.base_z + ob.height) - cells[:, 2]
    if ob.kind == "cylinder":
        dxy = np.maximum(np.linalg.norm(cells[:, :2] - c, axis=1) - ob.radius, 0.0)
    else:
        cy, sy = math.cos(ob.yaw), math.sin(ob.yaw)
        rel = cells[:, :2] - c
        lx, ly = cy * rel[:, 0] + sy * rel[:, 1], -sy * rel[:, 0] + cy * rel[:, 1]
        dxy = np.hypot(np.maximum(np.abs(lx) - ob.size[0] / 2, 0), np.maximum(np.abs(ly) - ob.size[1] / 2, 0))
    return np.hypot(dxy, z) <= tol


def _timed_update(layer: LiveLayer, pts: np.ndarray, o: np.ndarray, t: float):
    w0, c0 = time.perf_counter(), time.thread_time()
    ch = layer.update(pts, o, t)
    return ch, time.perf_counter() - w0, time.thread_time() - c0


def _summary(wall: list[float], cpu: list[float], parts: list[dict]) -> dict:
    w = np.array(wall[1:] or wall) * 1e3      # the first scan builds tiles: reported apart
    c = np.array(cpu[1:] or cpu) * 1e3
    keys = parts[0].keys() if parts else []
    return {"update_median_ms": float(np.median(w)), "update_p90_ms": float(np.percentile(w, 90)),
            "update_max_ms": float(w.max()), "update_cpu_median_ms": float(np.median(c)),
            "first_scan_ms": float(wall[0] * 1e3),
            "parts_median_ms": {k: float(np.median([p[k] for p in parts[1:] or parts]) * 1e3) for k in keys}}


def run_scene(name: str, n_scans: int = 20, config: LiveConfig | None = None, seed: int = 0,
              built=None, prepared: bool = True) -> list[dict]:
    """The ``static`` and ``obstacles`` runs of one scene: two JSON records (``prepared``: the
    explained grid's tiles built before the first scan, as the node does at map load)."""
    cfg = config or LiveConfig()
    built = built or scenes.build(name)
    sim = LiveLidar(built.mesh_vertices, built.mesh_triangles)
    poses = drive(name, built.start, n_scans)
    rows = []
    t0 = time.perf_counter()
    shared = LiveLayer(built.scene, cfg).static
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_tiles = shared.prepare() if prepared else 0
    prepare_s = time.perf_counter() - t0
    for variant in ("static", "obstacles"):
        obstacles, role = scenario(built, poses, seed) if variant == "obstacles" else ([], {})
        sim.obstacles = obstacles
        layer = LiveLayer(shared if prepared else built.scene, cfg)
        wall, cpu, parts = [], [], []
        n_static = n_false = 0
        n_pts, n_ev, changes = [], [], []
        seen_at = detect_at = None
        gone_cleared_at = None
        gone_cells_at_off = None
        gone_left = 0
        stale_max = stale_body_max = 0
        for k, pose in enumerate(poses):
            t = 0.1 * k
            pts, o, lab = sim.scan_map(pose, t, seed=seed * 1000 + k)
            ch, w, c = _timed_update(layer, pts, o, t)
            wall.append(w)
            cpu.append(c)
            parts.append(ch.timings)
            n_pts.append(len(pts))
            n_ev.append(ch.n_evidence)
            changes.append(len(ch.added) + len(ch.removed_ids))
            ids = layer.obstacles().ids
            v = cfg.voxel_size
            keys = pack_keys(np.floor(pts / v).astype(np.int64))
            static_pts = lab == -1
            n_static += int(static_pts.sum())
            n_false += int(np.isin(keys[static_pts], ids).sum())
            if obstacles:
                cells = (unpack_keys(ids) + 0.5) * v
                tol = v * math.sqrt(3)
                a = obstacles[role["appear"]]
                if seen_at is None and (lab == role["appear"]).sum() >= 20:
                    seen_at = k
                if seen_at is not None and detect_at is None and _near_surface(cells, a, t, tol).sum() >= 5:
                    detect_at = k
                gone = obstacles[role["vanish"]]
                rel = cells - o
                el = np.degrees(np.arcsin(rel[:, 2] / np.maximum(np.linalg.norm(rel, axis=1), 1e-9)))
                in_view = np.abs(el) <= FOV_DEG                  # the beams can reach these
                n_gone = int((_near_surface(cells, dataclasses.replace(gone, t_off=math.inf), t, tol)
                              & in_view).sum())
                if t < gone.t_off:
                    gone_cells_at_off = n_gone
                elif gone_cleared_at is None and n_gone <= 0.1 * max(gone_cells_at_off or 0, 1):
                    gone_cleared_at = k
                gone_left = n_gone
                near_any = np.zeros(len(cells), dtype=bool)
                for ob in obstacles:
                    near_any |= _near_surface(cells, ob, t, tol)
                stale = ~near_any
                stale_max = max(stale_max, int(stale.sum()))
                body = (cells[:, 2] > BODY_BAND[0]) & (cells[:, 2] < BODY_BAND[1])
                stale_body_max = max(stale_body_max, int((stale & body).sum()))
        row = {"variant": "live_layer", "run": variant, "scene": name, "scans": n_scans,
               "scan_points_mean": float(np.mean(n_pts)), "evidence_points_mean": float(np.mean(n_ev)),
               "gaussians": len(built.scene), "init_s": init_s, "prepared": prepared,
               "prepare_s": prepare_s, "prepare_tiles": n_tiles, "backend": layer.backend,
               "static_tiles": int(layer.static.n_tiles_built),
               "tile_time_s": float(layer.static.tile_time_s),
               "false_obstacle_fraction": n_false / max(n_static, 1),
               "obstacles_final": layer.size(), "cells_final": layer.n_cells,
               "changes_per_scan_median": float(np.median(changes))}
        row.update(_summary(wall, cpu, parts))
        if obstacles:
            first_off = next((k for k in range(n_scans) if 0.1 * k >= obstacles[role["vanish"]].t_off), None)
            row.update({"detect_scans": None if detect_at is None or seen_at is None else detect_at - seen_at,
                        "clear_scans": None if gone_cleared_at is None or first_off is None
                        else gone_cleared_at - first_off,
                        "vanished_cells_before": gone_cells_at_off, "vanished_cells_left": gone_left,
                        "stale_cells_max": stale_max, "stale_body_cells_max": stale_body_max})
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------- method studies
def _median_time(f, n: int = 7) -> float:
    ts = []
    for _ in range(n):
        t0 = time.thread_time()
        f()
        ts.append(time.thread_time() - t0)
    return float(np.median(ts))


def study_clearing(name: str = "pillars", n_scans: int = 12, built=None) -> dict:
    """Clearing methods for one scan against the voxels of the ``obstacles`` run's layer (padded
    with more evidence voxels to ~1000 so that the layer-size dependence shows)."""
    built = built or scenes.build(name)
    sim = LiveLidar(built.mesh_vertices, built.mesh_triangles)
    poses = drive(name, built.start, n_scans)
    sim.obstacles, _ = scenario(built, poses)
    layer = LiveLayer(built.scene, LiveConfig())
    for k, p in enumerate(poses):
        pts, o, _ = sim.scan_map(p, 0.1 * k, seed=k)
        layer.update(pts, o, 0.1 * k)
    out = {"scene": name, "scan_points": int(len(pts))}
    cells_layer = unpack_keys(layer.keys)
    rng = np.random.default_rng(0)
    extra = np.floor((o + rng.normal(size=(1000, 3)) * [3.0, 3.0, 0.4]) / 0.1).astype(np.int64)
    for label, cells in (("layer", cells_layer), ("1000", np.unique(np.vstack([cells_layer, extra]), axis=0)[:1000])):
        exact = beam_misses(o, pts, cells, 0.1)
        t_exact = _median_time(lambda: beam_misses(o, pts, cells, 0.1))
        t_samp = _median_time(lambda: beam_misses_sampled(o, pts, cells, 0.1), n=3)
        samp = beam_misses_sampled(o, pts, cells, 0.1)
        t_ref = _median_time(lambda: beam_misses_reference(o, pts, cells, 0.1), n=1)
        ref = beam_misses_reference(o, pts, cells, 0.1)
        out[label] = {"cells": int(len(cells)), "exact_ms": t_exact * 1e3, "sampled_ms": t_samp * 1e3,
                      "brute_force_ms": t_ref * 1e3, "exact_equals_brute_force": bool((exact == ref).all()),
                      "sampled_disagrees": int((samp != ref).sum())}
    return out


def study_explained(name: str = "hall", built=None) -> dict:
    """Tiled explained grid vs a KD-tree of the kept means for the evidence candidates of a scan."""
    from scipy.spatial import cKDTree

    built = built or scenes.build(name)
    sim = LiveLidar(built.mesh_vertices, built.mesh_triangles)
    cfg = LiveConfig()
    layer = LiveLayer(built.scene, cfg)
    pts, o, _ = sim.scan_map(built.start, 0.0)
    r = np.linalg.norm(pts - o, axis=1)
    hg = pts[:, 2] - layer.static.ground(pts)
    cand = pts[(r <= cfg.max_range) & (r >= cfg.min_range) & (hg >= cfg.ground_height) & (hg <= cfg.max_height)]
    t0 = time.perf_counter()
    layer.static.explained(cand)
    first = time.perf_counter() - t0
    t_grid = _median_time(lambda: layer.static.explained(cand))
    ex = layer.static.explained(cand)
    t0 = time.perf_counter()
    tree = cKDTree(layer.static.means)
    build = time.perf_counter() - t0
    t_kd = _median_time(lambda: tree.query(cand, k=1, distance_upper_bound=cfg.static_distance))
    d, _ = tree.query(cand, k=1, distance_upper_bound=1.0)
    out = {"scene": name, "candidates": int(len(cand)), "grid_ms": t_grid * 1e3, "grid_first_scan_ms": first * 1e3,
           "grid_unexplained_fraction": float((~ex).mean()), "kdtree_ms": t_kd * 1e3, "kdtree_build_s": build}
    for dist in (0.1, 0.15):
        out[f"kdtree_unexplained_fraction_{dist:g}"] = float((d > dist).mean())
    return out


def study_shape(name: str = "corridor", n_scans: int = 5, built=None) -> list[dict]:
    """Obstacle Gaussian shapes: the robot box at poses in front of a box 2.5 m ahead; the live
    Gaussians' clearance check vs the true clearance (see the module doc)."""
    built = built or scenes.build(name)
    robot = anymal()
    sim = LiveLidar(built.mesh_vertices, built.mesh_triangles)
    p0 = drive(name, built.start, 1)[0]
    h = np.array([math.cos(p0[3]), math.sin(p0[3])])
    ob = box(p0[:2] + 2.5 * h, yaw=float(p0[3]) + 0.3)
    sim.obstacles = [ob]
    scans = [sim.scan_map(p0 + [0.05 * k * h[0], 0.05 * k * h[1], 0, 0], 0.1 * k, seed=k) for k in range(n_scans)]
    rng = np.random.default_rng(1)
    m = 4000
    ang = rng.uniform(-1.2, 1.2, m) + p0[3] + math.pi           # around the box, on the sensor's side
    dist = rng.uniform(0.3, 1.3, m)
    c = ob.centre_xy(0.0)
    poses = np.column_stack([c[0] + dist * np.cos(ang), c[1] + dist * np.sin(ang), np.full(m, 0.55),
                             rng.uniform(-math.pi, math.pi, m)])
    true = obstacle_clearance(poses, robot, [ob], 0.0)
    rows = []
    for shape in ("cell", "points"):
        for voxel in (0.1, 0.15):
            layer = LiveLayer(built.scene, LiveConfig(shape=shape, voxel_size=voxel))
            for k, (pts, o, _) in enumerate(scans):
                layer.update(pts, o, 0.1 * k)
            g = layer.obstacles()
            chk = ClearanceChecker(g, robot, sigma_extent=2.0, min_opacity=0.3, search_margin=2.0)
            live = np.array([chk.check(p[None]).min_clearance_m for p in poses])
            ok = live > 0.0
            near = ok & (live < 0.1)
            rows.append({"scene": name, "shape": shape, "voxel_size": voxel, "gaussians": len(g),
                         "poses_passed": int(ok.sum()),
                         "min_true_clearance_of_passed_m": float(true[ok].min()) if ok.any() else None,
                         "colliding_passed": int((ok & (true <= 0)).sum()),
                         "margin_median_m": float(np.median(true[near] - live[near])) if near.any() else None})
    return rows


def _perturb(pts: np.ndarray, o: np.ndarray, rng: np.random.Generator, sigma_t: float,
             sigma_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The scan placed with a localization error: rotated about the sensor (each axis N(0,
    sigma_deg)) and shifted (each axis N(0, sigma_t) metres)."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(np.radians(rng.normal(0.0, sigma_deg, 3))).as_matrix()
    t = rng.normal(0.0, sigma_t, 3)
    return (pts - o) @ R.T + o + t, o + t


def study_static_distance(distances=(0.05, 0.1, 0.15), errors=((0.0, 0.0), (0.015, 0.15), (0.03, 0.3)),
                          n_scans: int = 10) -> list[dict]:
    """``live.static_distance`` against localization error: the false obstacle fraction of
    static scans per scene, and how much of a box standing on the floor the map hides (its points
    above the leg band that the floor explains), per height band."""
    rows = []
    for name in scenes.NAMES:
        built = scenes.build(name)
        sim = LiveLidar(built.mesh_vertices, built.mesh_triangles)
        poses = drive(name, built.start, n_scans)
        p0 = poses[0]
        h = np.array([math.cos(p0[3]), math.sin(p0[3])])
        ob = box(p0[:2] + 2.2 * h, yaw=float(p0[3]))
        scans = [sim.scan_map(p, 0.1 * k, seed=k) for k, p in enumerate(poses)]
        sim.obstacles = [ob]
        boxed = sim.scan_map(p0, 0.0, seed=99)
        for dist in distances:
            shared = LiveLayer(built.scene, LiveConfig(static_distance=dist)).static
            shared.prepare()
            for sigma_t, sigma_deg in errors:
                rng = np.random.default_rng(0)
                layer = LiveLayer(shared, LiveConfig(static_distance=dist))
                n_static = n_false = 0
                for k, (pts, o, lab) in enumerate(scans):
                    pp, oo = _perturb(pts, o, rng, sigma_t, sigma_deg)
                    layer.update(pp, oo, 0.1 * k)
                    keys = pack_keys(np.floor(pp / layer.config.voxel_size).astype(np.int64))
                    n_false += int(np.isin(keys, layer.obstacles().ids).sum())
                    n_static += len(pp)
                bp, bo, blab = boxed
                on = bp[blab == 0]
                ex = shared.explained(on)
                bands = {}
                for lo_z, hi_z in ((0.2, 0.3), (0.3, 0.4), (0.4, 1.2)):
                    sel = (on[:, 2] >= lo_z) & (on[:, 2] < hi_z)
                    bands[f"{lo_z:g}-{hi_z:g}"] = float(ex[sel].mean()) if sel.any() else None
                rows.append({"scene": name, "static_distance": dist, "pose_error_m": sigma_t,
                             "pose_error_deg": sigma_deg, "false_obstacle_fraction": n_false / n_static,
                             "box_hidden_fraction_by_height": bands})
    return rows


def study_remove_static(n_scans: int = 15) -> dict:
    """``live.remove_static``: a door (flat Gaussians filling the corridor's doorway) in the map but
    open in the world, scans from 1.5 m before it: the door Gaussians in the sensor's vertical view
    removed after each scan; false removals over every scene's static drive; the update's thread
    CPU time with and without the option."""
    from ..splat import GaussianScene, flat_surface_rotation

    built = scenes.build("corridor")
    s = built.scene
    gy, gz = np.meshgrid(np.arange(-0.36, 0.37, 0.085), np.arange(0.05, 2.0, 0.085), indexing="ij")
    dm = np.column_stack([np.zeros(gy.size), gy.ravel(), gz.ravel()])
    door = GaussianScene(np.vstack([s.means, dm]), np.vstack([s.scales, np.tile([0.025, 0.025, 0.004], (len(dm), 1))]),
                         np.vstack([s.rotations, flat_surface_rotation(np.tile([1.0, 0, 0], (len(dm), 1)))]),
                         np.concatenate([s.opacities, np.full(len(dm), 0.9)]))
    n0 = len(s.means)
    sim = LiveLidar(built.mesh_vertices, built.mesh_triangles)
    layer = LiveLayer(door, LiveConfig(remove_static=True))
    pose = np.array([-1.5, -0.5, 0.55, 0.0])
    removed: set[int] = set()
    in_view = None
    frac, cpu = [], []
    for k in range(n_scans):
        pts, o, _ = sim.scan_map(pose, 0.1 * k, seed=k)
        if in_view is None:
            rel = dm - o
            in_view = np.abs(np.degrees(np.arcsin(rel[:, 2] / np.linalg.norm(rel, axis=1)))) < FOV_DEG - 1
        t0 = time.thread_time()
        ch = layer.update(pts, o, 0.1 * k)
        cpu.append(time.thread_time() - t0)
        removed = (removed | set(ch.static_removed.tolist())) - set(ch.static_restored.tolist())
        r = np.array(sorted(removed), dtype=np.int64)
        frac.append(float(np.isin(n0 + np.flatnonzero(in_view), r).mean()))
        pose = pose + [0.05, 0.03, 0.0, 0.02]
    false = {}
    for name in scenes.NAMES:
        b = built if name == "corridor" else scenes.build(name)
        sm = LiveLidar(b.mesh_vertices, b.mesh_triangles)
        la = LiveLayer(b.scene, LiveConfig(remove_static=True))
        plain = LiveLayer(la.static, LiveConfig())
        t_on, t_off, gone = [], [], set()
        for k, p in enumerate(drive(name, b.start, n_scans)):
            pts, o, _ = sm.scan_map(p, 0.1 * k, seed=k)
            t0 = time.thread_time()
            ch = la.update(pts, o, 0.1 * k)
            t_on.append(time.thread_time() - t0)
            t0 = time.thread_time()
            plain.update(pts, o, 0.1 * k)
            t_off.append(time.thread_time() - t0)
            gone = (gone | set(ch.static_removed.tolist())) - set(ch.static_restored.tolist())
        false[name] = {"removed": len(gone), "cpu_on_ms": float(np.median(t_on[1:]) * 1e3),
                       "cpu_off_ms": float(np.median(t_off[1:]) * 1e3)}
    return {"door_gaussians_in_view": int(in_view.sum()), "door_removed_fraction_by_scan": frac,
            "door_update_cpu_median_ms": float(np.median(cpu[1:]) * 1e3), "static_drives": false}


def run_kitti_layer(kitti_dir: Path, max_ranges=(10.0, 20.0)) -> list[dict]:
    """The layer on the four real KITTI scans: the map is scan 000000 as a point cloud (one 5 cm
    Gaussian per point), scans 000000-000003 placed with KISS-ICP's frame-to-frame poses (as the
    localization benchmark's reference), the defaults but ``max_range``. Per scan: the unexplained
    fraction, live voxels and obstacles, how many obstacles the previous scan also held, thread
    CPU time (the first scan builds the explained grid's tiles around the car)."""
    from ..scans import load_scan
    from .bench_localization import kiss_reference, points_scene

    scans = [load_scan(kitti_dir / f"{i:06d}.bin") for i in range(4)]
    ref = kiss_reference(scans)
    scene = points_scene(scans[0])
    rows = []
    for max_range in max_ranges:
        layer = LiveLayer(scene, LiveConfig(max_range=max_range))
        prev: set[int] = set()
        per_scan = []
        for i, (pts, T) in enumerate(zip(scans, ref)):
            pm = pts @ T[:3, :3].T + T[:3, 3]
            t0 = time.thread_time()
            ch = layer.update(pm, T[:3, 3], 0.1 * i)
            cpu = time.thread_time() - t0
            ids = set(layer.obstacles().ids.tolist())
            per_scan.append({"points": int(len(pts)), "accepted": ch.accepted,
                             "unexplained_fraction": ch.unexplained_fraction, "cells": layer.n_cells,
                             "obstacles": layer.size(), "obstacles_also_before": len(ids & prev),
                             "cpu_ms": cpu * 1e3})
            prev = ids
        rows.append({"scene": "kitti", "max_range": max_range, "scans": per_scan})
    return rows


def run_live_layer(scene_names=scenes.NAMES, n_scans: int = 20, quick: bool = False,
                   config: LiveConfig | None = None, prepared: bool = True) -> list[dict]:
    """The per-scene records (``static`` and ``obstacles`` runs) for ``foci bench --live``."""
    rows = []
    for name in scene_names:
        rows += run_scene(name, 12 if quick else n_scans, config, prepared=prepared)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=list(scenes.NAMES), choices=scenes.NAMES)
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="12 scans per run")
    ap.add_argument("--lazy", action="store_true", help="no prepare(): tiles built as scans reach them")
    ap.add_argument("--studies", action="store_true", help="also the method studies")
    ap.add_argument("--kitti", default=str(KITTI_DIR) if KITTI_DIR.is_dir() else "none",
                    help="directory of the KITTI scans 000000-000003.bin, or 'none'")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    rows = run_live_layer(args.scenes, args.scans, args.quick, prepared=not args.lazy)
    hdr = (f"{'scene':9} {'run':9} {'pts':>6} {'median':>7} {'p90':>7} {'cpu':>6} {'1st':>7} {'class':>6} "
           f"{'clear':>5} {'false %':>8} {'cells':>5} {'detect':>6} {'clear':>5} {'left':>4} {'stale':>5} {'body':>4}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        p = r["parts_median_ms"]
        print(f"{r['scene']:9} {r['run']:9} {r['scan_points_mean']:6.0f} {r['update_median_ms']:7.2f} "
              f"{r['update_p90_ms']:7.2f} {r['update_cpu_median_ms']:6.2f} {r['first_scan_ms']:7.1f} "
              f"{p['classify']:6.2f} {p['clear']:5.2f} "
              f"{100 * r['false_obstacle_fraction']:8.4f} {r['obstacles_final']:5d} "
              f"{str(r.get('detect_scans', '-')):>6} {str(r.get('clear_scans', '-')):>5} "
              f"{str(r.get('vanished_cells_left', '-')):>4} {str(r.get('stale_cells_max', '-')):>5} "
              f"{str(r.get('stale_body_cells_max', '-')):>4}")
    for r in rows[::2]:
        print(f"({r['scene']}: layer init {r['init_s']:.2f} s, prepare() of all {r['prepare_tiles']} tiles "
              f"{r['prepare_s']:.2f} s; backend {r['backend']})")
    kitti = []
    if args.kitti != "none":
        kitti = run_kitti_layer(Path(args.kitti))
        for r in kitti:
            print(f"kitti max_range {r['max_range']:g} m: " + "; ".join(
                f"scan {i}: {100 * x['unexplained_fraction']:.2f} % unexplained, {x['obstacles']} obstacles "
                f"({x['obstacles_also_before']} held before), {x['cpu_ms']:.0f} ms" for i, x in enumerate(r["scans"])))
    studies = {}
    if args.studies:
        studies["clearing"] = study_clearing()
        studies["explained"] = study_explained()
        studies["shape"] = study_shape()
        studies["static_distance"] = study_static_distance()
        studies["remove_static"] = study_remove_static()
        print(json.dumps(studies, indent=1))
    load1 = os.getloadavg()
    print(f"(ms per update, wall; cpu = thread CPU time; {os.cpu_count()} CPUs, {cpu_model()}; "
          f"load average {load0[0]:.2f} -> {load1[0]:.2f})")
    if args.json:
        doc = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "processor": cpu_model(),
                           "python": platform.python_version(), "loadavg_before": load0, "loadavg_after": load1},
               "config": dataclasses.asdict(LiveConfig()), "results": rows, "kitti": kitti, "studies": studies}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
