"""``foci bench``: the benchmark harness of the FOCI planner (scenes, kernel speed-up, sweeps).

Everything goes through the public :class:`foci_ros.planner.Planner` and
:class:`foci_ros.collision.OverlapField`, so the figures are those of the code the ROS node runs.
Stages (per Warp device; ``cuda`` is skipped with a note when Warp finds no CUDA device):

1. ``plan``       each built-in scene with its fixed default query: one warm-up plan (compiles
                  the Warp module, builds the IPOPT solver), then ``repeats`` plans; medians.
2. ``kernel_50k`` one cost + gradient evaluation, 50k Gaussians (pillars), ONE robot Gaussian,
                  K = 40: serial brute force on the CPU vs culled, on CPU and CUDA, in one record.
3. sweeps at a fixed query: ``size`` (N = 10k .. 1M at fixed density,
   :func:`~foci_ros.tools.bench_inputs.pillar_field`), ``robot_M`` (M = 1, 3, 6, 12 robot
   Gaussians, :func:`~foci_ros.tools.bench_inputs.robot_line`) and ``points_K`` (K = 20 .. 160
   collision samples) on the pillars scene.
4. ``profile``    (``--profile SCENE``) where one solve's wall time goes: overlap evaluations vs
                  CasADi function glue vs constraint evaluation vs IPOPT itself, per iteration,
                  with IPOPT's own timing statistics and a few solver-option experiments.

The stages live in :mod:`~foci_ros.tools.bench_plans` (1, 3), :mod:`~foci_ros.tools.bench_kernel`
(2), :mod:`~foci_ros.tools.bench_profile` (4), :mod:`~foci_ros.tools.bench_occupancy` and
:mod:`~foci_ros.tools.bench_replan` (``--occupancy``, ``--replan``),
:mod:`~foci_ros.tools.bench_live_walk` (``--live``); what they share in
:mod:`~foci_ros.tools.bench_common`; the report in :mod:`~foci_ros.tools.bench_report`. This
module is the CLI.

Output: a JSON list of run records (:data:`~foci_ros.tools.bench_report.REQUIRED_KEYS` in each,
plus the machine), a markdown report and, when matplotlib imports, PNG plots. Only numpy, warp,
casadi and the planner's own dependencies are needed; psutil and matplotlib are optional.

Times are seconds (``*_s``), memory MiB (``*_mb``); ``eval_time_s`` is the median wall time of one
cost + gradient evaluation (``OverlapField.evaluate``) at the solved trajectory's K points.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from .bench_kernel import bench_kernel
from .bench_machine import PeakMemory, machine_info
from .bench_occupancy import bench_occupancy
from .bench_plans import bench_points, bench_robot, bench_scenes, bench_size
from .bench_profile import profile_solve
from .bench_report import json_clean, markdown_report, plot_sweeps, validate_runs

SWEEPS: tuple[str, ...] = ("size", "robot", "points")

SIZE_FULL: tuple[int, ...] = (10_000, 30_000, 100_000, 300_000, 1_000_000)
SIZE_QUICK: tuple[int, ...] = (10_000, 50_000)
ROBOT_FULL: tuple[int, ...] = (1, 3, 6, 12)
ROBOT_QUICK: tuple[int, ...] = (1, 3)
POINTS_FULL: tuple[int, ...] = (20, 40, 80, 160)
POINTS_QUICK: tuple[int, ...] = (20, 40)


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
    p.add_argument("--replan-live", action="store_true",
                   help="with --replan: every walk without and with the live layer (a simulated LiDAR "
                        "of the static scene), back to back")
    p.add_argument("--solver-study", action="store_true",
                   help="with --replan: also every solver option of bench_replan.SOLVER_OPTIONS")
    p.add_argument("--live", action="store_true",
                   help="live obstacles: each scene's default query walked with a simulated LiDAR, boxes "
                        "and a person the splat lacks (bench_live_walk.py), instead of the other stages")
    p.add_argument("--live-runs", type=int, default=0,
                   help="with --live: randomized runs with a free way per scene (default 20; --quick: 3)")
    p.add_argument("--live-blocked", type=int, default=None,
                   help="with --live: runs with every way blocked per scene (default 5; --quick: 1)")
    p.add_argument("--live-no-localization", action="store_true",
                   help="with --live: scans placed with the drifting odometry instead of the localizer")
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
    if args.live:
        from .bench_live_walk import live_cli
        return live_cli(args, devices, msum)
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
