"""Following one goal in a live world: replan at the replan rate, react to live obstacles and map
changes at once, stop along the path when no way is free, come back to the shorter way (ROS-free).

The planner node's replanning loop (:func:`foci_ros.ros.replanning.replan_loop`) and the live
benchmark (``foci bench --live``) drive the same :class:`GoalFollower`: they call
:meth:`GoalFollower.step` at every replanning tick and whenever the live world asks for a
reaction (:attr:`foci_ros.live_world.LiveWorld.react`), and publish what it returns.

One step (``now`` = the caller's clock; the switch time ``t_s = now + lead`` is where a new
trajectory takes over; the robot's state there comes from the caller's ``state_at``):

1. The staged live obstacles go into the World (:meth:`~foci_ros.live_world.LiveWorld.apply_pending`).
2. **Following a trajectory.** Its first collision from now on with the live obstacles is looked
   up. None: a tick replans as before (:meth:`foci_ros.replan.Replanner.replan`), and when live
   obstacles were removed since the last full plan (at most every ``live.full_replan_period``) a
   full plan from the reference state at ``t_s`` replaces the executing trajectory if it arrives
   at least ``live.shorter_margin`` earlier: the way back after an obstacle left.
   A collision: **react** - when it is within the braking time + ``live.stop_margin`` +
   ``live.brake_first`` of ``t_s`` (or too near for a warm replan and a full plan), the stop
   trajectory at once and a full plan from its braking state (a *resume*); farther, a warm
   replan first; then, if the collision is near enough that a
   full plan might come too late (within the braking time + the full plan's lead +
   ``live.stop_margin`` of ``t_s``), the stop trajectory at once; then a full plan from the
   state at its switch time. Nothing collision-free: the stop trajectory when the collision is
   near (the goal is then *blocked*: answered NO_VALID_PATH with the reason, once), else the
   robot keeps going and the full plan is retried every ``live.full_replan_period``.
3. **Stopped** (blocked): a full plan from the stop's state every ``live.full_replan_period``
   (and at once when a live obstacle appears on the braking path: the stop brakes as hard as the
   limits allow, so only a way around answers it); it resumes the goal when one is free; after
   ``live.blocked_timeout`` seconds the goal is abandoned (the step finishes it NO_VALID_PATH;
   the robot stays at rest).

Every trajectory a step returns for publishing passed the planner's verdict (the independent
check against the World) and the live gate (the obstacles of now, staged ones included; a
narrow plan held to ``check.narrow_min_clearance``, as the planner accepted it: see
:func:`foci_ros.live_world.held_to`); a stop
trajectory keeps to poses the executing trajectory had passed the check with, up to its rest.

A map change (:meth:`GoalFollower.switch_world`) follows the same rule: the executing trajectory
is checked against the new World; colliding, the step reacts as above.

Times are seconds on the caller's clock; poses map frame [x, y, z, yaw].
"""
from __future__ import annotations

import math
import statistics
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import spline
from .geometry import position_dims
from .guess import GuessError, path_length
from .planner import PlanResult
from .replan import ReplanResult, Replanner, Trajectory
from .state import NoStateError
from .stop import StopResult, stop_along
from .result_codes import ResultCode
from .live_world import held_to

__all__ = ["GoalFollower", "Step", "StopTrajectory", "plan_gated", "stop_plan"]

#: lead of a full plan's switch time before any full plan was timed, seconds
_FIRST_FULL_LEAD_S = 0.5
#: a reaction's warm replan gets this many times the median warm replan (at least
#: _REACT_WARM_MIN_S, at most planning.replan_time_budget): one that pushes the executing
#: trajectory off an obstacle converges in about a tick's replan or not at all, and the full plan
#: or the stop that comes next must not wait for the whole replan budget (measured: a map
#: change's box through the path cost the 0.5 s budget, then the full plan)
_REACT_WARM_FACTOR = 3.0
_REACT_WARM_MIN_S = 0.05


