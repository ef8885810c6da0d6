"""``foci inspect SPLAT.ply [--plot FILE.png] [--json FILE]``: what a capture holds and where a
robot can stand in it.

Prints the Gaussian count, bounding box (full and 2nd-98th percentile), opacity and scale
percentiles, the up axis by evidence with its runner-up and the ground plane
(:mod:`foci_ros.tools.capture`), whether the capture looks metric, the suggested ``scene.*``
transform, and the free poses. A map ``foci prepare`` wrote (its header mark, or its ``.yaml``
beside it) is taken as it is: no estimate, no flip. The free poses are a grid of poses at the
planning height whose body box clears every 2-sigma ellipsoid (the planner's own
:class:`foci_ros.check.ClearanceChecker` on the planner's obstacles: opacity >=
max(scene.min_opacity, check.min_opacity)) at 4 yaws, with mapped ground under it. ``--plot``
draws the body-height slab top-down in the suggested map frame with a metric grid and the free
poses marked, so a start and a goal can be read off it. Exit codes: 0, 1 when the capture is not a
usable map (the statistics are still printed), 2 bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from .capture import (AXES, CaptureError, apply_transform, estimate_ground, gather_evidence, join_up_argument,
                      map_transform, metric_check, scale_from_points)

__all__ = ["inspect", "free_poses", "plot_slab", "main"]

#: A free pose needs a ground Gaussian within this distance (x, y), metres.
GROUND_RADIUS_M = 0.5
#: Yaws tried at every grid pose, rad.
YAWS = tuple(math.radians(a) for a in (0.0, 45.0, 90.0, 135.0))


def _pct(values: np.ndarray, q=(5, 25, 50, 75, 95)) -> dict[str, float]:
    v = np.percentile(values, q) if len(values) else [math.nan] * len(q)
    return {f"p{k}": float(x) for k, x in zip(q, v)}


def obstacle_opacity(cfg) -> float:
    """Gaussians at least this opaque are obstacles (as the planner: max of scene.min_opacity and
    check.min_opacity)."""
    return max(float(cfg.scene.min_opacity), float(getattr(cfg.check, "min_opacity", 0.0)))


def free_poses(scene, cfg, spacing: float | None = None, max_poses: int = 40_000) -> dict:
    """Free poses on a grid at the planning height (map frame): the body box clears every 2-sigma
    ellipsoid (the independent check) and mapped ground lies under it (a Gaussian within 0.2 m of
    z = 0 within :data:`GROUND_RADIUS_M`).

    Args:
        scene: GaussianScene in the map frame (metres, z up, ground at 0).
        cfg: FociConfig (robot model, planning height, check sigma, scene.min_opacity).
        spacing: grid step, metres; default: diagonal / 60 rounded to 0.05 m (>= 0.1 m) of the
            0.5-99.5 percentile box of the Gaussians above ``scene.min_opacity``.

    Returns:
        ``{"spacing", "xy": (P, 2) grid, "free": (P, len(YAWS)) bool, "clearance": (P,) best
        clearance over the yaws}``.
    """
    from ..check import ClearanceChecker
    from ..robot import load_robot

    robot = load_robot(cfg.robot.model_file)
    checker = ClearanceChecker(scene, robot, sigma_extent=cfg.check.sigma_extent,
                               min_opacity=obstacle_opacity(cfg),
                               min_clearance=cfg.check.min_clearance)
    kept = scene.means[scene.opacities >= obstacle_opacity(cfg)].astype(np.float64)
    if len(kept) == 0:
        kept = scene.means.astype(np.float64)
    lo, hi = np.percentile(kept, 0.5, axis=0), np.percentile(kept, 99.5, axis=0)  # not the stray floaters
    if spacing is None:
        spacing = max(0.1, round(float(np.linalg.norm(hi[:2] - lo[:2])) / 60 / 0.05) * 0.05)
    while True:
        xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
        ys = np.arange(lo[1] + spacing / 2, hi[1], spacing)
        if len(xs) * len(ys) <= max_poses:
            break
        spacing *= 1.5
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    h = cfg.robot.planning_height
    from scipy.spatial import cKDTree
    clear = np.full((len(xy), len(YAWS)), -np.inf)
    # a kept mean within the box's smallest half extent of its centre is inside the box at every
    # yaw: such poses are occupied without the exact check (which dense captures make slow)
    centre_z = h + float(robot.box_offset[2])
    r_in = 0.5 * float(np.min(robot.box_size))
    kept_means = scene.means[scene.opacities >= obstacle_opacity(cfg)].astype(np.float64)
    hit = np.zeros(len(xy), dtype=bool)
    if len(kept_means) and np.allclose(robot.box_offset[:2], 0.0):
        d, _ = cKDTree(kept_means).query(np.column_stack([xy, np.full(len(xy), centre_z)]), k=1,
                                         distance_upper_bound=r_in)
        hit = np.isfinite(d)
    todo = np.flatnonzero(~hit)
    for j, yaw in enumerate(YAWS):
        if len(todo) == 0:
            break
        poses = np.column_stack([xy[todo], np.full(len(todo), h), np.full(len(todo), yaw)])
        clear[todo, j] = checker.check(poses).clearances
    # only poses over mapped ground count: a floor Gaussian (mean within +-0.2 m of z = 0) within
    # GROUND_RADIUS_M (x, y); outside the walls of a room scan nothing is known, not free
    kept = scene.opacities >= obstacle_opacity(cfg)
    floor = scene.means[kept & (np.abs(scene.means[:, 2]) <= 0.2), :2].astype(np.float64)
    if len(floor):
        d, _ = cKDTree(floor).query(xy, k=1, distance_upper_bound=GROUND_RADIUS_M)
        on_ground = np.isfinite(d)
    else:
        on_ground = np.zeros(len(xy), dtype=bool)
    return {"spacing": float(spacing), "xy": xy, "free": (clear > checker.min_clearance) & on_ground[:, None],
            "on_ground": on_ground,
            "clearance": clear.max(axis=1), "best_yaw": np.asarray(YAWS)[np.argmax(clear, axis=1)]}


def _grid_step(extent: float) -> float:
    for s in (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0):
        if extent / s <= 16:
            return s
    return 50.0


def plot_slab(path: str | Path, scene, cfg, free: dict, title: str = "") -> None:
    """Top-down PNG of the body-height slab with a metric grid and the free poses marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..robot import load_robot

    robot = load_robot(cfg.robot.model_file)
    h = cfg.robot.planning_height
    z_lo = h + robot.box_offset[2] - robot.box_size[2] / 2
    z_hi = h + robot.box_offset[2] + robot.box_size[2] / 2
    k = cfg.check.sigma_extent
    sz = k * np.sqrt(np.maximum(scene.covariances[:, 2, 2], 0.0))
    kept = scene.opacities >= obstacle_opacity(cfg)
    slab = kept & (scene.means[:, 2] + sz >= z_lo) & (scene.means[:, 2] - sz <= z_hi)
    lo, hi = scene.bounds()
    aspect = (hi[1] - lo[1] + 1e-9) / (hi[0] - lo[0] + 1e-9)
    fig, ax = plt.subplots(figsize=(9, max(3.5, min(11.0, 9 * aspect)) + 0.8), dpi=110)
    other = kept & ~slab
    ax.scatter(scene.means[other, 0], scene.means[other, 1], s=0.15, c="0.85", linewidths=0,
               rasterized=True, label="other Gaussians (floor, above the body)")
    sc = ax.scatter(scene.means[slab, 0], scene.means[slab, 1], s=0.6, c=scene.opacities[slab],
                    cmap="viridis", vmin=obstacle_opacity(cfg), vmax=1.0, linewidths=0,
                    rasterized=True, label=f"body slab z {z_lo:.2f}-{z_hi:.2f} m ({k:g} sigma)")
    fig.colorbar(sc, ax=ax, label="opacity", fraction=0.04, pad=0.02)
    xy, fr = free["xy"], free["free"]
    some, every = fr.any(axis=1), fr.all(axis=1)
    ax.scatter(xy[some & ~every, 0], xy[some & ~every, 1], s=6, marker="s", c="tab:orange",
               linewidths=0, label=f"free at some yaw ({int(np.sum(some & ~every))})")
    ax.scatter(xy[every, 0], xy[every, 1], s=8, marker="s", c="tab:green", linewidths=0,
               label=f"free at every yaw ({int(np.sum(every))})")
    step = _grid_step(max(hi[0] - lo[0], hi[1] - lo[1]))
    ax.set_xticks(np.arange(math.floor(lo[0] / step) * step, hi[0] + step, step))
    ax.set_yticks(np.arange(math.floor(lo[1] / step) * step, hi[1] + step, step))
    ax.grid(True, lw=0.4, c="0.6")
    ax.set_xlim(lo[0] - step / 4, hi[0] + step / 4)
    ax.set_ylim(lo[1] - step / 4, hi[1] + step / 4)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (map frame)")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=7, markerscale=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def inspect(path: str, cfg, *, up: str = "auto", scale: float | None = None,
            scale_from: list[float] | None = None, level: bool = True, plot: str | None = None,
            log=print) -> tuple[dict, bool]:
    """Statistics, ground, suggested transform and free poses of one capture.

    Returns:
        (report, usable): the JSON-ready report and whether a ground plane was found.
    """
    from ..maps import check_map_format, is_point_map, load_point_map
    from ..ply import load_ply
    from .prepare import prepared_reason

    check_map_format(path)
    point_map = is_point_map(path)
    if point_map:  # a point map: kNN Gaussians (scene.knn, scene.point_layout), file frame
        # the file frame and its units as they are: no crop box or size filter (both are map-frame metres)
        file_cfg = cfg.updated({"scene.scale": 1.0, "scene.transform": np.eye(4).reshape(-1).tolist(),
                                "scene.crop_min": [-1e30] * 3, "scene.crop_max": [1e30] * 3,
                                "scene.max_scale": 1e4})
        sc = load_point_map(path, file_cfg.scene)
    else:
        sc = load_ply(path)
    n = len(sc)
    m = sc.means.astype(np.float64)
    smax, smin = sc.scales.max(axis=1), sc.scales.min(axis=1)
    rep: dict = {"file": str(path), "n_gaussians": n,
                 "bbox_min": m.min(axis=0).tolist(), "bbox_max": m.max(axis=0).tolist(),
                 "bbox_p2": np.percentile(m, 2, axis=0).tolist(),
                 "bbox_p98": np.percentile(m, 98, axis=0).tolist(),
                 "opacity": _pct(sc.opacities),
                 "n_opacity_below_0.1": int(np.sum(sc.opacities < 0.1)),
                 "n_opacity_below_0.3": int(np.sum(sc.opacities < 0.3)),
                 "max_sigma": _pct(smax, (50, 90, 99, 100)), "min_sigma": _pct(smin, (5, 50, 95))}
    log(f"{path}: {n} Gaussians")
    log(f"  bbox          {np.round(rep['bbox_min'], 3).tolist()} - {np.round(rep['bbox_max'], 3).tolist()} (file units)")
    log(f"  bbox 2-98 %   {np.round(rep['bbox_p2'], 3).tolist()} - {np.round(rep['bbox_p98'], 3).tolist()}")
    log("  opacity       " + ", ".join(f"{k} {v:.3f}" for k, v in rep["opacity"].items())
        + f"; {rep['n_opacity_below_0.1']} below 0.1, {rep['n_opacity_below_0.3']} below 0.3")
    log("  largest sigma " + ", ".join(f"{k} {v:.4g}" for k, v in rep["max_sigma"].items()))
    log("  smallest sigma " + ", ".join(f"{k} {v:.3g}" for k, v in rep["min_sigma"].items()))
    if scale_from is not None:
        s = scale_from_points(scale_from[:3], scale_from[3:6], scale_from[6])
    else:
        s = 1.0 if scale is None else float(scale)
    scale_given = scale is not None or scale_from is not None
    prepared = prepared_reason(path) if up in ("auto", "+z") and not scale_given else None
    if prepared:
        # a map foci prepare wrote is in the map frame already: no estimate, no flip
        rep["prepared"] = prepared
        up_axis = "+z"
        t = np.eye(4)
        rep["suggested"] = {"scene.scale": 1.0, "scene.transform": [float(v) for v in t.reshape(-1)]}
        k = sc.opacities >= 0.3
        near = float(np.mean(np.abs(sc.means[k, 2]) < 0.05)) if k.any() else 0.0
        rep["ground"] = {"up_axis": "+z", "up_auto": False, "prepared": True,
                         "fraction_within_5cm_of_z0": near}
        log(f"  prepared map  {prepared}: taken as it is (map frame: z up, ground at z = 0, metres); "
            f"{100 * near:.1f} % of the opaque Gaussians lie within 5 cm of z = 0")
        log(f"  use it with   foci plan {path} --config {Path(path).with_suffix('.yaml')} --start X Y "
            f"{cfg.robot.planning_height:g} YAW --goal X Y {cfg.robot.planning_height:g} YAW")
        mapped = sc
    else:
        opaque = sc.means[sc.opacities >= 0.3]
        ev = gather_evidence(path, opaque if len(opaque) else sc.means, point_map=point_map,
                             metres_per_unit=s if scale_given else None)
        try:
            est = estimate_ground(sc.means, sc.opacities, up=up, sensors=ev.sensors, camera_up=ev.camera_up,
                                  metres_per_unit=ev.metres_per_unit)
        except CaptureError as exc:
            rep["error"] = str(exc)
            for note in ev.notes:
                log(f"  evidence      {note}")
            log(f"  {exc}")
            return rep, False
        up_axis = est.up_axis
        t = map_transform(est, s, level=level)
        rep["ground"] = est.to_dict()
        rep["evidence"] = list(ev.notes)
        rep["suggested"] = {"scene.scale": s, "scene.transform": [float(v) for v in t.reshape(-1)]}
        ru = est.runner_up
        how = "given" if not est.up_auto else "by evidence"
        log(f"  up axis       {est.up_axis} ({how}); ground plane normal {np.round(est.normal, 4).tolist()} at "
            f"{est.height:.4g} units, tilt {est.tilt_deg:.2f} deg, {est.inliers} of {est.n_opaque} opaque "
            f"Gaussians on it")
        for note in ev.notes:
            log(f"  evidence      {note}")
        chosen = next((c for c in est.candidates if c.axis == est.up_axis), None)
        if chosen is not None:
            log(f"  chosen        {chosen.describe()}")
        if ru is not None:
            gap = (chosen.score - ru.score) if chosen is not None and chosen.valid and ru.valid else math.inf
            log(f"  runner-up     {ru.describe()}" + (f", {gap:.2f} lower" if math.isfinite(gap) else ""))
        for note in est.notes:
            if not note.startswith(("up axis ", "runner-up ")):
                log(f"  note          {note}")
        why = metric_check(est, s)
        if why:
            rep["scale_warning"] = why
            log(f"  scale         does not look metric at {s:.6g} m per unit: {why}; the free poses below "
                f"are in those units: pass --scale S or --scale-from X1 Y1 Z1 X2 Y2 Z2 METRES")
        log(f"  suggested     scene.scale: {s:.6g}" + ("" if scale_given else
                                                       "  (file units taken as metres: pass --scale or --scale-from)"))
        log(f"                scene.transform: {[round(float(v), 6) for v in t.reshape(-1)]}")
        args = f"--up={est.up_axis}" + (" --level" if est.tilt_deg > 0.5 else "")  # '=': argparse and '-y'
        s_arg = (f"--scale {s:.6g}" if scale_given else
                 "(a sensor's point cloud: metres)" if ev.metres_per_unit else "--scale S (metres per unit)")
        log(f"  prepare with  foci prepare {path} OUT.ply {args} {s_arg}")
        mapped = apply_transform(sc, t, s)
    lo, hi = mapped.bounds()
    rep["map_bbox_min"], rep["map_bbox_max"] = lo.tolist(), hi.tolist()
    log(f"  map frame     bbox {np.round(lo, 2).tolist()} - {np.round(hi, 2).tolist()} m")
    fp = free_poses(mapped, cfg)
    some, every = fp["free"].any(axis=1), fp["free"].all(axis=1)
    rep["free_poses"] = {"spacing_m": fp["spacing"], "n_grid": int(len(fp["xy"])),
                         "n_free_some_yaw": int(some.sum()), "n_free_every_yaw": int(every.sum()),
                         "poses": [[round(float(x), 3), round(float(y), 3),
                                    round(float(cfg.robot.planning_height), 3), round(float(a), 4)]
                                   for (x, y), a in zip(fp["xy"][some][:2000], fp["best_yaw"][some][:2000])]}
    log(f"  ground        {int(fp['on_ground'].sum())} of {len(fp['xy'])} grid poses have mapped ground "
        f"within {GROUND_RADIUS_M:g} m")
    log(f"  free poses    {int(some.sum())} of {len(fp['xy'])} grid poses ({fp['spacing']:.2f} m "
        f"apart, z {cfg.robot.planning_height:g} m) free at some yaw, {int(every.sum())} at every yaw")
    finite = some & np.isfinite(fp["clearance"])  # +inf: nothing within the check's search margin
    if finite.any():
        best = int(np.argmax(np.where(finite, fp["clearance"], -np.inf)))
        x, y = fp["xy"][best]
        log(f"  most clearance {fp['clearance'][best]:.2f} m at x {x:.2f} y {y:.2f} (yaw "
            f"{math.degrees(fp['best_yaw'][best]):.0f} deg)")
    if plot:
        plot_slab(plot, mapped, cfg, fp, title=f"{Path(path).name}: body-height slab, "
                  f"{int(some.sum())} free poses (scale {s:.3g}, up {up_axis})")
        log(f"wrote {plot}")
    return rep, True


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``foci inspect``."""
    p = argparse.ArgumentParser(prog="foci inspect", description=(
        "Statistics, up axis, ground plane, suggested transform and free poses of a 3DGS capture."))
    p.add_argument("splat", help="3DGS PLY (raw or prepared), or a point map (.ply x y z, .pcd, .bin, "
                   ".npy, .npz, .vtk; kNN Gaussians per scene.knn / scene.point_layout of --config)")
    p.add_argument("--plot", help="top-down PNG of the body-height slab with the free poses")
    p.add_argument("--json", help="write the report as JSON")
    p.add_argument("--up", default="auto", choices=("auto",) + AXES, help="file axis that points up")
    p.add_argument("--scale", type=float, help="metres per file unit (preview of the map frame)")
    p.add_argument("--scale-from", type=float, nargs=7, metavar=("X1", "Y1", "Z1", "X2", "Y2", "Z2", "METRES"),
                   help="scale from two file-frame points a known distance apart")
    p.add_argument("--no-level", action="store_true", help="suggest a transform that keeps the tilt")
    p.add_argument("--config", help="parameter YAML (robot, planning height, check; default config/planner.yaml)")
    return p


def main(argv: list[str] | None = None) -> int:
    """``foci inspect``: 0 usable map, 1 not a usable map, 2 bad input (one line on stderr)."""
    args = build_parser().parse_args(join_up_argument(sys.argv[1:] if argv is None else list(argv)))
    from ..config import ConfigError, default_config_path, load_config
    from ..splat import SplatError
    try:
        if args.scale is not None and args.scale_from is not None:
            raise ValueError("give --scale or --scale-from, not both")
        if args.scale is not None and not (args.scale > 0 and math.isfinite(args.scale)):
            raise ValueError(f"--scale must be a positive number, got {args.scale}")
        if args.plot and Path(args.plot).suffix.lower() != ".png":
            raise ValueError(f"--plot must name a .png file, got {args.plot}")
        cfg = load_config(args.config or default_config_path())
        rep, usable = inspect(args.splat, cfg, up=args.up, scale=args.scale, scale_from=args.scale_from,
                              level=not args.no_level, plot=args.plot)
        if args.json:
            Path(args.json).write_text(json.dumps(rep, indent=1))
    except (SplatError, ConfigError, ValueError, OSError) as exc:
        print(f"foci inspect: error: {exc}", file=sys.stderr)
        return 2
    return 0 if usable else 1
