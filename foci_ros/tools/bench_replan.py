"""``foci bench --replan``: receding-horizon replanning on a simulated walk, and the
solver-option study (which IPOPT options pay off for full plans and warm replans).

Walk: the robot starts standing at a built-in scene's default start, a full plan is made, and
the robot follows the executing trajectory exactly (a perfect tracking controller) while the
replanner runs every ``1 / rate`` seconds of simulated time with the *measured* pose: the true
pose perturbed by N(0, 2 cm) per horizontal axis and N(0, 1 deg) in yaw (localization updates).
Each replan switches at its call time; a publishable replan replaces the executing trajectory.
Simulated time is not wall time: every replan is timed on its own (the whole
:meth:`Replanner.replan` call: shift, solve, check, continuity), solver builds included.

Records (variant ``replan``), one per scene and start mode: replans, replan_success (fraction
publishable), replan_time_s (median), replan_time_p95_s, continuity_error_m (max over published
replans: position of the new trajectory vs the executing one at the switch), iterations,
collision-free fraction of the candidates, whether the goal was reached; plus the scene's full
plan (guess + solve, median of repeats) for the full-plan targets.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

#: start modes of the walk: warm (shifted trajectory + multipliers), primal only, cold (A*)
MODES = {"warm": dict(warm=True, multipliers=True), "primal": dict(warm=True, multipliers=False),
         "cold": dict(warm=False, multipliers=False)}

#: the solver-option study: label -> config overrides (same queries, one run)
SOLVER_OPTIONS = {
    "baseline (config: L-BFGS history 5, SX, gradient scaling)": {},
    "MX expression graph": {"ipopt.expression_graph": "mx"},
    "no NLP scaling": {"ipopt.nlp_scaling_method": "none"},
    "exact Hessian (Gauss-Newton overlap)": {"ipopt.hessian_approximation": "exact"},
    "mu_strategy monotone": {"ipopt.mu_strategy": "monotone"},
    "L-BFGS history 50 (the earlier default)": {"ipopt.limited_memory_max_history": 50},
    "L-BFGS history 10": {"ipopt.limited_memory_max_history": 10},
    "warm push 1e-3": {"ipopt.warm_start_push": 1e-3},
    "warm push 1e-9": {"ipopt.warm_start_push": 1e-9},
    "warm mu_init 1e-1": {"ipopt.warm_start_mu_init": 1e-1},
    "warm mu_init 1e-5": {"ipopt.warm_start_mu_init": 1e-5},
}


def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def simulate_walk(planner, start: np.ndarray, goal: np.ndarray, *, rate_hz: float = 10.0,
                  pos_noise: float = 0.02, yaw_noise_deg: float = 1.0, seed: int = 0,
                  max_replans: int = 0, warm: bool = True, multipliers: bool = True,
                  prebuild: bool = True, live=None) -> dict[str, Any]:
    """Walk one query with replanning; per-replan lists and the first plan.

    Args:
        planner: a :class:`foci_ros.planner.Planner` on the scene.
        start, goal: (4,) poses [x, y, z, yaw], map frame.
        rate_hz: replanning rate in simulated time.
        pos_noise: std dev of the measured position per horizontal axis, metres.
        yaw_noise_deg: std dev of the measured yaw, degrees.
        max_replans: stop after this many replans (0: walk to the goal).
        warm / multipliers: start mode (:data:`MODES`).
        prebuild: build the next NLP shape between replans (:meth:`Replanner.prepare_next`, as
            the node does); its time is recorded as ``prebuild_time_s``, outside the replans.
        live: ``(LiveWorld, LiveLidar)``: the live layer on, as in the node: a scan at the true
            pose into the live world before every replan (outside the timed replan, the node's
            scan thread), and in the timed replan what the node's tick adds (the staged layer
            applied, the executing trajectory's re-check, the live gate on what it publishes).
    Returns:
        dict with ``plan`` (PlanResult), ``results`` (list of ReplanResult), ``goal_reached``,
        ``walk_s`` (simulated seconds), ``build_time_s`` (solver builds during the walk).
    """
    from ..replan import Replanner
    rng = np.random.default_rng(seed)
    rp = Replanner(planner)
    lw, lidar = live if live is not None else (None, None)
    if lw is not None:
        for k in range(3):                          # the layer sees the start before the plan
            _live_scan(lw, lidar, start, 0.1 * k - 0.3, seed)
    first = rp.plan(start, goal, 0.0)
    if lw is not None and first.success:
        lw.set_executing(first.poses[:, 0], first.poses[:, 1:])
    out: dict[str, Any] = {"plan": first, "results": [], "goal_reached": False, "walk_s": 0.0,
                           "prebuild_time_s": 0.0}
    if not first.success:
        return out
    builds0 = planner.optimizer.build_time_s
    if warm and prebuild:  # the node does this right after publishing the plan
        out["prebuild_time_s"] += rp.prepare_next(multipliers=multipliers)
    dt = 1.0 / rate_hz
    t = 0.0
    while True:
        t = round(t + dt, 9)
        true_pose, true_vel, _ = rp.current.state(t)
        measured = true_pose.copy()
        measured[:2] += rng.normal(0.0, pos_noise, 2)
        measured[3] += math.radians(yaw_noise_deg) * rng.normal()
        if rp.goal_reached(t, true_pose):
            out["goal_reached"] = True
            break
        if lw is not None:
            _live_scan(lw, lidar, true_pose, t, seed)
            t0 = time.perf_counter()
            lw.apply_pending()
            lw.collision(t)
            res = rp.replan(t, measured, true_vel, warm=warm, multipliers=multipliers)
            if res.publishable and res.plan is not None:
                if lw.gate(t + res.plan.poses[:, 0], res.plan.poses[:, 1:]) is None:
                    lw.set_executing(t + res.plan.poses[:, 0], res.plan.poses[:, 1:])
            res.total_time_s = time.perf_counter() - t0        # the replan and what live adds
        else:
            res = rp.replan(t, measured, true_vel, warm=warm, multipliers=multipliers)
        if warm and prebuild:  # between replans (as the node does), not inside the timed call
            out["prebuild_time_s"] += rp.prepare_next(multipliers=multipliers)
        if res.goal_reached:
            out["goal_reached"] = True
            break
        if res.trajectory is not None or res.reset:
            out["results"].append(res)
        if max_replans and len(out["results"]) >= max_replans:
            break
        if t > rp.current.end_time + 1.0:
            break
    out["walk_s"] = t
    out["build_time_s"] = planner.optimizer.build_time_s - builds0 - out["prebuild_time_s"]
    out["final"] = rp.current
    return out


def _live_scan(lw, lidar, pose: np.ndarray, t: float, seed: int) -> None:
    """One scan of the simulated LiDAR (0.2 m above the base) into the live world."""
    pts, o, _ = lidar.scan_map(pose, t, seed=seed * 100003 + int(round(t * 10)) + 1000)
    lw.on_scan(pts, o, t, base_pose=pose)


def walk_record(name: str, walk: dict, *, device: str, machine: str, mode: str) -> dict[str, Any]:
    """One ``replan`` record from :func:`simulate_walk`'s output."""
    res = walk["results"]
    pub = [r for r in res if r.publishable]
    times = [r.total_time_s for r in res]
    its = [r.iterations for r in res]
    cand_free = [r.plan.collision_free for r in res if r.plan is not None]
    first = walk["plan"]
    return {
        "variant": "replan", "scene": name, "device": device, "machine": machine, "mode": mode,
        "replans": len(res), "replan_success": (len(pub) / len(res)) if res else None,
        "replan_time_s": _pct(times, 50), "replan_time_p95_s": _pct(times, 95),
        "replan_time_max_s": _pct(times, 100),
        "replan_solve_time_s": _pct([r.solve_time_s for r in res], 50),
        # where the time goes: the overlap kernel inside the solve, IPOPT + CasADi (the rest of
        # the solve), and everything outside the solve (shift, check, continuity)
        "replan_kernel_time_s": _pct([r.trajectory.solve.eval_time_s for r in res
                                      if r.trajectory is not None and r.trajectory.solve is not None], 50),
        "replan_outside_solve_s": _pct([r.total_time_s - r.solve_time_s for r in res], 50),
        "replan_iterations": _pct(its, 50), "replan_iterations_p95": _pct(its, 95),
        "continuity_error_m": max((r.continuity_m for r in pub), default=None),
        "continuity_vel_error_mps": max((r.continuity_vel_mps for r in pub), default=None),
        "candidates_collision_free": (sum(cand_free) / len(cand_free)) if cand_free else None,
        "published_collision_free": all(r.plan.collision_free for r in pub),
        "resets": sum(r.reset for r in res), "goal_reached": walk["goal_reached"],
        "walk_s": walk["walk_s"], "solver_build_time_s": walk.get("build_time_s"),
        "prebuild_time_s": walk.get("prebuild_time_s"),
        "first_plan_success": first.success, "first_plan_total_s": first.total_time_s,
        "first_plan_iterations": first.ipopt_iterations,
        "reasons": sorted({r.reason for r in res if not r.publishable})[:5],
    }


