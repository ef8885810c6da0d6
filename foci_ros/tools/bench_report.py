"""Records, targets and reports of ``foci bench``: the record schema and its validation, the
targets table, the markdown report and the sweep plots."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np


#: Keys every run record carries (``None`` where a figure does not apply or was not measured).
REQUIRED_KEYS: tuple[str, ...] = (
    "scene", "device", "variant", "n_gaussians", "robot_gaussians", "k_points",
    "initial_guess_time_s", "solve_time_s", "total_time_s", "ipopt_iterations",
    "cost_evaluations", "eval_time_s", "peak_rss_mb", "rel_err_vs_brute", "machine")
#: Variants whose records come from full plans (every timing key must be a positive number).

#: Variants whose records come from full plans (every timing key must be a positive number).
PLAN_VARIANTS: tuple[str, ...] = ("plan", "size", "robot_M", "points_K")
#: The sweeps ``--sweeps`` accepts.

#: Paper figures (i7-8750H + RTX 2070 Max-Q, 3-Gaussian robot): (N, guess s, solve s).
PAPER: dict[str, tuple[int, float, float]] = {
    "corridor": (24_000, 0.24, 0.47), "pillars": (49_000, 0.25, 0.45),
    "hall": (243_000, 0.22, 2.12), "stonehenge": (138_000, 0.55, 0.83)}
#: Paper: GPU collision functor vs serial CPU at 50k Gaussians, one robot Gaussian.

#: Paper: GPU collision functor vs serial CPU at 50k Gaussians, one robot Gaussian.
PAPER_KERNEL_SPEEDUP = 320.0

def loglog_slope(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Least-squares slope of log(y) over log(x) (``None`` with fewer than 2 valid points)."""
    pts = [(float(a), float(b)) for a, b in zip(x, y)
           if a is not None and b is not None and a > 0 and b > 0]
    if len(pts) < 2:
        return None
    lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(lx, ly, 1)[0])

