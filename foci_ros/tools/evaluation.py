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
import os
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from scipy import ndimage

from ..check import ClearanceChecker, densify
from ..config import FociConfig, load_config, default_config_path
from ..guess import GuessError, build_occupancy, path_yaw, plan_path
from ..geometry import wrap_angle
from ..planner import Planner
from ..robot import bounding_gaussian
from .eval_report import (_fmt, failures, markdown_paired, markdown_table, method_order, paired, summarize,
                          write_plots)

__all__ = [
    "Query", "SceneSetup", "DEFAULT_QUERIES", "METHODS", "sample_queries", "setup_scene",
    "judge", "yaw_rate_at_speed", "run_foci", "run_astar", "run_rrtstar", "ompl_version",
    "evaluate", "eval_cli",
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
DEFAULT_LONG_PER_SCENE = 3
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
    # a kept mean within the box's smallest half extent of its centre is inside the box: such a
    # pose fails the exact check anyway (same draws, same result; dense captures check slowly)
    from scipy.spatial import cKDTree
    chk = setup.checker
    r_in = float(np.min(chk.box_half))
    tree = cKDTree(chk.means) if len(chk.means) else None

    def draw() -> np.ndarray | None:
        p = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), h,
                      rng.uniform(-math.pi, math.pi)])
        if not grid.contains(p[:3]) or not region[grid.cell_of(p[:3])]:
            return None
        if tree is not None and math.isfinite(
                tree.query(chk.box_centres(p[None])[0], k=1, distance_upper_bound=r_in)[0]):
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
                ipopt_iterations=r.ipopt_iterations, ipopt_status=r.ipopt_status,
                attempts=r.attempts, limits_ok=r.limits_ok,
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


def _unavailable_row(setup: SceneSetup, q: Query, method: str, budget_s: float,
                     error: str) -> dict[str, Any]:
    """Row for an RRT* run that could not start (OMPL missing or failing)."""
    return _row(setup, q, method, False, np.zeros((0, 4)), 0.0, "UNAVAILABLE", error, math.nan,
                budget_s=float(budget_s), time_to_first_solution_s=None)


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
                    out.append(_unavailable_row(setup, q, method, seconds,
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
        from .eval_scene import offender_table
        return _report(args, rows, setups, meta, log, extra=offender_table(rows))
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
