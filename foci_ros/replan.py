"""Receding-horizon replanning (ROS-free): refresh the executing trajectory from the robot's
current state, warm-started from the previous solution.

A :class:`Trajectory` is a uniform cubic B-spline (control points ``Q: (H, 4)``, map frame)
with a fixed time scale ``m = ds/dt`` (1/s) that starts at progress ``s0`` at time ``t0``
(seconds, any monotonic clock the caller uses). A replan at switch time ``t_s``:

1. evaluates the executing trajectory at ``t_s`` (position, velocity, acceleration);
2. shifts it to ``t_s`` *exactly*: with ``s = s0 + (t_s - t0) m``, passed control points are
   dropped B = ``trajectory.replan_shift_segments`` at a time and the new trajectory starts at
   progress ``s - drop`` in ``[0, B)`` of the remaining ones (the passed ones in front are held
   fixed), so the warm start is the previous optimum itself and a new NLP shape (a solver build)
   is needed only every B segments; the multipliers of the dropped segments' constraints are
   dropped with them (:func:`foci_ros.optimizer.shift_multipliers`);
3. solves the remaining horizon (same time scale, so the arrival time is kept) with the start
   state fixed to the executing trajectory's state at ``t_s`` (position, velocity and
   acceleration: C2 at the switch);
   Only the control points of the next ``planning.replan_horizon`` seconds are free (a receding
   window); the later ones stay exactly as they were;
4. judges it with the planner's verdict (:meth:`foci_ros.planner.Planner.judge`): the independent
   clearance check (samples whose pose is unchanged keep their clearance from the previous check
   of the same world), the dynamic limits, the goal, the end at rest; then continuity with the
   executing trajectory at ``t_s`` (position, velocity, yaw). Only then is it *publishable* and
   adopted.

A plan whose start footprint was cleared (a faint Gaussian around the robot) hands the cleared
Gaussians on to its replans, as long as the robot's box at the switch still overlaps them: they
are ignored near each replan's start while the robot leaves them (the check's footprint rule),
in the cost and in the cold A* guess, as in the full plan.

The measured pose decides between continuing and resetting: within
``planning.replan_max_drift`` of the reference, the replan starts from the reference state (a
controller tracks it; 2 cm of localization noise must not make the plan jump); farther, a full
plan from the measured pose and velocity replaces it (``reset=True``; not continuous by design).
A goal is done when the measured pose is within the goal tolerance, or the executing trajectory
has ended (it reached the goal when it was checked).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import spline
from .guess import GuessError, path_length
from .optimizer import ProblemShape, SolveResult, position_dims, shift_multipliers
from .planner import Clearance, PlanResult, Planner, wrap_angle


@dataclass
class Trajectory:
    """An executing trajectory: B-spline, time scale, start progress and start time.

    Attributes:
        control: (H, 4) control points [x, y, z, yaw], metres / rad, map frame.
        time_scale: m = ds/dt, 1/s.
        start_progress: s0, progress at ``t0``.
        t0: time at which the trajectory starts, seconds (caller's clock).
        goal: (4,) goal pose, yaw unwrapped to the trajectory's branch.
        n_samples: K collision samples of its NLP (kept proportional to the segments on replans).
        solve: the solve it came from (multipliers and constraint layout for warm starts).
        cleared: world indices of the Gaussians cleared from its plan's start footprint.
    """
    control: np.ndarray
    time_scale: float
    start_progress: float
    t0: float
    goal: np.ndarray
    n_samples: int
    solve: SolveResult | None = None
    #: the clearance check of this trajectory on the absolute time grid t_k = k * dt:
    #: grid indices (S,), poses (S, 4) and per-sample clearances (S,), metres
    check_k: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    check_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    check_clear: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: the world version that check saw (clearances carry over only within one version), and
    #: the Gaussians cleared from the start footprint of the plan it descends from
    check_version: int = -1
    #: the static part of ``check_clear`` (S,) and the world it holds for (carries over layer
    #: changes: only the layers' part is checked again)
    check_static: np.ndarray = field(default_factory=lambda: np.zeros(0))
    check_world: int = -1
    cleared: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def n_control(self) -> int:
        return int(self.control.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from ``t0`` to the end (at rest)."""
        return (self.n_control - 3 - self.start_progress) / self.time_scale

    @property
    def end_time(self) -> float:
        return self.t0 + self.duration

    def progress(self, t: float) -> float:
        """Progress s at time ``t`` (clamped to [s0, H - 3])."""
        s = self.start_progress + (t - self.t0) * self.time_scale
        return float(np.clip(s, self.start_progress, self.n_control - 3))

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pose, velocity, acceleration) at time ``t``, each (4,): metres, m/s, m/s^2 and rad,
        rad/s, rad/s^2; after the end the trajectory is at rest at its end pose."""
        s = np.array([self.progress(t)])
        m = self.time_scale
        return (spline.evaluate(self.control, s, 0)[0], spline.evaluate(self.control, s, 1)[0] * m,
                spline.evaluate(self.control, s, 2)[0] * m ** 2)

    def poses(self, rate_hz: float = 20.0) -> np.ndarray:
        """(P, 5) rows [t, x, y, z, yaw] with absolute times (``t0`` .. ``end_time``)."""
        n = max(int(math.ceil(self.duration * rate_hz)) + 1, 2)
        t = np.linspace(0.0, self.duration, n)
        s = np.clip(self.start_progress + t * self.time_scale, 0.0, self.n_control - 3)
        return np.c_[t + self.t0, spline.evaluate(self.control, s, 0)]

    @classmethod
    def from_plan(cls, result: PlanResult, t0: float, n_samples: int, solve: SolveResult | None = None,
                  goal: np.ndarray | None = None) -> "Trajectory":
        """The trajectory of a successful :class:`PlanResult` starting at time ``t0``."""
        n = result.control.shape[0]
        m = (n - 3 - result.start_progress) / result.duration_s
        g = np.asarray(result.goal if goal is None else goal, dtype=np.float64).copy()
        end_yaw = float(spline.evaluate(result.control, np.array([float(n - 3)]), 0)[0, 3])
        g[3] = end_yaw + float(wrap_angle(g[3] - end_yaw))  # the branch the trajectory ends on
        return cls(result.control.copy(), m, result.start_progress, t0, g, n_samples, solve)


@dataclass
class ReplanResult:
    """Outcome of one replan.

    Attributes:
        publishable: passed the check, limits, goal and continuity: the new executing trajectory.
        reason: why not (or what was done).
        trajectory: the candidate (None when nothing was solved).
        switch_time: t_s, seconds.
        goal_reached: the goal is done (nothing more to replan).
        reset: planned from the measured pose (drift beyond planning.replan_max_drift).
        warm: the solve was warm-started with multipliers.
        iterations / solve_time_s / total_time_s: IPOPT iterations, solve and whole-call seconds.
        continuity_m / continuity_vel_mps / continuity_yaw_rad: new vs executing state at t_s.
        plan: the planner's evaluation of the candidate (check, limits, metrics).
    """
    publishable: bool
    reason: str
    trajectory: Trajectory | None = None
    switch_time: float = 0.0
    goal_reached: bool = False
    reset: bool = False
    warm: bool = False
    iterations: int = 0
    solve_time_s: float = 0.0
    total_time_s: float = 0.0
    continuity_m: float = float("nan")
    continuity_vel_mps: float = float("nan")
    continuity_yaw_rad: float = float("nan")
    plan: PlanResult | None = field(default=None, repr=False)


class Replanner:
    """Receding-horizon replanning of one goal on a :class:`Planner` (and its world).

    Use: :meth:`plan` (or :meth:`adopt` an existing plan), then :meth:`replan` at the replanning
    rate with the current time and measured state; :attr:`current` is what the robot executes.
    """

    def __init__(self, planner: Planner) -> None:
        self.planner = planner
        self.current: Trajectory | None = None
        #: collision samples per segment of the first plan (kept on replans)
        self._samples_per_segment = 4.0

    # ------------------------------------------------------------------ goals
    def plan(self, start: np.ndarray, goal: np.ndarray, t0: float, *,
             start_velocity: np.ndarray | None = None,
             cancel: Callable[[], bool] | None = None) -> PlanResult:
        """Full plan for a new goal (adopted as :attr:`current` when it succeeds); ``cancel`` as
        in :meth:`Planner.plan`."""
        r = self.planner.plan(start, goal, start_velocity=start_velocity, cancel=cancel)
        if r.success:
            self.adopt(r, t0)
        return r

    def adopt(self, result: PlanResult, t0: float) -> Trajectory:
        """Make a successful plan the executing trajectory, starting at ``t0``."""
        if not result.success:
            raise ValueError(f"cannot execute a failed plan ({result.code}: {result.message})")
        sol = self.planner.last_solve
        if sol is not None and not np.array_equal(sol.control, result.control):
            sol = None  # (a retry or in-place result): no multipliers of this trajectory
        log = self.planner.attempt_log
        k = log[-1][1] if log else 4 * (result.control.shape[0] - 3)
        self._samples_per_segment = k / max(result.control.shape[0] - 3, 1)
        self.current = Trajectory.from_plan(result, t0, k, sol)
        if result.footprint_cleared:  # the plan's clearing, recomputed at its start (deterministic)
            cleared, _ = self.planner.start_footprint(result.start)
            if cleared is not None:
                self.current.cleared = cleared
        return self.current

    def goal_reached(self, t: float, pose: np.ndarray) -> bool:
        """Whether the goal is done: the measured pose within the goal tolerance, or the executing
        trajectory has ended."""
        cur = self.current
        if cur is None:
            return False
        cfg = self.planner.config
        dims = position_dims(cfg.robot.legged)
        pose = np.asarray(pose, dtype=np.float64)
        near = (np.linalg.norm(pose[dims] - cur.goal[dims]) <= cfg.goal.position_tolerance
                and abs(float(wrap_angle(pose[3] - cur.goal[3]))) <= cfg.goal.yaw_tolerance)
        return bool(near or t >= cur.end_time)

    # ------------------------------------------------------------------ replan
    def replan(self, t: float, pose: np.ndarray, velocity: np.ndarray | None = None, *,
               warm: bool = True, multipliers: bool = True,
               cancel: Callable[[], bool] | None = None, budget: float | None = None) -> ReplanResult:
        """Replan the remaining horizon from switch time ``t``.

        Args:
            t: switch time, seconds (the time at which the new trajectory would take over).
            pose: (4,) measured [x, y, z, yaw], map frame.
            velocity: (4,) measured velocity (used only for a reset); None = the reference's.
            warm: start from the shifted executing trajectory (False: from a fresh A* guess, the
                cold start the benchmark compares against).
            multipliers: with ``warm``, also warm-start the multipliers (IPOPT warm_start_init_point).
            cancel: polled after every IPOPT iteration; True stops the solve (not publishable).
            budget: wall seconds for the call, a solver build included (default
                ``planning.replan_time_budget``); a solve stopped by it is not publishable.
        Returns:
            :class:`ReplanResult`; when publishable, :attr:`current` is the new trajectory.
        """
        with self.planner.world.lock:
            return self._replan(t, pose, velocity, warm, multipliers, cancel or (lambda: False),
                                self.planner.config.planning.replan_time_budget if budget is None else budget)

    def _replan(self, t: float, pose: np.ndarray, velocity: np.ndarray | None, warm: bool,
                multipliers: bool, canceled: Callable[[], bool], budget: float) -> ReplanResult:
        t_call = time.perf_counter()
        cur = self.current
        if cur is None:
            raise RuntimeError("no executing trajectory: plan() or adopt() first")
        planner = self.planner
        cfg = planner.config
        pose = np.asarray(pose, dtype=np.float64).reshape(-1)

        def done(res: ReplanResult) -> ReplanResult:
            res.switch_time = t
            res.total_time_s = time.perf_counter() - t_call
            return res

        if pose.shape != (4,) or not np.all(np.isfinite(pose)):
            return done(ReplanResult(False, "measured pose must be 4 finite numbers"))
        if self.goal_reached(t, pose):
            return done(ReplanResult(False, "goal reached", goal_reached=True))
        ref_pose, ref_vel, ref_acc = cur.state(t)
        dims = position_dims(cfg.robot.legged)
        drift = float(np.linalg.norm(pose[dims] - ref_pose[dims]))
        if drift > cfg.planning.replan_max_drift:
            return done(self._reset(t, pose, velocity, drift, canceled))
        s_abs = cur.progress(t)
        if cur.n_control - 3 - s_abs < 2.0:
            return done(ReplanResult(False, "last segments: the executing trajectory runs out"))
        bucket = max(1, cfg.trajectory.replan_shift_segments) if warm else 1
        drop = bucket * int(math.floor(s_abs / bucket))
        n_new = cur.n_control - drop
        nb = min(bucket, n_new - 3)
        if s_abs - drop >= nb:  # near the end: fewer segments than a bucket remain
            drop = int(math.floor(s_abs))
            n_new = cur.n_control - drop
            nb = 1
        s0 = min(s_abs - drop, nb - 1e-9)
        k_new = max(int(math.ceil(self._samples_per_segment * (n_new - 3))), 16)
        opt = planner.optimizer
        lam_g = lam_x = None
        fixed_from = None
        if warm and cfg.planning.replan_horizon > 0:  # receding window: the tail stays as it is
            fixed_from = int(math.floor(s0)) + int(math.ceil(cfg.planning.replan_horizon * cur.time_scale)) + 3
        cleared = cur.cleared
        if len(cleared):  # those the robot is still in at the switch (it only leaves them), and
            # faint (a layer change may have given an index to another Gaussian)
            world = planner.world
            cleared = np.intersect1d(cleared, world.footprint(ref_pose)[0])
            cleared = cleared[world.opacities[cleared] < cfg.check.footprint_max_opacity]
        if warm:
            initial = cur.control[drop:]
            if multipliers and cur.solve is not None and cur.solve.layout is not None:
                shape = ProblemShape(n_new, k_new, cfg.robot.legged, cfg.collision.freeze_yaw,
                                     start_accel=True, warm=True, start_segments=nb)
                shifted = shift_multipliers(cur.solve.lam_g, cur.solve.lam_x, cur.solve.layout,
                                            opt.layout_for(shape), drop)
                if shifted is not None:
                    lam_g, lam_x = shifted
        else:  # the planner's guess builder, from the reference state
            try:
                path, yaw = planner.guess_path(ref_pose, cur.goal, cleared)
            except GuessError:
                return done(ReplanResult(False, "no A* guess from the reference state"))
            # it meets the start state at s = 0, not s0: IPOPT restores feasibility
            initial = planner.fit_guess(path, yaw, n_new, ref_pose, cur.goal, ref_vel / cur.time_scale)
        if len(cleared):
            s = np.linspace(s0, n_new - 3, 64)
            remaining = path_length(spline.evaluate(initial, s, 0)[:, :3])
            planner.world.set_cost_clearing(cleared, planner.near_samples(k_new, remaining, s0 / (n_new - 3)))
        else:
            planner.world.set_cost_clearing(None)
        budget_end = t_call + budget  # the solver build and the guess count too
        try:
            sol = opt.solve(initial, ref_pose, cur.goal, n_samples=k_new, start_velocity=ref_vel,
                            start_acceleration=ref_acc, time_scale=cur.time_scale, start_progress=s0,
                            start_segments=nb, lam_g0=lam_g, lam_x0=lam_x, fixed_from=fixed_from,
                            should_stop=lambda: canceled() or time.perf_counter() > budget_end)
        except RuntimeError as exc:
            return done(ReplanResult(False, f"solver error: {exc}"))
        cand = Trajectory(sol.control, cur.time_scale, s0, t, cur.goal.copy(), k_new, sol, cleared=cleared)
        ev = self._judge(cand, ref_pose, ref_vel, sol)
        new_pose, new_vel, _ = cand.state(t)
        cont = float(np.linalg.norm(new_pose[:3] - ref_pose[:3]))
        cont_v = float(np.linalg.norm(new_vel[:3] - ref_vel[:3]))
        cont_y = float(abs(wrap_angle(new_pose[3] - ref_pose[3])))
        tol = cfg.planning.replan_continuity_tolerance
        continuous = cont <= tol and cont_v <= 10 * tol and cont_y <= tol
        why = []
        if canceled():
            why.append("canceled")
        if time.perf_counter() > budget_end:
            why.append(f"over the replan budget ({budget:.3g} s)")
        if not ev.success:
            why.append(ev.message)
        if not continuous:
            why.append(f"not continuous: {cont:.4f} m, {cont_v:.4f} m/s, {cont_y:.4f} rad at the switch")
        ok = not why
        res = ReplanResult(ok, "replanned" if ok else "; ".join(why), trajectory=cand,
                           warm=lam_g is not None, iterations=sol.iterations,
                           solve_time_s=sol.solve_time_s, continuity_m=cont,
                           continuity_vel_mps=cont_v, continuity_yaw_rad=cont_y, plan=ev)
        if ok:
            self.current = cand
        return done(res)

    def prepare_next(self, *, multipliers: bool = True, stop: Callable[[], bool] | None = None) -> float:
        """Build (if not cached) the solver the replans will need once the robot passes the next
        B = ``trajectory.replan_shift_segments`` segments, so that no replan pays for a build.

        Call it between replans (the node does, after each tick's replan); ``stop`` is asked
        before each build (a reaction waiting). Returns the seconds spent building (0 when it
        was already cached or nothing is executing).
        """
        cur = self.current
        if cur is None:
            return 0.0
        cfg = self.planner.config
        bucket = max(1, cfg.trajectory.replan_shift_segments)
        opt = self.planner.optimizer
        before = opt.build_time_s
        # this bucket's shape (a trajectory just adopted from a full plan has another one) and
        # the next bucket's
        for k in (0, 1):
            drop = bucket * (int(math.floor(cur.start_progress / bucket)) + k)
            n_new = cur.n_control - drop
            if n_new - 3 < 2 or (stop is not None and stop()):
                break
            nb = min(bucket, n_new - 3)
            k_new = max(int(math.ceil(self._samples_per_segment * (n_new - 3))), 16)
            opt.solver_for(ProblemShape(n_new, k_new, cfg.robot.legged, cfg.collision.freeze_yaw,
                                        start_accel=True, warm=multipliers and cur.solve is not None,
                                        start_segments=nb))
        return opt.build_time_s - before

    def check_dt(self) -> float:
        """Time step of the check grid, seconds: at the speed and yaw-rate limits (2 % slack) a
        step moves at most ``check.sample_spacing`` metres and 3 degrees (what
        :func:`foci_ros.check.densify` guarantees for full plans)."""
        cfg = self.planner.config
        lim = cfg.limits
        return min(cfg.check.sample_spacing / (1.02 * lim.max_velocity),
                   math.radians(3.0) / (1.02 * lim.max_yaw_rate))

    def _judge(self, cand: Trajectory, start: np.ndarray, start_velocity: np.ndarray,
               sol: SolveResult) -> PlanResult:
        """The planner's verdict (:meth:`Planner.judge`) on a candidate, from its start time to
        its end, with the clearance check on the absolute time grid of :meth:`check_dt` (plus
        both ends).

        A grid sample whose pose equals, to 1e-9, the executing trajectory's pose at the same
        time (the part beyond the receding window is unchanged) keeps that trajectory's
        clearance from its own check when the world has not changed since, and its static part
        when only the layers changed (then only :meth:`World.layer_clearances` is computed for
        it: a live layer changes at the scan rate); every other sample is checked against the
        static scene and the layers. The kept clearances ignore nothing; the candidate's
        footprint clearing is applied on top, on the leading samples within
        ``check.footprint_distance`` of its start (the only ones it can affect).
        """
        cfg = self.planner.config
        world = self.planner.world
        cur = self.current
        dt = self.check_dt()
        t0, t1 = cand.t0, cand.end_time
        ks = np.arange(int(math.floor(t0 / dt)) + 1, int(math.ceil(t1 / dt)))
        times = np.r_[t0, ks * dt, t1]
        s = np.clip(cand.start_progress + (times - t0) * cand.time_scale, 0.0, cand.n_control - 3)
        m = cand.time_scale
        pose = spline.evaluate(cand.control, s, 0)
        vel = spline.evaluate(cand.control, s, 1) * m
        acc = spline.evaluate(cand.control, s, 2) * m ** 2
        clear = np.full(len(times), np.nan)
        static = np.full(len(times), np.nan)
        if cur is not None and len(cur.check_k) and cur.check_world == id(world):
            idx = np.searchsorted(cur.check_k, ks)
            idx_c = np.clip(idx, 0, len(cur.check_k) - 1)
            same = (cur.check_k[idx_c] == ks) & (np.abs(cur.check_pose[idx_c] - pose[1:-1]).max(axis=1) < 1e-9)
            static[1:-1][same] = cur.check_static[idx_c[same]]
            if cur.check_version == world.version:
                clear[1:-1][same] = cur.check_clear[idx_c[same]]
        todo = np.flatnonzero(np.isnan(static))
        static[todo] = world.static_clearances(pose[todo])
        # a layer change (a live obstacle) re-checks every sample against the layers alone
        todo = np.flatnonzero(np.isnan(clear))
        clear[todo] = np.minimum(static[todo], world.layer_clearances(pose[todo]))
        cand.check_k, cand.check_pose, cand.check_clear = ks, pose[1:-1].copy(), clear[1:-1].copy()
        cand.check_static, cand.check_world = static[1:-1].copy(), id(world)
        cand.check_version = world.version
        d = cfg.check.footprint_distance
        if len(cand.cleared) and d > 0:
            centres = world.checker.box_centres(pose)
            near = np.linalg.norm(centres[:, :2] - centres[0, :2], axis=1) <= d
            lead = len(near) if near.all() else int(np.argmin(near))
            if lead:
                clear = clear.copy()
                clear[:lead] = world.check(pose[:lead], ignore=cand.cleared, ignore_distance=d).clearances
        worst = int(np.argmin(clear))
        verdict = Clearance(bool(clear[worst] > world.checker.min_clearance), float(clear[worst]),
                            float(times[worst]))
        return self.planner.judge(sol, {"t": times - t0, "pose": pose, "vel": vel, "acc": acc}, verdict,
                                  start=start, start_velocity=start_velocity, goal=cand.goal,
                                  duration=cand.duration, cleared=cand.cleared)

    def _reset(self, t: float, pose: np.ndarray, velocity: np.ndarray | None, drift: float,
               canceled: Callable[[], bool]) -> ReplanResult:
        """Drift beyond planning.replan_max_drift: a full plan from the measured state."""
        r = self.planner.plan(pose, self.current.goal, start_velocity=velocity, cancel=canceled)
        res = ReplanResult(r.success, f"reset after {drift:.3f} m drift: {r.message}", reset=True,
                           iterations=r.ipopt_iterations, solve_time_s=r.solve_time_s, plan=r)
        if r.success:
            res.trajectory = self.adopt(r, t)
        return res
