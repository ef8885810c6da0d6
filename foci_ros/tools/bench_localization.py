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

Real scans (``--kitti DIR``, default ``../shared/data/real/kitti`` from the repository root when it
exists; ``--kitti none`` skips it): the four KITTI Velodyne HDL-64 scans (~124k points each). The
map is scan 000000 as a point cloud (one isotropic 5 cm Gaussian per point, the map index built
once); scans 000000-000003 are tracked, the sequence repeated ``--kitti-repeats`` times (the
localizer reset in between), with the prediction from

* ``robot``: the robot's own odometry (``update(odom_pose=)``, as the node passes the ``odom``
  topic), here a wheel-odometry-like 0.69 m forward per scan: no KISS-ICP;
* ``kiss``: KISS-ICP (``odom_voxel_size`` 1 m, its own outdoor default);
* ``none``: constant velocity;

plus ``identity``: each of scans 1-3 alone from an identity seed (coarse stages, as ``foci
localize`` does). Reported: ms per scan (the whole ``update``: range filter, voxel subsample,
odometry, ICP, gate), and the node's PointCloud2 -> numpy conversion of one scan; the error is
the distance to KISS-ICP's own frame-to-frame odometry (100 m range, 0.25 m voxel).

Usage::

    .venv/bin/python -m foci_ros.tools.bench_localization [--scenes corridor pillars hall]
        [--scans 20] [--methods gauss_newton open3d] [--kitti DIR|none] [--json out.json]
    .venv/bin/python -m foci_ros.tools.bench_localization --scenes --kitti-repeats 10   # KITTI only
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
from ..geometry import xyzyaw_to_matrix
from ..localization import MapLocalizer
from .bench_machine import cpu_model
from .lidar_sim import LidarSimulator

LIDAR_HEIGHT = 0.2
#: the real KITTI scans, relative to the repository root (read-only shared data)
KITTI_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "kitti"
#: what a KITTI user sets (120k points to 80 m); the rest is the default LocalizationConfig
KITTI_CONFIG = {"max_range": 80.0, "odom_voxel_size": 1.0}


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


def points_scene(points: np.ndarray, sigma: float = 0.05):
    """A point-cloud map: one isotropic Gaussian (``sigma`` metres) per (N, 3) point, opacity 1."""
    from ..splat import GaussianScene
    n = len(points)
    return GaussianScene(points, np.full((n, 3), sigma), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), np.ones(n))


def kiss_reference(scans: list[np.ndarray]) -> list[np.ndarray]:
    """KISS-ICP's own frame-to-frame odometry (its default 100 m range, at the map ICP's scan voxel,
    0.25 m): (4, 4) pose of each scan in scan 0's frame."""
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP
    kcfg = load_config(None)
    kcfg.data.deskew = False
    kcfg.mapping.voxel_size = LocalizationConfig().voxel_size
    k = KissICP(kcfg)
    out = []
    for s in scans:
        k.register_frame(np.ascontiguousarray(s), np.zeros(0))
        out.append(np.asarray(k.last_pose, dtype=np.float64).copy())
    return out


