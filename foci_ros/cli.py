"""The ``foci`` command line: plan, scene, localize, bench, eval.

Every subcommand goes through the same :class:`foci_ros.planner.Planner` the ROS node uses and
reads the same ``config/planner.yaml`` defaults. Errors exit non-zero with one clear line.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .config import ConfigError, default_config_path, load_config


def _pose(values, name: str) -> np.ndarray | None:
    if values is None:
        return None
    arr = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"--{name} must be finite")
    return arr


def cmd_plan(args: argparse.Namespace) -> int:
    from .planner import Planner
    from .scenes import load_configured

    overrides = {}
    if args.device:
        overrides["collision.device"] = args.device
    if args.freeze_yaw:
        overrides["collision.freeze_yaw"] = True
    cfg = load_config(args.config or default_config_path(), overrides)
    scene, built = load_configured(cfg.scene, args.scene)
    start = _pose(args.start, "start")
    goal = _pose(args.goal, "goal")
    if start is None or goal is None:
        if built is None:
            raise ValueError("--start and --goal are required for a PLY scene")
        start = built.start if start is None else start
        goal = built.goal if goal is None else goal
    t0 = time.perf_counter()
    planner = Planner(scene, cfg)
    setup = time.perf_counter() - t0
    result = planner.plan(start, goal)
    report = {"scene": args.scene, "n_gaussians": len(planner.scene),
              "robot_gaussians": planner.robot.n_gaussians, "device": planner.overlap.device,
              "setup_time_s": setup, **result.to_json()}
    report["success"] = bool(result.success)
    keys = ("success", "code", "message", "initial_guess_time_s", "solve_time_s", "total_time_s",
            "ipopt_iterations", "ipopt_status", "cost_evaluations", "collision_free",
            "min_clearance_m", "path_length_m", "duration_s", "max_speed_mps", "max_accel_mps2",
            "max_yaw_rate_rps")
    print(f"scene {args.scene}: {report['n_gaussians']} Gaussians, robot {report['robot_gaussians']} "
          f"Gaussians, device {report['device']}, setup {setup:.2f} s")
    for k in keys:
        v = report[k]
        print(f"  {k:22s} {v:.4f}" if isinstance(v, float) else f"  {k:22s} {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    if args.plot:
        from .plot import plot_plan
        plot_plan(args.plot, planner.scene, planner.robot, result.poses, result.guess_path,
                  height=cfg.robot.planning_height if cfg.robot.legged else None,
                  title=f"{args.scene}: {result.code} ({result.total_time_s:.2f} s)")
    return 0 if result.success else 1


def cmd_scene(args: argparse.Namespace) -> int:
    from . import scenes
    if args.name not in scenes.NAMES:
        raise ValueError(f"unknown scene '{args.name}' (built-in: {', '.join(scenes.NAMES)})")
    built = scenes.build(args.name, seed=args.seed)
    from .splat import save_ply
    save_ply(built.scene, args.out)
    print(f"wrote {args.out}: {len(built.scene)} Gaussians; default start {built.start.tolist()} "
          f"goal {built.goal.tolist()}")
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    from .config import render_parameter_file
    text = render_parameter_file()
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="foci", description="FOCI trajectory planning on 3D Gaussian splats")
    sub = p.add_subparsers(dest="command", required=True)
    pl = sub.add_parser("plan", help="plan one trajectory")
    pl.add_argument("scene", help="PLY path or built-in scene (corridor, pillars, hall)")
    pl.add_argument("--start", nargs=4, type=float, metavar=("X", "Y", "Z", "YAW"))
    pl.add_argument("--goal", nargs=4, type=float, metavar=("X", "Y", "Z", "YAW"))
    pl.add_argument("--config", help="parameter YAML (default: config/planner.yaml)")
    pl.add_argument("--device", choices=("cpu", "cuda", "auto"))
    pl.add_argument("--freeze-yaw", action="store_true", help="keep the start yaw (ablation)")
    pl.add_argument("--json", help="write the result as JSON")
    pl.add_argument("--plot", help="write a top-down PNG")
    pl.set_defaults(func=cmd_plan)
    sc = sub.add_parser("scene", help="write a built-in scene as a 3DGS PLY")
    sc.add_argument("name")
    sc.add_argument("--out", required=True)
    sc.add_argument("--seed", type=int, default=0)
    sc.set_defaults(func=cmd_scene)
    co = sub.add_parser("config", help="print or write the default parameter YAML")
    co.add_argument("--out", help="file to write (e.g. config/planner.yaml)")
    co.set_defaults(func=cmd_config)
    lo = sub.add_parser("localize", help="localize a recorded scan in a splat", add_help=False)
    lo.set_defaults(func=None)
    be = sub.add_parser("bench", help="benchmark harness", add_help=False)
    be.set_defaults(func=None)
    ev = sub.add_parser("eval", help="evaluation against baselines", add_help=False)
    ev.set_defaults(func=None)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # subcommands with their own parsers
    if argv and argv[0] == "localize":
        from .localization import localize_cli
        return localize_cli(argv[1:])
    if argv and argv[0] == "bench":
        from .bench import bench_cli
        return bench_cli(argv[1:])
    if argv and argv[0] == "eval":
        from .evaluation import eval_cli
        return eval_cli(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, ValueError, OSError, RuntimeError) as exc:
        print(f"foci: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
