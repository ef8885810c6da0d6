"""What the robot is executing: the last published trajectory, and how to bring it to rest.

ROS-free bookkeeping for the planner node (numpy and :mod:`foci_ros.stop` only). Every path the
node publishes on ``plan`` (a plan, a replan, a stop) is recorded here with its timing on the
node clock, so that

* a newer goal that fails after it preempted the running one brings the robot to rest along the
  path it is following (:meth:`Execution.stop`: the same poses, re-timed to decelerate within
  the limits; :func:`foci_ros.stop.stop_along`), instead of an empty Path that stops it at once;
* input refused before planning leaves it alone (the node never calls in here for those);
* a later live-obstacle check can ask what is executing (:meth:`Execution.current`).

Times are node-clock seconds; poses map frame ``[x, y, z, yaw]`` (metres, rad).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from .. import spline
from ..config import LimitsConfig
from ..geometry import wrap_angle
from ..stop import StopResult, stop_along

__all__ = ["ExecutingTrajectory", "Execution"]


@dataclass(frozen=True)
class ExecutingTrajectory:
    """A published trajectory.

    Attributes:
        control: (H, 4) control points of its uniform cubic B-spline, map frame (None for a stop
            trajectory, which is a re-timed piece of another one).
        time_scale: m = ds/dt, 1/s.
        start_progress: progress s0 at ``t0``.
        t0: node-clock seconds of its first pose (the Path's stamp).
        end_time: node-clock seconds at which it is at rest at its end.
        kind: ``"plan"`` (a plan or replan) or ``"stop"``.
    """
    control: np.ndarray | None
    time_scale: float
    start_progress: float
    t0: float
    end_time: float
    kind: str = "plan"

    def moving_at(self, t: float) -> bool:
        """Whether the robot following it is still on its way at node-clock time ``t``."""
        return t < self.end_time

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``(pose (4,), velocity (4,))`` map frame (metres, rad; m/s, rad/s) of a plan at
        node-clock time ``t`` (clamped to its span); None for a stop trajectory."""
        if self.control is None:
            return None
        n = self.control.shape[0]
        s = np.array([float(np.clip(self.start_progress + (t - self.t0) * self.time_scale,
                                    self.start_progress, n - 3))])
        return (spline.evaluate(self.control, s, 0)[0],
                spline.evaluate(self.control, s, 1)[0] * self.time_scale)


class Execution:
    """The node's record of the executing trajectory (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._current: ExecutingTrajectory | None = None

    def current(self) -> ExecutingTrajectory | None:
        """The last published trajectory (None: nothing published since start or :meth:`clear`)."""
        with self._lock:
            return self._current

    def record_plan(self, control: np.ndarray, duration_s: float, start_progress: float, t0: float) -> None:
        """A plan or replan was published: ``control`` (H, 4) from progress ``start_progress`` at
        node-clock ``t0`` to its end ``duration_s`` seconds later."""
        control = np.asarray(control, dtype=np.float64)
        n = control.shape[0]
        if n < 4 or not duration_s > 0:
            return
        m = (n - 3 - float(start_progress)) / float(duration_s)
        with self._lock:
            self._current = ExecutingTrajectory(control.copy(), m, float(start_progress), float(t0),
                                                float(t0) + float(duration_s))

    def record_stop(self, t0: float, duration_s: float) -> None:
        """A stop trajectory (a re-timed piece of another one, no control points of its own) was
        published: the robot is coming to rest from node-clock ``t0`` for ``duration_s`` s."""
        with self._lock:
            self._current = ExecutingTrajectory(None, 0.0, 0.0, float(t0), float(t0) + max(float(duration_s), 0.0),
                                                kind="stop")

    def continuation(self, t_start: float, now: float, measured: np.ndarray,
                     max_drift: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The start of a new plan that takes over the executing one at ``t_start``: its state
        there, when the robot follows it (the measured pose (4,) at ``now`` within ``max_drift``
        metres and 0.2 rad of the plan's pose then); else None. A plan that ends before
        ``t_start`` gives its end, at rest.

        A robot tracking a plan is where the plan says, better than its odometry extrapolated
        over the planning time (a linear extrapolation leaves a curving path: near a doorway,
        into the jamb; and it runs on past a plan's end: a robot braking into its goal while a
        loaded machine plans for 2 s was extrapolated 1.3 m through the wall behind it)."""
        cur = self.current()
        if cur is None:
            return None
        here = cur.state(now)
        if here is None:
            return None
        d = float(np.linalg.norm(np.asarray(measured[:2]) - here[0][:2]))
        if d > max_drift or abs(float(wrap_angle(measured[3] - here[0][3]))) > 0.2:
            return None
        pose, vel = cur.state(t_start)
        pose = pose.copy()
        pose[3] = float(wrap_angle(pose[3]))
        return pose, vel

    def clear(self) -> None:
        """Nothing is executing any more (an empty Path was published, the scene was released)."""
        with self._lock:
            self._current = None

    def stop(self, t: float, limits: LimitsConfig, *, legged: bool) -> tuple[str, StopResult | None]:
        """Bring the robot to rest along the executing trajectory from node-clock time ``t``.

        Returns ``("stop", result)`` when a stop trajectory was computed (the caller publishes it
        stamped ``t``; it is recorded as executing), ``("stopping", None)`` when a stop is already
        executing (it stays), or ``("idle", None)`` when nothing is on its way (the caller
        publishes an empty Path).
        """
        with self._lock:
            cur = self._current
            if cur is None or not cur.moving_at(t):
                return "idle", None
            if cur.kind == "stop" or cur.control is None:
                return "stopping", None
            res = stop_along(cur.control, cur.time_scale, cur.start_progress, cur.t0, t, limits, legged=legged)
            self._current = ExecutingTrajectory(None, 0.0, 0.0, t, t + res.stop_time_s, kind="stop")
            return "stop", res
