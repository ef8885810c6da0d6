"""``foci bench``: the benchmark harness of the FOCI planner (scenes, kernel speed-up, sweeps).

Everything goes through the public :class:`foci_ros.planner.Planner` and
:class:`foci_ros.collision.OverlapField`, so the figures are those of the code the ROS node runs.
Stages (per Warp device; ``cuda`` is skipped with a note when Warp finds no CUDA device):

1. ``plan``       each built-in scene with its fixed default query: one warm-up plan (compiles
                  the Warp module, builds the IPOPT solver), then ``repeats`` plans; medians.
2. ``kernel_50k`` one cost + gradient evaluation, 50k Gaussians (pillars), ONE robot Gaussian,
                  K = 40: serial brute force on the CPU vs culled, on CPU and CUDA, in one record.
3. sweeps at a fixed query: ``size`` (N = 10k .. 1M at fixed density, :func:`pillar_field`),
   ``robot_M`` (M = 1, 3, 6, 12 robot Gaussians, :func:`robot_line`) and ``points_K``
   (K = 20 .. 160 collision samples) on the pillars scene.
4. ``profile``    (``--profile SCENE``) where one solve's wall time goes: overlap evaluations vs
                  CasADi function glue vs constraint evaluation vs IPOPT itself, per iteration,
                  with IPOPT's own timing statistics and a few solver-option experiments.

Output: a JSON list of run records (:data:`REQUIRED_KEYS` in each, plus the machine), a markdown
report and, when matplotlib imports, PNG plots. Only numpy, warp, casadi and the planner's own
dependencies are needed; psutil and matplotlib are optional.

Times are seconds (``*_s``), memory MiB (``*_mb``); ``eval_time_s`` is the median wall time of one
cost + gradient evaluation (``OverlapField.evaluate``) at the solved trajectory's K points.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from .bench_inputs import pillar_field, robot_line
from .bench_machine import PeakMemory, gpu_memory_used_mb, machine_info
from .bench_report import (PAPER, PAPER_KERNEL_SPEEDUP, REQUIRED_KEYS, format_profile, json_clean,
                           markdown_report, plot_sweeps, validate_runs)

SWEEPS: tuple[str, ...] = ("size", "robot", "points")

SIZE_FULL: tuple[int, ...] = (10_000, 30_000, 100_000, 300_000, 1_000_000)
SIZE_QUICK: tuple[int, ...] = (10_000, 50_000)
ROBOT_FULL: tuple[int, ...] = (1, 3, 6, 12)
ROBOT_QUICK: tuple[int, ...] = (1, 3)
POINTS_FULL: tuple[int, ...] = (20, 40, 80, 160)
POINTS_QUICK: tuple[int, ...] = (20, 40)

#: Brute-force cross-checks in sweeps are skipped above this many (point, robot, env) pairs on
#: the CPU (~12 M pairs / s single-threaded); the ``plan`` scenes are always checked.
BRUTE_PAIR_BUDGET_CPU = 60_000_000


# ----------------------------------------------------------------------------- machine, memory
def median(values: Sequence[float]) -> float | None:
    """Median of the finite values, ``None`` when there are none."""
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.median(vals)) if vals else None


def time_evaluations_stats(overlap, points: np.ndarray, n_calls: int = 20,
                           gradient: bool = True) -> tuple[float, float]:
    """(median, min) wall time (s) of one ``overlap.evaluate(points, gradient)`` over ``n_calls``.

    One untimed call first (compiles the kernel, allocates the buffers). Warp's ``numpy()``
    copy-back synchronises, so on CUDA each call is timed to completion. The minimum is the
    better estimate of the uncontended cost on a shared machine.
    """
    overlap.evaluate(points, gradient=gradient)
    times = []
    for _ in range(max(1, n_calls)):
        t0 = time.perf_counter()
        overlap.evaluate(points, gradient=gradient)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times))


def relative_error(culled, brute, points: np.ndarray) -> dict[str, float]:
    """Culled vs brute-force overlap at ``points``: value and gradient relative errors.

    Returns ``{"value": |dv| / |v|, "gradient": ||dg|| / ||g||, "max": max of the two,
    "brute_value": v, "brute_time_s": time of the brute-force evaluation}`` (denominators floored
    at 1e-300).
    """
    vc, gc = culled.evaluate(points, gradient=True)
    t0 = time.perf_counter()
    vb, gb = brute.evaluate(points, gradient=True)
    tb = time.perf_counter() - t0
    dv = abs(vc - vb) / max(abs(vb), 1e-300)
    dg = float(np.linalg.norm(gc - gb)) / max(float(np.linalg.norm(gb)), 1e-300)
    return {"value": float(dv), "gradient": dg, "max": float(max(dv, dg)),
            "brute_value": float(vb), "brute_time_s": tb}


def default_config(device: str, config_path: str | None = None, overrides: dict | None = None):
    """The planner configuration the CLI uses (``config/planner.yaml`` when readable), on ``device``.

    Falls back to the dataclass defaults when the parameter file cannot be read.
    """
    from ..config import FociConfig, default_config_path, load_config
    values = {"collision.device": device, **(overrides or {})}
    path = config_path or default_config_path()
    try:
        return load_config(path if Path(path).exists() else None, values)
    except Exception as exc:  # noqa: BLE001 - e.g. PyYAML missing: defaults are the same values
        if config_path:
            raise
        print(f"bench: note: {path} unreadable ({exc}); using the built-in defaults")
        return FociConfig().updated(values)


# ----------------------------------------------------------------------------- robots, scenes
class SolveRecorder:
    """Wraps ``planner.optimizer.solve`` to keep each solve's arguments and result.

    The planner calls ``self.optimizer.solve(...)``; an instance attribute shadows the method, so
    nothing in the planner changes. :attr:`calls` holds ``(args, kwargs, SolveResult)``.
    """

    def __init__(self, optimizer) -> None:
        self.optimizer = optimizer
        self._solve = optimizer.solve
        self.calls: list[tuple[tuple, dict, Any]] = []
        optimizer.solve = self

    def __call__(self, *args, **kwargs):
        res = self._solve(*args, **kwargs)
        self.calls.append((args, dict(kwargs), res))
        return res

    def clear(self) -> None:
        """Forget the recorded calls."""
        self.calls.clear()

    def last_points(self) -> np.ndarray:
        """(K, 4) collision samples of the last solve's optimised spline (what the NLP saw)."""
        from .. import spline
        args, kwargs, res = self.calls[-1]
        h = res.control.shape[0]
        k = int(kwargs["n_samples"])
        return spline.basis_matrix(h, spline.sample_progress(h, k), 0) @ res.control