def _pc2_time(points: np.ndarray, repeats: int = 5) -> float | None:
    """Median seconds of the node's PointCloud2 -> (N, 3) conversion of one scan (None without
    the ROS message packages)."""
    try:
        from ..ros.pointcloud import pointcloud2_to_xyz, xyz_to_pointcloud2
    except ImportError:
        return None
    msg = xyz_to_pointcloud2(points.astype(np.float32), "velodyne", 0.0)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        pointcloud2_to_xyz(msg)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def run_kitti(kitti_dir: Path, repeats: int = 5) -> list[dict]:
    """The real-scan benchmark (see the module docstring); one dict per prediction mode."""
    from ..scans import load_scan
    scans = [load_scan(kitti_dir / f"{i:06d}.bin") for i in range(4)]
    ref = kiss_reference(scans)
    scene = points_scene(scans[0])
    pc2 = _pc2_time(scans[1])
    rows = []
    for mode in ("robot", "kiss", "none", "identity"):
        cfg = LocalizationConfig(use_odometry=(mode == "kiss"), **KITTI_CONFIG)
        t0 = time.perf_counter()
        loc = MapLocalizer(scene, cfg)
        t_init = time.perf_counter() - t0
        times, cpu, errs, acc, n, icp_pts = [], [], [], 0, 0, []
        for _ in range(repeats):
            loc.reset()
            loc.set_pose(np.zeros(4))
            for i, s in enumerate(scans):
                if mode == "identity":
                    if i == 0:
                        continue
                    loc.reset()
                    loc.set_pose(np.zeros(4))
                odom = xyzyaw_to_matrix([0.69 * i, 0.0, 0.0, 0.0]) if mode == "robot" else None
                c0 = time.process_time()
                r = loc.update(s, stamp=0.1 * i, odom_pose=odom)
                c1 = time.process_time()
                if i == 0:      # scan 0 is the map itself: not timed
                    continue
                times.append(r.time_s)
                cpu.append(c1 - c0)
                errs.append(float(np.linalg.norm(r.pose[:2, 3] - ref[i][:2, 3])))
                acc += int(r.accepted)
                n += 1
                icp_pts.append(r.n_points)
        ms = np.array(times) * 1e3
        rows.append({"scene": "kitti", "prediction": mode, "map_points": loc.n_map_points,
                     "scans": n, "scan_points_mean": float(np.mean([len(s) for s in scans[1:]])),
                     "icp_points_mean": float(np.mean(icp_pts)), "init_s": t_init,
                     "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
                     "max_ms": float(ms.max()), "cpu_median_ms": float(np.median(cpu) * 1e3),
                     "max_err_m": float(max(errs)), "accepted": acc,
                     "pointcloud2_ms": pc2 * 1e3 if pc2 is not None else None})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="*", default=list(scenes.NAMES), choices=list(scenes.NAMES),
                    help="built-in scenes of the simulated drive (none: skip it)")
    ap.add_argument("--kitti", default=str(KITTI_DIR),
                    help="directory of the KITTI scans 000000-000003.bin, or 'none'")
    ap.add_argument("--kitti-repeats", type=int, default=5)
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--methods", nargs="+", default=["gauss_newton", "open3d"],
                    choices=["gauss_newton", "open3d"])
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    rows = run(args.scenes, args.scans, args.methods) if args.scenes else []
    kitti_rows: list[dict] = []
    if args.kitti != "none":
        if Path(args.kitti).is_dir():
            kitti_rows = run_kitti(Path(args.kitti), args.kitti_repeats)
        else:
            print(f"(KITTI scans not found at {args.kitti}: real-scan stage skipped)")
    load1 = os.getloadavg()
    hdr = (f"{'scene':9} {'map pts':>8} {'odom':>5} {'method':>12} {'scan pts':>8} {'icp pts':>7} "
           f"{'median':>7} {'p90':>7} {'max':>7} {'kiss':>6} {'err m':>6} {'err deg':>7} {'acc':>5}")
    if rows:
        print(hdr)
        print("-" * len(hdr))
    for r in rows:
        kiss = f"{r['kiss_median_ms']:6.1f}" if r["kiss_median_ms"] is not None else "     -"
        print(f"{r['scene']:9} {r['map_points']:8d} {str(r['odometry']):>5} {r['method']:>12} "
              f"{r['scan_points_mean']:8.0f} {r['icp_points_mean']:7.0f} {r['median_ms']:7.1f} "
              f"{r['p90_ms']:7.1f} {r['max_ms']:7.1f} {kiss} {r['max_err_m']:6.3f} "
              f"{r['max_err_deg']:7.2f} {r['accepted']:>2d}/{r['scans']:<2d}")
    if kitti_rows:
        print()
        hdr = (f"{'KITTI':9} {'predict':>8} {'map pts':>8} {'scan pts':>8} {'icp pts':>7} {'median':>7} "
               f"{'p90':>7} {'max':>7} {'cpu':>6} {'err m':>6} {'acc':>5}")
        print(hdr)
        print("-" * len(hdr))
        for r in kitti_rows:
            print(f"{'kitti':9} {r['prediction']:>8} {r['map_points']:8d} {r['scan_points_mean']:8.0f} "
                  f"{r['icp_points_mean']:7.0f} {r['median_ms']:7.1f} {r['p90_ms']:7.1f} {r['max_ms']:7.1f} "
                  f"{r['cpu_median_ms']:6.1f} {r['max_err_m']:6.3f} {r['accepted']:>2d}/{r['scans']:<2d}")
        print("(cpu: median process CPU time per update, all threads; less sensitive to other load "
              "than wall time)")
        pc2 = kitti_rows[0]["pointcloud2_ms"]
        if pc2 is not None:
            print(f"(node: PointCloud2 -> numpy of one {kitti_rows[0]['scan_points_mean']:.0f}-point scan "
                  f"{pc2:.1f} ms, on top of the update)")
    print(f"(times in ms per update; {os.cpu_count()} CPUs, {cpu_model()}; "
          f"load average {load0[0]:.2f} -> {load1[0]:.2f})")
    if args.json:
        doc = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                           "processor": cpu_model(), "python": platform.python_version(),
                           "loadavg_before": load0, "loadavg_after": load1},
               "lidar": {"beams": 32, "columns": 900, "vertical_fov_deg": [-15, 15], "max_range_m": 30,
                         "range_noise_m": 0.01, "height_above_base_m": LIDAR_HEIGHT},
               "results": rows, "kitti": kitti_rows}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
