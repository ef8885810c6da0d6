"""Benchmark of MapLocalizer.update: time per ~30k-point simulated LiDAR scan, and its accuracy.

For each built-in scene a drive of ``--scans`` scans (0.2 m forward and 2 deg of yaw per scan,
from the scene's start pose; the corridor drive is shorter-stepped to stay in its half-room) is
simulated with a 32-beam, 900-column lidar 0.2 m above the base, and localized

* with KISS-ICP odometry (``use_odometry=True``, the default) and
* without (constant-velocity prediction),

for each map-ICP method (``gauss_newton``: the default, over an NNS index built once;
``open3d``: ``registration_icp``, which builds a KD-tree over the map every call).

Reported per configuration: median / 90th percentile / max wall time of ``update`` (ms), the
median time spent inside KISS-ICP's ``register_frame`` (ms), the worst translation (m) and
rotation (deg) error, and how many scans the gate accepted. Times are single-process wall
clock on this machine; other load on the CPU inflates them (the load average is recorded).

Usage::

    .venv/bin/python -m foci_ros.tools.bench_localization [--scenes corridor pillars hall]
        [--scans 20] [--methods gauss_newton open3d] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from .. import scenes
from ..config import LocalizationConfig
from ..localization import MapLocalizer, xyzyaw_to_matrix
from .bench_machine import cpu_model
from .lidar_sim import LidarSimulator

LIDAR_HEIGHT = 0.2


def _drive(name: str, start: np.ndarray, n: int) -> list[np.ndarray]:
    """Poses (x, y, z, yaw) of the benchmark drive in scene ``name``."""
    if name == "corridor":   # stay inside the left half-room (8 x 5 m room, wall at x = 0)
        x, y, z, yaw = -3.2, -1.6, scenes.PLANNING_HEIGHT, 0.35
        step, dyaw = 0.12, math.radians(2.0)
    else:
        x, y, z, yaw = (float(v) for v in start)
        step, dyaw = 0.2, math.radians(2.0)
    out = []
    for _ in range(n):
        out.append(np.array([x, y, z, yaw]))
        x, y, yaw = x + step * math.cos(yaw), y + step * math.sin(yaw), yaw + dyaw
    return out


def _err(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    E = np.linalg.inv(T_true) @ T_est
    ang = math.degrees(math.acos(float(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))))
    return float(np.linalg.norm(E[:3, 3])), ang


def run(scene_names: list[str], n_scans: int, methods: list[str]) -> list[dict]:
    """Run the benchmark; one dict per (scene, odometry, method)."""
    T_bl = np.eye(4)
    T_bl[2, 3] = LIDAR_HEIGHT
    rows = []
    for name in scene_names:
        built = scenes.build(name)
        sim = LidarSimulator(built.mesh_vertices, built.mesh_triangles)
        poses = _drive(name, built.start, n_scans)
        scans = [sim.scan(xyzyaw_to_matrix(p) @ T_bl, seed=k) for k, p in enumerate(poses)]
        n_pts = [len(s) for s in scans]
        for use_odom in (True, False):
            for method in methods:
                cfg = LocalizationConfig(lidar_to_base=tuple(T_bl.reshape(-1)), use_odometry=use_odom,
                                         icp_method=method)
                t0 = time.perf_counter()
                loc = MapLocalizer(built.scene, cfg)
                t_init = time.perf_counter() - t0
                kiss_times: list[float] = []
                if loc._kiss is not None:   # wrap KISS-ICP to time odometry alone
                    inner = loc._kiss.register_frame

                    def timed(*a, _f=inner):
                        t = time.perf_counter()
                        out = _f(*a)
                        kiss_times.append(time.perf_counter() - t)
                        return out
                    loc._kiss.register_frame = timed
                loc.set_pose(poses[0])
                times, errs_t, errs_r, acc, icp_pts = [], [], [], 0, []
                for k, (p, s) in enumerate(zip(poses, scans)):
                    r = loc.update(s, stamp=0.1 * k)
                    times.append(r.time_s)
                    e_t, e_r = _err(r.pose, xyzyaw_to_matrix(p))
                    errs_t.append(e_t)
                    errs_r.append(e_r)
                    acc += int(r.accepted)
                    icp_pts.append(r.n_points)
                ms = np.array(times) * 1e3
                rows.append({
                    "scene": name, "gaussians": len(built.scene), "map_points": loc.n_map_points,
                    "odometry": use_odom, "method": method, "scans": len(scans),
                    "scan_points_mean": float(np.mean(n_pts)), "icp_points_mean": float(np.mean(icp_pts)),
                    "init_s": t_init,
                    "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
                    "max_ms": float(ms.max()),
                    "kiss_median_ms": float(np.median(kiss_times) * 1e3) if kiss_times else None,
                    "max_err_m": float(max(errs_t)), "max_err_deg": float(max(errs_r)),
                    "accepted": acc,
                })
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", default=list(scenes.NAMES), choices=list(scenes.NAMES))
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--methods", nargs="+", default=["gauss_newton", "open3d"],
                    choices=["gauss_newton", "open3d"])
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    rows = run(args.scenes, args.scans, args.methods)
    load1 = os.getloadavg()
    hdr = (f"{'scene':9} {'map pts':>8} {'odom':>5} {'method':>12} {'scan pts':>8} {'icp pts':>7} "
           f"{'median':>7} {'p90':>7} {'max':>7} {'kiss':>6} {'err m':>6} {'err deg':>7} {'acc':>5}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        kiss = f"{r['kiss_median_ms']:6.1f}" if r["kiss_median_ms"] is not None else "     -"
        print(f"{r['scene']:9} {r['map_points']:8d} {str(r['odometry']):>5} {r['method']:>12} "
              f"{r['scan_points_mean']:8.0f} {r['icp_points_mean']:7.0f} {r['median_ms']:7.1f} "
              f"{r['p90_ms']:7.1f} {r['max_ms']:7.1f} {kiss} {r['max_err_m']:6.3f} "
              f"{r['max_err_deg']:7.2f} {r['accepted']:>2d}/{r['scans']:<2d}")
    print(f"(times in ms per update; {os.cpu_count()} CPUs, {cpu_model()}; "
          f"load average {load0[0]:.2f} -> {load1[0]:.2f})")
    if args.json:
        doc = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                           "processor": cpu_model(), "python": platform.python_version(),
                           "loadavg_before": load0, "loadavg_after": load1},
               "lidar": {"beams": 32, "columns": 900, "vertical_fov_deg": [-15, 15], "max_range_m": 30,
                         "range_noise_m": 0.01, "height_above_base_m": LIDAR_HEIGHT},
               "results": rows}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