def _base_record(scene: str, device: str, variant: str, machine: str) -> dict[str, Any]:
    rec: dict[str, Any] = {k: None for k in REQUIRED_KEYS}
    rec.update(scene=scene, device=device, variant=variant, machine=machine)
    return rec


def bench_plan(label: str, gscene, start: np.ndarray, goal: np.ndarray, *, device: str,
               variant: str, machine: str, repeats: int = 3, config=None, robot=None,
               n_eval_calls: int = 20, brute_check: bool | None = None,
               memory: PeakMemory | None = None, extra: dict | None = None,
               log: Callable[[str], None] = print) -> dict[str, Any]:
    """Plan one query ``repeats`` times after a warm-up plan; one record of medians.

    Args:
        label: scene name for the record.
        gscene: the GaussianScene.
        start, goal: (4,) [x, y, z, yaw] poses, map frame.
        device: Warp device (``cpu``, ``cuda:0``).
        variant: record variant (``plan``, ``size``, ``robot_M``, ``points_K``).
        machine: machine summary line.
        repeats: timed plans (medians are reported; per-run values under ``samples``).
        config: FociConfig (default: :func:`default_config` on ``device``).
        robot: RobotModel (default: the configured one, ANYmal).
        n_eval_calls: calls for the per-evaluation median.
        brute_check: cross-check culled vs brute force at the solution; ``None`` = only when
            cheap (:data:`BRUTE_PAIR_BUDGET_CPU` on the CPU, always on CUDA).
        memory: the peak-RSS meter.
        extra: more keys for the record.
    """
    from ..collision import OverlapField
    from ..planner import Planner
    cfg = config or default_config(device)
    memory = memory or PeakMemory()
    rec = _base_record(label, device, variant, machine)
    memory.reset()
    t0 = time.perf_counter()
    planner = Planner(gscene, cfg, robot=robot)
    construct = time.perf_counter() - t0
    rec.update(n_gaussians_input=len(gscene), n_gaussians=len(planner.scene),
               robot_gaussians=planner.robot.n_gaussians, robot=planner.robot.name,
               setup_time_s=float(getattr(planner, "setup_time_s", construct)),
               construct_time_s=construct, grid_build_time_s=planner.overlap.build_time_s,
               grid_cells=int(np.prod(planner.overlap.grid.dims)),
               max_cell_items=planner.overlap.grid.max_cell_items, chunk=planner.overlap.chunk,
               setup_peak_rss_mb=memory.peak_mb(), repeats=repeats, median_of=repeats,
               peak_rss_source=memory.source)
    rec.update(extra or {})
    recorder = SolveRecorder(planner.optimizer)
    t0 = time.perf_counter()
    warm = planner.plan(start, goal)
    rec["warmup_total_s"] = time.perf_counter() - t0
    keys = ("initial_guess_time_s", "solve_time_s", "total_time_s", "ipopt_iterations",
            "cost_evaluations", "eval_total_s", "peak_rss_mb", "attempts", "plan_cpu_s")
    samples: dict[str, list] = {k: [] for k in keys}
    results = []
    for _ in range(max(1, repeats)):
        recorder.clear()
        memory.reset()
        c0 = time.process_time()
        res = planner.plan(start, goal)
        cpu = time.process_time() - c0
        peak = memory.peak_mb()
        results.append(res)
        for k, v in (("initial_guess_time_s", res.initial_guess_time_s),
                     ("solve_time_s", res.solve_time_s), ("total_time_s", res.total_time_s),
                     ("ipopt_iterations", res.ipopt_iterations),
                     ("cost_evaluations", res.cost_evaluations), ("eval_total_s", res.eval_time_s),
                     ("peak_rss_mb", peak), ("attempts", res.attempts), ("plan_cpu_s", cpu)):
            samples[k].append(float(v))
    for k in keys:
        rec[k] = median(samples[k])
    for k in ("ipopt_iterations", "cost_evaluations", "attempts"):
        rec[k] = None if rec[k] is None else float(rec[k])
    last = results[-1]
    rec.update(success=all(r.success for r in results), collision_free=all(r.collision_free for r in results),
               code=last.code, message=last.message, warmup_success=bool(warm.success),
               min_clearance_m=None if not math.isfinite(last.min_clearance_m) else last.min_clearance_m,
               path_length_m=last.path_length_m, duration_s=last.duration_s, samples=samples)
    if device.startswith("cuda"):
        rec["gpu_mem_used_mb"] = gpu_memory_used_mb(device)
    if not recorder.calls:  # failed before the optimiser (guess failed, start occupied, ...)
        log(f"  {label}: no solve ({last.code}: {last.message})")
        return rec
    pts = recorder.last_points()
    rec["k_points"] = int(len(pts))
    rec["h_control"] = int(recorder.calls[-1][2].control.shape[0])
    rec["eval_time_s"], rec["eval_time_min_s"] = time_evaluations_stats(planner.overlap, pts, n_eval_calls)
    if rec["solve_time_s"] and rec["eval_total_s"] is not None:
        rec["eval_fraction"] = rec["eval_total_s"] / rec["solve_time_s"]
    if rec["solve_time_s"] and rec["ipopt_iterations"]:
        rec["solve_time_per_iter_s"] = rec["solve_time_s"] / rec["ipopt_iterations"]
    # brute force over exactly the Gaussians of the culled field (legged robots leave the
    # terrain below collision.step_height out of the cost): this measures the cut alone
    mask = planner.field_mask
    pairs = len(pts) * planner.robot.n_gaussians * int(mask.sum())
    if brute_check is None:
        brute_check = device != "cpu" or pairs <= BRUTE_PAIR_BUDGET_CPU
    if brute_check:
        brute = OverlapField(planner.scene.means[mask], planner.scene.covariances[mask], planner.robot,
                             brute_force=True, device=device, measure=planner.overlap.measure,
                             opacities=planner.scene.opacities[mask])
        err = relative_error(planner.overlap, brute, pts)
        rec.update(rel_err_vs_brute=err["max"], rel_err_value=err["value"],
                   rel_err_grad=err["gradient"], brute_eval_time_s=err["brute_time_s"],
                   cost_at_solution=err["brute_value"])
        del brute
    return rec


