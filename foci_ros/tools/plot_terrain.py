"""``python -m foci_ros.tools.plot_terrain MAP [MAP ...] --out PNG``: the Gaussians of a prepared
map that the terrain classification (:mod:`foci_ros.terrain`, applied by
:class:`foci_ros.world.World`) turned from obstacles into walkable ground, top-down and from the
side, one row per map.

Classes (default configuration, legged robot):

* red: terrain whose ``check.sigma_extent`` ellipsoid reaches into the body band (a wall for the
  check and the A* grid before, however large it is);
* orange: terrain that was in the overlap cost (top at 3 sigma above ``collision.step_height``)
  but stays below the body;
* grey: every other opaque Gaussian within 1 m of the ground (subsampled).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

__all__ = ["classes", "main"]


def classes(world) -> dict[str, np.ndarray]:
    """(N,) bool masks of the world's static Gaussians: ``band`` (terrain reaching the body band),
    ``cost`` (terrain that the step-height rule kept in the cost, below the band), ``other``
    (opaque, not terrain)."""
    sc = world.scene
    cfg = world.config
    opaque = sc.opacities >= world.obstacle_opacity
    var_z = sc.covariances[:, 2, 2].astype(np.float64)
    top_k = sc.means[:, 2] + cfg.check.sigma_extent * np.sqrt(var_z)
    top3 = sc.means[:, 2] + 3.0 * np.sqrt(var_z)
    terrain = world.terrain_mask & opaque
    band = terrain & (top_k > world.body_band[0])
    cost = terrain & ~band & (top3 >= cfg.collision.step_height)
    return {"band": band, "cost": cost, "other": opaque & ~terrain}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="+", help="prepared splats (PLY, z up, ground at z = 0, metres)")
    ap.add_argument("--out", required=True, help="PNG to write")
    args = ap.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..config import FociConfig
    from ..maps import load_configured
    from ..robot import load_robot
    from ..world import World

    cfg = FociConfig()
    fig, axes = plt.subplots(len(args.maps), 2, figsize=(11, 4.6 * len(args.maps)), squeeze=False,
                             gridspec_kw={"width_ratios": [1.25, 1]})
    rng = np.random.default_rng(0)
    for row, path in zip(axes, args.maps):
        scene, _ = load_configured(cfg.scene, path)
        world = World(scene, load_robot(cfg.robot.model_file), cfg)
        c = classes(world)
        m = world.scene.means
        grey = np.flatnonzero(c["other"] & (m[:, 2] < 1.0))
        grey = rng.choice(grey, min(len(grey), 15000), replace=False)
        lo, hi = world.body_band
        for ax, (i, j) in zip(row, ((0, 1), (0, 2))):
            ax.scatter(m[grey, i], m[grey, j], s=0.3, c="0.75", lw=0, rasterized=True)
            ax.scatter(m[c["cost"], i], m[c["cost"], j], s=1.5, c="tab:orange", lw=0, rasterized=True,
                       label=f"terrain, was in the cost ({int(c['cost'].sum())})")
            ax.scatter(m[c["band"], i], m[c["band"], j], s=12, c="tab:red", lw=0,
                       label=f"terrain reaching the body band ({int(c['band'].sum())})")
        row[0].set_aspect("equal")
        row[0].set_title(f"{Path(path).name}: {len(world.scene):,} Gaussians, {int(world.terrain_mask.sum()):,} "
                         "terrain; top-down", fontsize=9)
        row[0].set_xlabel("x [m]")
        row[0].set_ylabel("y [m]")
        row[1].axhspan(lo, hi, color="tab:blue", alpha=0.12, label="body band")
        row[1].set_ylim(-0.8, 1.0)
        row[1].set_xlabel("x [m]")
        row[1].set_ylabel("z [m]")
        row[1].set_title("side view (means below 1 m)", fontsize=9)
        row[1].legend(loc="upper right", fontsize=7, markerscale=2)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
