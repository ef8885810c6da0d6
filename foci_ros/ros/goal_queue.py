"""Goal arbitration for the planner node: the newest goal wins, every goal is answered once.

ROS-free bookkeeping (no rclpy): at most one request is *queued* (received, not started) and one
*running* (being planned by the worker thread). A new request replaces the queued one (which
the caller answers CANCELED) and marks the running one preempted; the worker then drops that
result. :class:`GoalRequest` records whether its answer went out, so each goal gets exactly one
:class:`Outcome`, whoever decides it first (worker, cancel, deactivate, shutdown).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np


@dataclass
class Outcome:
    """The one answer to one goal.

    ``code`` is a :class:`foci_ros.result_codes.ResultCode` and ``code_value`` its number;
    ``path`` the published ``nav_msgs/Path`` (empty on failure; None when nothing was
    published); ``result`` the PlanResult when the planner ran; ``time_s`` seconds from receipt
    to the decision.
    """
    seq: int
    code: Any
    code_value: int
    message: str
    path: Any = None
    result: Any = None
    time_s: float = 0.0


@dataclass
class GoalRequest:
    """One goal as received.

    ``goal`` / ``start``: (4,) float64 [x, y, z, yaw], metres / rad, map frame (``start`` None:
    the robot's current start). ``seq`` is 0 for goals answered before they became a planning
    request (rejected). ``received`` is ``time.monotonic()`` at receipt; ``stamp`` the goal
    header's "sec.nanosec", echoed in the answer; ``source`` the topic or action it came from;
    ``done`` the completion hook (the action's), called once with the :class:`Outcome`.
    """
    seq: int
    goal: np.ndarray | None
    received: float
    stamp: str
    source: str
    start: np.ndarray | None = None
    done: Callable[[Outcome], None] | None = None
    cancel_reason: str = ""  # set when preempted / canceled while running
    answered: bool = field(default=False, repr=False)


class GoalQueue:
    """Newest-wins hand-over of goals from ROS callbacks to one worker thread (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self.queued: GoalRequest | None = None
        self.running: GoalRequest | None = None
        self.seq = 0  # sequence number of the newest planning request
        self.stopped = False
        #: incremented by :meth:`restart`: a worker of an older generation gets no more requests
        #: (a worker still busy in an uninterruptible step when its node was cleaned up)
        self.generation = 0

    def push(self, goal: np.ndarray, received: float, stamp: str, source: str, *,
             start: np.ndarray | None = None, done=None) -> tuple[GoalRequest, GoalRequest | None,
                                                                  GoalRequest | None]:
        """Queue a new request (next seq); returns ``(request, dropped queued, running)``.

        The dropped request must be answered by the caller; the running one is marked preempted
        (its ``cancel_reason`` set) and the caller stops its solve.
        """
        with self._wake:
            self.seq += 1
            req = GoalRequest(self.seq, goal, received, stamp, source, start=start, done=done)
            dropped, self.queued = self.queued, req
            running = self.running
            if running is not None and not running.cancel_reason:
                running.cancel_reason = f"preempted by a newer goal on {source} (#{req.seq})"
            self._wake.notify()
        return req, dropped, running

    def take(self, generation: int | None = None) -> GoalRequest | None:
        """Block until a request is queued and make it the running one; None once stopped, or
        once ``generation`` (the worker's, from :meth:`restart`) is no longer the current one."""
        def retired() -> bool:
            return self.stopped or (generation is not None and generation != self.generation)

        with self._wake:
            while self.queued is None and not retired():
                self._wake.wait()
            if retired():
                return None
            self.running, self.queued = self.queued, None
            return self.running

    def finished(self, req: GoalRequest) -> None:
        """The worker is done with ``req`` (answered)."""
        with self._lock:
            if self.running is req:
                self.running = None

    def cancel(self, seq: int, reason: str) -> tuple[str, GoalRequest | None]:
        """Cancel request ``seq``: ``("queued", req)`` (caller answers it), ``("running", req)``
        (marked; caller stops the solve) or ``("", None)`` when it is already decided."""
        with self._lock:
            if self.queued is not None and self.queued.seq == seq:
                req, self.queued = self.queued, None
                return "queued", req
            if self.running is not None and self.running.seq == seq:
                if not self.running.cancel_reason:
                    self.running.cancel_reason = reason
                return "running", self.running
            return "", None

    def cancel_all(self, reason: str) -> tuple[GoalRequest | None, GoalRequest | None]:
        """Drop the queued request and mark the running one; returns ``(queued, running)``."""
        with self._lock:
            queued, self.queued = self.queued, None
            running = self.running
            if running is not None and not running.cancel_reason:
                running.cancel_reason = reason
            return queued, running

    def cancel_reason(self, req: GoalRequest) -> str:
        """Why ``req`` was preempted or canceled ("" when it was not)."""
        with self._lock:
            return req.cancel_reason

    def cancel_check(self, req: GoalRequest) -> Callable[[], bool]:
        """The cancel check of ``req``'s solves: true once it is preempted or canceled (push,
        :meth:`cancel`, :meth:`cancel_all`) or the queue is stopped. Each request has its own,
        so a cancel meant for one goal never stops the solve of the next."""
        return lambda: bool(self.cancel_reason(req)) or self.stopped

    def claim_answer(self, req: GoalRequest) -> bool:
        """True exactly once per request: the caller then sends its one answer."""
        with self._lock:
            if req.answered:
                return False
            req.answered = True
            return True

    def stop(self) -> None:
        """Wake the worker and make :meth:`take` return None."""
        with self._wake:
            self.stopped = True
            self._wake.notify_all()

    def restart(self) -> int:
        """Accept requests again after :meth:`stop` (lifecycle configure after cleanup); returns
        the new generation, the one the new worker passes to :meth:`take`."""
        with self._wake:
            self.stopped = False
            self.generation += 1
            self._wake.notify_all()
            return self.generation