def bench_scenes(names: Sequence[str], device: str, repeats: int, machine: str, *,
                 config_path: str | None = None, n_eval_calls: int = 20,
                 memory: PeakMemory | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Stage 1: every named built-in scene with its default query (variant ``plan``)."""
    from .. import scenes
    out = []
    for name in names:
        t0 = time.perf_counter()
        built = scenes.build(name, seed=0)
        build_s = time.perf_counter() - t0
        paper = PAPER.get(name)
        rec = bench_plan(name, built.scene, built.start, built.goal, device=device, variant="plan",
                         machine=machine, repeats=repeats,
                         config=default_config(device, config_path), n_eval_calls=n_eval_calls,
                         brute_check=True, memory=memory,
                         extra={"scene_build_time_s": build_s,
                                "paper_guess_s": paper[1] if paper else None,
                                "paper_solve_s": paper[2] if paper else None})
        out.append(rec)
        log(_one_line(rec))
    return out


def _one_line(rec: dict) -> str:
    def f(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)
    return (f"  [{rec['variant']}] {rec['scene']} on {rec['device']}: N={rec['n_gaussians']} "
            f"M={rec['robot_gaussians']} K={rec['k_points']} setup {f(rec.get('setup_time_s'))} s, "
            f"guess {f(rec['initial_guess_time_s'])} s, solve {f(rec['solve_time_s'])} s, "
            f"{f(rec['ipopt_iterations'], '{:.0f}')} it, eval {f(rec['eval_time_s'] and rec['eval_time_s'] * 1e3, '{:.2f}')} ms, "
            f"rel err {f(rec['rel_err_vs_brute'], '{:.1e}')}, ok={rec.get('success')}")


# ----------------------------------------------------------------------------- kernel speed-up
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
    rec = _base_record("pillars", ",".join(["cpu", *[d for d in devices if d != "cpu"]]),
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


# ----------------------------------------------------------------------------- occupancy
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


# ----------------------------------------------------------------------------- sweeps
def bench_size(device: str, sizes: Sequence[int], repeats: int, machine: str, *,
               config_path: str | None = None, n_eval_calls: int = 20,
               memory: PeakMemory | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Size sweep (variant ``size``): pillar fields of growing area at fixed density."""
    out = []
    for n in sizes:
        t0 = time.perf_counter()
        fs = pillar_field(n)
        build_s = time.perf_counter() - t0
        rec = bench_plan("pillar_field", fs.scene, fs.start, fs.goal, device=device, variant="size",
                         machine=machine, repeats=repeats, config=default_config(device, config_path),
                         n_eval_calls=n_eval_calls, memory=memory,
                         extra={"n_target": n, "tiles": list(fs.tiles), "scene_build_time_s": build_s,
                                "description": fs.description})
        out.append(rec)
        log(_one_line(rec))
    return out


def bench_robot(device: str, ms: Sequence[int], repeats: int, machine: str, *,
                config_path: str | None = None, n_eval_calls: int = 20,
                memory: PeakMemory | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Robot sweep (variant ``robot_M``): :func:`robot_line` robots on the pillars scene."""
    from .. import scenes
    built = scenes.build("pillars", seed=0)
    out = []
    for m in ms:
        rec = bench_plan("pillars", built.scene, built.start, built.goal, device=device,
                         variant="robot_M", machine=machine, repeats=repeats,
                         config=default_config(device, config_path), robot=robot_line(m),
                         n_eval_calls=n_eval_calls, memory=memory)
        out.append(rec)
        log(_one_line(rec))
    return out


def bench_points(device: str, ks: Sequence[int], repeats: int, machine: str, *,
                 config_path: str | None = None, n_eval_calls: int = 20,
                 memory: PeakMemory | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Points sweep (variant ``points_K``): ``trajectory.samples = K`` on the pillars scene."""
    from .. import scenes
    built = scenes.build("pillars", seed=0)
    out = []
    for k in ks:
        rec = bench_plan("pillars", built.scene, built.start, built.goal, device=device,
                         variant="points_K", machine=machine, repeats=repeats,
                         config=default_config(device, config_path, {"trajectory.samples": int(k)}),
                         n_eval_calls=n_eval_calls, memory=memory, extra={"k_requested": int(k)})
        out.append(rec)
        log(_one_line(rec))
    return out


# ----------------------------------------------------------------------------- profiling
_TIMING_LINE = re.compile(r"^\s*([A-Za-z][A-Za-z0-9 ]*?)\.*:\s+([0-9.]+) \(sys:\s+([0-9.]+) wall:\s+([0-9.]+)\)")


def parse_ipopt_timing(text: str) -> dict[str, dict[str, float]]:
    """IPOPT's ``print_timing_statistics`` block: ``{name: {"cpu": s, "sys": s, "wall": s}}``.

    ``text`` may hold several solves; the last value of each name wins.
    """
    out: dict[str, dict[str, float]] = {}
    for line in text.splitlines():
        m = _TIMING_LINE.match(line)
        if m:
            out[m.group(1).strip()] = {"cpu": float(m.group(2)), "sys": float(m.group(3)),
                                       "wall": float(m.group(4))}
    return out


@contextlib.contextmanager
def capture_fd_stdout() -> Iterator[list[str]]:
    """Capture what native code (IPOPT) writes to file descriptor 1; the text lands in the list."""
    box: list[str] = []
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            yield box
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            tmp.seek(0)
            box.append(tmp.read().decode(errors="replace"))


@contextlib.contextmanager
def ipopt_timing_solvers(print_level: int = 3) -> Iterator[list]:
    """While active, ``casadi.nlpsol`` builds IPOPT solvers that print timing statistics.

    Yields the list of solver Functions built meanwhile (for their ``stats()``). The optimiser
    looks ``nlpsol`` up on the casadi module at build time, so nothing in it changes.
    """
    import casadi as ca
    orig = ca.nlpsol
    built: list = []

    def patched(name, plugin, nlp, opts=None, *rest):
        opts = dict(opts or {})
        if plugin == "ipopt":
            opts["ipopt.print_timing_statistics"] = "yes"
            opts["ipopt.print_level"] = max(int(opts.get("ipopt.print_level", 0)), print_level)
        solver = orig(name, plugin, nlp, opts, *rest)
        built.append(solver)
        return solver

    ca.nlpsol = patched
    try:
        yield built
    finally:
        ca.nlpsol = orig


def launch_only_time(overlap, points: np.ndarray, n_calls: int = 20) -> float | None:
    """Minimum time of the bare kernel launch + synchronise (no host copies), or ``None``."""
    try:
        return overlap.launch_time(points, n_calls)
    except Exception:  # noqa: BLE001 - the figure is optional
        return None


PROFILE_EXPERIMENTS: tuple[tuple[str, dict], ...] = (
    ("baseline (config)", {}),
    ("L-BFGS history 5", {"ipopt.limited_memory_max_history": 5}),
    ("L-BFGS history 10", {"ipopt.limited_memory_max_history": 10}),
    ("mu_strategy monotone", {"ipopt.mu_strategy": "monotone"}),
    ("max_iter 1 (fixed cost)", {"ipopt.max_iter": 1}),
)


def profile_solve(scene_name: str, device: str, machine: str, *, repeats: int = 3,
                  config_path: str | None = None, experiments: bool = True,
                  log: Callable[[str], None] = print) -> dict[str, Any]:
    """Where one scene's solve time goes (variant ``profile``).

    Builds the planner with IPOPT timing statistics on (print level 3, output captured), plans
    once to warm up, then ``repeats`` times; reports per solve and per iteration: IPOPT wall
    time, time inside ``OverlapField.evaluate`` (its ``stats.time_s``), the rest of the objective
    evaluations (CasADi MX + Python callback glue), constraint evaluations, and IPOPT's own work
    (linear solves, barrier updates, line search). With ``experiments`` the last solve is
    replayed with a few IPOPT options changed (same overlap field, same initial guess).
    """
    from .. import scenes
    from ..planner import Planner
    built = scenes.build(scene_name, seed=0)
    cfg = default_config(device, config_path)
    rec = _base_record(scene_name, device, "profile", machine)
    with ipopt_timing_solvers() as solvers:
        planner = Planner(built.scene, cfg)
        recorder = SolveRecorder(planner.optimizer)
        with capture_fd_stdout():
            planner.plan(built.start, built.goal)  # warm-up: compile, build the solver
        rows = []
        for _ in range(max(1, repeats)):
            recorder.clear()
            ov0 = planner.overlap.stats.time_s
            with capture_fd_stdout() as out:
                res = planner.plan(built.start, built.goal)
            text = out[0] if out else ""
            timing = parse_ipopt_timing(text)
            st = solvers[-1].stats() if solvers else {}
            sol = recorder.calls[-1][2] if recorder.calls else None
            wall = sum(c[2].solve_time_s for c in recorder.calls)
            ov = planner.overlap.stats.time_s - ov0
            # CasADi's timers cover the last solve only; scale to all attempts if several
            f_s = float(st.get("t_wall_nlp_f", 0.0)) + float(st.get("t_wall_nlp_grad_f", 0.0))
            g_s = float(st.get("t_wall_nlp_g", 0.0)) + float(st.get("t_wall_nlp_jac_g", 0.0))
            cb_s = float(st.get("t_wall_callback_fun", 0.0))  # IPOPT iteration callback (cancel check)
            last_wall = sol.solve_time_s if sol else wall
            last_ov = sol.eval_time_s if sol else ov
            its = sol.iterations if sol else 0
            rows.append({
                "attempts": len(recorder.calls), "iterations": its, "solve_wall_s": last_wall,
                "overlap_s": last_ov, "objective_glue_s": max(f_s - last_ov, 0.0),
                "constraints_s": g_s, "iteration_callback_s": cb_s,
                "ipopt_internal_s": max(last_wall - f_s - g_s - cb_s, 0.0),
                "n_call_callback_fun": st.get("n_call_callback_fun"),
                "n_call_nlp_f": st.get("n_call_nlp_f"), "n_call_nlp_grad_f": st.get("n_call_nlp_grad_f"),
                "n_call_nlp_g": st.get("n_call_nlp_g"), "n_call_nlp_jac_g": st.get("n_call_nlp_jac_g"),
                "cost_evaluations": sol.cost_evaluations if sol else None,
                "ipopt_timing": timing, "plan_total_s": res.total_time_s,
                "plan_guess_s": res.initial_guess_time_s, "plan_success": bool(res.success),
                "plan_solve_s": res.solve_time_s})
    best = sorted(rows, key=lambda r: r["solve_wall_s"])[len(rows) // 2]  # the median solve
    its = max(best["iterations"], 1)
    per_iter = {k.replace("_s", "_per_iter_s"): best[k] / its
                for k in ("solve_wall_s", "overlap_s", "objective_glue_s", "constraints_s",
                          "iteration_callback_s", "ipopt_internal_s")}
    tm = best["ipopt_timing"]

    def wall(name: str) -> float | None:
        return tm[name]["wall"] if name in tm else None

    rec.update(n_gaussians=len(planner.scene), robot_gaussians=planner.robot.n_gaussians,
               repeats=repeats, median_of=repeats, initial_guess_time_s=best["plan_guess_s"],
               solve_time_s=best["solve_wall_s"], total_time_s=best["plan_total_s"],
               ipopt_iterations=float(best["iterations"]), cost_evaluations=best["cost_evaluations"],
               success=best["plan_success"], breakdown=best, per_iteration=per_iter, runs=rows,
               ipopt_linear_solves_s=wall("PDSystemSolverTotal"),
               ipopt_backsolve_s=wall("LinearSystemBackSolve"),
               ipopt_update_barrier_s=wall("UpdateBarrierParameter"),
               ipopt_line_search_s=wall("ComputeAcceptableTrialPoint"),
               ipopt_function_evals_s=wall("Function Evaluations"),
               ipopt_overall_s=wall("OverallAlgorithm"),
               ipopt_overall_cpu_s=tm.get("OverallAlgorithm", {}).get("cpu"))
    if recorder.calls:
        args, kwargs, sol = recorder.calls[-1]
        pts = recorder.last_points()
        rec["k_points"] = len(pts)
        rec["h_control"] = sol.control.shape[0]
        rec["eval_time_s"], rec["eval_time_min_s"] = time_evaluations_stats(planner.overlap, pts, 20)
        rec["launch_only_time_s"] = launch_only_time(planner.overlap, pts, 20)
        rec["peak_rss_mb"] = PeakMemory().peak_mb()
        if experiments:
            rec["experiments"] = _profile_experiments(planner, cfg, args, kwargs, log)
    log(format_profile(rec))
    return rec


def _profile_experiments(planner, cfg, args: tuple, kwargs: dict,
                         log: Callable[[str], None]) -> list[dict]:
    """Replay one solve with IPOPT options changed; median of 3 solves each (solver built once)."""
    from ..optimizer import TrajectoryOptimizer
    out = []
    for label, opts in PROFILE_EXPERIMENTS:
        c = cfg.updated(opts)
        opt = TrajectoryOptimizer(planner.overlap, c)
        sols = [opt.solve(*args, **kwargs) for _ in range(3)]
        sols.sort(key=lambda s: s.solve_time_s)
        s = sols[1]
        out.append({"label": label, "options": opts, "iterations": s.iterations,
                    "solve_time_s": s.solve_time_s, "overlap_s": s.eval_time_s,
                    "non_overlap_per_iter_s": (s.solve_time_s - s.eval_time_s) / max(s.iterations, 1),
                    "status": s.status, "success": bool(s.success),
                    "collision_cost": s.objective.get("collision")})
    return out


def build_parser() -> argparse.ArgumentParser:
    """The ``foci bench`` argument parser."""
    p = argparse.ArgumentParser(prog="foci bench", description=__doc__.split("\n")[0])
    p.add_argument("--scenes", nargs="+", default=None, help="built-in scenes (default: corridor pillars hall)")
    p.add_argument("--devices", nargs="+", default=["cpu", "cuda"], help="Warp devices (cuda skipped if absent)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed plans per scene after the warm-up (default 3; 1 with --quick; sweeps use min(repeats, 2))")
    p.add_argument("--json", help="write the run records here")
    p.add_argument("--report", help="write DIR/benchmarks.md and the PNG plots here")
    p.add_argument("--quick", action="store_true", help="corridor only, 1 repeat, small sweeps (< 60 s on a laptop CPU)")
    p.add_argument("--sweeps", default=None,
                   help="comma list from size,robot,points; 'none' for no sweeps (default: all)")
    p.add_argument("--skip-plan", action="store_true", help="skip the scene benchmarks")
    p.add_argument("--skip-kernel", action="store_true", help="skip the 50k kernel speed-up")
    p.add_argument("--profile", nargs="?", const="pillars", default=None, metavar="SCENE",
                   help="profile one scene's solve (default scene: pillars)")
    p.add_argument("--sizes", type=lambda s: [int(float(v)) for v in s.split(",")], default=None,
                   help="comma list of N for the size sweep (overrides the default)")
    p.add_argument("--config", help="planner parameter YAML (default: config/planner.yaml)")
    p.add_argument("--occupancy", action="store_true",
                   help="time the A* occupancy grid (means vs extents) on the built-in scenes and on "
                        "--occupancy-sizes random Gaussians, instead of the other stages")
    p.add_argument("--occupancy-sizes", type=lambda s: [int(float(v)) for v in s.split(",")],
                   default=[1_000_000], help="with --occupancy: Gaussian counts of the random scenes")
    p.add_argument("--replan", action="store_true",
                   help="receding-horizon replanning on a simulated walk per scene (bench_replan.py) "
                        "instead of the other stages")
    p.add_argument("--replan-modes", default="warm",
                   help="with --replan: start modes, comma-separated from warm,primal,cold")
    p.add_argument("--replan-max", type=int, default=0,
                   help="with --replan: replans per walk (0: walk to the goal; --quick: 20)")
    p.add_argument("--solver-study", action="store_true",
                   help="with --replan: also every solver option of bench_replan.SOLVER_OPTIONS")
    return p


def resolve_devices(requested: Sequence[str]) -> tuple[list[str], list[str]]:
    """Warp device names for the requested ones, and notes on those skipped."""
    from ..collision import resolve_device
    devices, notes = [], []
    for d in requested:
        try:
            name = resolve_device(d)
        except RuntimeError as exc:
            notes.append(f"skipping device '{d}': {exc}")
            continue
        if name not in devices:
            devices.append(name)
    return devices, notes


def bench_cli(argv: Sequence[str] | None = None) -> int:
    """``foci bench ...``: run the stages, print the report, write JSON / markdown / plots.

    Returns 0 when the records pass :func:`validate_runs`, 1 otherwise, 2 on bad arguments.
    """
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    if args.repeats is not None and args.repeats < 1:
        print("foci bench: --repeats must be >= 1", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    quick = args.quick
    scene_names = args.scenes or (["corridor"] if quick else ["corridor", "pillars", "hall"])
    repeats = args.repeats or (1 if quick else 3)
    if args.sweeps is None:
        sweeps = list(SWEEPS)
    elif args.sweeps.strip().lower() in ("", "none"):
        sweeps = []
    else:
        sweeps = [s.strip() for s in args.sweeps.split(",") if s.strip()]
        bad = [s for s in sweeps if s not in SWEEPS]
        if bad:
            print(f"foci bench: unknown sweep(s) {bad}; choose from {','.join(SWEEPS)}", file=sys.stderr)
            return 2
    devices, notes = resolve_devices(args.devices)
    for n in notes:
        print(f"bench: note: {n}")
    if not devices:
        print("foci bench: no usable device", file=sys.stderr)
        return 2
    machine = machine_info()
    msum = machine["summary"]
    print(f"bench: machine {msum}; devices {', '.join(devices)}; repeats {repeats}"
          f"{' (quick)' if quick else ''}")
    if args.replan:
        from .bench_replan import replan_cli
        return replan_cli(args, devices, msum)
    if args.occupancy:
        rows = bench_occupancy(scene_names, args.occupancy_sizes, repeats)
        if args.json:
            Path(args.json).write_text(json.dumps([{**r, "machine": msum} for r in rows], indent=1))
        return 0
    memory = PeakMemory()
    n_eval = 5 if quick else 20
    sweep_repeats = 1 if quick else min(repeats, 2)
    runs: list[dict] = []

    def stage(title: str, fn: Callable[[], Any]) -> None:
        """Run one stage; a missing optional package skips it with a note instead of failing."""
        print(f"bench: {title}")
        try:
            got = fn()
        except ImportError as exc:
            notes.append(f"{title} skipped: {exc}")
            print(f"bench: note: {title} skipped: {exc}")
            return
        runs.extend(got if isinstance(got, list) else [got])

    if not args.skip_kernel:
        stage("kernel speed-up at 50k Gaussians, one robot Gaussian, K = 40",
              lambda: bench_kernel(devices, msum, quick=quick))
    for dev in devices:
        kw = dict(config_path=args.config, n_eval_calls=n_eval, memory=memory)
        if not args.skip_plan:
            stage(f"scenes {' '.join(scene_names)} on {dev}",
                  lambda: bench_scenes(scene_names, dev, repeats, msum, **kw))
        if "size" in sweeps:
            sizes = args.sizes or (SIZE_QUICK if quick else SIZE_FULL)
            stage(f"size sweep on {dev}: N ~ {list(sizes)}",
                  lambda: bench_size(dev, sizes, sweep_repeats, msum, **kw))
        if "robot" in sweeps:
            stage(f"robot sweep on {dev}",
                  lambda: bench_robot(dev, ROBOT_QUICK if quick else ROBOT_FULL, sweep_repeats, msum, **kw))
        if "points" in sweeps:
            stage(f"points sweep on {dev}",
                  lambda: bench_points(dev, POINTS_QUICK if quick else POINTS_FULL, sweep_repeats, msum, **kw))
        if args.profile:
            stage(f"profile of {args.profile} on {dev}",
                  lambda: profile_solve(args.profile, dev, msum, repeats=max(repeats, 1),
                                        config_path=args.config, experiments=not quick))
    elapsed = time.perf_counter() - t_start
    try:
        machine["load_avg_end"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        pass
    for r in runs:
        r["bench_wall_s"] = elapsed
    command = "foci bench " + " ".join(argv if argv is not None else sys.argv[1:])
    report = markdown_report(runs, machine, command=command,
                             notes=[*notes, f"whole bench took {elapsed:.0f} s"])
    if args.report:
        out = Path(args.report)
        out.mkdir(parents=True, exist_ok=True)
        pngs, note = plot_sweeps(runs, out)
        if note:
            print(f"bench: note: {note}")
            report += f"\n- note: {note}\n"
        elif pngs:
            report += "\n## Plots\n\n" + "\n".join(f"![{p.stem}]({p.name})" for p in pngs) + "\n"
        (out / "benchmarks.md").write_text(report)
        print(f"bench: wrote {out / 'benchmarks.md'}" + (f" and {len(pngs)} plots" if pngs else ""))
    print()
    print(report)
    if args.json:
        payload = [json_clean({**r, "machine_info": machine}) for r in runs]
        Path(args.json).write_text(json.dumps(payload, indent=1, allow_nan=False))
        print(f"bench: wrote {args.json} ({len(runs)} records)")
    errors = validate_runs(runs)
    for e in errors:
        print(f"bench: schema: {e}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(bench_cli())
