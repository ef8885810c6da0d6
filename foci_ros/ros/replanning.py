"""Receding-horizon replanning inside the planner node (issue 14 item 1).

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

Nav2 action goals are not replanned here: Nav2's behaviour tree calls the planner again itself.
"""
from __future__ import annotations

import time
from typing import Any

__all__ = ["replan_loop"]


def _should_exit(node: Any, req: Any) -> bool:
    goals = node.goals
    return bool(goals.cancel_reason(req) or goals.queued is not None or goals.stopped
                or node.config.planning.replan_rate <= 0)


def replan_loop(node: Any, req: Any, planner: Any, result: Any, t_start: float | None) -> dict[str, Any]:
    """Replan goal ``req`` until it is done; returns the counters (also on /diagnostics).

    Args:
        node: the :class:`foci_ros.ros.planner_node.PlannerNode` (goals, config, robot_state,
            ``_publish_plan``, ``_publish_diagnostics``, logger).
        req: the running :class:`foci_ros.ros.goal_queue.GoalRequest`.
        planner: the node's :class:`foci_ros.planner.Planner`.
        result: the goal's published :class:`foci_ros.planner.PlanResult`.
        t_start: node-clock seconds its first pose refers to (None: published now).
    """
    from ..replan import Replanner
    from ..state import NoStateError
    log = node.get_logger()
    rs = node.robot_state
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
            node._publish_diagnostics(extra={"goal_seq": req.seq, **stats})

    next_tick = time.monotonic()
    while True:
        period = 1.0 / max(node.config.planning.replan_rate, 1e-6)
        next_tick = max(next_tick + period, time.monotonic())
        while time.monotonic() < next_tick:
            if _should_exit(node, req):
                diag(force=True)
                return stats
            time.sleep(min(0.01, max(next_tick - time.monotonic(), 0.0)))
        if _should_exit(node, req):
            diag(force=True)
            return stats
        rs = node.robot_state
        if rs is None:
            return stats
        try:
            t_s = rs.now() + period
            pose, vel, _ = rs.state_at(t_s)
        except NoStateError as exc:
            stats["replan_last"] = f"no robot state: {exc}"
            diag()
            continue
        res = rp.replan(t_s, pose, vel)
        if res.goal_reached:
            stats["replan_goal_reached"] = True
            stats["replan_last"] = "goal reached"
            log.info(f"goal #{req.seq}: reached after {stats['replans_published']} replans")
            diag(force=True)
            return stats
        if res.trajectory is None and not res.reset:  # nothing solved (last segments): keep going
            continue
        if _should_exit(node, req):  # preempted while solving: drop it
            diag(force=True)
            return stats
        stats["replans"] += 1
        stats["replan_time_s"] = res.total_time_s
        if res.publishable and res.plan is not None:
            node._publish_plan(res.plan, planner, t_s)
            stats["replans_published"] += 1
            stats["replan_last"] = "published" + (" (reset from the measured pose)" if res.reset else "")
        else:
            stats["replans_rejected"] += 1
            stats["replan_last"] = f"kept the current trajectory: {res.reason}"
            log.warn(f"goal #{req.seq}: replan not published: {res.reason}")
        diag()
        rp.prepare_next()  # the solver the next segments need, built in the tick's idle time
