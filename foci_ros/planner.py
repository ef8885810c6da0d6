"""The Planner facade: scene + robot + config -> plan(start, goal) -> PlanResult.

One code path for the CLI, the ROS node, the benchmark and the evaluation::

    PLY -> GaussianScene -> World (once per scene: overlap field, occupancy grid, clearance
                           checker; live layers on top)
    plan(start, goal): A* guess -> spline fit -> IPOPT -> dense sampling -> clearance check
                       -> retry with a heavier collision weight and more control points if the
                          check fails, bounded in attempts and time -> PlanResult

The guess builder (:meth:`Planner.guess_path`, :meth:`Planner.fit_guess`) and the verdict
(:meth:`Planner.judge`) are the ones the replanner (:mod:`foci_ros.replan`) uses too.

Result codes follow Nav2's ComputePathToPose: a failed plan is never returned as a success.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from . import spline
from .check import ClearanceChecker, densify
from .collision import OverlapField
from .config import FociConfig
from .geometry import wrap_angle
from .guess import GuessError, OccupancyGrid, path_length, path_yaw, plan_path
from .optimizer import SolveResult, TrajectoryOptimizer, limit_ratio, position_dims
from .passage import clearance_along, fit_turning, grid_clearance, plan_passage, turning_length
from .robot import RobotModel, load_robot
from .splat import GaussianScene
from .world import CheckTimeout, World
from .result_codes import ResultCode


#: the final check may run this long past ``planning.time_budget`` (sampling and the verdict's
#: bookkeeping fit in the rest of the 0.2 s a plan may overrun its budget by)
CHECK_OVERRUN_S = 0.05
#: the weight of the Gaussians a failed check names, in the attempt after it (times
#: planning.weight_escalation for every further attempt)
EMPHASIS = 20.0
#: a re-routed guess keeps this much (plus the margin) farther from the named Gaussians, metres
AVOID_RADIUS_M = 0.15
#: another attempt starts only with at least this long (or a tenth of the budget) left for it
MIN_ATTEMPT_S = 0.3


@dataclass
class PlanResult:
    """Everything known about one planning query.

    Poses are ``(P, 5)`` rows ``[t, x, y, z, yaw]``: seconds from the start, metres and rad in
    the map frame, at ``1 / sample_rate`` spacing (10 Hz or finer) and always including t = T.
    """
    success: bool
    code: ResultCode
    message: str
    start: np.ndarray
    goal: np.ndarray
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    control: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    guess_path: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    guess_control: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    duration_s: float = 0.0
    initial_guess_time_s: float = 0.0
    solve_time_s: float = 0.0
    total_time_s: float = 0.0
    ipopt_iterations: int = 0
    ipopt_status: str = ""
    cost_evaluations: int = 0
    eval_time_s: float = 0.0
    attempts: int = 0
    collision_free: bool = False
    min_clearance_m: float = float("nan")
    path_length_m: float = 0.0
    max_speed_mps: float = 0.0
    max_accel_mps2: float = 0.0
    max_yaw_rate_rps: float = 0.0
    max_yaw_accel_rps2: float = 0.0
    goal_error_m: float = float("nan")
    goal_yaw_error_rad: float = float("nan")
    limits_ok: bool = False
    objective: dict = field(default_factory=dict)
    #: Gaussians cleared from the start footprint (ignored while the robot leaves them)
    footprint_cleared: int = 0
    #: distance from the requested (occupied) goal to the free goal planned to, metres
    goal_shift_m: float = 0.0
    #: progress s0 in [0, 1) at which the trajectory starts on ``control`` (replans; 0 otherwise)
    start_progress: float = 0.0
    #: every check but the margin passed, with a clearance of at least check.narrow_min_clearance
    narrow_ok: bool = False
    #: speed (m/s) and |yaw rate| (rad/s) at t = 0 and at t = T, on the spline
    start_speed_mps: float = float("nan")
    end_speed_mps: float = float("nan")

    @property
    def code_value(self) -> int:
        """Numeric Nav2 result code (0 on success)."""
        return int(self.code)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (the CLI's ``--json`` output, minus the scene fields)."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            if isinstance(v, np.ndarray):
                out[k] = np.round(v.astype(float), 6).tolist()
            elif isinstance(v, float) and not math.isfinite(v):
                out[k] = None
            else:
                out[k] = v
        out["code"] = self.code.name
        out["code_value"] = self.code_value
        return out


@dataclass
class Clearance:
    """The independent check's verdict on a trajectory's samples (input of :meth:`Planner.judge`).

    ``worst_time_s``: when the smallest clearance occurs, seconds on the caller's clock.
    """
    collision_free: bool
    min_clearance_m: float
    worst_time_s: float


def _never() -> bool:
    return False


class Planner:
    """FOCI planning in one :class:`~foci_ros.world.World`. Build once per scene; call
    :meth:`plan` per goal.

    Thread-safety: one :meth:`plan` at a time (it holds the world's lock); a plan is stopped
    through the ``cancel`` check it was given.
    """

    def __init__(self, scene: GaussianScene | World, config: FociConfig | None = None,
                 robot: RobotModel | None = None) -> None:
        """
        Args:
            scene: the static splat (a :class:`World` is built from it) or a world to plan in.
            config: the parameters (default: :class:`FociConfig` defaults, or the world's).
            robot: the robot model (default: ``robot.model_file``; a world brings its own).
        Raises:
            ValueError: no Gaussian above ``scene.min_opacity``; a world built from other
                scene / robot / collision / guess / check parameters, or with another robot.
        """
        if isinstance(scene, World):
            world = scene
            self.config = config or world.config
            if robot is not None and robot is not world.robot:
                raise ValueError("a world brings its own robot model: pass robot=None")
            if not world.compatible(self.config):
                raise ValueError("the world was built from other scene / robot / collision / guess / "
                                 "check parameters than the planner's config")
        else:
            self.config = config or FociConfig()
            world = World(scene, robot or load_robot(self.config.robot.model_file), self.config)
        #: the world this planner plans in (static scene + layers): cost, A* grid and check
        self.world = world
        #: per attempt of the last plan: (H, K, collision weight, IPOPT status, iterations, verdict)
        self.attempt_log: list[tuple] = []
        #: the last attempt's solve of the last plan (multipliers for warm-started replans)
        self.last_solve: SolveResult | None = None
        #: the last guess: "astar", "passage" (the passage search's route, yaw along it) or
        #: "passage_turning" (its yaws, turning in place where the passage needs it); metres per
        #: radian its progress counts for turning (0 but for "passage_turning"); what it was
        self.guess_kind = "astar"
        self.guess_yaw_metric = 0.0
        self.guess_note = ""
        self._passage_cache: tuple = (None, None)  # (query key, PassageResult or GuessError)
        self._narrow_cache: tuple = (None, None)   # (A* grid, its distance field)
        self.optimizer = TrajectoryOptimizer(world.cost, self.config)

    # ------------------------------------------------------------------ the world's structures
    @property
    def robot(self) -> RobotModel:
        return self.world.robot

    @property
    def scene(self) -> GaussianScene:
        """The static scene's kept Gaussians."""
        return self.world.scene

    @property
    def overlap(self) -> OverlapField:
        """The static scene's overlap field (the optimiser evaluates :attr:`World.cost`)."""
        return self.world.overlap

    @property
    def grid(self) -> OccupancyGrid:
        """The A* occupancy grid (static scene and layers)."""
        return self.world.grid

    @property
    def checker(self) -> ClearanceChecker:
        """The static scene's clearance checker (plans are judged by :meth:`World.check`)."""
        return self.world.checker

    @property
    def field_mask(self) -> np.ndarray:
        return self.world.field_mask

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.world.bounds

    @property
    def setup_time_s(self) -> float:
        """Seconds to build the world's structures."""
        return self.world.setup_time_s

    # ------------------------------------------------------------------ helpers
    def update_config(self, config: FociConfig) -> None:
        """Apply parameters that need no new world (limits, weights, IPOPT, goal, planning...).

        Cached solvers are dropped: limits and IPOPT options are part of a built NLP.

        Raises:
            ValueError: ``config`` changes a parameter the world is built from (scene, robot,
                collision, guess, check): that needs a new Planner.
        """
        if not self.world.compatible(config):
            raise ValueError("scene / robot / collision / guess / check parameters changed: build a new Planner")
        self.config = config
        self.optimizer.set_config(config)

    def _shape(self, length: float, yaw_change: float) -> tuple[int, int]:
        """(H, K) for a guess of ``length`` metres turning ``yaw_change`` rad in total."""
        tc = self.config.trajectory
        extent = max(length / tc.control_point_spacing, yaw_change / 0.5)  # 0.5 rad per segment
        # rounded up to buckets so that few distinct NLP shapes (cached solvers) occur
        h = tc.control_points or int(np.clip(4 * math.ceil((math.ceil(extent) + 4) / 4), 8, 80))
        k = tc.samples or int(16 * math.ceil(max(tc.min_samples, length / tc.sample_spacing) / 16))
        return h, k

    def _duration(self, length: float, yaw_change: float) -> float:
        tc, lim = self.config.trajectory, self.config.limits
        r = tc.speed_ratio
        return max(length / (r * lim.max_velocity), yaw_change / (r * lim.max_yaw_rate),
                   2.0 * math.sqrt(length / (r * lim.max_acceleration)),
                   2.0 * math.sqrt(yaw_change / (r * lim.max_yaw_acceleration)), 1.0)

    def sample(self, control: np.ndarray, duration: float, rate_hz: float = 20.0, *,
               start_progress: float = 0.0) -> dict[str, np.ndarray]:
        """Dense samples of a spline: times (S,), poses (S, 4), velocity / acceleration (S, 4).

        Args:
            control: (H, 4) control points, map frame.
            duration: seconds from ``start_progress`` to the end (s = H - 3).
            rate_hz: sampling rate; t = 0 and t = duration are always included.
            start_progress: s0, progress at t = 0 (replanned trajectories start inside segment 0).
        """
        n_control = control.shape[0]
        m = (n_control - 3 - start_progress) / duration
        n = max(int(math.ceil(duration * rate_hz)) + 1, 2)
        t = np.linspace(0.0, duration, n)
        s = np.clip(start_progress + t * m, 0.0, n_control - 3)
        return {"t": t, "pose": spline.evaluate(control, s, 0),
                "vel": spline.evaluate(control, s, 1) * m,
                "acc": spline.evaluate(control, s, 2) * m ** 2}

    # ------------------------------------------------------------------ start / goal occupancy
    def start_footprint(self, start: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Footprint clearing at the start pose (4,): :meth:`World.start_footprint`."""
        return self.world.start_footprint(start)

    def near_samples(self, n_samples: int, length: float, start_fraction: float = 0.0) -> int:
        """Leading collision samples (of ``n_samples`` over the whole spline) that ignore the
        footprint-cleared Gaussians: the ``start_fraction`` of the progress before the start (a
        replan's passed segments) and the first ``check.footprint_distance`` metres of the
        ``length`` metres after it."""
        frac = min(1.0, self.config.check.footprint_distance / max(length, 1e-9))
        return int(math.ceil((start_fraction + (1.0 - start_fraction) * frac) * n_samples))

    def in_bounds(self, xyz: np.ndarray, margin: float = 0.0) -> bool:
        """Whether a map-frame point lies inside the scene's bounding box (xy for legged robots)."""
        return self.world.in_bounds(xyz, margin)

    # ------------------------------------------------------------------ the initial guess
    def guess_path(self, start: np.ndarray, goal: np.ndarray, cleared: np.ndarray,
                   start_velocity: np.ndarray | None = None, *,
                   avoid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The A* guess from ``start`` to ``goal`` ((4,) map frame) on the world's grid without
        the footprint-cleared Gaussians ``cleared`` (world indices): (path (P, 3) metres, yaw
        (P,) rad, unwrapped, ending on the branch of the goal yaw nearest the final heading).
        ``avoid``: world indices of Gaussians the guess keeps an extra
        :data:`AVOID_RADIUS_M` from (:meth:`World.guess_grid_avoiding`).

        The start state is a hard constraint the guess must respect (a robot at 1 m/s cannot
        turn on the spot): from a moving start (``start_velocity`` (4,) map frame, m/s) it first
        runs straight along the velocity, holding the start yaw, to where braking brings it to
        rest (:meth:`_braking_prefix`); A* starts there.

        Raises:
            GuessError: START_/GOAL_OUTSIDE_MAP, START_/GOAL_OCCUPIED, NO_VALID_PATH.
        """
        self.guess_kind, self.guess_yaw_metric, self.guess_note = "astar", 0.0, ""
        prefix = self._braking_prefix(start, start_velocity, cleared)
        grid = (self.world.guess_grid(cleared) if avoid is None or len(avoid) == 0 else
                self.world.guess_grid_avoiding(cleared, avoid, AVOID_RADIUS_M + self.world.margin))
        radius = self.robot.circumradius_xy
        try:
            try:
                path = plan_path(grid, (start if prefix is None else prefix[-1])[:3], goal[:3],
                                 occupied_radius=radius)
            except GuessError:
                if prefix is None:
                    raise
                prefix = None  # the stop point is not on the grid: the plain guess
                path = plan_path(grid, start[:3], goal[:3], occupied_radius=radius)
        except GuessError as exc:
            if exc.code != ResultCode.NO_VALID_PATH or not (self.config.guess.passage and self.config.robot.legged):
                raise
            return self._passage_guess(start, goal, cleared)
        if len(path) < 2:  # moving start next to the goal: a straight guess, stopping and coming back
            path = np.vstack([(start if prefix is None else prefix[-1])[:3], goal[:3]])
        yaw = path_yaw(path, start[3], goal[3])  # from the start yaw (held while braking)
        if prefix is None:
            return path, yaw
        return np.vstack([prefix[:-1, :3], path]), np.concatenate([prefix[:-1, 3], yaw])

    def _braking_prefix(self, start: np.ndarray, start_velocity: np.ndarray | None,
                        cleared: np.ndarray) -> np.ndarray | None:
        """(B, 4) poses 5 cm apart from ``start`` straight along its velocity for the braking
        distance ``v^2 / (2 a)`` (``a``: ``speed_ratio`` of the acceleration limit), yaw held;
        cut from the end until the independent check finds it free. None below 0.05 m/s."""
        cfg = self.config
        dims = position_dims(cfg.robot.legged)
        v = np.zeros(3)
        if start_velocity is not None:
            v[dims] = np.asarray(start_velocity, dtype=np.float64)[dims]
        speed = float(np.linalg.norm(v))
        if speed < 0.05:
            return None
        dist = speed * speed / (2.0 * cfg.trajectory.speed_ratio * cfg.limits.max_acceleration)
        d = np.linspace(0.0, dist, max(2, int(math.ceil(dist / 0.05)) + 1))
        poses = np.c_[start[:3] + d[:, None] * (v / speed), np.full(len(d), start[3])]
        while len(poses) >= 2:  # cut before the worst colliding pose until the rest is free
            rep = self.world.check(poses, ignore=cleared, ignore_distance=cfg.check.footprint_distance)
            if rep.collision_free:
                return poses
            poses = poses[:max(int(rep.worst_sample), 0)]
        return None

    @staticmethod
    def fit_guess(path: np.ndarray, yaw: np.ndarray, n_control: int, start: np.ndarray,
                  end: np.ndarray, start_derivative: np.ndarray, yaw_metric: float = 0.0) -> np.ndarray:
        """(H, 4) control points of the guess (path (P, 3), yaw (P,)): starting at ``start`` (4,)
        with d/ds = ``start_derivative`` (4,) (velocity / time scale), ending at rest at ``end``.
        Progress follows the path's length, plus ``yaw_metric`` metres per radian of turning
        (a guess that turns in place: :func:`foci_ros.passage.fit_turning`)."""
        if yaw_metric > 0:
            return fit_turning(path, yaw, n_control, start, end, start_derivative, yaw_metric)
        return spline.fit_control_points(np.c_[path, yaw], n_control, start=start, end=end,
                                         start_derivative=start_derivative, end_rest=True)

    # ------------------------------------------------------------------ narrow passages
    def _passage_guess(self, start: np.ndarray, goal: np.ndarray, cleared: np.ndarray,
                       turning: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """A guess from the passage search (:func:`foci_ros.passage.plan_passage`: where the body
        box fits, over (x, y, yaw)), for where the A* grid has none or its guess failed: its route
        with the yaw along it (:func:`~foci_ros.guess.path_yaw`, the body along the passage), or
        (``turning``) with the search's own yaws, which turn in place where a passage needs it
        (progress then counts turning: :attr:`guess_yaw_metric`). Sets :attr:`guess_kind` and
        :attr:`guess_note`. Raises GuessError NO_VALID_PATH naming the narrowest place when the
        body does not pass."""
        cfg, grid = self.config, self.world.grid
        key = (self.world.version, tuple(np.round(np.r_[start, goal], 9)), tuple(np.asarray(cleared).tolist()))
        if self._passage_cache[0] != key:
            means, covs, use = self.world.obstacles(cleared)
            try:
                res = plan_passage(means, covs, use, np.r_[start[:2], start[3]], np.r_[goal[:2], goal[3]],
                                   box_size=self.robot.box_size, box_offset=self.robot.box_offset,
                                   z_band=grid.z_band, sigma_extent=cfg.check.sigma_extent,
                                   voxel=cfg.guess.passage_voxel, n_yaw=cfg.guess.passage_yaws,
                                   margin=cfg.guess.passage_margin, bounds=(grid.origin[:2], grid.upper),
                                   max_nodes=cfg.guess.passage_max_nodes,
                                   ground_radius=cfg.guess.ground_radius if grid.unmapped is not None else None,
                                   ground=self.world.ground())
            except GuessError as exc:
                res = exc
            self._passage_cache = (key, res)
        res = self._passage_cache[1]
        if isinstance(res, GuessError):
            raise res
        path = np.column_stack([res.poses[:, :2], np.full(len(res.poses), start[2])])
        w, x, y = res.narrowest
        self.guess_note = (f"guess: passage search ({res.method}, {res.voxel:.3g} m cells), narrowest "
                           f"free half-width {w:.2f} m at ({x:.2f}, {y:.2f}), "
                           + ("turning in place where the passage needs it" if turning else "yaw along it"))
        if turning:
            self.guess_kind = "passage_turning"
            self.guess_yaw_metric = cfg.limits.max_velocity / cfg.limits.max_yaw_rate
            return path, res.poses[:, 2]
        self.guess_kind, self.guess_yaw_metric = "passage", 0.0
        return path, path_yaw(path, start[3], goal[3])

    def _fitted_guess(self, path: np.ndarray, yaw: np.ndarray, start: np.ndarray, goal: np.ndarray,
                      v0: np.ndarray) -> tuple[np.ndarray, float, int, int, float, np.ndarray]:
        """A guess (path (P, 3), yaw (P,)) from ``start`` to ``goal`` ((4,) each, starting at
        velocity ``v0`` (4,)) made a spline: (goal on the guess's yaw branch (4,), length metres,
        H, K, duration seconds, control points (H, 4))."""
        goal_u = goal.copy()
        goal_u[3] = yaw[-1]
        length = self._guess_length(path, yaw)
        yaw_change = float(np.sum(np.abs(np.diff(yaw))))
        n_control, n_samples = self._shape(length, yaw_change)
        duration = self._duration(length, yaw_change)
        control = self.fit_guess(path, yaw, n_control, start, goal_u, v0 * duration / (n_control - 3),
                                 self.guess_yaw_metric)
        if self.guess_yaw_metric > 0:
            duration, control = self._slow_guess(path, yaw, n_control, start, goal_u, v0, duration, control)
        return goal_u, length, n_control, n_samples, duration, control

    def _passage_retry(self, start: np.ndarray, goal: np.ndarray, cleared: np.ndarray, v0: np.ndarray,
                       path: np.ndarray):
        """After failed attempts on a guess whose yaw follows its path through a passage (a
        passage guess: the second attempt; an A* guess passing closer to an obstacle than the
        body's circumradius: the last one): the passage search's guess that turns in place where
        the passage needs it, as (path, yaw, :meth:`_fitted_guess`'s tuple); None otherwise or
        when the search finds none (the attempt then refines the same guess). An A* guess gets
        the plain retry (more control points, a heavier collision weight) first: where that
        passes a passage, its trajectory is about twice as fast as the turning guess's (the
        built-in corridor, measured)."""
        cfg = self.config
        if self.guess_kind == "passage_turning" or not (cfg.guess.passage and cfg.robot.legged):
            return None
        if self.guess_kind == "astar":
            grid = self.world.guess_grid(cleared)
            if self._narrow_cache[0] is not grid:
                self._narrow_cache = (grid, grid_clearance(grid))
            if clearance_along(grid, self._narrow_cache[1], path) >= self.robot.circumradius_xy:
                return None
        try:
            new_path, new_yaw = self._passage_guess(start, goal, cleared, turning=True)
        except GuessError:
            return None
        return new_path, new_yaw, self._fitted_guess(new_path, new_yaw, start, goal, v0)

    def _slow_guess(self, path: np.ndarray, yaw: np.ndarray, n_control: int, start: np.ndarray,
                    goal: np.ndarray, v0: np.ndarray, duration: float,
                    control: np.ndarray) -> tuple[float, np.ndarray]:
        """(duration, control): a passage guess's spline lengthened in time until it meets the
        dynamic limits (its turns in place and the slow walk through a passage need more time than
        the path length suggests; a guess that breaks them leaves IPOPT to trade clearance for
        them). ``duration`` seconds, ``control`` (H, 4) its fit at that duration."""
        for _ in range(6):
            ratio = self._limit_ratio(control, duration, 50.0)
            if ratio <= 0.98:
                break
            duration *= ratio / 0.97
            control = self.fit_guess(path, yaw, n_control, start, goal, v0 * duration / (n_control - 3),
                                     self.guess_yaw_metric)
        return duration, control

    def _guess_as_plan(self, control: np.ndarray, start: np.ndarray, goal: np.ndarray, duration: float,
                       v0: np.ndarray, cleared: np.ndarray, failed: PlanResult) -> PlanResult:
        """A passage guess's spline (``control`` (H, 4) over ``duration`` s, already within the
        limits) judged as the trajectory when every optimised one failed: in a passage a few
        centimetres wider than the body IPOPT may trade the guess's clearance for smoothness.
        Returns the verdict when it passes the check (same judge as every plan), else ``failed``."""
        sol = SolveResult(control=control, success=False, status="not optimised (passage guess)",
                          iterations=0, solve_time_s=0.0, cost_evaluations=0, eval_time_s=0.0)
        r = self._evaluate(sol, start, goal, duration, v0, cleared)
        if not r.success:
            return failed
        r.message = (f"collision-free trajectory: the passage guess itself (the optimised ones failed: "
                     f"{failed.message})")
        return r

    def _limit_ratio(self, control: np.ndarray, duration: float, rate_hz: float) -> float:
        """How far a spline (control (H, 4) over ``duration`` s) exceeds the dynamic limits on its
        samples at ``rate_hz``: the factor its duration must grow by to meet them (<= 1: met)."""
        lim = self.config.limits
        dims = position_dims(self.config.robot.legged)
        dense = self.sample(control, duration, rate_hz=rate_hz)
        return max(np.linalg.norm(dense["vel"][:, dims], axis=1).max() / lim.max_velocity,
                   np.abs(dense["vel"][:, 3]).max() / lim.max_yaw_rate,
                   math.sqrt(np.linalg.norm(dense["acc"][:, dims], axis=1).max() / lim.max_acceleration),
                   math.sqrt(np.abs(dense["acc"][:, 3]).max() / lim.max_yaw_acceleration))

    def _guess_length(self, path: np.ndarray, yaw: np.ndarray) -> float:
        """Length of a guess for its shape and duration, metres: the path's, plus turning at
        ``guess_yaw_metric`` metres per radian where the guess turns in place."""
        if self.guess_yaw_metric <= 0:
            return path_length(path)
        return turning_length(path, yaw, self.guess_yaw_metric)

    # ------------------------------------------------------------------ main entry
    def plan(self, start: np.ndarray, goal: np.ndarray, *, start_velocity: np.ndarray | None = None,
             cancel: Callable[[], bool] | None = None) -> PlanResult:
        """Plan a trajectory from ``start`` to ``goal``, both (4,) [x, y, z, yaw] in the map frame.

        The trajectory starts at ``start_velocity`` ((4,) [vx, vy, vz, yaw rate], map frame, m/s
        and rad/s; None = standing) and ends at rest (velocity and acceleration zero at the end of
        the spline). A goal within the position tolerance of a standing start gives a short
        in-place trajectory (turning if the yaw differs). For legged robots both z are replaced
        by the planning height (and vz by 0). Never returns ``success=True`` for a path that fails
        the independent clearance check.

        ``cancel`` is polled after every IPOPT iteration (on this thread); once it returns True
        the plan ends CANCELED. ``planning.time_budget`` bounds the call as well.
        """
        with self.world.lock:
            try:
                return self._plan(start, goal, start_velocity, cancel or _never)
            finally:
                self.world.set_emphasis(None)

    def _plan(self, start: np.ndarray, goal: np.ndarray, start_velocity: np.ndarray | None,
              canceled: Callable[[], bool]) -> PlanResult:
        self.attempt_log = []
        self.last_solve = None
        self._last_check = None
        t_total = time.perf_counter()
        cfg = self.config
        start = np.asarray(start, dtype=np.float64).reshape(-1)
        goal = np.asarray(goal, dtype=np.float64).reshape(-1)

        def fail(code: str, message: str, **kw) -> PlanResult:
            r = PlanResult(False, code, message, start, goal, **kw)
            r.total_time_s = time.perf_counter() - t_total
            return r

        if start.shape != (4,) or goal.shape != (4,):
            return fail(ResultCode.INVALID_INPUT, "start and goal must be [x, y, z, yaw]")
        if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
            return fail(ResultCode.INVALID_INPUT, "start or goal is not finite")
        try:
            v0 = self._start_velocity(start_velocity)
        except ValueError as exc:
            return fail(ResultCode.INVALID_INPUT, str(exc))
        if cfg.robot.legged:
            start[2] = goal[2] = cfg.robot.planning_height
        start[3] = float(wrap_angle(start[3]))
        if not self.in_bounds(start):
            return fail(ResultCode.START_OUTSIDE_MAP, f"start {start[:3].round(3).tolist()} is outside the map")
        if not self.in_bounds(goal):
            return fail(ResultCode.GOAL_OUTSIDE_MAP, f"goal {goal[:3].round(3).tolist()} is outside the map")
        # -- start footprint clearing and the nearest free goal (Nav2-like)
        self.world.set_cost_clearing(None)
        cleared, why = self.start_footprint(start)
        if cleared is None:
            return fail(ResultCode.START_OCCUPIED, why)
        free_goal, goal_shift, why = self.world.free_goal(goal, start, cleared, cfg.goal.search_radius)
        if free_goal is None:
            return fail(ResultCode.GOAL_OCCUPIED, why)
        goal = free_goal
        dims = position_dims(cfg.robot.legged)
        if (np.linalg.norm(goal[dims] - start[dims]) < cfg.goal.position_tolerance
                and not np.any(np.abs(v0) > 1e-3)):
            return self._in_place(start, goal, t_total, cleared)
        # -- initial guess
        t0 = time.perf_counter()
        try:
            path, yaw = self.guess_path(start, goal, cleared, v0)
        except GuessError as exc:
            return fail(exc.code, str(exc), initial_guess_time_s=time.perf_counter() - t0)
        goal_u, length, n_control, n_samples, duration, guess_control = self._fitted_guess(path, yaw, start,
                                                                                          goal, v0)
        guess_time = time.perf_counter() - t0
        first_guess, first_duration = guess_control, duration

        # -- optimise, check, retry, within the budget: each solve stops early enough for its
        # check (estimated from this world's recent checks), the check itself stops at the end
        budget = cfg.planning.time_budget
        deadline = t_total + budget
        yaw_change = float(np.sum(np.abs(np.diff(yaw))))
        n_check = int(1.3 * (length / cfg.check.sample_spacing + yaw_change / math.radians(3.0))) + 2
        reserve = min(0.5 * budget, self.world.check_time(n_check) + 0.02)
        solve_deadline = deadline - reserve
        should_stop = lambda: canceled() or time.perf_counter() > solve_deadline  # noqa: E731
        result: PlanResult | None = None
        weight = cfg.weights.collision
        total_iters = total_evals = 0
        solve_time = eval_time = 0.0
        attempt = 0
        emphasis = np.zeros(0, dtype=np.int64)
        initial = guess_control
        narrow: PlanResult | None = None
        for attempt in range(1, cfg.planning.max_attempts + 1):
            # a passage guess is retried turning at once; an A* guess first by the plain retry
            turn_now = attempt == (2 if self.guess_kind == "passage" else max(2, cfg.planning.max_attempts))
            retry = self._passage_retry(start, goal, cleared, v0, path) if turn_now else None
            if retry is not None:  # the guess squeezed through a passage: the body's turning guess
                path, yaw, (goal_u, length, n_control, n_samples, duration, guess_control) = retry
                first_guess, first_duration = guess_control, duration
                initial = guess_control
            elif attempt > 1:
                near = self._offenders(result, cleared)
                rerouted = False
                if len(near) and attempt > 2:
                    # still too close: a guess that keeps away from everything named so far
                    # (another way round where the gap is too narrow for the margin)
                    emphasis = np.union1d(emphasis, near)
                    self.world.set_emphasis(emphasis, EMPHASIS * cfg.planning.weight_escalation ** (attempt - 2))
                    try:
                        path, yaw = self.guess_path(start, goal, cleared, v0, avoid=emphasis)
                        rerouted = True
                    except GuessError:   # no other way round: the plain retry below, emphasis kept
                        near = near[:0]
                    if rerouted:
                        goal_u, length, n_control, n_samples, duration, guess_control = self._fitted_guess(
                            path, yaw, start, goal, v0)
                        initial = guess_control
                if rerouted:
                    pass
                elif len(near) and attempt <= 2:
                    # the check names what the trajectory came too close to: weigh those more
                    # and start from the trajectory itself (same shape: no solver build)
                    emphasis = np.union1d(emphasis, near)
                    self.world.set_emphasis(emphasis, EMPHASIS * cfg.planning.weight_escalation ** (attempt - 2))
                    initial = sol.control
                else:
                    n_control = min(int(n_control * 1.5), 120)
                    n_samples = max(n_samples, 4 * (n_control - 3))
                    guess_control = initial = self.fit_guess(path, yaw, n_control, start, goal_u,
                                                             v0 * duration / (n_control - 3),
                                                             self.guess_yaw_metric)
                    weight *= cfg.planning.weight_escalation
            self.world.set_cost_clearing(cleared, self.near_samples(n_samples, length))
            if canceled():               # before a solver build, which no cancel can interrupt
                return fail(ResultCode.CANCELED, "canceled by the caller")
            try:
                sol = self.optimizer.solve(initial, start, goal_u, duration, n_samples=n_samples,
                                           start_velocity=v0, collision_weight=weight,
                                           should_stop=should_stop)
            except RuntimeError as exc:  # CasADi wraps any error raised inside a callback
                return fail(ResultCode.UNKNOWN, f"solver error: {exc}")
            if canceled():
                return fail(ResultCode.CANCELED, "canceled by the caller")
            total_iters += sol.iterations
            total_evals += sol.cost_evaluations
            solve_time += sol.solve_time_s
            eval_time += sol.eval_time_s
            self.last_solve = sol
            try:
                result = self._evaluate(sol, start, goal, duration, v0, cleared,
                                        deadline=deadline + CHECK_OVERRUN_S)
            except CheckTimeout as exc:
                result = PlanResult(False, ResultCode.TIMEOUT, f"time budget {budget} s spent before the check of the "
                                    f"trajectory finished ({exc}); the trajectory is not returned", start, goal)
            self.attempt_log.append((n_control, n_samples, weight, sol.status, sol.iterations, result.message))
            if result.narrow_ok and (narrow is None or result.min_clearance_m > narrow.min_clearance_m):
                narrow = result          # the best trajectory that misses only the margin
            # another attempt needs time for a solver build, some iterations and its check
            if result.success or result.code == ResultCode.TIMEOUT or \
                    solve_deadline - time.perf_counter() < max(0.1 * budget, MIN_ATTEMPT_S):
                break
        assert result is not None
        if not result.success and self.guess_kind == "passage_turning":
            result = self._guess_as_plan(first_guess, start, goal, first_duration, v0, cleared, result)
        if not result.success and narrow is not None:
            # the margin does not fit here (a doorway, a gap between furniture): the best
            # trajectory that passes every other check, and the answer says so
            result = narrow
            result.success, result.code, result.collision_free = True, ResultCode.NONE, True
            result.message = (f"collision-free trajectory, clearance {result.min_clearance_m:.3f} m: the "
                              f"{cfg.check.min_clearance:g} m margin (check.min_clearance) does not fit here "
                              f"({result.message}; check.narrow_min_clearance {cfg.check.narrow_min_clearance:g} m)")
        result.attempts = attempt
        result.goal_shift_m = goal_shift
        if goal_shift > 0:
            result.message += f"; goal occupied, planned to the nearest free pose {goal_shift:.3f} m away"
        result.guess_path = path
        if self.guess_note:
            result.message += "; " + self.guess_note
        result.guess_control = guess_control
        result.initial_guess_time_s = guess_time
        result.solve_time_s = solve_time
        result.ipopt_iterations = total_iters
        result.cost_evaluations = total_evals
        result.eval_time_s = eval_time
        result.total_time_s = time.perf_counter() - t_total
        if not result.success and result.code == ResultCode.NO_VALID_PATH and \
                time.perf_counter() > solve_deadline - max(0.1 * budget, MIN_ATTEMPT_S):
            result.code = ResultCode.TIMEOUT
            result.message = f"time budget {cfg.planning.time_budget} s spent: " + result.message
        return result

    # ------------------------------------------------------------------ the verdict
    def _evaluate(self, sol: SolveResult, start: np.ndarray, goal: np.ndarray, duration: float,
                  start_velocity: np.ndarray, cleared: np.ndarray, *,
                  deadline: float | None = None) -> PlanResult:
        """The verdict on one full-plan solve (``duration`` from ``sol.start_progress`` to the
        end, seconds): retimed to the limits if needed, samples at 20 Hz, checked densified with
        the start's footprint clearing (until ``deadline``, perf_counter seconds: CheckTimeout)."""
        cfg = self.config
        planned = duration
        control, duration = self.retime(sol.control, duration, start_velocity)
        if control is not sol.control:
            sol = replace(sol, control=control)
        dense = self.sample(sol.control, duration, start_progress=sol.start_progress)
        check_poses = densify(dense["pose"], cfg.check.sample_spacing)
        rep = self.world.check(check_poses, ignore=cleared, ignore_distance=cfg.check.footprint_distance,
                               deadline=deadline)
        self._last_check = (check_poses, rep)
        verdict = Clearance(rep.collision_free, rep.min_clearance_m,
                            rep.worst_sample / max(len(check_poses) - 1, 1) * duration)
        r = self.judge(sol, dense, verdict, start=start, start_velocity=start_velocity, goal=goal,
                       duration=duration, cleared=cleared)
        if duration > planned * 1.0005:
            r.message += f"; slowed down by {100 * (duration / planned - 1):.1f} % to meet the dynamic limits"
        return r

    def _offenders(self, result: PlanResult | None, cleared: np.ndarray) -> np.ndarray:
        """World indices of the Gaussians the last checked trajectory came closer to than the
        margin (+ 2 cm), when it failed the check but reached the goal; else empty."""
        last = getattr(self, "_last_check", None)
        if result is None or result.collision_free or last is None or \
                not result.goal_error_m <= self.config.goal.position_tolerance * 1.05:
            return np.zeros(0, dtype=np.int64)
        poses, rep = last
        return self.world.offenders(poses, rep.clearances, self.world.margin + 0.02, ignore=cleared)

    def retime(self, control: np.ndarray, duration: float,
               start_velocity: np.ndarray) -> tuple[np.ndarray, float]:
        """A full plan's spline slowed down just enough to meet the dynamic limits exactly.

        IPOPT's answer meets them (the NLP's limits lie 0.5 % inside) unless it was stopped early
        (the time budget) on an iterate that still violates them by a little. Such a spline is
        slowed down by :func:`~foci_ros.optimizer.limit_ratio` (over its MINVO hulls, so the
        whole curve meets the limits): the same poses, later, ending at rest at the goal as
        before. A moving start keeps its velocity: the first and third control points move
        apart along it (position and acceleration at the start stay), and the check judges the
        result as any trajectory.

        Args:
            control: (H, 4) control points, map frame. duration: seconds (s = 0 to H - 3).
            start_velocity: (4,) m/s, rad/s at t = 0, map frame.
        Returns:
            (control, duration): the inputs themselves when the limits hold, or when they cannot
            be met this way (a violation at a moving start).
        """
        n_seg = control.shape[0] - 3
        ratio = limit_ratio(control, n_seg / duration, self.config)
        if ratio <= 1.0:
            return control, duration
        original = (control, duration)
        moving = bool(np.any(np.asarray(start_velocity) != 0.0))
        for _ in range(4):
            if ratio <= 1.0:
                break
            duration *= ratio * (1.0 + 1e-9)
            m = n_seg / duration
            if moving:
                v_now = spline.evaluate(control, np.zeros(1), 1)[0] * m
                delta = (np.asarray(start_velocity, dtype=np.float64) - v_now) / m
                control = control.copy()
                control[0] -= delta                  # v(0) = m (q2 - q0) / 2; x(0), a(0) unchanged
                control[2] += delta
            ratio = limit_ratio(control, m, self.config)
        # a violation at a moving start that slowing down cannot remove: the solve's own answer
        return (control, duration) if ratio <= 1.0 else original

    def judge(self, sol: SolveResult, samples: dict[str, np.ndarray], clearance: "Clearance", *,
              start: np.ndarray, start_velocity: np.ndarray, goal: np.ndarray, duration: float,
              cleared: np.ndarray) -> PlanResult:
        """The one verdict on a trajectory, for full plans and replans alike.

        A trajectory is valid (``success``) when it is collision free by the independent check
        (``clearance``, computed by the caller on its samples), within the dynamic limits (the
        configured ones, no slack), at the goal (position and yaw within
        1.05 x the tolerances; any yaw with ``collision.freeze_yaw``), starts at ``start`` (1 mm)
        with ``start_velocity`` (1e-2) and ends at rest (1e-3). IPOPT's convergence flag is
        reported, not judged: an iterate that passes every check is a valid plan even when IPOPT
        stopped at max_iter.

        Args:
            sol: the solve (its control points, IPOPT status, objective terms).
            samples: ``t`` (S,) seconds from the trajectory's start and ``pose`` / ``vel`` /
                ``acc`` (S, 4) on the spline, map frame (the published poses are these).
            clearance: the check's verdict on the trajectory.
            start / start_velocity / goal: (4,) each, map frame.
            duration: seconds from the start to the end.
            cleared: world indices ignored near the start (footprint clearing).
        """
        cfg = self.config
        pose, vel, acc = samples["pose"], samples["vel"], samples["acc"]
        dims = position_dims(cfg.robot.legged)
        speed = np.linalg.norm(vel[:, dims], axis=1)
        accel = np.linalg.norm(acc[:, dims], axis=1)
        lim = cfg.limits
        slack = 1.0 + 1e-9  # the limits themselves (rounding aside): the NLP's lie inside them
        limits_ok = bool(speed.max() <= lim.max_velocity * slack
                         and accel.max() <= lim.max_acceleration * slack
                         and np.abs(vel[:, 3]).max() <= lim.max_yaw_rate * slack
                         and np.abs(acc[:, 3]).max() <= lim.max_yaw_acceleration * slack)
        goal_err = float(np.linalg.norm(pose[-1, dims] - goal[dims]))
        yaw_err = float(abs(wrap_angle(pose[-1, 3] - goal[3])))
        start_err = float(np.linalg.norm(pose[0] - start))
        start_vel_err = float(np.abs(vel[0] - np.asarray(start_velocity, dtype=np.float64)).max())
        end_vel = float(np.abs(vel[-1]).max())
        reached = (goal_err <= cfg.goal.position_tolerance * 1.05
                   and yaw_err <= cfg.goal.yaw_tolerance * 1.05 + (math.pi if cfg.collision.freeze_yaw else 0))
        state_ok = start_vel_err < 1e-2 and end_vel < 1e-3
        rest_ok = limits_ok and reached and start_err < 1e-3 and state_ok
        ok = clearance.collision_free and rest_ok
        narrow_ok = bool(not ok and rest_ok and clearance.min_clearance_m >= cfg.check.narrow_min_clearance
                         and cfg.check.narrow_min_clearance < cfg.check.min_clearance)
        if ok:
            code, msg = ResultCode.NONE, "collision-free trajectory"
        else:
            why = []
            if not sol.success:
                why.append(f"IPOPT: {sol.status}")
            if start_err >= 1e-3:
                why.append(f"start missed by {start_err:.4f}")
            if not state_ok:
                why.append(f"start velocity off by {start_vel_err:.4f}, end velocity {end_vel:.4f}")
            if not clearance.collision_free:
                why.append(f"clearance {clearance.min_clearance_m:.3f} m at t = {clearance.worst_time_s:.2f} s")
            if not limits_ok:
                why.append("dynamic limits violated")
            if not reached:
                why.append(f"goal missed by {goal_err:.3f} m / {yaw_err:.3f} rad")
            code, msg = ResultCode.NO_VALID_PATH, "; ".join(why)
        seg = np.linalg.norm(np.diff(pose[:, :3], axis=0), axis=1)
        return PlanResult(
            ok, code, msg, start, goal, poses=np.c_[samples["t"], pose], control=sol.control,
            duration_s=duration, ipopt_iterations=sol.iterations, ipopt_status=sol.status,
            collision_free=clearance.collision_free, min_clearance_m=clearance.min_clearance_m,
            path_length_m=float(seg.sum()), max_speed_mps=float(speed.max()),
            max_accel_mps2=float(accel.max()), max_yaw_rate_rps=float(np.abs(vel[:, 3]).max()),
            max_yaw_accel_rps2=float(np.abs(acc[:, 3]).max()),
            goal_error_m=goal_err, goal_yaw_error_rad=yaw_err, limits_ok=limits_ok,
            objective=sol.objective, footprint_cleared=int(len(cleared)), start_progress=sol.start_progress,
            start_speed_mps=float(speed[0]), end_speed_mps=float(speed[-1]), narrow_ok=narrow_ok)

    def _start_velocity(self, start_velocity: np.ndarray | None) -> np.ndarray:
        """(4,) start velocity clipped to the limits (vz = 0 for legged robots); raises ValueError
        for a malformed one. None means standing (zero)."""
        if start_velocity is None:
            return np.zeros(4)
        v = np.asarray(start_velocity, dtype=np.float64).reshape(-1)
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise ValueError("start_velocity must be 4 finite numbers [vx, vy, vz, yaw_rate]")
        v = v.copy()
        lim = self.config.limits
        dims = position_dims(self.config.robot.legged)
        if self.config.robot.legged:
            v[2] = 0.0
        speed = float(np.linalg.norm(v[dims]))
        cap = 0.98 * lim.max_velocity  # strictly inside the hull limit, or the NLP is infeasible
        if speed > cap:
            v[dims] *= cap / speed
        v[3] = float(np.clip(v[3], -0.98 * lim.max_yaw_rate, 0.98 * lim.max_yaw_rate))
        if self.config.collision.freeze_yaw:
            v[3] = 0.0
        return v

    def _in_place(self, start: np.ndarray, goal: np.ndarray, t_total: float,
                  cleared: np.ndarray) -> PlanResult:
        """Goal within the position tolerance of a standing start: a rest-to-rest spline to the
        goal pose (a turn in place when the yaw differs), checked like any plan."""
        cfg = self.config
        goal_u = goal.copy()
        goal_u[3] = start[3] + float(wrap_angle(goal[3] - start[3]))
        if cfg.collision.freeze_yaw:
            goal_u[3] = start[3]
        # three repeated control points at each end: position, velocity and acceleration are
        # exactly the start / goal state and zero; the middle two interpolate.
        w = np.array([0, 0, 0, 1 / 3, 2 / 3, 1, 1, 1], dtype=np.float64)[:, None]
        control = start[None, :] * (1 - w) + goal_u[None, :] * w
        dist = float(np.linalg.norm(goal_u[:3] - start[:3]))
        duration = self._duration(dist, abs(goal_u[3] - start[3]))
        for _ in range(20):  # lengthen until the limits hold on the samples
            ratio = self._limit_ratio(control, duration, 200.0)
            if ratio <= 1.0:
                break
            duration *= ratio * 1.01
        sol = SolveResult(control=control, success=True, status="not solved (in place)", iterations=0,
                          solve_time_s=0.0, cost_evaluations=0, eval_time_s=0.0)
        r = self._evaluate(sol, start, goal, duration, np.zeros(4), cleared)
        if r.success:
            r.message = ("goal within tolerance of the start: in-place trajectory"
                         + (f" turning {math.degrees(goal_u[3] - start[3]):.1f} deg"
                            if abs(goal_u[3] - start[3]) >= 1e-6 else ""))
        else:
            r.message = "goal within tolerance of the start; the in-place trajectory fails: " + r.message
        r.attempts = 1
        r.total_time_s = time.perf_counter() - t_total
        return r
