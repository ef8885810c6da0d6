"""``foci eval``: FOCI against RRT*, a fixed-orientation (sphere-robot) optimiser and plain A*.

Every method is judged by the SAME independent clearance check: the body box of the robot (the
real ANYmal box, 1.0 x 0.5 x 0.3 m) against the 2-sigma ellipsoids of the splat
(:class:`foci_ros.check.ClearanceChecker` of the FOCI planner), on the method's poses densified
to 0.05 m / 3 deg (:func:`foci_ros.check.densify`). A query counts as a success for a method when

* the method itself reports a solution (FOCI / fixed orientation: ``PlanResult.success``, which
  also includes its dynamic limits; RRT*: an exact OMPL solution; A*: a path was found),
* the independent check passes on its densified poses (min clearance > ``check.min_clearance``),
* and its last pose is within 0.1 m (x, y) of the goal.

Methods:

``foci``
    :class:`foci_ros.planner.Planner` with the default configuration and the 3-Gaussian ANYmal.
``fixed_orientation``
    The same optimiser with the robot as ONE isotropic Gaussian enclosing the body
    (:func:`foci_ros.robot.bounding_gaussian`): its collision cost does not depend on yaw, which is
    what sphere-robot planners (Splat-Nav, GS-Planner) can express. The body box judged is still
    the real ANYmal box.
``astar``
    The A* initial guess alone (voxel grid, :func:`foci_ros.guess.plan_path`) with the yaw of
    :func:`foci_ros.guess.path_yaw`, exactly as FOCI builds its guess.
``rrtstar_same`` / ``rrtstar_<B>s``
    OMPL's RRT* over SE(2) (x, y, yaw) at the planning height, objective path length, state
    validity = the clearance check of one pose, motion validity = the clearance check of the
    straight SE(2) motion densified to 0.05 m / 3 deg (checked as one batch). ``same`` gives it the
    wall time FOCI took on that query; ``<B>s`` a fixed budget of B seconds.

For RRT* and A*, which produce geometric paths, the yaw rate is computed assuming the planner's
nominal speed ``trajectory.speed_ratio * limits.max_velocity`` (0.7 m/s by default) along the
path; FOCI and the fixed-orientation variant report the yaw rate of their timed spline.

Queries: start and goal poses sampled with a seeded generator in free space (see
:func:`sample_queries`), the same for every method.
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from scipy import ndimage

from .check import ClearanceChecker, densify
from .config import FociConfig, load_config, default_config_path
from .guess import GuessError, build_occupancy, path_length, path_yaw, plan_path
from .planner import Planner, wrap_angle
from .robot import anymal, bounding_gaussian

__all__ = [
    "Query", "SceneSetup", "DEFAULT_QUERIES", "METHODS", "sample_queries", "setup_scene",
    "judge", "yaw_rate_at_speed", "run_foci", "run_astar", "run_rrtstar", "ompl_version",
    "evaluate", "summarize", "markdown_table", "plot_scene", "eval_cli",
]

#: Default number of queries per built-in scene (50 in total); a PLY scene gets 10.
DEFAULT_QUERIES: dict[str, int] = {"corridor": 10, "pillars": 20, "hall": 20}
DEFAULT_PLY_QUERIES = 10
#: Quick suite (tests): 1 corridor + 2 pillars queries.
QUICK_QUERIES: dict[str, int] = {"corridor": 1, "pillars": 2}
#: Minimum box clearance of a sampled start / goal pose, metres.
POSE_MARGIN_M = 0.15
#: Minimum start-goal distance (x, y), metres.
MIN_QUERY_DISTANCE_M = 3.0
#: A path must end this close (x, y) to the goal, metres.
GOAL_TOLERANCE_M = 0.1
#: Densification of every judged path.
CHECK_SPACING_M = 0.05
CHECK_SPACING_RAD = math.radians(3.0)
#: Long RRT* budgets run on the first this many queries of each scene by default (keeps the
#: default suite under 15 minutes on a 2-core CPU).
DEFAULT_LONG_PER_SCENE = 2
#: Fixed-method names, in table order (RRT* rows follow, one per budget).
METHODS: tuple[str, ...] = ("foci", "fixed_orientation", "astar")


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


# ------------------------------------------------------------------------------------ queries
def _free_component(setup: SceneSetup, voxel: float = 0.1) -> tuple[Any, np.ndarray]:
    """Largest connected free region of a body-height occupancy slice.

    The slice counts the means inside the body box's z band, inflated by the robot's half width.
    The synthetic scenes' obstacles are hollow (only their surfaces carry Gaussians), so a pose
    inside a machine box can pass the clearance check; restricting queries to the largest free
    region excludes such enclosed pockets.

    Returns:
        (grid, mask): the OccupancyGrid and a bool mask of its cells in the largest region.
    """
    p = setup.foci
    cfg = p.config
    h = cfg.robot.planning_height
    z_lo = h + p.robot.box_offset[2] - p.robot.box_size[2] / 2
    z_hi = h + p.robot.box_offset[2] + p.robot.box_size[2] / 2
    grid = build_occupancy(p.scene.means, p.scene.opacities, voxel_size=voxel,
                           inflation_radius=p.robot.half_width, min_opacity=cfg.scene.min_opacity,
                           planar_height=h, z_band=(z_lo - 0.05, z_hi + 0.05),
                           max_cells=cfg.guess.max_cells)
    labels, n = ndimage.label(~grid.blocked)
    if n == 0:
        return grid, np.zeros_like(grid.blocked)
    # the region outside the scene's bounds (the grid's free margin) is not eligible
    lo, hi = p.bounds
    centres_x = grid.origin[0] + (np.arange(grid.shape[0]) + 0.5) * voxel
    centres_y = grid.origin[1] + (np.arange(grid.shape[1]) + 0.5) * voxel
    inside = ((centres_x[:, None] > lo[0]) & (centres_x[:, None] < hi[0])
              & (centres_y[None, :] > lo[1]) & (centres_y[None, :] < hi[1]))
    counts = np.bincount(labels[inside].ravel(), minlength=n + 1)
    counts[0] = 0
    return grid, labels == int(np.argmax(counts))


def sample_queries(setup: SceneSetup, n: int, seed: int, *, margin: float = POSE_MARGIN_M,
                   min_distance: float = MIN_QUERY_DISTANCE_M, max_tries: int = 200_000) -> list[Query]:
    """Sample ``n`` start/goal pairs in free space, deterministically from (seed, scene name).

    A pose (x, y uniform in the scene's bounds, z the planning height, yaw uniform) is free if
    the independent clearance check gives its box at least ``margin`` metres and it lies in the
    largest connected free region (see :func:`_free_component`). The goal is at least
    ``min_distance`` metres (x, y) from the start; in the corridor, start and goal lie on
    opposite sides of the cross wall (x = 0), so every corridor query goes through the doorway.

    Raises:
        RuntimeError: if fewer than ``n`` pairs are found in ``max_tries`` pose samples.
    """
    rng = np.random.default_rng([int(seed), zlib.crc32(setup.name.encode())])
    grid, region = _free_component(setup)
    lo, hi = setup.foci.bounds
    h = setup.height

    def draw() -> np.ndarray | None:
        p = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), h,
                      rng.uniform(-math.pi, math.pi)])
        if not grid.contains(p[:3]) or not region[grid.cell_of(p[:3])]:
            return None
        if setup.checker.check(p[None]).min_clearance_m < margin:
            return None
        return p

    out: list[Query] = []
    tries = 0
    while len(out) < n:
        start = None
        while start is None:
            tries += 1
            if tries > max_tries:
                raise RuntimeError(f"{setup.name}: found only {len(out)} of {n} free queries")
            start = draw()
        goal = None
        for _ in range(2000):
            tries += 1
            g = draw()
            if g is None or np.hypot(*(g[:2] - start[:2])) < min_distance:
                continue
            if setup.corridor_wall_x is not None and \
                    (g[0] - setup.corridor_wall_x) * (start[0] - setup.corridor_wall_x) >= 0:
                continue
            goal = g
            break
        if goal is not None:
            out.append(Query(setup.name, len(out), start, goal))
    return out


# ------------------------------------------------------------------------------------- judging
def yaw_rate_at_speed(poses: np.ndarray, speed: float) -> float:
    """Largest |yaw rate| of a geometric path traversed at constant speed.

    Args:
        poses: (P, 4) [x, y, z, yaw] waypoints (yaw unwrapped), linear in between.
        speed: m/s along the path's x-y length.
    Returns:
        rad/s; ``inf`` if the path turns in place (yaw changes over zero length), 0 for P < 2.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    if len(poses) < 2:
        return 0.0
    ds = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    dyaw = np.abs(np.diff(poses[:, 3]))
    turning = dyaw > 1e-9
    if np.any(turning & (ds < 1e-9)):
        return math.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(turning, dyaw * speed / np.maximum(ds, 1e-12), 0.0)
    return float(rate.max())


def judge(checker: ClearanceChecker, poses: np.ndarray, goal: np.ndarray) -> dict[str, Any]:
    """The independent check of a path: clearance along it and the distance to the goal.

    Args:
        checker: the scene's judge.
        poses: (P, 4) [x, y, z, yaw] (yaw unwrapped), metres / rad, map frame.
        goal: (4,) goal pose.
    Returns:
        dict with ``collision_free``, ``min_clearance_m``, ``goal_error_m`` (x, y),
        ``goal_yaw_error_rad``, ``path_length_m`` (x, y polyline), ``n_check_poses``.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    if len(poses) == 0:
        return {"collision_free": False, "min_clearance_m": math.nan, "goal_error_m": math.inf,
                "goal_yaw_error_rad": math.nan, "path_length_m": 0.0, "n_check_poses": 0}
    dense = densify(poses, CHECK_SPACING_M, CHECK_SPACING_RAD)
    rep = checker.check(dense)
    return {"collision_free": bool(rep.collision_free), "min_clearance_m": float(rep.min_clearance_m),
            "goal_error_m": float(np.linalg.norm(poses[-1, :2] - goal[:2])),
            "goal_yaw_error_rad": float(abs(wrap_angle(poses[-1, 3] - goal[3]))),
            "path_length_m": float(np.sum(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1))),
            "n_check_poses": int(len(dense))}


def _row(setup: SceneSetup, q: Query, method: str, claimed: bool, poses: np.ndarray,
         solve_time: float, code: str, message: str, yaw_rate: float,
         **extra: Any) -> dict[str, Any]:
    """One JSON row: the method's own claim plus the independent verdict."""
    j = judge(setup.checker, poses, q.goal)
    success = bool(claimed and j["collision_free"] and j["goal_error_m"] <= GOAL_TOLERANCE_M)
    if claimed and not success:
        why = []
        if not j["collision_free"]:
            why.append(f"independent check: clearance {j['min_clearance_m']:.3f} m")
        if j["goal_error_m"] > GOAL_TOLERANCE_M:
            why.append(f"goal missed by {j['goal_error_m']:.3f} m")
        code, message = "REJECTED", "; ".join(why)
    row = {"scene": q.scene, "method": method, "query": q.index,
           "start": [round(float(v), 6) for v in q.start],
           "goal": [round(float(v), 6) for v in q.goal],
           "success": success, "claimed_success": bool(claimed), "code": code, "message": message,
           "solve_time_s": float(solve_time), "path_length_m": j["path_length_m"],
           "path_length_rel": j["path_length_m"] / setup.diagonal_m,
           "min_clearance_m": j["min_clearance_m"], "max_yaw_rate_rps": float(yaw_rate),
           "goal_error_m": j["goal_error_m"], "goal_yaw_error_rad": j["goal_yaw_error_rad"],
           "collision_free": j["collision_free"], "n_check_poses": j["n_check_poses"],
           "scene_diagonal_m": setup.diagonal_m}
    row.update(extra)
    row["poses"] = np.round(np.asarray(poses, dtype=np.float64).reshape(-1, 4), 5).tolist()
    return row


# ------------------------------------------------------------------------------------ methods
def run_foci(setup: SceneSetup, q: Query, method: str = "foci") -> dict[str, Any]:
    """Plan with FOCI (``method='foci'``) or the fixed-orientation variant and judge it."""
    planner = setup.foci if method == "foci" else setup.fixed
    r = planner.plan(q.start.copy(), q.goal.copy())
    poses = r.poses[:, 1:5] if len(r.poses) else np.zeros((0, 4))
    return _row(setup, q, method, r.success, poses, r.total_time_s, r.code, r.message,
                r.max_yaw_rate_rps, planner_min_clearance_m=r.min_clearance_m,
                ipopt_time_s=r.solve_time_s, initial_guess_time_s=r.initial_guess_time_s,
                ipopt_iterations=r.ipopt_iterations, attempts=r.attempts, limits_ok=r.limits_ok,
                duration_s=r.duration_s)


def run_astar(setup: SceneSetup, q: Query) -> dict[str, Any]:
    """The A* guess alone, with FOCI's guess yaw, judged like every other method."""
    t0 = time.perf_counter()
    try:
        path = plan_path(setup.foci.grid, q.start[:3], q.goal[:3])
    except GuessError as exc:
        return _row(setup, q, "astar", False, np.zeros((0, 4)), time.perf_counter() - t0,
                    exc.code, str(exc), math.nan)
    yaw = path_yaw(path, float(q.start[3]), float(q.goal[3]))
    elapsed = time.perf_counter() - t0
    poses = np.c_[path[:, :2], np.full(len(path), setup.height), yaw]
    return _row(setup, q, "astar", True, poses, elapsed, "NONE", "A* path",
                yaw_rate_at_speed(poses, setup.nominal_speed), nominal_speed_mps=setup.nominal_speed)


def ompl_version() -> str | None:
    """Version of the installed OMPL Python bindings, or None if they cannot be imported."""
    try:
        from importlib.metadata import version
        import ompl.base  # noqa: F401
        return version("ompl")
    except Exception:  # noqa: BLE001 - any import problem means "no OMPL"
        return None


def run_rrtstar(setup: SceneSetup, q: Query, budget_s: float, method: str,
                slice_s: float = 0.1, goal_threshold: float = 0.05) -> dict[str, Any]:
    """OMPL RRT* over SE(2) with the independent clearance check as its collision checker.

    The planner runs in slices of ``slice_s`` seconds (RRT* keeps its tree between calls) until
    ``budget_s`` is spent, to record the time to its first exact solution. The goal region is the
    SE(2) ball of radius ``goal_threshold`` (OMPL's SE(2) distance: x-y distance + 0.5 |yaw|).
    Only exact solutions count. OMPL's RNG cannot be seeded from these bindings, so runs are not
    bit-reproducible.
    """
    from ompl import base as ob, geometric as og, util as ou
    ou.setLogLevel(ou.LOG_ERROR)
    checker, h = setup.checker, setup.height
    lo, hi = setup.foci.bounds
    counters = {"states": 0, "motions": 0, "poses": 0}

    def state_valid(s) -> bool:
        counters["states"] += 1
        return bool(checker.check(np.array([[s.getX(), s.getY(), h, s.getYaw()]])).collision_free)

    class Motion(ob.MotionValidator):
        """Straight SE(2) motion (shortest yaw) densified to 0.05 m / 3 deg, checked in one batch."""

        def checkMotion(self, a, b) -> bool:  # noqa: N802 - OMPL's name
            counters["motions"] += 1
            ax, ay, ayaw = a.getX(), a.getY(), a.getYaw()
            dx, dy = b.getX() - ax, b.getY() - ay
            dyaw = float(wrap_angle(b.getYaw() - ayaw))
            n = max(int(math.ceil(math.hypot(dx, dy) / CHECK_SPACING_M)),
                    int(math.ceil(abs(dyaw) / CHECK_SPACING_RAD)), 1)
            f = np.arange(1, n + 1) / n
            poses = np.column_stack([ax + f * dx, ay + f * dy, np.full(n, h), ayaw + f * dyaw])
            counters["poses"] += n
            return bool(checker.check(poses).collision_free)

    space = ob.SE2StateSpace()
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, float(lo[0]))
    bounds.setLow(1, float(lo[1]))
    bounds.setHigh(0, float(hi[0]))
    bounds.setHigh(1, float(hi[1]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(state_valid)
    mv = Motion(si)
    si.setMotionValidator(mv)
    si.setup()
    start, goal = space.allocState(), space.allocState()
    for st, p in ((start, q.start), (goal, q.goal)):
        st.setX(float(p[0]))
        st.setY(float(p[1]))
        st.setYaw(float(wrap_angle(p[3])))
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(start, goal, goal_threshold)
    pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = og.RRTstar(si)
    planner.setProblemDefinition(pdef)
    planner.setup()
    t0 = time.perf_counter()
    first = None
    while True:
        left = budget_s - (time.perf_counter() - t0)
        if left <= 1e-3:
            break
        planner.solve(min(slice_s, left))
        if first is None and pdef.hasExactSolution():
            first = time.perf_counter() - t0
    elapsed = time.perf_counter() - t0
    extra = {"budget_s": float(budget_s), "time_to_first_solution_s": first,
             "state_checks": counters["states"], "motion_checks": counters["motions"],
             "motion_check_poses": counters["poses"], "nominal_speed_mps": setup.nominal_speed,
             "planner": "OMPL " + (ompl_version() or "?") + " RRTstar"}
    if pdef.hasExactSolution():
        path = pdef.getSolutionPath()
        xyyaw = np.array([[s.getX(), s.getY(), s.getYaw()] for s in path.getStates()])
        poses = np.c_[xyyaw[:, :2], np.full(len(xyyaw), h), np.unwrap(xyyaw[:, 2])]
        extra["ompl_cost"] = float(path.length())
        row = _row(setup, q, method, True, poses, elapsed, "NONE", "exact solution",
                   yaw_rate_at_speed(poses, setup.nominal_speed), **extra)
    else:
        row = _row(setup, q, method, False, np.zeros((0, 4)), elapsed, "TIMEOUT",
                   f"no exact solution in {budget_s:.2f} s", math.nan, **extra)
    del planner, pdef, mv, si, space
    gc.collect()
    return row
