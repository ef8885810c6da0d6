"""The methods of ``foci eval`` and how each is judged (one JSON row per query and method).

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
"""
from __future__ import annotations

import gc
import math
import time
from typing import Any

import numpy as np

from ..check import ClearanceChecker, densify
from ..geometry import wrap_angle
from ..guess import GuessError, path_yaw, plan_path
from .eval_common import CHECK_SPACING_M, CHECK_SPACING_RAD, GOAL_TOLERANCE_M, Query, SceneSetup
from ..result_codes import ResultCode

__all__ = ["judge", "yaw_rate_at_speed", "run_foci", "run_astar", "run_rrtstar", "ompl_version",
           "unavailable_row"]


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
         solve_time: float, code: ResultCode | str, message: str, yaw_rate: float,
         **extra: Any) -> dict[str, Any]:
    """One JSON row: the method's own claim plus the independent verdict. Collision-free: the
    judge's margin (``check.min_clearance``) kept, or at least ``check.narrow_min_clearance``
    where the planner said the margin does not fit (``kept_margin`` tells them apart)."""
    j = judge(setup.checker, poses, q.goal)
    floor = min(setup.foci.config.check.narrow_min_clearance, setup.checker.min_clearance)
    clear = bool(j["collision_free"] or (j["n_check_poses"] > 0 and j["min_clearance_m"] >= floor))
    success = bool(claimed and clear and j["goal_error_m"] <= GOAL_TOLERANCE_M)
    if claimed and not success:
        why = []
        if not clear:
            why.append(f"independent check: clearance {j['min_clearance_m']:.3f} m")
        if j["goal_error_m"] > GOAL_TOLERANCE_M:
            why.append(f"goal missed by {j['goal_error_m']:.3f} m")
        code, message = "REJECTED", "; ".join(why)
    row = {"scene": q.scene, "method": method, "query": q.index,
           "start": [round(float(v), 6) for v in q.start],
           "goal": [round(float(v), 6) for v in q.goal],
           "success": success, "claimed_success": bool(claimed), "code": str(code), "message": message,
           "kept_margin": bool(success and j["collision_free"]),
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
    return _row(setup, q, "astar", True, poses, elapsed, ResultCode.NONE, "A* path",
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
        row = _row(setup, q, method, True, poses, elapsed, ResultCode.NONE, "exact solution",
                   yaw_rate_at_speed(poses, setup.nominal_speed), **extra)
    else:
        row = _row(setup, q, method, False, np.zeros((0, 4)), elapsed, ResultCode.TIMEOUT,
                   f"no exact solution in {budget_s:.2f} s", math.nan, **extra)
    del planner, pdef, mv, si, space
    gc.collect()
    return row


def unavailable_row(setup: SceneSetup, q: Query, method: str, budget_s: float,
                     error: str) -> dict[str, Any]:
    """Row for an RRT* run that could not start (OMPL missing or failing)."""
    return _row(setup, q, method, False, np.zeros((0, 4)), 0.0, "UNAVAILABLE", error, math.nan,
                budget_s=float(budget_s), time_to_first_solution_s=None)
