"""What every part of ``foci eval`` shares: the method names, the judge's densification and goal
tolerance, one query, one scene's setup (both planners and the judge), and a run's metadata.

Poses are ``(4,)`` ``[x, y, z, yaw]`` (metres, rad, map frame); times seconds.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..check import ClearanceChecker
from ..config import FociConfig
from ..planner import Planner
from ..robot import bounding_gaussian

__all__ = ["METHODS", "GOAL_TOLERANCE_M", "CHECK_SPACING_M", "CHECK_SPACING_RAD", "Query", "SceneSetup",
           "setup_scene", "method_order", "run_meta"]

#: Fixed-method names, in table order (RRT* rows follow, one per budget).
METHODS: tuple[str, ...] = ("foci", "fixed_orientation", "astar")
#: A path must end this close (x, y) to the goal, metres.
GOAL_TOLERANCE_M = 0.1
#: Densification of every judged path.
CHECK_SPACING_M = 0.05
CHECK_SPACING_RAD = math.radians(3.0)


# ---------------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class Query:
    """One planning query: start and goal ``(4,)`` [x, y, z, yaw] (metres, rad, map frame)."""
    scene: str
    index: int
    start: np.ndarray
    goal: np.ndarray


@dataclass
class SceneSetup:
    """Everything built once per scene: both planners, the judge and the scene's scale.

    Attributes:
        name: scene label (built-in name or the PLY's file name).
        foci: the FOCI planner (3-Gaussian ANYmal).
        fixed: the fixed-orientation planner (one bounding Gaussian, same box).
        checker: the independent clearance check every method is judged by (``foci.checker``).
        diagonal_m: 3D diagonal of the (opacity-filtered) Gaussians' bounding box, metres.
        setup_time_s: wall time to build both planners, seconds.
    """
    name: str
    foci: Planner
    fixed: Planner
    checker: ClearanceChecker
    diagonal_m: float
    setup_time_s: float
    corridor_wall_x: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def height(self) -> float:
        """Planning height, metres."""
        return float(self.foci.config.robot.planning_height)

    @property
    def nominal_speed(self) -> float:
        """Nominal speed of the planner's time scaling, m/s (speed_ratio * max_velocity)."""
        cfg = self.foci.config
        return float(cfg.trajectory.speed_ratio * cfg.limits.max_velocity)


def setup_scene(name: str, scene, cfg: FociConfig) -> SceneSetup:
    """Build the FOCI planner, the fixed-orientation planner and the judge for one scene.

    Raises:
        AssertionError: if the two planners' clearance checks do not use the same body box.
    """
    t0 = time.perf_counter()
    foci = Planner(scene, cfg)
    fixed = Planner(scene, cfg, robot=bounding_gaussian(foci.robot))
    setup = time.perf_counter() - t0
    # the fixed-orientation planner is judged with the real box: verify it is the same box
    assert np.allclose(fixed.checker.box_half, foci.checker.box_half), "box sizes differ"
    assert np.allclose(fixed.checker.box_offset, foci.checker.box_offset), "box offsets differ"
    lo, hi = foci.bounds
    return SceneSetup(name=name, foci=foci, fixed=fixed, checker=foci.checker,
                      diagonal_m=float(np.linalg.norm(hi - lo)), setup_time_s=setup,
                      corridor_wall_x=0.0 if name == "corridor" else None)


# ------------------------------------------------------------------------------------- runs
def method_order(rows: Sequence[dict]) -> list[str]:
    """Methods in table order: FOCI, fixed orientation, A*, then RRT* by budget."""
    seen = list(dict.fromkeys(r["method"] for r in rows))
    fixed = [m for m in METHODS if m in seen]
    return fixed + [m for m in seen if m not in fixed]


def run_meta(rows: Sequence[dict], setups: dict, t_all: float, load_start: Sequence[float],
             **extra: Any) -> dict[str, Any]:
    """The metadata of one evaluation run: wall time since ``t_all`` (perf_counter seconds), the
    given fields, setup and per-method times, load average, CPU count and the git commit."""
    return {"wall_time_s": time.perf_counter() - t_all, **extra,
            "setup_time_s": {k: v.setup_time_s for k, v in setups.items()},
            "method_time_s": {m: float(sum(r["solve_time_s"] for r in rows if r["method"] == m))
                              for m in method_order(rows)},
            "load_average": {"start": list(load_start), "end": list(os.getloadavg())},
            "cpu_count": os.cpu_count(), "git": _git_commit()}


def _git_commit() -> str | None:
    """Short commit of the source tree (with ``-dirty``), or None outside a git checkout."""
    import subprocess
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                              text=True, timeout=10, cwd=Path(__file__).resolve().parent,
                              check=True).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None
