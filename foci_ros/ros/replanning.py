"""Receding-horizon replanning and live reactions inside the planner node.

After a topic goal's first plan is published, the node's worker thread stays with that goal
(while ``planning.replan_rate`` > 0, or the live layer is on) and drives a
:class:`foci_ros.follow.GoalFollower` (the same object ``foci bench --live`` drives):

* a **tick** every replanning period (``planning.replan_rate`` Hz; none at 0): switch time
  ``t_s`` = now + one period (node clock), a warm replan from the robot state there, published on
  ``plan`` (stamped ``t_s``) only when it passed the independent check, is continuous with the
  executing trajectory and clears the live gate;
* a **reaction** as soon as the live world finds the executing trajectory colliding (its
  ``react`` event, set from the scan callback; a running tick replan is canceled by it): warm
  replan, stop, full plan, as :mod:`foci_ros.follow` says; and the follower's retries (a blocked
  goal, the way back) when due;
* a **map change** (the node's planner replaced, same frame): the loop wakes at once (a step in
  flight on the old map is canceled), the follower continues on the new planner and its live
  world, and that step checks the executing trajectory against the new map first.

A goal blocked by live obstacles (a stop published) is reported on /diagnostics
(``goal_code`` NO_VALID_PATH, ``goal_message`` with the reason, ``goal_state`` "blocked") and in
the log, once; when it resumes, ``goal_state`` goes back to "following". After
``live.blocked_timeout`` the loop ends and the goal is abandoned (NO_VALID_PATH), the robot at rest.
The loop also ends when the goal is reached, a newer goal preempts it, it is canceled, or the node
deactivates / stops. The loop reads nothing of the node but the :class:`ReplanPorts` it is given.
Nav2 action goals are not followed here: Nav2's behaviour tree calls the planner again itself.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable

from ..result_codes import ResultCode

__all__ = ["ReplanPorts", "replan_loop"]


@dataclass
class ReplanPorts:
    """What :func:`replan_loop` needs from its host (the planner node).

    Attributes:
        publish_plan: ``(PlanResult, t_s)``: publish a trajectory whose first pose is at
            node-clock time ``t_s`` seconds.
        publish_diagnostics: ``(extra key/values)``: the host's /diagnostics with these added.
        robot_state: ``() ->`` the robot state (``now()`` node-clock seconds, ``state_at(t)`` ->
            pose, velocity, source; raises :class:`foci_ros.state.NoStateError`), or None once
            the host released it (the loop ends).
        replan_rate: ``() ->`` Hz, the current ``planning.replan_rate``.
        should_exit: ``() ->`` True once the goal is preempted or canceled or the host stops;
            also the cancel check of every solve.
        logger: with ``info``, ``warn`` and ``error`` (an rclpy logger).
        live: ``() ->`` the host's current :class:`foci_ros.live_world.LiveWorld`, or None.
        planner: ``() ->`` the host's current planner (a map change replaces it), or None: the
            loop keeps the one it started with.
    """
    publish_plan: Callable[[Any, float], Any]
    publish_diagnostics: Callable[[dict], None]
    robot_state: Callable[[], Any]
    replan_rate: Callable[[], float]
    should_exit: Callable[[], bool]
    logger: Any
    live: Callable[[], Any] = lambda: None
    planner: Callable[[], Any] | None = None


def replan_loop(ports: ReplanPorts, seq: int, planner: Any, result: Any,
                t_start: float | None, goal: Any = None) -> dict[str, Any]:
    """Follow goal ``seq`` until it is done; returns the counters (also on /diagnostics).

    Args:
        ports: the host's side (see :class:`ReplanPorts`).
        seq: the goal's sequence number (in the log and on /diagnostics as ``goal_seq``).
        planner: the :class:`foci_ros.planner.Planner` that planned it.
        result: the goal's published :class:`foci_ros.planner.PlanResult`.
        t_start: node-clock seconds its first pose refers to (None: published now).
        goal: (4,) the goal as requested (full plans plan to it again; default the plan's).
    """
    from ..follow import GoalFollower
    log = ports.logger
    should_exit = ports.should_exit
    rs = ports.robot_state()
    t0 = t_start if t_start is not None else (rs.now() if rs is not None else 0.0)
    live = ports.live()
    follower = GoalFollower(planner, result, t0, goal=goal, live=live, replan_rate=ports.replan_rate)
    follower.prepare()  # the replans' first NLP shapes, before the first tick
    stats: dict[str, Any] = {"replans": 0, "replans_published": 0, "replans_rejected": 0, "replan_last": "",
                             "replan_time_s": 0.0, "replan_goal_reached": False, "goal_state": "following"}
    last_diag = 0.0
    last_react_note = ""

    def diag(force: bool = False) -> None:
        nonlocal last_diag
        now = time.monotonic()
        if force or now - last_diag >= 1.0:
            last_diag = now
            ports.publish_diagnostics({"goal_seq": seq, **stats, **{f"live_{k}": v for k, v in
                                                                   follower.counters.items()}})

    def report(code: ResultCode, message: str) -> None:
        """The goal's state changed after its answer (blocked, resumed, abandoned): one log line
        and /diagnostics with the code and the reason."""
        if code == ResultCode.NONE:  # one call site per severity (rclpy refuses to mix them)
            log.info(message)
        else:
            log.error(message)
        ports.publish_diagnostics({"goal_seq": seq, "goal_code": code.name, "goal_code_value": int(code),
                                   "goal_message": message, "goal_state": stats["goal_state"]})

    def clock() -> float:
        r = ports.robot_state()
        return r.now() if r is not None else math.inf

    def map_changed() -> bool:
        """The host has a new planner (map) the follower does not follow yet."""
        return ports.planner is not None and ports.planner() not in (None, follower.planner)

    next_tick = time.monotonic() + follower.tick_period()
    while True:
        # wait for the tick, a reaction, a retry that is due, or the end
        woke = False
        while True:
            if should_exit():
                diag(force=True)
                return stats
            lv = follower.live
            if (lv is not None and lv.react.is_set()) or map_changed():
                woke = True
                break
            now_m = time.monotonic()
            if now_m >= next_tick:
                break
            rs = ports.robot_state()
            if rs is not None and rs.now() >= follower.next_due(rs.now()):
                woke = True
                break
            time.sleep(min(0.01, max(next_tick - now_m, 0.0)))
        tick = not woke
        rs = ports.robot_state()
        if rs is None:
            return stats
        new_planner = ports.planner() if ports.planner is not None else None
        if new_planner is not None and new_planner is not follower.planner:
            follower.switch_world(new_planner, ports.live())
            log.info(f"goal #{seq}: map changed: following on the new map (the executing trajectory is "
                     f"checked against it first)")
        follower.attach_live(ports.live())  # built at the first scan, rebuilt for a new map

        def state_at(t: float):
            pose, vel, _ = rs.state_at(t)
            return pose, vel

        def cancel() -> bool:  # a map change stops any step: it is redone on the new map at once
            return (should_exit() or (tick and follower.live is not None and follower.live.react.is_set())
                    or map_changed())

        again = True
        while again:
            step = follower.step(clock, state_at, tick=tick, cancel=cancel)
            again = step.again
            if step.action == "finish":
                if step.kind == "goal":
                    stats["replan_goal_reached"] = True
                    stats["replan_last"] = "goal reached"
                    stats["goal_state"] = "reached"
                    log.info(f"goal #{seq}: reached after {stats['replans_published']} replans")
                else:
                    stats["goal_state"] = "abandoned"
                    stats["replan_last"] = step.reason
                    report(step.code, f"goal #{seq} abandoned: {step.reason}")
                diag(force=True)
                return stats
            if should_exit():  # preempted while solving: drop it
                diag(force=True)
                return stats
            if step.replan is not None:
                stats["replans"] += 1
                stats["replan_time_s"] = step.replan.total_time_s
            if step.action == "publish" and step.plan is not None:
                ports.publish_plan(step.plan, step.t_s)
                stats["replans_published"] += 1
                stats["replan_last"] = f"published ({step.kind})" + (" late" if step.late else "")
                if step.kind in ("avoid", "full", "stop", "resume", "shorter"):
                    log.info(f"goal #{seq}: published {step.kind} trajectory"
                             + (f": {step.reason}" if step.reason else ""))
                if step.kind == "resume" and stats["goal_state"] == "blocked":
                    stats["goal_state"] = "following"
                    report(ResultCode.NONE, f"goal #{seq} resumed: a collision-free way again")
            elif step.replan is not None and not step.replan.publishable:
                stats["replans_rejected"] += 1
                stats["replan_last"] = f"kept the current trajectory: {step.reason}"
                log.warn(f"goal #{seq}: replan not published: {step.reason}")
            elif step.reason:
                stats["replan_last"] = step.reason
                if step.collision is not None and step.reason != last_react_note:
                    last_react_note = step.reason     # a reaction still looking for a way: said once
                    log.warn(f"goal #{seq}: {step.reason}")
            if step.blocked:
                stats["goal_state"] = "blocked"
                report(step.code, f"goal #{seq} blocked: {step.reason}")
            diag()
        follower.prepare()  # the solver the next segments need, built in the idle time
        period = follower.tick_period()
        if not math.isfinite(next_tick):           # ticks (re)started at run time
            next_tick = time.monotonic() + period
        elif tick:
            next_tick = max(next_tick + period, time.monotonic())
