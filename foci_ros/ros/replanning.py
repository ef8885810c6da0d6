"""Receding-horizon replanning inside the planner node.

After a topic goal's first plan is published, the node's worker thread stays with that goal and
replans at ``planning.replan_rate`` Hz (0 = off) with :class:`foci_ros.replan.Replanner`:

* switch time ``t_s`` = now + one replanning period (node clock): the new trajectory takes over
  there, so it is published before the robot gets there;
* the measured state at ``t_s`` comes from the robot state (odometry + localization,
  :mod:`foci_ros.ros.robot_state`); without one the tick is skipped;
* a replan is published on ``plan`` (stamped ``t_s``, poses from ``t_s`` on) only when it passed
  the independent check and is continuous with the executing trajectory; otherwise the current
  one stays and the reason is logged and put on /diagnostics (``replan_*`` keys, at most 1 Hz);
* the loop ends when the goal is reached (the robot within the goal tolerance, or the executing
  trajectory ended), a newer goal preempts it, it is canceled, or the node deactivates / stops.

The loop reads nothing of the node but the :class:`ReplanPorts` it is given.
Nav2 action goals are not replanned here: Nav2's behaviour tree calls the planner again itself.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

__all__ = ["ReplanPorts", "replan_loop"]


@dataclass
class ReplanPorts:
    """What :func:`replan_loop` needs from its host (the planner node).

    Attributes:
        publish_plan: ``(PlanResult, t_s)``: publish a replan whose first pose is at node-clock
            time ``t_s`` seconds.
        publish_diagnostics: ``(extra key/values)``: the host's /diagnostics with these added.
        robot_state: ``() ->`` the robot state (``now()`` node-clock seconds, ``state_at(t)`` ->
            pose, velocity, source; raises :class:`foci_ros.state.NoStateError`), or None once
            the host released it (the loop ends).
        replan_rate: ``() ->`` Hz, the current ``planning.replan_rate``.
        should_exit: ``() ->`` True once the goal is preempted or canceled or the host stops;
            also the cancel check of every replan's solve.
        logger: with ``info`` and ``warn`` (an rclpy logger).
    """
    publish_plan: Callable[[Any, float], Any]
    publish_diagnostics: Callable[[dict], None]
    robot_state: Callable[[], Any]
    replan_rate: Callable[[], float]
    should_exit: Callable[[], bool]
    logger: Any


def replan_loop(ports: ReplanPorts, seq: int, planner: Any, result: Any,
                t_start: float | None) -> dict[str, Any]:
    """Replan goal ``seq`` until it is done; returns the counters (also on /diagnostics).

    Args:
        ports: the host's side (see :class:`ReplanPorts`).
        seq: the goal's sequence number (in the log and on /diagnostics as ``goal_seq``).
        planner: the :class:`foci_ros.planner.Planner` that planned it.
        result: the goal's published :class:`foci_ros.planner.PlanResult`.
        t_start: node-clock seconds its first pose refers to (None: published now).
    """
    from ..replan import Replanner
    from ..state import NoStateError
    log = ports.logger
    should_exit = ports.should_exit
    rs = ports.robot_state()
    rp = Replanner(planner)
    t0 = t_start if t_start is not None else (rs.now() if rs is not None else 0.0)
    rp.adopt(result, t0)
    rp.prepare_next()  # the replans' first NLP shapes, before the first tick
    stats = {"replans": 0, "replans_published": 0, "replans_rejected": 0, "replan_last": "",
             "replan_time_s": 0.0, "replan_goal_reached": False}
    last_diag = 0.0

    def diag(force: bool = False) -> None:
        nonlocal last_diag
        now = time.monotonic()
        if force or now - last_diag >= 1.0:
            last_diag = now
            ports.publish_diagnostics({"goal_seq": seq, **stats})

    next_tick = time.monotonic()
    while True:
        period = 1.0 / max(ports.replan_rate(), 1e-6)
        next_tick = max(next_tick + period, time.monotonic())
        while time.monotonic() < next_tick:
            if should_exit():
                diag(force=True)
                return stats
            time.sleep(min(0.01, max(next_tick - time.monotonic(), 0.0)))
        if should_exit():
            diag(force=True)
            return stats
        rs = ports.robot_state()
        if rs is None:
            return stats
        try:
            t_s = rs.now() + period
            pose, vel, _ = rs.state_at(t_s)
        except NoStateError as exc:
            stats["replan_last"] = f"no robot state: {exc}"
            diag()
            continue
        res = rp.replan(t_s, pose, vel, cancel=should_exit)
        if res.goal_reached:
            stats["replan_goal_reached"] = True
            stats["replan_last"] = "goal reached"
            log.info(f"goal #{seq}: reached after {stats['replans_published']} replans")
            diag(force=True)
            return stats
        if res.trajectory is None and not res.reset:  # nothing solved (last segments): keep going
            continue
        if should_exit():  # preempted while solving: drop it
            diag(force=True)
            return stats
        stats["replans"] += 1
        stats["replan_time_s"] = res.total_time_s
        if res.publishable and res.plan is not None:
            ports.publish_plan(res.plan, t_s)
            stats["replans_published"] += 1
            stats["replan_last"] = "published" + (" (reset from the measured pose)" if res.reset else "")
        else:
            stats["replans_rejected"] += 1
            stats["replan_last"] = f"kept the current trajectory: {res.reason}"
            log.warn(f"goal #{seq}: replan not published: {res.reason}")
        diag()
        rp.prepare_next()  # the solver the next segments need, built in the tick's idle time