def format_profile(rec: dict) -> str:
    """Markdown tables of a ``profile`` record."""
    b = rec.get("breakdown") or {}
    if not b:
        return "(no profile)"
    w = b["solve_wall_s"] or 1e-12
    its = b["iterations"]
    lines = [f"Profile of one `{rec['scene']}` solve on `{rec['device']}` (N = {rec['n_gaussians']}, "
             f"K = {rec.get('k_points')}, H = {rec.get('h_control')}; median of {rec['repeats']} "
             f"solves, {its} IPOPT iterations, {b['cost_evaluations']} overlap evaluations):", "",
             "| part | total ms | per iteration ms | share |", "|---|---:|---:|---:|"]
    for label, key in (("IPOPT solve (wall)", "solve_wall_s"),
                       ("overlap evaluations (`OverlapField.evaluate`)", "overlap_s"),
                       ("objective glue (CasADi MX jerk/goal terms + Python callback)", "objective_glue_s"),
                       ("constraints + Jacobian (CasADi MX)", "constraints_s"),
                       ("IPOPT iteration callback (Python, cancel check)", "iteration_callback_s"),
                       ("IPOPT itself (linear algebra, barrier, line search)", "ipopt_internal_s")):
        v = b[key]
        lines.append(f"| {label} | {v * 1e3:.1f} | {v / max(its, 1) * 1e3:.2f} | {v / w:.0%} |")
    tm = b.get("ipopt_timing") or {}
    if tm:
        lines += ["", "IPOPT's own timing statistics (wall ms) of that solve:", "",
                  "| IPOPT timer | wall ms | cpu ms |", "|---|---:|---:|"]
        for name in ("OverallAlgorithm", "UpdateBarrierParameter", "ComputeSearchDirection",
                     "ComputeAcceptableTrialPoint", "CheckConvergence", "PDSystemSolverTotal",
                     "StdAugSystemSolverMultiSolve", "LinearSystemBackSolve",
                     "LinearSystemFactorization", "Function Evaluations", "Objective function",
                     "Objective function gradient", "Inequality constraint Jacobian"):
            if name in tm:
                lines.append(f"| {name} | {tm[name]['wall'] * 1e3:.1f} | {tm[name]['cpu'] * 1e3:.1f} |")
    ev, lo = rec.get("eval_time_min_s"), rec.get("launch_only_time_s")
    if ev:
        lines += ["", f"One evaluation (min of 20): {ev * 1e3:.3f} ms through `OverlapField.evaluate`"
                  + (f", {lo * 1e3:.3f} ms for the bare launch + synchronise (host glue: copy-in, "
                     f"two zeroings, two copy-backs: {(ev - lo) * 1e3:.3f} ms)" if lo else "") + "."]
    ex = rec.get("experiments")
    if ex:
        lines += ["", "Replays of the same solve with IPOPT options changed (median of 3):", "",
                  "| variant | iterations | solve ms | overlap ms | non-overlap ms / iteration | status |",
                  "|---|---:|---:|---:|---:|---|"]
        for e in ex:
            lines.append(f"| {e['label']} | {e['iterations']} | {e['solve_time_s'] * 1e3:.1f} | "
                         f"{e['overlap_s'] * 1e3:.1f} | {e['non_overlap_per_iter_s'] * 1e3:.2f} | {e['status']} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- validation


def _is_pos(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def validate_runs(runs: Sequence[dict]) -> list[str]:
    """Schema problems of a run list (empty when fine).

    Every record has :data:`REQUIRED_KEYS`; plan-like records (:data:`PLAN_VARIANTS`) have
    finite positive counts and times (``rel_err_vs_brute`` null or finite >= 0); the kernel
    record has a positive ``eval_time_s`` and brute-force CPU time.
    """
    errors = []
    for i, r in enumerate(runs):
        tag = f"run {i} ({r.get('variant')}/{r.get('scene')}/{r.get('device')})"
        missing = [k for k in REQUIRED_KEYS if k not in r]
        if missing:
            errors.append(f"{tag}: missing {missing}")
            continue
        if r["variant"] in PLAN_VARIANTS:
            for k in ("n_gaussians", "robot_gaussians", "k_points", "initial_guess_time_s",
                      "solve_time_s", "total_time_s", "ipopt_iterations", "cost_evaluations",
                      "eval_time_s", "peak_rss_mb"):
                if not _is_pos(r[k]):
                    errors.append(f"{tag}: {k} = {r[k]!r} is not a finite positive number")
        elif r["variant"] in ("kernel_50k", "profile"):
            for k in ("n_gaussians", "robot_gaussians", "eval_time_s"):
                if not _is_pos(r[k]):
                    errors.append(f"{tag}: {k} = {r[k]!r} is not a finite positive number")
        else:
            errors.append(f"{tag}: unknown variant")
        e = r["rel_err_vs_brute"]
        if e is not None and not (isinstance(e, (int, float)) and math.isfinite(e) and e >= 0):
            errors.append(f"{tag}: rel_err_vs_brute = {e!r}")
    return errors


# ----------------------------------------------------------------------------- report


def _f(v: Any, fmt: str = "{:.3f}") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def _ms(v: Any) -> str:
    return _f(None if v is None else v * 1e3, "{:.2f}")


def _eval_t(r: dict) -> float | None:
    """Per-evaluation time for scaling checks: the min of the timed calls where recorded."""
    return r.get("eval_time_min_s") or r.get("eval_time_s")


def evaluate_targets(runs: Sequence[dict]) -> list[dict[str, Any]]:
    """The project's performance targets against these runs: ``[{target, measured, met}]``.

    ``met`` is ``None`` where nothing was measured for a target.
    """
    out: list[dict[str, Any]] = []
    plans = [r for r in runs if r["variant"] == "plan"]

    def gs(r: dict) -> float | None:
        a, b = r.get("initial_guess_time_s"), r.get("solve_time_s")
        return None if a is None or b is None else a + b

    def add(target: str, measured: str, met: bool | None) -> None:
        out.append({"target": target, "measured": measured, "met": met})

    for dev_kind, limits in (("cpu", {"pillars": 1.0, "hall": 3.0}),
                             ("cuda", {"corridor": 0.05, "pillars": 0.05, "hall": 0.15})):
        for scene, lim in limits.items():
            rs = [r for r in plans if r["scene"] == scene and r["device"].startswith(dev_kind)]
            label = f"{scene}: guess + solve <= {lim:g} s on {'this CPU' if dev_kind == 'cpu' else 'the GPU'}"
            if not rs:
                add(label, "not run", None)
                continue
            for r in rs:
                v = gs(r)
                ok = v is not None and v <= lim and bool(r.get("success"))
                add(label + f" ({r['device']})", f"{_f(v)} s" + ("" if r.get("success") else " (plan failed)"), ok)
    guesses = [r for r in plans if r["device"] == "cpu"]
    if guesses:
        worst = max(guesses, key=lambda r: r["initial_guess_time_s"] or 0)
        add("initial guess <= 0.1 s on every scene (CPU)",
            f"max {_f(worst['initial_guess_time_s'])} s ({worst['scene']})",
            all((r["initial_guess_time_s"] or 1e9) <= 0.1 for r in guesses))
    errs = [r for r in plans if r.get("rel_err_vs_brute") is not None]
    if errs:
        worst = max(errs, key=lambda r: r["rel_err_vs_brute"])
        add("culled vs brute force within 1e-4 relative on every scene (value and gradient)",
            f"max {worst['rel_err_vs_brute']:.1e} ({worst['scene']}, {worst['device']})",
            all(r["rel_err_vs_brute"] <= 1e-4 for r in errs))
    for r in runs:
        if r["variant"] == "kernel_50k":
            g = r.get("gpu_speedup")
            add("kernel at 50k, M = 1: GPU culled >= 300x serial brute-force CPU",
                "no CUDA device in this run" if g is None else f"{g:.0f}x", None if g is None else g >= 300)
    for variant, key, what in (("robot_M", "robot_gaussians", "M"), ("points_K", "k_points", "K")):
        for dev in sorted({r["device"] for r in runs if r["variant"] == variant}):
            rs = sorted([r for r in runs if r["variant"] == variant and r["device"] == dev],
                        key=lambda r: r[key] or 0)
            s_eval = loglog_slope([r[key] for r in rs], [_eval_t(r) for r in rs])
            s_iter = loglog_slope([r[key] for r in rs], [r.get("solve_time_per_iter_s") for r in rs])
            if s_eval is None:
                continue
            add(f"time linear or better in {what} ({dev}): log-log slope of per-eval time (min of calls) <= 1.1",
                f"per-eval slope {s_eval:.2f}, solve-per-iteration slope {_f(s_iter, '{:.2f}')}",
                s_eval <= 1.1)
    for dev in sorted({r["device"] for r in runs if r["variant"] == "size"}):
        rs = sorted([r for r in runs if r["variant"] == "size" and r["device"] == dev],
                    key=lambda r: r["n_gaussians"] or 0)
        ev = [_eval_t(r) for r in rs]
        s_eval = loglog_slope([r["n_gaussians"] for r in rs], ev)
        s_iter = loglog_slope([r["n_gaussians"] for r in rs], [r.get("solve_time_per_iter_s") for r in rs])
        if s_eval is None:
            continue
        ratio = max(ev) / min(ev)
        add(f"flat in N at fixed density ({dev}): per-eval time (min of calls) max/min <= 1.5 over "
            f"{rs[0]['n_gaussians']}..{rs[-1]['n_gaussians']}",
            f"max/min {ratio:.2f}, slope {s_eval:.3f}; solve-per-iteration slope {_f(s_iter, '{:.3f}')}",
            ratio <= 1.5)
    return out


def markdown_report(runs: Sequence[dict], machine: dict, *, command: str = "",
                    notes: Sequence[str] = ()) -> str:
    """The markdown report of a bench run (machine, tables, targets)."""
    L: list[str] = ["# foci bench report", "",
                    f"Machine: **{machine['summary']}**; {machine['platform']}; Python {machine['python']}, "
                    f"numpy {machine['numpy']}, Warp {machine['warp']}, CasADi {machine.get('casadi')}.", ""]
    if command:
        L += [f"Command: `{command}`", ""]
    if machine.get("load_avg"):
        L += [f"Load average (1/5/15 min) at the start: {machine['load_avg']}"
              + (f", at the end: {machine['load_avg_end']}" if machine.get("load_avg_end") else "")
              + f" on {machine['cores']} cores.", ""]
    L += ["Times are medians over the repeats after one warm-up plan (kernels compiled, solver "
          "built); the machine may be shared, so single figures are noisy. `per-eval` is the "
          "median wall time of one cost + gradient evaluation at the solution's K points "
          "(`min` columns: the fastest of those calls, the better uncontended estimate).", ""]
    for n in notes:
        L.append(f"- note: {n}")
    if notes:
        L.append("")
    plans = [r for r in runs if r["variant"] == "plan"]
    if plans:
        L += ["## Scenes (default queries)", "",
              "| scene | device | N | M | K | setup s | guess s | solve s | guess+solve s | paper guess / solve s "
              "| plan CPU s | iters | evals | per-eval ms | eval share | rel. err vs brute | peak RSS MB | success |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---|"]
        for r in plans:
            gs = None if r["solve_time_s"] is None else (r["initial_guess_time_s"] or 0) + r["solve_time_s"]
            paper = (f"{r['paper_guess_s']:.2f} / {r['paper_solve_s']:.2f}" if r.get("paper_guess_s") else "–")
            L.append(f"| {r['scene']} | {r['device']} | {r['n_gaussians']} | {r['robot_gaussians']} | "
                     f"{_f(r['k_points'], '{}')} | {_f(r.get('setup_time_s'), '{:.2f}')} | "
                     f"{_f(r['initial_guess_time_s'], '{:.4f}')} | {_f(r['solve_time_s'])} | {_f(gs)} | {paper} | "
                     f"{_f(r.get('plan_cpu_s'))} | {_f(r['ipopt_iterations'], '{:.0f}')} | {_f(r['cost_evaluations'], '{:.0f}')} | "
                     f"{_ms(r['eval_time_s'])} | {_f(r.get('eval_fraction'), '{:.0%}')} | "
                     f"{_f(r['rel_err_vs_brute'], '{:.1e}')} | {_f(r['peak_rss_mb'], '{:.0f}')} | "
                     f"{r.get('success')} |")
        L.append("")
    for r in runs:
        if r["variant"] != "kernel_50k":
            continue
        L += [f"## Kernel at 50k Gaussians (N = {r['n_gaussians']}, M = 1, K = {r['k_points']})", "",
              "| kernel | device | per-eval ms (median) | min ms | speed-up vs serial brute-force CPU (median / min) |",
              "|---|---|---:|---:|---:|"]
        tmin = r.get("eval_times_min_s") or {}
        for key, t in r["eval_times_s"].items():
            mode, dev = key.split("_", 1)
            m = tmin.get(key)
            L.append(f"| {mode} | {dev} | {t * 1e3:.3f} | {_ms(m)} | {r['eval_times_s']['brute_cpu'] / t:.1f}x"
                     + (f" / {tmin['brute_cpu'] / m:.1f}x" if m and tmin.get("brute_cpu") else "") + " |")
        L += ["", f"Paper: GPU functor {PAPER_KERNEL_SPEEDUP:.0f}x the serial CPU one; target >= 300x. "
              f"Culled vs brute-force value: max relative difference {r['rel_err_vs_brute']:.1e}.", ""]
    for variant, title, key, label in (("size", "Size sweep (fixed density, fixed 18 m query)", "n_gaussians", "N"),
                                       ("robot_M", "Robot sweep (pillars)", "robot_gaussians", "M"),
                                       ("points_K", "Points sweep (pillars)", "k_points", "K")):
        rs = [r for r in runs if r["variant"] == variant]
        if not rs:
            continue
        L += [f"## {title}", "",
              f"| {label} | device | N | M | K | setup s | per-eval ms | min ms | solve s | iters | solve / iter ms "
              "| guess s | rel. err | success |", "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        for r in sorted(rs, key=lambda r: (r["device"], r[key] or 0)):
            L.append(f"| {r[key]} | {r['device']} | {r['n_gaussians']} | {r['robot_gaussians']} | "
                     f"{_f(r['k_points'], '{}')} | {_f(r.get('setup_time_s'), '{:.2f}')} | "
                     f"{_ms(r['eval_time_s'])} | {_ms(r.get('eval_time_min_s'))} | {_f(r['solve_time_s'])} | "
                     f"{_f(r['ipopt_iterations'], '{:.0f}')} | {_ms(r.get('solve_time_per_iter_s'))} | {_f(r['initial_guess_time_s'], '{:.4f}')} | "
                     f"{_f(r['rel_err_vs_brute'], '{:.1e}')} | {r.get('success')} |")
        L.append("")
    for r in runs:
        if r["variant"] == "profile":
            L += ["## Profile", "", format_profile(r), ""]
    targets = evaluate_targets(runs)
    if targets:
        L += ["## Targets", "", "| target | measured | met |", "|---|---|---|"]
        for t in targets:
            met = "n/a" if t["met"] is None else ("met" if t["met"] else "**not met**")
            L.append(f"| {t['target']} | {t['measured']} | {met} |")
        L.append("")
    return "\n".join(L)


def plot_sweeps(runs: Sequence[dict], out_dir: str | Path) -> tuple[list[Path], str | None]:
    """``time_vs_N.png``, ``time_vs_M.png``, ``time_vs_K.png`` in ``out_dir`` (small PNGs).

    Returns (written paths, a note when matplotlib is missing).
    """
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception as exc:  # noqa: BLE001 - optional
        return [], f"plots skipped: matplotlib unavailable ({exc.__class__.__name__})"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for variant, key, xlabel, fname in (("size", "n_gaussians", "N (Gaussians)", "time_vs_N.png"),
                                        ("robot_M", "robot_gaussians", "M (robot Gaussians)", "time_vs_M.png"),
                                        ("points_K", "k_points", "K (collision samples)", "time_vs_K.png")):
        rs = [r for r in runs if r["variant"] == variant and r["eval_time_s"]]
        if not rs:
            continue
        fig, axes = plt.subplots(1, 3 if variant == "size" else 2, figsize=(9 if variant == "size" else 6.5, 2.8))
        panels = [("eval_time_s", "per-eval ms", 1e3), ("solve_time_s", "solve s", 1.0)]
        if variant == "size":
            panels.append(("setup_time_s", "setup s", 1.0))
        from matplotlib.ticker import FuncFormatter, NullFormatter
        for ax, (k, yl, scale) in zip(axes, panels):
            ys_all = []
            for dev in sorted({r["device"] for r in rs}):
                d = sorted([r for r in rs if r["device"] == dev], key=lambda r: r[key])
                xs = [r[key] for r in d]
                ys = [(r.get(k) or np.nan) * scale for r in d]
                ys_all += [y for y in ys if np.isfinite(y) and y > 0]
                ax.plot(xs, ys, "o-", label=dev)
                if k == "eval_time_s" and np.isfinite(ys[0]):  # the expected scaling
                    ref = [ys[0]] * len(xs) if variant == "size" else [ys[0] * x / xs[0] for x in xs]
                    ax.plot(xs, ref, "--", color="grey", lw=0.8,
                            label="flat" if variant == "size" else "linear")
                    ys_all += ref
            ax.set_xscale("log")
            ax.set_yscale("log")
            if ys_all:  # at least a factor 16 on the axis, so noise does not look like a trend
                lo, hi = min(ys_all), max(ys_all)
                c = math.sqrt(lo * hi)
                ax.set_ylim(min(lo, c / 4) * 0.9, max(hi, c * 4) * 1.1)
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(NullFormatter())
            ax.set_xlabel(xlabel, fontsize=8)
            ax.set_ylabel(yl, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle(f"{variant}: {rs[0]['machine']}", fontsize=7)
        fig.tight_layout()
        p = out_dir / fname
        fig.savefig(p, dpi=80)
        plt.close(fig)
        written.append(p)
    return written, None


# ----------------------------------------------------------------------------- CLI


def json_clean(o: Any) -> Any:
    """JSON-ready copy: numpy scalars / arrays to Python, non-finite floats to ``None``."""
    if isinstance(o, dict):
        return {str(k): json_clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_clean(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if o is None or isinstance(o, (bool, int, float, str)):
        return o
    return str(o)
