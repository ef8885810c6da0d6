"""The small ``foci`` sub-commands: ``plan``, ``scene`` and ``config``.

``plan`` goes through the same :class:`foci_ros.planner.Planner` the ROS node uses and reads the
same ``config/planner.yaml`` defaults. Errors exit 2 with one clear line.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..config import ConfigError, default_config_path, load_config


def _pose(values, name: str) -> np.ndarray | None:
    if values is None:
        return None
    arr = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"--{name} must be finite")
    return arr


def cmd_plan(args: argparse.Namespace) -> int:
    from ..planner import Planner
    from ..maps import load_configured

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
            raise ValueError("--start and --goal are required for a PLY scene (`foci inspect "
                             f"{args.scene} --plot free.png` shows the free poses to pick them from)")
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
    from .. import scenes
    if args.name not in scenes.NAMES:
        raise ValueError(f"unknown scene '{args.name}' (built-in: {', '.join(scenes.NAMES)})")
    built = scenes.build(args.name, seed=args.seed)
    from ..ply import save_ply
    if args.artifacts:
        from ..artifacts import add_artifacts
        art = add_artifacts(built, seed=args.seed)
        save_ply(art.file_scene, args.out)
        inv = np.linalg.inv(art.map_to_file)
        print(f"wrote {args.out}: {len(art.file_scene)} Gaussians with capture artifacts "
              f"({art.n_floaters} faint floaters at body height, {art.n_big} big flat Gaussians, "
              f"tilt {art.tilt_deg:.2f} deg, y down, {art.scale:g} file units per metre)")
        print(f"  map -> file: {np.round(art.map_to_file, 6).reshape(-1).tolist()}")
        print(f"  file -> map (scene.transform with scene.scale 1): {np.round(inv, 6).reshape(-1).tolist()}")
        print(f"  map-frame default start {built.start.tolist()} goal {built.goal.tolist()}; "
              f"prepare with: foci prepare {args.out} OUT.ply --level --scale {1 / art.scale:g}")
        return 0
    save_ply(built.scene, args.out)
    print(f"wrote {args.out}: {len(built.scene)} Gaussians; default start {built.start.tolist()} "
          f"goal {built.goal.tolist()}")
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    from ..config import render_markdown, render_parameter_file
    text = render_parameter_file()
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    elif not args.markdown:
        print(text, end="")
    if args.markdown:
        Path(args.markdown).write_text(render_markdown())
        print(f"wrote {args.markdown}")
    return 0


def _run(parser: argparse.ArgumentParser, argv: list[str] | None) -> int:
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, ValueError, OSError, RuntimeError) as exc:
        print(f"foci: error: {exc}", file=sys.stderr)
        return 2


def plan_main(argv: list[str] | None = None) -> int:
    """``foci plan SCENE [--start X Y Z YAW] [--goal X Y Z YAW] ...``."""
    pl = argparse.ArgumentParser(prog="foci plan", description="plan one trajectory")
    pl.add_argument("scene", help="PLY path or built-in scene (corridor, pillars, hall)")
    pl.add_argument("--start", nargs=4, type=float, metavar=("X", "Y", "Z", "YAW"))
    pl.add_argument("--goal", nargs=4, type=float, metavar=("X", "Y", "Z", "YAW"))
    pl.add_argument("--config", help="parameter YAML (default: config/planner.yaml)")
    pl.add_argument("--device", choices=("cpu", "cuda", "auto"))
    pl.add_argument("--freeze-yaw", action="store_true", help="keep the start yaw (ablation)")
    pl.add_argument("--json", help="write the result as JSON")
    pl.add_argument("--plot", help="write a top-down PNG")
    pl.set_defaults(func=cmd_plan)
    return _run(pl, argv)


def scene_main(argv: list[str] | None = None) -> int:
    """``foci scene NAME --out FILE [--seed N] [--artifacts]``."""
    sc = argparse.ArgumentParser(prog="foci scene", description="write a built-in scene as a 3DGS PLY")
    sc.add_argument("name")
    sc.add_argument("--out", required=True)
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--artifacts", action="store_true",
                    help="add real-capture artifacts: faint floaters, big flat Gaussians, a 2-3 deg "
                    "tilt, a y-down frame at 0.2 units per metre")
    sc.set_defaults(func=cmd_scene)
    return _run(sc, argv)


def config_main(argv: list[str] | None = None) -> int:
    """``foci config [--out FILE] [--markdown FILE]``."""
    co = argparse.ArgumentParser(prog="foci config", description="print or write the default parameter YAML")
    co.add_argument("--out", help="file to write (e.g. config/planner.yaml)")
    co.add_argument("--markdown", help="also write the parameter reference (e.g. docs/parameters.md)")
    co.set_defaults(func=cmd_config)
    return _run(co, argv)
