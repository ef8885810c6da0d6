"""``foci bench`` stages 1 and 3: full plans of the built-in scenes and the size, robot and
points sweeps, all through :func:`bench_plan` (the public :class:`foci_ros.planner.Planner`).

Times are seconds (``*_s``), memory MiB (``*_mb``); ``eval_time_s`` is the median wall time of one
cost + gradient evaluation (``OverlapField.evaluate``) at the solved trajectory's K points.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Sequence

import numpy as np

from .bench_common import (SolveRecorder, base_record, default_config, median, relative_error,
                           time_evaluations_stats)
from .bench_inputs import pillar_field, robot_line
from .bench_machine import PeakMemory, gpu_memory_used_mb
from .bench_report import PAPER

__all__ = ["bench_plan", "bench_scenes", "bench_size", "bench_robot", "bench_points", "one_line"]

#: Brute-force cross-checks in sweeps are skipped above this many (point, robot, env) pairs on
#: the CPU (~12 M pairs / s single-threaded); the ``plan`` scenes are always checked.
BRUTE_PAIR_BUDGET_CPU = 60_000_000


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
    rec = base_record(label, device, variant, machine)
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
               code=str(last.code), message=last.message, warmup_success=bool(warm.success),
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
    # brute force over exactly the Gaussians of the culled field (the world's cost Gaussians,
    # its padded robot): this measures the cut alone
    means, covs, opac, weights = planner.world.field_gaussians
    pairs = len(pts) * planner.robot.n_gaussians * len(means)
    if brute_check is None:
        brute_check = device != "cpu" or pairs <= BRUTE_PAIR_BUDGET_CPU
    if brute_check:
        brute = OverlapField(means, covs, planner.world.cost_robot, brute_force=True, device=device,
                             measure=planner.overlap.measure, opacities=opac, weights=weights)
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
        log(one_line(rec))
    return out


def one_line(rec: dict) -> str:
    def f(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)
    return (f"  [{rec['variant']}] {rec['scene']} on {rec['device']}: N={rec['n_gaussians']} "
            f"M={rec['robot_gaussians']} K={rec['k_points']} setup {f(rec.get('setup_time_s'))} s, "
            f"guess {f(rec['initial_guess_time_s'])} s, solve {f(rec['solve_time_s'])} s, "
            f"{f(rec['ipopt_iterations'], '{:.0f}')} it, eval {f(rec['eval_time_s'] and rec['eval_time_s'] * 1e3, '{:.2f}')} ms, "
            f"rel err {f(rec['rel_err_vs_brute'], '{:.1e}')}, ok={rec.get('success')}")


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
        log(one_line(rec))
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
        log(one_line(rec))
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
        log(one_line(rec))
    return out