def plan_gated(planner, live, start: np.ndarray, goal: np.ndarray, t_start: float, *,
               start_velocity: np.ndarray | None = None, cancel: Callable[[], bool] | None = None,
               timings: deque | None = None, budget: float | None = None):
    """A full plan in the live world: the staged live obstacles applied first, the result through
    the live gate at ``t_start`` (its first pose's time). Returns (PlanResult, the gate's
    Collision or None). The node's first plan of a goal and the follower's full plans use it.

    ``budget``: seconds after which the solve is stopped (CANCELED); ``timings``: gets the wall
    time of a successful plan."""
    if live is not None:
        live.apply_pending()
    w0 = time.perf_counter()
    stop = cancel
    if budget is not None:
        deadline = w0 + budget
        stop = lambda: (cancel is not None and cancel()) or time.perf_counter() > deadline  # noqa: E731
    r = planner.plan(start, goal, start_velocity=start_velocity, cancel=stop)
    if r.success and timings is not None:
        timings.append(time.perf_counter() - w0)
    if not r.success or live is None:
        return r, None
    return r, live.gate(t_start + r.poses[:, 0], r.poses[:, 1:], held_to(planner.config, r))


def stop_plan(stop: StopResult) -> PlanResult:
    """A stop as the PlanResult the node publishes (poses from its switch time; ``collision_free``:
    it comes to rest before the obstacle it was made for)."""
    p = stop.poses
    return PlanResult(True, ResultCode.NONE, stop.message, p[0, 1:].copy(), p[-1, 1:].copy(), poses=p.copy(),
                      duration_s=stop.stop_time_s, collision_free=bool(stop.stops_before),
                      limits_ok=stop.limits_ok, path_length_m=stop.stop_distance_m,
                      max_speed_mps=stop.max_speed_mps, max_accel_mps2=stop.max_accel_mps2)


