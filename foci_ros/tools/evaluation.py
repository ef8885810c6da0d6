"""``foci eval``: FOCI against RRT*, a fixed-orientation (sphere-robot) optimiser and plain A*.

Every method is judged by the same independent clearance check on the same sampled queries.
The parts: :mod:`foci_ros.tools.eval_methods` (the methods and the judge),
:mod:`foci_ros.tools.eval_queries` (the queries), :mod:`foci_ros.tools.eval_report` (tables and
plots), :mod:`foci_ros.tools.eval_scene` (``--scene``: the maps users bring) and
:mod:`foci_ros.tools.eval_common` (what they share). This module runs the suite and is the CLI.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..config import FociConfig, default_config_path, load_config
from .eval_common import SceneSetup, run_meta, setup_scene
from .eval_methods import ompl_version, run_astar, run_foci, run_rrtstar, unavailable_row
from .eval_queries import sample_queries
from .eval_report import _fmt, failures, markdown_paired, markdown_table, paired, summarize, write_plots

__all__ = ["DEFAULT_QUERIES", "rrt_method_name", "parse_budgets", "evaluate", "eval_cli"]

#: Default number of queries per built-in scene (50 in total); a PLY scene gets 10.
DEFAULT_QUERIES: dict[str, int] = {"corridor": 10, "pillars": 20, "hall": 20}
DEFAULT_PLY_QUERIES = 10
#: Quick suite (tests): 1 corridor + 2 pillars queries.
QUICK_QUERIES: dict[str, int] = {"corridor": 1, "pillars": 2}
#: Long RRT* budgets run on the first this many queries of each scene by default (keeps the
#: default suite under 15 minutes on a 2-core CPU).
DEFAULT_LONG_PER_SCENE = 3


# ------------------------------------------------------------------------------ the whole run
def rrt_method_name(budget: str | float) -> str:
    """``rrtstar_same`` for the FOCI-matched budget, ``rrtstar_<B>s`` for a fixed one."""
    return "rrtstar_same" if budget == "same" else f"rrtstar_{float(budget):g}s"


def parse_budgets(tokens: Sequence[str]) -> list[str | float]:
    """``["same", "60"]`` -> ``["same", 60.0]``; raises ValueError on anything else."""
    out: list[str | float] = []
    for t in tokens:
        if str(t).lower() == "same":
            out.append("same")
            continue
        v = float(t)
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"--rrt-budgets: budgets must be positive seconds or 'same', got {t}")
        out.append(v)
    return out


def evaluate(scenes: Sequence[tuple[str, Any, int]], cfg: FociConfig, *, seed: int = 0,
             budgets: Sequence[str | float] = ("same", 60.0),
             long_per_scene: int | None = DEFAULT_LONG_PER_SCENE,
             log: Callable[[str], None] | None = None) -> tuple[list[dict], dict[str, SceneSetup],
                                                                  dict[str, Any]]:
    """Run every method on every query of every scene.

    Args:
        scenes: ``(name, GaussianScene, number of queries)`` per scene.
        cfg: planner configuration (defaults for the paper-style comparison).
        seed: query sampling seed.
        budgets: RRT* budgets, "same" (FOCI's wall time on that query) or seconds.
        long_per_scene: fixed RRT* budgets run on the first this many queries of each scene
            (None: all queries); the "same" budget always runs on all.
        log: progress sink (one line per query), e.g. ``print`` to stderr.
    Returns:
        (rows, setups by scene name, meta) where meta holds timings and versions.
    """
    log = log or (lambda s: None)
    t_all = time.perf_counter()
    load_start = os.getloadavg()
    ompl = ompl_version()
    ompl_error = None
    if ompl is None:
        try:
            import ompl.base  # noqa: F401
        except Exception as exc:  # noqa: BLE001 - reported verbatim
            ompl_error = f"{type(exc).__name__}: {exc}"
    rows: list[dict] = []
    setups: dict[str, SceneSetup] = {}
    n_total = sum(n for _, _, n in scenes)
    done = 0
    for name, scene, n in scenes:
        setup = setup_scene(name, scene, cfg)
        setups[name] = setup
        t0 = time.perf_counter()
        queries = sample_queries(setup, n, seed)
        setup.extra["sampling_time_s"] = time.perf_counter() - t0
        log(f"{name}: {len(setup.foci.scene)} Gaussians, diagonal {setup.diagonal_m:.2f} m, "
            f"setup {setup.setup_time_s:.2f} s, {len(queries)} queries")
        for q in queries:
            out = [run_foci(setup, q, "foci"), run_foci(setup, q, "fixed_orientation"),
                   run_astar(setup, q)]
            for b in budgets:
                if b != "same" and long_per_scene is not None and q.index >= long_per_scene:
                    continue
                method = rrt_method_name(b)
                seconds = out[0]["solve_time_s"] if b == "same" else float(b)
                if ompl is None:
                    out.append(unavailable_row(setup, q, method, seconds,
                                                f"OMPL unavailable: {ompl_error}"))
                    continue
                out.append(run_rrtstar(setup, q, seconds, method))
            rows.extend(out)
            done += 1
            log(f"[{done}/{n_total}] {name} q{q.index}: " + " | ".join(
                f"{r['method']} {'ok' if r['success'] else r['code']} {r['solve_time_s']:.2f}s"
                for r in out))
    meta = run_meta(rows, setups, t_all, load_start, ompl=ompl, ompl_error=ompl_error, seed=seed,
                    budgets=list(budgets), long_per_scene=long_per_scene)
    return rows, setups, meta


def _json_ready(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_ready(x) for x in v]
    if isinstance(v, np.generic):
        return _json_ready(v.item())
    return v


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``foci eval``."""
    p = argparse.ArgumentParser(prog="foci eval", description=(
        "Evaluate FOCI against RRT* (OMPL), a fixed-orientation optimiser and A* on sampled "
        "queries; every method is judged by the same independent clearance check."))
    p.add_argument("scenes", nargs="*", help="built-in scenes or PLY paths (default: corridor pillars hall)")
    p.add_argument("--queries", type=int, help="queries per scene (default: corridor 10, pillars 20, "
                   f"hall 20, PLY {DEFAULT_PLY_QUERIES}; --quick: corridor 1, pillars 2)")
    p.add_argument("--seed", type=int, default=0, help="query sampling seed (default 0)")
    p.add_argument("--json", help="write every row (one per query and method) as a JSON list")
    p.add_argument("--report", help="directory for the PNG plots (eval_<scene>.png)")
    p.add_argument("--rrt-budgets", nargs="+", default=None, metavar="B",
                   help="RRT* budgets: 'same' (FOCI's wall time on the query) and/or seconds "
                   "(default: same 60; --quick: same 2)")
    p.add_argument("--long-per-scene", type=int, default=None, metavar="K",
                   help=f"fixed RRT* budgets run on the first K queries per scene (default "
                   f"{DEFAULT_LONG_PER_SCENE}; --quick: all); -1 = all")
    p.add_argument("--quick", action="store_true",
                   help="3-query suite (1 corridor + 2 pillars), RRT* same + 2 s")
    p.add_argument("--config", help="parameter YAML (default: config/planner.yaml)")
    p.add_argument("--scene", action="append", metavar="FILE", help="plan sampled queries on this map "
                   "file (repeatable; a prepared splat or a point map): FOCI per --measures and A*, "
                   "no RRT*; pairs >= a third of the scene's diagonal apart (foci_ros.tools.eval_scene)")
    p.add_argument("--measures", nargs="+", metavar="M", help="--scene: collision.measure values to "
                   "compare (default: the configured one)")
    p.add_argument("--from-json", metavar="FILE", help="do not plan: print the tables of (and, with "
                   "--report, plot) the rows of an earlier --json file; SCENES name the PLYs it used")
    return p


def eval_cli(argv: Sequence[str] | None = None) -> int:
    """``foci eval``: run the suite, print the table, write JSON / plots. Returns the exit code."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    from ..maps import load_configured
    from .. import scenes as builtin

    def log(s: str) -> None:
        print(s, file=sys.stderr, flush=True)

    if args.from_json:
        return _replay(args, log)
    if args.scene:
        from .eval_scene import evaluate_scenes
        try:
            if args.scenes:
                raise ValueError("give map files with --scene, or scene names / PLYs as arguments, not both")
            cfg = load_config(args.config or default_config_path())
            n = DEFAULT_PLY_QUERIES if args.queries is None else args.queries
            rows, setups, meta = evaluate_scenes(args.scene, cfg, n, seed=args.seed,
                                                 measures=args.measures, log=log)
        except (ValueError, OSError, RuntimeError) as exc:
            print(f"foci eval: error: {exc}", file=sys.stderr)
            return 2
        from .eval_scene import scene_tables
        return _report(args, rows, setups, meta, log, extra=scene_tables(rows))
    try:
        cfg = load_config(args.config or default_config_path())
        budgets = parse_budgets(args.rrt_budgets or (["same", "2"] if args.quick else ["same", "60"]))
        names = args.scenes or (list(QUICK_QUERIES) if args.quick else list(builtin.NAMES))
        if args.long_per_scene is None:
            long_k = None if args.quick else DEFAULT_LONG_PER_SCENE
        else:
            long_k = None if args.long_per_scene < 0 else args.long_per_scene
        specs = []
        for name in names:
            scene, built = load_configured(cfg.scene, name)
            label = name if built is not None else Path(name).name  # "x.ply" never clashes
            if args.queries is not None:
                n = args.queries
            elif built is None:
                n = DEFAULT_PLY_QUERIES
            else:
                n = (QUICK_QUERIES if args.quick else DEFAULT_QUERIES).get(name, DEFAULT_PLY_QUERIES)
            if n < 1:
                raise ValueError("--queries must be at least 1")
            specs.append((label, scene, n))
        rows, setups, meta = evaluate(specs, cfg, seed=args.seed, budgets=budgets,
                                      long_per_scene=long_k, log=log)
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"foci eval: error: {exc}", file=sys.stderr)
        return 2
    return _report(args, rows, setups, meta, log)


def _report(args: argparse.Namespace, rows: Sequence[dict], setups: dict, meta: dict,
            log: Callable[[str], None], extra: str | None = None) -> int:
    """Print the tables (and ``extra``), the run's metadata; write --json and --report."""
    _print_tables(rows)
    if extra:
        print()
        print(extra)
    _print_meta(meta)
    if args.json:
        Path(args.json).write_text(json.dumps(_json_ready(rows)))
    if args.report:
        for p in write_plots(args.report, rows, setups):
            log(f"wrote {p}")
    return 0


def _print_tables(rows: Sequence[dict]) -> None:
    """The summary table, the paired comparison and FOCI's failures, on stdout."""
    summary = summarize(rows)
    print(markdown_table(summary))
    print()
    print(markdown_paired(paired(rows)))
    fails = failures(rows)
    print()
    print(f"FOCI failures: {len(fails)}")
    for f in fails:
        others = ", ".join(f"{m} {'ok' if ok else 'failed'}" for m, ok in f["others"].items())
        print(f"  {f['scene']} q{f['query']}: {f['code']}: {f['message']} "
              f"(clearance {_fmt(f['min_clearance_m'], 3)} m, {f['solve_time_s']:.2f} s; {others})")


def _print_meta(meta: dict) -> None:
    """Versions, load and wall times of a run, on stdout."""
    print()
    print(f"OMPL: {meta['ompl'] or meta['ompl_error']}; git {meta['git']}; {meta['cpu_count']} CPUs, "
          f"load average {meta['load_average']['start'][0]:.2f} at start, "
          f"{meta['load_average']['end'][0]:.2f} at end")
    print("time per method [s]: " + ", ".join(f"{m} {t:.1f}" for m, t in meta["method_time_s"].items()))
    print(f"total wall time {meta['wall_time_s']:.1f} s")


def _replay(args: argparse.Namespace, log: Callable[[str], None]) -> int:
    """``--from-json``: tables (and plots) of an earlier run's rows, without planning."""
    from ..maps import load_configured
    try:
        rows = json.loads(Path(args.from_json).read_text())
        if not isinstance(rows, list):
            raise ValueError(f"{args.from_json}: expected a JSON list of rows")
        _print_tables(rows)
        if args.report:
            cfg = load_config(args.config or default_config_path())
            paths = {Path(p).name: p for p in args.scenes}
            setups = {}
            for name in dict.fromkeys(r["scene"] for r in rows):
                scene, _ = load_configured(cfg.scene, paths.get(name, name))
                setups[name] = setup_scene(name, scene, cfg)
            for p in write_plots(args.report, rows, setups):
                log(f"wrote {p}")
    except (ValueError, OSError, RuntimeError, KeyError) as exc:
        print(f"foci eval: error: {exc}", file=sys.stderr)
        return 2
    return 0
