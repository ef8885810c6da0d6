"""Top-down PNG of a plan: Gaussians, the A* guess, the optimised path and the robot Gaussians.

Colours follow the FOCI paper's figures: front robot Gaussian green, centre red, rear blue.
matplotlib is imported here only (Agg backend), never by the planning core.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..robot import RobotModel
from ..splat import GaussianScene

ROBOT_COLOURS = ("tab:green", "tab:red", "tab:blue")


def plot_plan(path: str | Path, scene: GaussianScene, robot: RobotModel, poses: np.ndarray,
              guess_path: np.ndarray | None = None, *, height: float | None = None,
              title: str = "", every_s: float = 0.5, max_points: int = 150_000) -> None:
    """Write a top-down PNG.

    Args:
        path: output PNG file.
        scene: environment Gaussians (means drawn as dots; those near ``height`` darker).
        robot: robot model (its Gaussians drawn as 2-sigma ellipses along the path).
        poses: (P, 5) [t, x, y, z, yaw] optimised trajectory, map frame.
        guess_path: (G, 3) A* polyline, map frame.
        height: planning height, metres; Gaussians within the robot's body band are emphasised.
        every_s: draw the robot every this many seconds.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    means = scene.means
    if len(means) > max_points:
        means = means[np.random.default_rng(0).choice(len(means), max_points, replace=False)]
    lo, hi = means[:, :2].min(0), means[:, :2].max(0)
    aspect = (hi[1] - lo[1] + 1e-9) / (hi[0] - lo[0] + 1e-9)
    fig, ax = plt.subplots(figsize=(10, max(3.0, min(10.0, 10 * aspect)) + 0.6), dpi=110)
    if height is not None:
        band = np.abs(means[:, 2] - height) < 0.5
        ax.scatter(means[~band, 0], means[~band, 1], s=0.2, c="0.85", linewidths=0, rasterized=True)
        ax.scatter(means[band, 0], means[band, 1], s=0.4, c="0.25", linewidths=0, rasterized=True,
                   label="Gaussians near the body's height")
    else:
        ax.scatter(means[:, 0], means[:, 1], s=0.3, c="0.4", linewidths=0, rasterized=True)
    if guess_path is not None and len(guess_path):
        ax.plot(guess_path[:, 0], guess_path[:, 1], "--", c="orange", lw=1.2, label="A* guess")
    if len(poses):
        ax.plot(poses[:, 1], poses[:, 2], "-", c="k", lw=1.5, label="FOCI trajectory")
        dt = poses[1, 0] - poses[0, 0] if len(poses) > 1 else 1.0
        step = max(1, int(round(every_s / max(dt, 1e-9))))
        idx = list(range(0, len(poses), step)) + [len(poses) - 1]
        rm, rc = robot.world_gaussians(poses[idx, 1:5])
        for a in range(len(idx)):
            for j in range(robot.n_gaussians):
                w, v = np.linalg.eigh(rc[a, j, :2, :2])
                angle = np.degrees(np.arctan2(v[1, 1], v[0, 1]))
                ax.add_patch(Ellipse(rm[a, j, :2], 4 * np.sqrt(w[1]), 4 * np.sqrt(w[0]), angle=angle,
                                     fill=False, lw=0.8, ec=ROBOT_COLOURS[j % 3]))
        ax.plot(*poses[0, 1:3], "o", c="tab:green", ms=6, label="start")
        ax.plot(*poses[-1, 1:3], "*", c="tab:red", ms=9, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
