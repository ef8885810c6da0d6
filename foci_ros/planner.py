"""The Planner facade: scene + robot + config -> plan(start, goal) -> PlanResult.

One code path for the CLI, the ROS node, the benchmark and the evaluation::

    PLY -> GaussianScene -> (once per scene) overlap field, occupancy grid, clearance checker
    plan(start, goal): A* guess -> spline fit -> IPOPT -> dense sampling -> clearance check
                       -> retry with a heavier collision weight and more control points if the
                          check fails, bounded in attempts and time -> PlanResult

Result codes follow Nav2's ComputePathToPose: a failed plan is never returned as a success.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import spline
from .check import ClearanceChecker, densify
from .collision import OverlapField
from .config import FociConfig
from .guess import GuessError, build_occupancy, path_length, path_yaw, plan_path
from .optimizer import SolveResult, TrajectoryOptimizer
from .robot import RobotModel, load_robot
from .splat import GaussianScene

#: Nav2 ComputePathToPose result codes.
RESULT_CODES = {"NONE": 0, "UNKNOWN": 200, "INVALID_PLANNER": 201, "TF_ERROR": 202,
                "START_OUTSIDE_MAP": 203, "GOAL_OUTSIDE_MAP": 204, "START_OCCUPIED": 205,
                "GOAL_OCCUPIED": 206, "TIMEOUT": 207, "NO_VALID_PATH": 208, "CANCELED": 209,
                "INVALID_INPUT": 210}


@dataclass
class PlanResult:
    """Everything known about one planning query.

    Poses are ``(P, 5)`` rows ``[t, x, y, z, yaw]``: seconds from the start, metres and rad in
    the map frame, at ``1 / sample_rate`` spacing (10 Hz or finer) and always including t = T.
    """
    success: bool
    code: str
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

    @property
    def code_value(self) -> int:
        """Numeric Nav2 result code (0 on success)."""
        return RESULT_CODES.get(self.code, 200)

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
        out["code_value"] = self.code_value
        return out


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class Planner:
    """FOCI planning on one scene. Build once per scene; call :meth:`plan` per goal.

    Thread-safety: one :meth:`plan` at a time; :meth:`cancel` may be called from any thread.
    """

    def __init__(self, scene: GaussianScene, config: FociConfig | None = None,
                 robot: RobotModel | None = None) -> None:
        self.config = config or FociConfig()
        cfg = self.config
        self._cancel = threading.Event()
        #: per attempt of the last plan: (H, K, collision weight, IPOPT status, iterations, verdict)
        self.attempt_log: list[tuple] = []
        self.robot = robot or load_robot(cfg.robot.model_file)
        t0 = time.perf_counter()
        keep = scene.opacities >= cfg.scene.min_opacity
        self.scene = scene.subset(keep) if not np.all(keep) else scene
        if len(self.scene) == 0:
            raise ValueError("no Gaussians above scene.min_opacity")
        covs = self.scene.covariances
        field_mask = np.ones(len(self.scene), dtype=bool)
        if cfg.robot.legged and cfg.collision.step_height >= 0:
            top = self.scene.means[:, 2] + 3.0 * np.sqrt(np.maximum(covs[:, 2, 2], 0.0))
            field_mask = top >= cfg.collision.step_height
        #: the Gaussians in the overlap cost (all but the terrain under a legged robot)
        self.field_mask = field_mask
        self.overlap = OverlapField(self.scene.means[field_mask], covs[field_mask], self.robot,
                                    tolerance=cfg.collision.tolerance, device=cfg.collision.device)
        self.optimizer = TrajectoryOptimizer(self.overlap, cfg)
        self.optimizer.should_stop = self._cancel.is_set
        h = cfg.robot.planning_height
        z_lo = h + self.robot.box_offset[2] - self.robot.box_size[2] / 2
        z_hi = h + self.robot.box_offset[2] + self.robot.box_size[2] / 2
        self.grid = build_occupancy(
            self.scene.means, self.scene.opacities, voxel_size=cfg.guess.voxel_size,
            inflation_radius=self.robot.half_width + cfg.guess.inflation,
            min_opacity=cfg.scene.min_opacity,
            planar_height=h if cfg.robot.legged else None,
            z_band=(z_lo - 0.05, z_hi + 0.05) if cfg.robot.legged else None,
            max_cells=cfg.guess.max_cells)
        self.checker = ClearanceChecker(self.scene, self.robot, sigma_extent=cfg.check.sigma_extent,
                                        min_opacity=cfg.scene.min_opacity,
                                        min_clearance=cfg.check.min_clearance)
        self.setup_time_s = time.perf_counter() - t0
        lo, hi = self.scene.bounds()
        self.bounds = (np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))

    # ------------------------------------------------------------------ helpers
    def update_config(self, config: FociConfig) -> None:
        """Apply parameters that need no new scene structures (limits, weights, IPOPT, goal...).

        Cached solvers are dropped: limits and IPOPT options are part of a built NLP.
        """
        self.config = config
        self.optimizer.config = config
        self.optimizer.clear_cache()

    def cancel(self) -> None:
        """Ask a running :meth:`plan` to stop at its next cost evaluation."""
        self._cancel.set()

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

    def sample(self, control: np.ndarray, duration: float, rate_hz: float = 20.0) -> dict[str, np.ndarray]:
        """Dense samples of a spline: times (S,), poses (S, 4), velocity / acceleration (S, 4)."""
        n_control = control.shape[0]
        m = (n_control - 3) / duration
        n = max(int(math.ceil(duration * rate_hz)) + 1, 2)
        t = np.linspace(0.0, duration, n)
        s = np.clip(t * m, 0.0, n_control - 3)
        return {"t": t, "pose": spline.evaluate(control, s, 0),
                "vel": spline.evaluate(control, s, 1) * m,
                "acc": spline.evaluate(control, s, 2) * m ** 2}

    def in_bounds(self, xyz: np.ndarray, margin: float = 0.0) -> bool:
        """Whether a map-frame point lies inside the scene's bounding box (xy for legged robots)."""
        lo, hi = self.bounds
        dims = 2 if self.config.robot.legged else 3
        return bool(np.all(xyz[:dims] >= lo[:dims] - margin) and np.all(xyz[:dims] <= hi[:dims] + margin))

    # ------------------------------------------------------------------ main entry
    def plan(self, start: np.ndarray, goal: np.ndarray) -> PlanResult:
        """Plan a trajectory from ``start`` to ``goal``, both (4,) [x, y, z, yaw] in the map frame.

        For legged robots both z are replaced by the planning height. Never returns
        ``success=True`` for a path that fails the independent clearance check.
        """
        self._cancel.clear()
        self.attempt_log = []
        t_total = time.perf_counter()
        cfg = self.config
        start = np.asarray(start, dtype=np.float64).reshape(-1)
        goal = np.asarray(goal, dtype=np.float64).reshape(-1)

        def fail(code: str, message: str, **kw) -> PlanResult:
            r = PlanResult(False, code, message, start, goal, **kw)
            r.total_time_s = time.perf_counter() - t_total
            return r

        if start.shape != (4,) or goal.shape != (4,):
            return fail("INVALID_INPUT", "start and goal must be [x, y, z, yaw]")
        if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
            return fail("INVALID_INPUT", "start or goal is not finite")
        if cfg.robot.legged:
            start[2] = goal[2] = cfg.robot.planning_height
        start[3] = float(wrap_angle(start[3]))
        if not self.in_bounds(start):
            return fail("START_OUTSIDE_MAP", f"start {start[:3].round(3).tolist()} is outside the map")
        if not self.in_bounds(goal):
            return fail("GOAL_OUTSIDE_MAP", f"goal {goal[:3].round(3).tolist()} is outside the map")
        for name, pose in (("START", start), ("GOAL", goal)):
            rep = self.checker.check(pose[None])
            if not rep.collision_free:
                return fail(f"{name}_OCCUPIED", f"{name.lower()} pose collides "
                            f"(box clearance {rep.min_clearance_m:.3f} m)")
        # -- initial guess
        t0 = time.perf_counter()
        try:
            path = plan_path(self.grid, start[:3], goal[:3])
        except GuessError as exc:
            return fail(exc.code, str(exc), initial_guess_time_s=time.perf_counter() - t0)
        yaw = path_yaw(path, start[3], goal[3])
        goal_u = goal.copy()
        goal_u[3] = yaw[-1]
        length = path_length(path)
        if length < cfg.goal.position_tolerance and abs(goal_u[3] - start[3]) < cfg.goal.yaw_tolerance:
            poses = np.array([[0.0, *start]])
            rep = self.checker.check(start[None])
            return PlanResult(True, "NONE", "start equals goal", start, goal, poses=poses,
                              collision_free=rep.collision_free, min_clearance_m=rep.min_clearance_m,
                              goal_error_m=float(np.linalg.norm(goal[:2] - start[:2])),
                              limits_ok=True, total_time_s=time.perf_counter() - t_total)
        yaw_change = float(np.sum(np.abs(np.diff(yaw))))
        n_control, n_samples = self._shape(length, yaw_change)
        duration = self._duration(length, yaw_change)
        guess_pts = np.c_[path, yaw]
        guess_control = spline.fit_control_points(guess_pts, n_control, start=start, end=goal_u)
        guess_time = time.perf_counter() - t0

        # -- optimise, check, retry
        result: PlanResult | None = None
        weight = cfg.weights.collision
        total_iters = total_evals = 0
        solve_time = eval_time = 0.0
        deadline = t_total + cfg.planning.time_budget
        attempt = 0
        for attempt in range(1, cfg.planning.max_attempts + 1):
            if attempt > 1:
                n_control = min(int(n_control * 1.5), 120)
                n_samples = max(n_samples, 4 * (n_control - 3))
                guess_control = spline.fit_control_points(guess_pts, n_control, start=start, end=goal_u)
            try:
                sol = self.optimizer.solve(guess_control, start, goal_u, duration, n_samples=n_samples,
                                           collision_weight=weight)
            except RuntimeError as exc:  # CasADi wraps any error raised inside a callback
                return fail("UNKNOWN", f"solver error: {exc}")
            if self._cancel.is_set():
                return fail("CANCELED", "canceled by a newer request")
            total_iters += sol.iterations
            total_evals += sol.cost_evaluations
            solve_time += sol.solve_time_s
            eval_time += sol.eval_time_s
            result = self._evaluate(sol, start, goal, duration)
            self.attempt_log.append((n_control, n_samples, weight, sol.status, sol.iterations, result.message))
            if result.success or time.perf_counter() > deadline:
                break
            weight *= cfg.planning.weight_escalation
        assert result is not None
        result.attempts = attempt
        result.guess_path = path
        result.guess_control = guess_control
        result.initial_guess_time_s = guess_time
        result.solve_time_s = solve_time
        result.ipopt_iterations = total_iters
        result.cost_evaluations = total_evals
        result.eval_time_s = eval_time
        result.total_time_s = time.perf_counter() - t_total
        if not result.success and time.perf_counter() > deadline and result.code == "NO_VALID_PATH":
            result.code = "TIMEOUT"
            result.message = f"time budget {cfg.planning.time_budget} s spent: " + result.message
        return result

    def _evaluate(self, sol: SolveResult, start: np.ndarray, goal: np.ndarray, duration: float) -> PlanResult:
        """Dense sampling, metrics, limits and the independent clearance check of one solve."""
        cfg = self.config
        dense = self.sample(sol.control, duration)
        pose, vel, acc = dense["pose"], dense["vel"], dense["acc"]
        dims = [0, 1] if cfg.robot.legged else [0, 1, 2]
        speed = np.linalg.norm(vel[:, dims], axis=1)
        accel = np.linalg.norm(acc[:, dims], axis=1)
        check_poses = densify(pose, cfg.check.sample_spacing)
        rep = self.checker.check(check_poses)
        lim = cfg.limits
        slack = 1.02  # IPOPT's constr_viol_tol on squared norms
        limits_ok = bool(speed.max() <= lim.max_velocity * slack
                         and accel.max() <= lim.max_acceleration * slack
                         and np.abs(vel[:, 3]).max() <= lim.max_yaw_rate * slack
                         and np.abs(acc[:, 3]).max() <= lim.max_yaw_acceleration * slack)
        goal_err = float(np.linalg.norm(pose[-1, dims] - goal[dims]))
        yaw_err = float(abs(wrap_angle(pose[-1, 3] - goal[3])))
        start_err = float(np.linalg.norm(pose[0] - start))
        reached = (goal_err <= cfg.goal.position_tolerance * 1.05
                   and yaw_err <= cfg.goal.yaw_tolerance * 1.05 + (math.pi if cfg.collision.freeze_yaw else 0))
        # What is published is decided by the independent checks, not by IPOPT's convergence flag:
        # an iterate that is collision-free, within the limits and at the goal is a valid plan
        # even when IPOPT stopped at max_iter (its status is reported as it is).
        ok = rep.collision_free and limits_ok and reached and start_err < 1e-3
        if ok:
            code, msg = "NONE", "collision-free trajectory"
        else:
            why = []
            if not sol.success:
                why.append(f"IPOPT: {sol.status}")
            if start_err >= 1e-3:
                why.append(f"start missed by {start_err:.4f}")
            if not rep.collision_free:
                why.append(f"clearance {rep.min_clearance_m:.3f} m at t = "
                           f"{rep.worst_sample / max(len(check_poses) - 1, 1) * duration:.2f} s")
            if not limits_ok:
                why.append("dynamic limits violated")
            if not reached:
                why.append(f"goal missed by {goal_err:.3f} m / {yaw_err:.3f} rad")
            code, msg = "NO_VALID_PATH", "; ".join(why)
        seg = np.linalg.norm(np.diff(pose[:, :3], axis=0), axis=1)
        return PlanResult(
            ok, code, msg, start, goal, poses=np.c_[dense["t"], pose], control=sol.control,
            duration_s=duration, ipopt_status=sol.status, collision_free=rep.collision_free,
            min_clearance_m=rep.min_clearance_m, path_length_m=float(seg.sum()),
            max_speed_mps=float(speed.max()), max_accel_mps2=float(accel.max()),
            max_yaw_rate_rps=float(np.abs(vel[:, 3]).max()),
            max_yaw_accel_rps2=float(np.abs(acc[:, 3]).max()),
            goal_error_m=goal_err, goal_yaw_error_rad=yaw_err, limits_ok=limits_ok,
            objective=sol.objective)
