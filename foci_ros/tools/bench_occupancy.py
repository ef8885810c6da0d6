"""``foci bench --occupancy``: the A* occupancy grid with means only and with extents, timed."""
from __future__ import annotations

import os
import time
from typing import Callable, Sequence

import numpy as np

__all__ = ["bench_occupancy"]


def bench_occupancy(scene_names: Sequence[str], sizes: Sequence[int], repeats: int,
                    log: Callable[[str], None] = print) -> list[dict]:
    """A* occupancy timing: ``build_occupancy`` (grid + graph) with means only and with extents,
    and the extent marking alone (:func:`foci_ros.guess.mark_extents`), best of ``repeats``.

    Scenes: the built-in ones and random ones of ``sizes`` Gaussians (20 m x 20 m x 2 m, log-normal
    sigmas around 5 cm, 1 % large flat ones of 0.3-1 m, seeded). Voxel, band and inflation as the
    planner uses them (defaults of the config). Seconds, wall clock, on this machine.
    """
    from .. import scenes
    from ..config import FociConfig
    from ..extents import mark_extents, mark_extents_warp
    from ..guess import build_occupancy
    from ..robot import anymal
    from ..splat import GaussianScene

    cfg, robot = FociConfig(), anymal()
    h = cfg.robot.planning_height
    band = (h - robot.box_size[2] / 2 - 0.05, h + robot.box_size[2] / 2 + 0.05)
    kw = dict(voxel_size=cfg.guess.voxel_size, inflation_radius=robot.half_width + cfg.guess.inflation,
              min_opacity=cfg.scene.min_opacity, planar_height=h, z_band=band,
              max_cells=cfg.guess.max_cells, sigma_extent=cfg.check.sigma_extent)
    inputs = [(n, scenes.build(n).scene) for n in scene_names]
    for n in sizes:
        rng = np.random.default_rng(n)
        sig = np.exp(rng.normal(np.log(0.05), 0.5, (n, 3)))
        big = rng.uniform(size=n) < 0.01
        sig[big] = np.column_stack([rng.uniform(0.3, 1.0, big.sum()), rng.uniform(0.05, 0.3, big.sum()),
                                    np.full(big.sum(), 1e-3)])
        q = rng.normal(size=(n, 4))
        inputs.append((f"random_{n}", GaussianScene(rng.uniform([0, 0, 0], [20, 20, 2], (n, 3)), sig,
                                                    q / np.linalg.norm(q, axis=1, keepdims=True),
                                                    rng.uniform(0.05, 1.0, n))))
    rows = []
    for name, sc in inputs:
        means, opac = sc.means.astype(np.float64), sc.opacities
        covs = sc.covariances.astype(np.float64)

        def best(fn):
            times = []
            for _ in range(max(repeats, 1)):
                t0 = time.perf_counter()
                out = fn()
                times.append(time.perf_counter() - t0)
            return min(times), out

        t_means, g_means = best(lambda: build_occupancy(means, opac, **kw))
        t_ext, g_ext = best(lambda: build_occupancy(means, opac, covariances=covs, **kw))
        keep = opac >= kw["min_opacity"]
        occ = np.zeros_like(g_ext.occupied)
        t_mark, _ = best(lambda: mark_extents_warp(occ, g_ext.origin[:2], g_ext.voxel_size, means,
                                                   sc.covariances, kw["sigma_extent"], band, keep))
        t_numpy, _ = best(lambda: mark_extents(occ, g_ext.origin[:2], g_ext.voxel_size, means[keep],
                                               covs[keep], kw["sigma_extent"], band))
        row = {"scene": name, "n_gaussians": len(sc), "cells": int(g_ext.n_cells),
               "build_means_s": t_means, "build_extent_s": t_ext, "mark_extents_s": t_mark,
               "mark_extents_numpy_s": t_numpy,
               "occupied_means": int(g_means.occupied.sum()), "occupied_extent": int(g_ext.occupied.sum())}
        try:
            row["load_avg"] = [round(v, 2) for v in os.getloadavg()]
        except OSError:
            pass
        rows.append(row)
        log(f"bench: occupancy {name:>16} N {len(sc):>8}: build means {t_means:.3f} s, extents "
            f"{t_ext:.3f} s (marking: Warp {t_mark:.3f} s, numpy {t_numpy:.3f} s); occupied cells {row['occupied_means']} -> "
            f"{row['occupied_extent']} of {row['cells']}")
    return rows
