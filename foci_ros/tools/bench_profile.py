"""``foci bench --profile SCENE``: where one solve's wall time goes (overlap evaluations, CasADi
glue, constraints, IPOPT itself), with IPOPT's own timing statistics and a few solver-option
experiments. Times are seconds.
"""
from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from typing import Any, Callable, Iterator

import numpy as np

from .bench_common import SolveRecorder, base_record, default_config, time_evaluations_stats
from .bench_machine import PeakMemory
from .bench_report import format_profile

__all__ = ["parse_ipopt_timing", "capture_fd_stdout", "ipopt_timing_solvers", "launch_only_time",
           "PROFILE_EXPERIMENTS", "profile_solve"]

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
    rec = base_record(scene_name, device, "profile", machine)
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
