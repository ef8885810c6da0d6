"""``foci localize SCENE SCAN``: localize one recorded LiDAR scan in a splat (offline)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..config import ConfigError, LocalizationConfig, load_config
from ..localization import localize_once
from ..maps import load_configured
from ..scans import load_scan


def main(argv: list[str] | None = None) -> int:
    """``foci localize SCENE SCAN [--config YAML] [--init X Y Z YAW] [--json FILE] [--seed N]``.

    ``--config`` reads the node's parameter file (``config.load_config``: the same
    ``localization.*`` and ``scene.*`` values the node uses); the options below override it.
    Prints the pose ``x y z yaw`` (metres, radians), fitness and RMSE. Exit status: 0 accepted,
    1 rejected by the gate, 2 bad input (one line on stderr).
    """
    ap = argparse.ArgumentParser(prog="foci localize",
                                 description="Localize one LiDAR scan in a Gaussian splat (ICP to the means).")
    ap.add_argument("scene", help="splat PLY path or built-in scene name")
    ap.add_argument("scan", help="scan file: .pcd, .ply, KITTI .bin or .npy (lidar frame, metres)")
    ap.add_argument("--init", nargs=4, type=float, metavar=("X", "Y", "Z", "YAW"),
                    help="initial T_map_base (metres, radians); default: the built-in scene's start, "
                         "else 0 0 0 0")
    ap.add_argument("--json", metavar="FILE", help="write the result as JSON")
    ap.add_argument("--config", metavar="YAML",
                    help="ROS 2 parameter file, as the node reads it (default: built-in defaults)")
    ap.add_argument("--seed", type=int, default=None, help="seed of a built-in scene")
    ap.add_argument("--lidar-height", type=float, default=None,
                    help="lidar above the base, metres (sets lidar_to_base to a pure z offset)")
    overridable = ("voxel_size", "max_range", "max_correspondence", "min_fitness", "max_rmse",
                   "min_conditioning", "max_iterations")
    for name in overridable:
        f = next(f for f in dataclasses.fields(LocalizationConfig) if f.name == name)
        ap.add_argument("--" + name.replace("_", "-"), type=type(f.default), default=None,
                        help=f.metadata["description"] + f" (default: the config's; built-in {f.default})")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:  # argparse already printed its one-line error
        return int(e.code) if isinstance(e.code, int) else 2
    try:
        overrides = {f"localization.{n}": getattr(args, n) for n in overridable if getattr(args, n) is not None}
        if args.lidar_height is not None:
            T = np.eye(4)
            T[2, 3] = args.lidar_height
            overrides["localization.lidar_to_base"] = T.reshape(-1).tolist()
        if args.seed is not None:
            overrides["scene.seed"] = args.seed
        full = load_config(args.config, overrides)
        cfg = dataclasses.replace(full.localization, use_odometry=False)

        scene, built = load_configured(full.scene, args.scene)
        start = None if built is None else np.asarray(built.start, dtype=np.float64)
        points = load_scan(args.scan)
        init = np.asarray(args.init if args.init is not None else
                          (start if start is not None else np.zeros(4)), dtype=np.float64)
        result = localize_once(scene, points, init, cfg)
    except (ValueError, OSError, ConfigError) as e:
        print(f"foci localize: error: {e}", file=sys.stderr)
        return 2
    x, y, z, yaw = result.pose_xyzyaw
    status = "accepted" if result.accepted else "REJECTED"
    print(f"pose x={x:.4f} y={y:.4f} z={z:.4f} yaw={yaw:.5f} rad ({math.degrees(yaw):.2f} deg)")
    print(f"fitness={result.fitness:.4f} inlier_rmse={result.inlier_rmse:.4f} m "
          f"points={result.n_points} time={result.time_s * 1e3:.1f} ms {status}: {result.reason}")
    if args.json:
        doc = {"scene": args.scene, "scan": str(args.scan), "init_xyzyaw": init.tolist(),
               **result.to_dict()}
        try:
            Path(args.json).write_text(json.dumps(doc, indent=2, allow_nan=True) + "\n")
        except OSError as e:
            print(f"foci localize: error: cannot write {args.json}: {e}", file=sys.stderr)
            return 2
    return 0 if result.accepted else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