def full_plan_times(planner, start, goal, repeats: int = 3, live=None) -> dict[str, Any]:
    """Median guess + solve time of the full plan (after one warm-up plan); with a live world,
    planned as the node plans a goal's first plan (:func:`foci_ros.follow.plan_gated`: the
    staged layer applied, the live gate on the result)."""
    from ..follow import plan_gated

    def plan():
        return plan_gated(planner, live, start, goal, 0.0)[0] if live is not None else planner.plan(start, goal)

    plan()
    rs = [plan() for _ in range(max(1, repeats))]
    return {"full_plan_s": float(np.median([r.initial_guess_time_s + r.solve_time_s for r in rs])),
            "full_plan_total_s": float(np.median([r.total_time_s for r in rs])),
            "full_plan_iterations": float(np.median([r.ipopt_iterations for r in rs])),
            "full_plan_success": all(r.success for r in rs)}


def bench_replan(names: Sequence[str], device: str, machine: str, *, config_path: str | None = None,
                 modes: Sequence[str] = ("warm",), max_replans: int = 0, repeats: int = 3,
                 live: Sequence[bool] = (False,), log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Every named built-in scene: full-plan time, then one walk per start mode; with ``live``
    (False, True) each of them without and with the live layer, back to back (``live`` key)."""
    from .. import scenes
    from ..planner import Planner
    from .bench_common import default_config
    out = []
    for name in names:
        built = scenes.build(name, seed=0)
        planner = Planner(built.scene, default_config(device, config_path))
        lidar = None
        for on in live:
            lw = None
            if on:
                from ..live_world import LiveWorld
                from .live_sim import LiveLidar
                lidar = lidar or LiveLidar(built.mesh_vertices, built.mesh_triangles)
                lw = LiveWorld(planner.world, planner.config, prepare=False)
                lw.layer.static.prepare()           # the node does it in the background at map load
            full = full_plan_times(planner, built.start, built.goal, repeats, live=lw)
            for mode in modes:
                walk = simulate_walk(planner, built.start, built.goal, max_replans=max_replans,
                                     live=(lw, lidar) if on else None, **MODES[mode])
                rec = walk_record(name, walk, device=device, machine=machine, mode=mode)
                rec.update(full)
                rec["live"] = on
                if lw is not None:
                    rec["live_changes"] = lw.changes            # false obstacles appeared / went
                    rec["live_obstacles_final"] = lw.layer.size()
                    rec["live_update_time_s"] = _pct(lw.counters.times, 50)
                    planner.world.remove_layer(lw.name)
                out.append(rec)
                log(("  [live on] " if on else "  [live off] ") + one_line(rec))
    return out


def solver_study(names: Sequence[str], device: str, machine: str, *, config_path: str | None = None,
                 max_replans: int = 30, repeats: int = 3,
                 log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Each :data:`SOLVER_OPTIONS` entry on the same queries: full plans (median of ``repeats``)
    and the first ``max_replans`` warm replans of the walk (same noise seed)."""
    from .. import scenes
    from ..planner import Planner
    from .bench_common import default_config
    out = []
    for name in names:
        built = scenes.build(name, seed=0)
        for label, overrides in SOLVER_OPTIONS.items():
            cfg = default_config(device, config_path, overrides)
            planner = Planner(built.scene, cfg)
            full = full_plan_times(planner, built.start, built.goal, repeats)
            walk = simulate_walk(planner, built.start, built.goal, max_replans=max_replans)
            rec = walk_record(name, walk, device=device, machine=machine, mode="warm")
            rec.update(full, variant="solver_option", option=label, overrides=overrides)
            out.append(rec)
            log(f"  [{label}] {one_line(rec)}")
    return out


def _f(v: Any, fmt: str = "{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


def one_line(rec: dict) -> str:
    return (f"  {rec['scene']} {rec['mode']} on {rec['device']}: full plan {_f(rec.get('full_plan_s'))} s "
            f"({_f(rec.get('full_plan_iterations'), '{:.0f}')} it); {rec['replans']} replans, "
            f"success {_f(rec['replan_success'], '{:.2f}')}, median {_f(rec['replan_time_s'])} s, "
            f"p95 {_f(rec['replan_time_p95_s'])} s, it {_f(rec['replan_iterations'], '{:.0f}')}, "
            f"continuity {_f(rec['continuity_error_m'], '{:.2e}')} m, goal {rec['goal_reached']}; "
            f"median solve {_f(rec.get('replan_solve_time_s'))} s (kernel {_f(rec.get('replan_kernel_time_s'))} s), "
            f"outside the solve {_f(rec.get('replan_outside_solve_s'))} s")


def markdown_table(runs: Sequence[dict]) -> str:
    """Replanning table (and the solver-option table when present)."""
    lines = ["| scene | device | start | full plan s (it) | replans | success | median s | p95 s | "
             "median it | continuity m | candidates collision-free | goal |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        if r["variant"] != "replan":
            continue
        mode = r["mode"] + (" + live" if r.get("live") else "")
        lines.append(
            f"| {r['scene']} | {r['device']} | {mode} | {_f(r['full_plan_s'])} "
            f"({_f(r['full_plan_iterations'], '{:.0f}')}) | {r['replans']} | "
            f"{_f(r['replan_success'], '{:.2f}')} | {_f(r['replan_time_s'])} | "
            f"{_f(r['replan_time_p95_s'])} | {_f(r['replan_iterations'], '{:.0f}')} | "
            f"{_f(r['continuity_error_m'], '{:.1e}')} | {_f(r['candidates_collision_free'], '{:.2f}')} | "
            f"{'yes' if r['goal_reached'] else 'no'} |")
    study = [r for r in runs if r["variant"] == "solver_option"]
    if study:
        lines += ["", "| scene | option | full plan s | full plan it | replan median s | replan p95 s | "
                  "replan median it | replan success |", "|---|---|---|---|---|---|---|---|"]
        for r in study:
            lines.append(f"| {r['scene']} | {r['option']} | {_f(r['full_plan_s'])} | "
                         f"{_f(r['full_plan_iterations'], '{:.0f}')} | {_f(r['replan_time_s'])} | "
                         f"{_f(r['replan_time_p95_s'])} | {_f(r['replan_iterations'], '{:.0f}')} | "
                         f"{_f(r['replan_success'], '{:.2f}')} |")
    return "\n".join(lines) + "\n"


def replan_cli(args, devices: Sequence[str], machine: str) -> int:
    """The ``--replan`` branch of ``foci bench`` (``args`` from its parser)."""
    names = args.scenes or (["corridor"] if args.quick else ["corridor", "pillars", "hall"])
    modes = [m.strip() for m in (args.replan_modes or "warm").split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad:
        print(f"foci bench: unknown replan mode(s) {bad}; choose from {','.join(MODES)}", file=sys.stderr)
        return 2
    try:
        load0 = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load0 = None
    runs: list[dict] = []
    t0 = time.perf_counter()
    for dev in devices:
        print(f"bench: replanning walk on {dev}: {' '.join(names)} ({', '.join(modes)})")
        runs += bench_replan(names, dev, machine, config_path=args.config, modes=modes,
                             max_replans=args.replan_max or (20 if args.quick else 0),
                             repeats=args.repeats or (1 if args.quick else 3),
                             live=(False, True) if args.replan_live else (False,))
        if args.solver_study:
            print(f"bench: solver-option study on {dev}")
            runs += solver_study(names, dev, machine, config_path=args.config,
                                 max_replans=args.replan_max or 30, repeats=args.repeats or 3)
    try:
        load1 = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load1 = None
    table = markdown_table(runs)
    print()
    print(f"machine: {machine}; load average at start {load0}, at end {load1}; "
          f"{time.perf_counter() - t0:.0f} s")
    print(table)
    if args.json:
        for r in runs:
            r.update(load_avg_start=load0, load_avg_end=load1)
        Path(args.json).write_text(json.dumps(runs, indent=1, default=float))
        print(f"bench: wrote {args.json} ({len(runs)} records)")
    ok = all(r["replans"] > 0 and r["published_collision_free"] for r in runs)
    return 0 if ok else 1
