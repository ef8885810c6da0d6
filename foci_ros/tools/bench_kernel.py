"""``foci bench`` stage 2: the kernel speed-up, one cost + gradient evaluation at 50k Gaussians
(pillars), ONE robot Gaussian, K = 40: serial brute force on the CPU vs culled, on CPU and CUDA.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from .bench_common import base_record, time_evaluations_stats
from .bench_report import PAPER_KERNEL_SPEEDUP

__all__ = ["kernel_points", "bench_kernel"]


def kernel_points(start: np.ndarray, goal: np.ndarray, k: int = 40) -> np.ndarray:
    """(k, 4) points on the straight start-goal segment, yaw turning by pi/2 along it.

    For the pillars scene this line runs through pillars, so the culled kernel has real work.
    """
    t = np.linspace(0.0, 1.0, k)[:, None]
    pts = (1 - t) * start[None, :] + t * goal[None, :]
    pts[:, 3] = start[3] + t[:, 0] * math.pi / 2
    return pts


def bench_kernel(devices: Sequence[str], machine: str, *, quick: bool = False,
                 n_points: int = 40, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Stage 2: per-evaluation time at 50k Gaussians, ONE robot Gaussian, K = 40 (one record).

    Measures the serial brute-force kernel on the CPU (Warp's CPU backend runs one thread), the
    culled kernel on the CPU and, for every CUDA device in ``devices``, brute force and culled
    there; ratios are against the serial brute-force CPU time.
    """
    from .. import scenes
    from ..collision import OverlapField
    from ..robot import anymal
    built = scenes.build("pillars", seed=0)
    keep = built.scene.opacities >= 0.1
    sc = built.scene.subset(keep)
    a = anymal()
    centre = int(np.argmin(np.linalg.norm(a.means, axis=1)))
    from ..robot import RobotModel
    robot = RobotModel(a.means[centre:centre + 1], a.covariances[centre:centre + 1], a.box_size,
                       a.box_offset, name="anymal-centre")
    pts = kernel_points(built.start, built.goal, n_points)
    rec = base_record("pillars", ",".join(["cpu", *[d for d in devices if d != "cpu"]]),
                       "kernel_50k", machine)
    rec.update(n_gaussians=len(sc), robot_gaussians=1, k_points=n_points, robot=robot.name)
    times: dict[str, float] = {}
    times_min: dict[str, float] = {}
    values: dict[str, float] = {}
    for dev in ["cpu", *[d for d in devices if d != "cpu"]]:
        for mode in ("brute", "culled"):
            f = OverlapField(sc.means, sc.covariances, robot, brute_force=(mode == "brute"), device=dev)
            slow = dev == "cpu" and mode == "brute"
            n = (3 if quick else 10) if slow else (10 if quick else 50)
            times[f"{mode}_{dev}"], times_min[f"{mode}_{dev}"] = time_evaluations_stats(f, pts, n)
            values[f"{mode}_{dev}"] = f.evaluate(pts)[0]
            if mode == "culled":
                rec[f"culled_{dev}_max_cell_items"] = f.grid.max_cell_items
            del f
    ref = times["brute_cpu"]
    for key, t in times.items():
        rec[f"{key}_eval_s"] = t
        rec[f"speedup_{key}"] = ref / t
    rec["eval_times_s"] = times
    rec["eval_times_min_s"] = times_min
    rec["cost_values"] = values
    rec["eval_time_s"] = min(v for k, v in times.items() if k.startswith("culled"))
    rec["rel_err_vs_brute"] = max(abs(values[f"culled_{d}"] - values[f"brute_{d}"]) / abs(values[f"brute_{d}"])
                                  for d in ["cpu", *[d for d in devices if d != "cpu"]])
    rec["paper_speedup"] = PAPER_KERNEL_SPEEDUP
    cuda = [d for d in devices if d != "cpu"]
    rec["gpu_speedup"] = max((rec[f"speedup_culled_{d}"] for d in cuda), default=None)
    rec["repeats"] = rec["median_of"] = None
    log("  [kernel_50k] " + ", ".join(f"{k} {v * 1e3:.3f} ms (x{ref / v:.1f})" for k, v in times.items()))
    return rec