class StopTrajectory:
    """The stop along an executing trajectory (:func:`foci_ros.stop.stop_along`), with its state
    at any time (the stop's time law: constant progress deceleration, or the executing timing
    when braking earlier breaks a limit).

    Args:
        traj: the trajectory it stops along.
        stop: the stop, switch time ``stop.t_switch``.
    """

    kind = "stop"

    def __init__(self, traj: Trajectory, stop: StopResult) -> None:
        self.traj = traj
        self.stop = stop
        self.t_switch = stop.t_switch
        self.s_switch = traj.progress(stop.t_switch)
        self.length = max(stop.stop_progress - self.s_switch, 0.0)
        m = traj.time_scale
        self.braking = self.length > 1e-9 and abs(stop.stop_time_s * m - 2.0 * self.length) <= 1e-6 * (1 + self.length)

    @property
    def end_time(self) -> float:
        return self.t_switch + self.stop.stop_time_s

    def _progress(self, t: float) -> tuple[float, float, float]:
        """(s, ds/dt, d2s/dt2) at time t."""
        m = self.traj.time_scale
        tau = float(np.clip(t - self.t_switch, 0.0, self.stop.stop_time_s))
        if self.length <= 1e-9 or t >= self.end_time:
            return self.s_switch + self.length, 0.0, 0.0
        if self.braking:
            q = 1.0 - m * tau / (2.0 * self.length)
            return self.s_switch + self.length * (1.0 - q * q), m * q, -m * m / (2.0 * self.length)
        return self.s_switch + m * tau, m, 0.0

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pose, velocity, acceleration) (4,) each at time t; at rest after the stop."""
        s, sd, sdd = self._progress(t)
        c = self.traj.control
        q = np.array([s])
        d1 = spline.evaluate(c, q, 1)[0]
        return spline.evaluate(c, q, 0)[0], d1 * sd, spline.evaluate(c, q, 2)[0] * sd * sd + d1 * sdd


@dataclass
class Step:
    """What one :meth:`GoalFollower.step` decided.

    Attributes:
        action: "none" (nothing to publish), "publish" (``plan`` from ``t_s`` on) or "finish"
            (the goal is done: reached, or abandoned with ``code``).
        kind: what was published or tried: "replan" (a tick), "avoid" (a warm replan around a
            live obstacle), "full" (a full plan from the state at ``t_s`` after a collision),
            "shorter" (a full plan that arrives earlier), "stop", "resume" (a full plan after a
            stop), "goal" (reached) or "" (nothing).
        plan: the trajectory to publish: ``poses`` rows [t, x, y, z, yaw], t from ``t_s``.
        t_s: switch time, seconds (the published Path's stamp).
        code / reason: the goal's state after the step: NONE or NO_VALID_PATH with why.
        blocked: the goal became blocked in this step (report it once).
        collision: the executing trajectory's first collision the step reacted to.
        replan: the tick's (or the reaction's) warm replan, for statistics.
        time_s: wall seconds of the step.
        late: the step finished after ``t_s`` (its trajectory starts in the past).
        again: step again at once (a stop was published to brake while a full plan runs).
        tried: what the reaction tried before, one line each.
    """
    action: str = "none"
    kind: str = ""
    plan: PlanResult | None = None
    t_s: float = 0.0
    code: ResultCode = ResultCode.NONE
    reason: str = ""
    blocked: bool = False
    collision: Any = None
    replan: ReplanResult | None = None
    time_s: float = 0.0
    late: bool = False
    again: bool = False
    tried: list = field(default_factory=list)


class GoalFollower:
    """One goal's execution (see the module doc).

    Args:
        planner: the planner whose plan ``result`` is executing.
        result: the goal's published plan (success).
        t0: the time its first pose refers to, seconds.
        goal: (4,) the goal as requested (full plans plan to it again; default ``result.goal``).
        live: the :class:`~foci_ros.live_world.LiveWorld` of the planner's world, or None.
        replan_rate: ``() ->`` Hz of the tick replans (0: none; reactions only).
    """

    def __init__(self, planner, result: PlanResult, t0: float, *, goal: np.ndarray | None = None,
                 live=None, replan_rate: Callable[[], float] = lambda: 0.0) -> None:
        self.planner = planner
        self.live = live
        self.replan_rate = replan_rate
        self.rp = Replanner(planner)
        self.rp.adopt(result, t0)
        self.goal = np.asarray(result.goal if goal is None else goal, dtype=np.float64).copy()
        self.executing: Trajectory | StopTrajectory = self.rp.current
        self._full_times: deque[float] = deque([_FIRST_FULL_LEAD_S], maxlen=5)
        self._warm_times: deque[float] = deque([0.1], maxlen=5)
        self._removals_seen = live.removals if live is not None else 0
        self._last_full_try = -math.inf
        self._blocked_since: float | None = None
        self._blocked_reason = ""
        self._world_changed = False
        self._ahead_blocked = False
        self._blocked_reported = False
        self._last_full_reason = ""
        self._stop_hit = False          # the executing stop was found colliding and replanned at once
        self._held = held_to(planner.config, result)   # the clearance the executing path was accepted with
        self.counters = {"reactions": 0, "avoided_warm": 0, "avoided_full": 0, "stops": 0, "resumed": 0,
                         "shorter": 0, "full_plans": 0, "gate_rejections": 0, "late": 0}
        self._register(result.poses, t0)

    # ------------------------------------------------------------------ timing
    def tick_period(self) -> float:
        """Seconds between tick replans (inf: none)."""
        r = float(self.replan_rate())
        return 1.0 / r if r > 0 else math.inf

    def _tick_lead(self) -> float:
        p = self.tick_period()
        return p if math.isfinite(p) else 0.2

    def full_lead(self) -> float:
        """Seconds a full plan is expected to take: the median of the last five that succeeded,
        20 % more, at most ``live.full_plan_budget``."""
        return min(1.2 * statistics.median(self._full_times) + 0.02, self.planner.config.live.full_plan_budget)

    def next_due(self, now: float) -> float:
        """When a step without a tick or a reaction has something to do (retry or the way back),
        caller's clock; inf when nothing is due."""
        cfg = self.planner.config.live
        if isinstance(self.executing, StopTrajectory) or self._shorter_due():
            return self._last_full_try + cfg.full_replan_period
        return math.inf

    def _shorter_due(self) -> bool:
        return self.live is not None and self.live.removals != self._removals_seen

    @property
    def stopped(self) -> bool:
        """The robot executes a stop (the goal is blocked)."""
        return isinstance(self.executing, StopTrajectory)

    def attach_live(self, live) -> None:
        """Follow with ``live`` from now on (the node builds its live world at the first scan,
        and a new one for a new map); the executing trajectory is registered with it."""
        if live is None or live is self.live:
            return
        self.live = live
        self._removals_seen = live.removals
        times, poses = self._samples(self.executing)
        live.set_executing(times, poses, "executing", self._held)

    # ------------------------------------------------------------------ map changes
    def switch_world(self, planner, live=None) -> None:
        """Continue on a new planner (a new map in the same frame) and its live world: the next
        step checks the executing trajectory against the new World first."""
        self.planner = planner
        self.rp.planner = planner
        if self.rp.current is not None:
            self.rp.current.solve = None            # multipliers of another NLP
            self.rp.current.check_version = self.rp.current.check_world = -1
            self.rp.current.cleared = np.zeros(0, dtype=np.int64)
        self.live = live
        self._removals_seen = live.removals if live is not None else 0
        self._world_changed = True
        times, poses = self._samples(self.executing)
        if live is not None:
            live.set_executing(times, poses, "executing", self._held)

    # ------------------------------------------------------------------ the step
    def step(self, clock: Callable[[], float], state_at: Callable[[float], tuple[np.ndarray, np.ndarray]],
             *, tick: bool = True, cancel: Callable[[], bool] | None = None) -> Step:
        """Decide and compute one step (module doc).

        Args:
            clock: ``() ->`` now, seconds (read again after long computations: lateness).
            state_at: ``(t) -> (pose (4,), velocity (4,))`` the measured state at time t, map
                frame; raises :class:`~foci_ros.state.NoStateError`.
            tick: a replanning tick (False: woken by the live world, or a retry).
            cancel: polled by every solve; True stops it (nothing is published then).
        Returns:
            The :class:`Step`; with ``again`` set the caller steps again at once (a stop was
            published before the full plan that may resume the goal).
        """
        w0 = time.perf_counter()
        cancel = cancel or (lambda: False)
        if self.live is not None:
            self.live.react.clear()
            self.live.apply_pending()
        out = self._step(clock, clock(), state_at, tick, cancel)
        out.time_s = time.perf_counter() - w0
        if out.action == "publish":
            out.late = clock() > out.t_s + 1e-3
            self.counters["late"] += int(out.late)
        return out

    def prepare(self, stop: Callable[[], bool] | None = None) -> float:
        """Build the solver the next segments' replans need (:meth:`Replanner.prepare_next`);
        call it after publishing a step, in the idle time before the next. ``stop`` is asked
        before each build (default: the live world's reaction event). Returns seconds."""
        if self.stopped:
            return 0.0
        if stop is None and self.live is not None:
            stop = self.live.react.is_set
        return self.rp.prepare_next(stop=stop)

    def _step(self, clock, now: float, state_at, tick: bool, cancel) -> Step:
        t_s = now + self._tick_lead()
        try:
            pose, vel = state_at(t_s)
        except NoStateError as exc:
            return Step(reason=f"no robot state: {exc}", t_s=t_s)
        if self.stopped:
            return self._while_stopped(clock, now, pose, vel, cancel)
        if self.rp.goal_reached(t_s, pose):
            return Step("finish", "goal", t_s=t_s, reason="goal reached")
        collision = self._collision(now)
        if collision is not None:
            return self._react(clock, now, t_s, pose, vel, collision, cancel)
        self._ahead_blocked = False
        cfg = self.planner.config.live
        if self._shorter_due() and now - self._last_full_try >= cfg.full_replan_period:
            got = self._shorter(clock, now, pose, vel, cancel)
            if got is not None:
                return got
        if not tick:
            return Step(t_s=t_s)
        prev = self.rp.current
        res = self._warm_replan(t_s, pose, vel, cancel)
        if res.goal_reached:
            return Step("finish", "goal", t_s=t_s, reason="goal reached", replan=res)
        if not res.publishable or res.plan is None:
            return Step(kind="replan", t_s=t_s, replan=res, reason=res.reason)
        coll = self._gate(res.plan, t_s)
        if coll is not None:       # an obstacle staged while it solved: the next step reacts
            self.rp.current = prev
            self.live.react.set()
            return Step(kind="replan", t_s=t_s, replan=res,
                        reason=f"not published: collides with a live obstacle at t = {coll.time:.2f} s")
        return self._publish(Step("publish", "replan", res.plan, t_s, replan=res))

    # ------------------------------------------------------------------ pieces
    def _collision(self, now: float):
        """The executing trajectory's first collision from now on with the live obstacles (the
        live world's re-check) and, after a map change, with the whole new World: checked at
        every step until it is found free or a published trajectory replaces it (a reaction that
        found no way yet retries; the map's obstacle must not be forgotten after one look, as the
        live world's re-check never forgets a live one)."""
        from .live_world import Collision
        if self._world_changed:
            times, poses = self._samples(self.executing)
            keep = np.flatnonzero(times >= now - 1e-9)
            if len(keep):
                world = self.planner.world
                rep = world.check(poses[keep])
                thr = world.checker.min_clearance if self._held is None else min(self._held, world.checker.min_clearance)
                bad = np.flatnonzero(rep.clearances <= thr)
                if len(bad):
                    k = int(bad[0])
                    return Collision(float(times[keep[k]]), poses[keep[k]].copy(), float(rep.clearances[k]))
            self._world_changed = False
        return self.live.collision(now) if self.live is not None else None

    def _start_state(self, t: float, pose: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Start of a full plan switching at t: the executing trajectory's state there, or the
        measured one when the robot is farther than ``planning.replan_max_drift`` from it."""
        ref_pose, ref_vel, _ = self.executing.state(t)
        dims = position_dims(self.planner.config.robot.legged)
        if np.linalg.norm(pose[dims] - ref_pose[dims]) > self.planner.config.planning.replan_max_drift:
            ref_pose, ref_vel = pose, (vel if vel is not None else ref_vel)
        return ref_pose, (ref_vel if np.any(np.abs(ref_vel) > 1e-4) else None)

    def _warm_replan(self, t_s: float, pose: np.ndarray, vel: np.ndarray, cancel, budget: float | None = None):
        """One warm replan from the executing trajectory at ``t_s`` (its wall time recorded, but
        for one cut short by ``budget``)."""
        w0 = time.perf_counter()
        res = self.rp.replan(t_s, pose, vel, cancel=cancel, budget=budget)
        took = time.perf_counter() - w0
        if budget is None or took < budget:
            self._warm_times.append(took)
        return res

    def _react_warm_budget(self) -> float:
        """Seconds a reaction's warm replan may take (see ``_REACT_WARM_FACTOR``)."""
        full = self.planner.config.planning.replan_time_budget
        return min(full, max(_REACT_WARM_MIN_S, _REACT_WARM_FACTOR * statistics.median(self._warm_times)))

    def _react(self, clock, now: float, t_s: float, pose, vel, collision, cancel) -> Step:
        self.counters["reactions"] += 1
        traj = self.executing
        cfg = self.planner.config.live
        tried: list[str] = []
        # 0. too near for what the reaction may cost, or within live.brake_first: brake now,
        # plan from the braking state
        planning = self._warm_lead() + self.full_lead()
        stop = self._stop_near(traj, now, collision, lead=max(planning, cfg.brake_first))
        if stop is not None:
            near = collision.time - stop.t_switch <= stop.stop_time_s + cfg.stop_margin + planning
            why = "too near to plan first" if near else f"braking first (live.brake_first {cfg.brake_first:g} s)"
            return self._stop(stop, traj, collision, [why], now, blocked=False)
        # 1. warm: the executing trajectory pushed off the obstacle (not again while the way
        # ahead stays blocked: it failed on this obstacle)
        if not self._ahead_blocked:
            prev = self.rp.current
            res = self._warm_replan(t_s, pose, vel, cancel, budget=self._react_warm_budget())
            if res.goal_reached:
                return Step("finish", "goal", t_s=t_s, reason="goal reached", replan=res)
            if res.publishable and res.plan is not None:
                if self._gate(res.plan, t_s) is None:
                    self.counters["avoided_warm"] += 1
                    return self._publish(Step("publish", "avoid", res.plan, t_s, collision=collision, replan=res))
                self.rp.current = prev
                tried.append("warm replan: collides with a staged live obstacle")
            else:
                tried.append(f"warm replan: {res.reason}")
            if cancel():
                return Step(t_s=t_s, collision=collision, reason="canceled", tried=tried)
        # 2. near now for a full plan's time: brake, plan from the braking state
        stop = self._stop_near(traj, clock(), collision, lead=self.full_lead())
        if stop is not None:
            return self._stop(stop, traj, collision, tried, clock(), blocked=False)
        # 3. a full plan from the state at its switch time (at most every full_replan_period
        # while the way ahead stays blocked)
        if not self._ahead_blocked or now - self._last_full_try >= cfg.full_replan_period:
            full = self._full(clock, pose, vel, cancel)
            if full is not None:
                self.counters["avoided_full"] += 1
                full.kind, full.collision, full.tried = "full", collision, tried
                return full
            tried.append(f"full plan: {self._last_full_reason}")
        # nothing collision-free: stop when the next retry would come too late, else keep going
        stop = self._stop_near(traj, clock(), collision, lead=self._warm_lead() + self._tick_lead())
        if stop is not None:
            return self._stop(stop, traj, collision, tried, clock(), blocked=True)
        self._ahead_blocked = True
        return Step(t_s=t_s, collision=collision, tried=tried,
                    reason=f"no collision-free way yet (collision in {collision.time - now:.1f} s): retrying")

    def _warm_lead(self) -> float:
        """Seconds a warm replan is expected to take (the median of the last five, 50 % more)."""
        return 1.5 * statistics.median(self._warm_times)

    def _stop_near(self, traj: Trajectory, now: float, collision, lead: float) -> StopResult | None:
        """The stop switching at ``now + tick lead`` when the collision comes within its braking
        time + ``live.stop_margin`` + ``lead`` (what the caller may spend first) of the switch;
        else None."""
        t_sw = now + self._tick_lead()
        cfg = self.planner.config
        stop = stop_along(traj.control, traj.time_scale, traj.start_progress, traj.t0, t_sw, cfg.limits,
                          legged=cfg.robot.legged, before_progress=traj.progress(collision.time))
        horizon = stop.stop_time_s + cfg.live.stop_margin + lead
        return stop if collision.time - t_sw <= horizon else None

    def _stop(self, stop: StopResult, traj: Trajectory, collision, tried: list, now: float, *,
              blocked: bool) -> Step:
        """Publish ``stop`` (``blocked``: no way was found; else braking while a full plan runs)."""
        self.executing = StopTrajectory(traj, stop)
        self.counters["stops"] += 1
        where = (f"live obstacle on the path at ({collision.pose[0]:.2f}, {collision.pose[1]:.2f}) in "
                 f"{collision.time - now:.1f} s")
        self._blocked_reason = (f"no collision-free way: {where}; " + "; ".join(tried)
                                + f"; stopping: {stop.message}"
                                + ("" if stop.stops_before else " (NOT before the obstacle)"))
        self._blocked_since = now
        self._blocked_reported = blocked
        self._stop_hit = False
        self._last_full_try = -math.inf if not blocked else now
        plan = stop_plan(stop)
        self._register(plan.poses, stop.t_switch)
        return Step("publish", "stop", plan, stop.t_switch, code=ResultCode.NO_VALID_PATH if blocked else ResultCode.NONE,
                    reason=self._blocked_reason, blocked=blocked, collision=collision, tried=tried,
                    again=not blocked)

    def _while_stopped(self, clock, now: float, pose, vel, cancel) -> Step:
        cfg = self.planner.config.live
        # an obstacle seen on the braking path (a person stepping in): the stop brakes as hard as
        # the limits allow already, so the answer is a way around - looked for at once, once per stop
        hit = (not self._stop_hit and self.live is not None and self.live.collision(now) is not None)
        self._stop_hit |= hit
        if now - self._last_full_try < cfg.full_replan_period and not hit:
            return Step(t_s=now, code=ResultCode.NO_VALID_PATH if self._blocked_reported else ResultCode.NONE,
                        reason=self._blocked_reason)
        full = self._full(clock, pose, vel, cancel)
        if full is not None:
            full.kind = "resume"
            self.counters["resumed"] += 1
            self._blocked_since = None
            return full
        report = not self._blocked_reported
        self._blocked_reported = True
        if report:
            self._blocked_reason += f"; full plan: {self._last_full_reason}"
        if now - self._blocked_since >= cfg.blocked_timeout:
            return Step("finish", "stop", t_s=now, code=ResultCode.NO_VALID_PATH,
                        reason=f"{self._blocked_reason}; no way for {now - self._blocked_since:.0f} s "
                               f"(live.blocked_timeout {cfg.blocked_timeout:g} s): goal abandoned at rest")
        return Step(t_s=now, code=ResultCode.NO_VALID_PATH, reason=self._blocked_reason, blocked=report)

    def _shorter(self, clock, now: float, pose, vel, cancel) -> Step | None:
        """The way back: a full plan that arrives ``live.shorter_margin`` earlier (None: not).
        Tried only when the A* path from the state at the switch is that much shorter than
        the executing trajectory's rest (A* costs ~10-50 ms, a full plan 0.1-1 s)."""
        self._removals_seen = self.live.removals
        self._last_full_try = now
        ex = self.executing
        t_s = now + self.full_lead()
        margin = self.planner.config.live.shorter_margin
        start, _ = self._start_state(t_s, pose, vel)
        try:
            path, _ = self.planner.guess_path(start, self.goal, np.zeros(0, dtype=np.int64))
        except GuessError:
            return None
        s = np.linspace(ex.progress(t_s), ex.n_control - 3, 200)
        rest = path_length(spline.evaluate(ex.control, s, 0)[:, :3])
        if path_length(path) > (1.0 - margin) * rest:
            return None
        full = self._full(clock, pose, vel, cancel, adopt=False)
        if full is None:
            return None
        remaining = self.executing.end_time - full.t_s
        if full.plan.duration_s > (1.0 - self.planner.config.live.shorter_margin) * remaining:
            return None
        self.rp.adopt(full.plan, full.t_s)
        self.counters["shorter"] += 1
        full.kind = "shorter"
        return self._publish(full)

    def _full(self, clock, pose: np.ndarray, vel: np.ndarray, cancel, adopt: bool = True) -> Step | None:
        """A full plan switching at now + :meth:`full_lead`, from :meth:`_start_state`: the step
        that publishes it (adopted with ``adopt``), or None (why in ``_last_full_reason``). A plan
        that meets a live obstacle staged while it ran is planned once more in the updated world
        (a walking person moves into the way it found). While moving (braking included: an
        obstacle may have stepped onto the braking path) it has ``live.full_plan_budget``; at
        rest, ``planning.time_budget`` (the robot can wait)."""
        self._last_full_try = clock()
        self.counters["full_plans"] += 1
        for attempt in range(2):
            if attempt and self.live is not None:
                self.live.apply_pending()
            t_s = clock() + self.full_lead()
            start, v0 = self._start_state(t_s, pose, vel)
            r, coll = plan_gated(self.planner, self.live, start, self.goal, t_s, start_velocity=v0,
                                 cancel=cancel, timings=self._full_times,
                                 budget=None if self._at_rest(clock()) else self.planner.config.live.full_plan_budget)
            self.counters["gate_rejections"] += int(coll is not None)
            if cancel():
                self._last_full_reason = "canceled"
                return None
            if not r.success:
                self._last_full_reason = (f"none within live.full_plan_budget "
                                          f"{self.planner.config.live.full_plan_budget:g} s" if r.code == ResultCode.CANCELED
                                          else f"{r.code}: {r.message}")
                return None
            if coll is None:
                step = Step("publish", "full", r, t_s)
                if not adopt:
                    return step
                self.rp.adopt(r, t_s)
                return self._publish(step)
            self._last_full_reason = f"collides with a live obstacle staged meanwhile (t = {coll.time:.2f} s)"
        return None

    def _at_rest(self, now: float) -> bool:
        """The robot is at rest on its stop trajectory (a blocked goal's retries may take long)."""
        return self.stopped and now >= self.executing.end_time

    def _gate(self, plan: PlanResult, t_s: float):
        """The live gate on a trajectory to publish (None: free of the live obstacles of now)."""
        if self.live is None:
            return None
        coll = self.live.gate(t_s + plan.poses[:, 0], plan.poses[:, 1:], held_to(self.planner.config, plan))
        self.counters["gate_rejections"] += int(coll is not None)
        return coll

    def _publish(self, step: Step) -> Step:
        """The step publishes :attr:`Replanner.current` (adopted): it is what executes now."""
        self.executing = self.rp.current
        self._world_changed = False      # judged in the planner's (new) World
        self._held = held_to(self.planner.config, step.plan)
        self._register(step.plan.poses, step.t_s)
        return step

    def _register(self, poses: np.ndarray, t0: float) -> None:
        """The executing trajectory (a stop: along the path it stops on, held to the same
        clearance) into the live world's re-check."""
        if self.live is not None:
            self.live.set_executing(t0 + poses[:, 0], poses[:, 1:], "executing", self._held)

    def _samples(self, ex) -> tuple[np.ndarray, np.ndarray]:
        """(times, poses) of an executing trajectory (20 Hz)."""
        if isinstance(ex, StopTrajectory):
            return ex.t_switch + ex.stop.poses[:, 0], ex.stop.poses[:, 1:]
        p = ex.poses(20.0)
        return p[:, 0], p[:, 1:]
