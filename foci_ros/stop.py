"""Stop trajectories: bring the robot to rest along the path it is following, within its limits.

When the way ahead is blocked (a live obstacle, a newer goal that cannot be planned), an empty
Path would be an abrupt stop. Instead the robot keeps to the executing trajectory's path - the
poses it was going to take anyway, yaw included - and only its *timing* changes: the progress
rate ``ds/dt`` falls from the trajectory's time scale ``m`` to zero.

Time law: with ``x = s - s_t`` the progress past the switch point ``s_t`` and ``L`` the progress
it takes to stop, ``(ds/dt)^2 = m^2 (1 - x / L)`` (a constant progress deceleration
``d2s/dt2 = -m^2 / (2 L)``). Then ``t(x) = (2 L / m) (1 - sqrt(1 - x / L))``, the robot is at
rest after ``T = 2 L / m`` seconds, and at the switch its velocity is exactly the executing
trajectory's (its acceleration gains the tangential braking term). Velocities are never above
the executing trajectory's at the same pose (``ds/dt <= m``), so the velocity and yaw-rate limits
hold wherever they held; ``L`` is the smallest progress (bisection) for which the acceleration
and yaw-acceleration limits hold on a dense sampling, so the robot stops as early as its limits
allow. With ``before_progress`` (an obstacle's progress minus a margin) the caller learns
whether that stop comes before it.

ROS-free, numpy only. Poses are map frame ``[x, y, z, yaw]`` (metres, rad); times seconds on
the caller's clock.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import spline
from .config import LimitsConfig
from .geometry import position_dims

__all__ = ["StopResult", "stop_along"]

#: progress samples per spline segment for the limit check
_SAMPLES_PER_SEGMENT = 64


@dataclass
class StopResult:
    """A trajectory from the switch time to rest along the executing path.

    Attributes:
        poses: (P, 5) rows ``[t, x, y, z, yaw]``, ``t`` seconds from the switch time (0 .. T),
            map frame, at ``rate_hz`` and always including t = T.
        t_switch: the switch time (caller's clock, seconds): ``poses[:, 0] + t_switch`` are
            absolute times.
        stop_time_s: T, seconds from the switch to rest.
        stop_progress: spline progress at rest (``start_progress`` .. ``H - 3``).
        stop_distance_m: path length from the switch to rest, metres (position dimensions).
        stops_before: True when the stop is at or before ``before_progress`` (True without one).
        limits_ok: acceleration and yaw-acceleration limits hold on the dense samples (exactly,
            no slack); velocity limits hold wherever the executing trajectory's held.
        max_speed_mps, max_accel_mps2, max_yaw_rate_rps, max_yaw_accel_rps2: over the samples.
        message: what was done, in one line.
    """
    poses: np.ndarray
    t_switch: float
    stop_time_s: float
    stop_progress: float
    stop_distance_m: float
    stops_before: bool
    limits_ok: bool
    max_speed_mps: float
    max_accel_mps2: float
    max_yaw_rate_rps: float
    max_yaw_accel_rps2: float
    message: str


def _profile(control: np.ndarray, m: float, s_t: float, length: float, dims: list[int],
             n: int) -> dict[str, np.ndarray]:
    """Velocity / acceleration (n, 4) along ``[s_t, s_t + length]`` for stopping progress
    ``length`` (the time law of the module docstring)."""
    x = np.linspace(0.0, length, n)
    s = s_t + x
    d1 = spline.evaluate(control, s, 1)
    d2 = spline.evaluate(control, s, 2)
    u = m * m * np.clip(1.0 - x / length, 0.0, 1.0)        # (ds/dt)^2
    sdd = -m * m / (2.0 * length)                            # d2s/dt2
    vel = d1 * np.sqrt(u)[:, None]
    acc = d2 * u[:, None] + d1 * sdd
    return {"s": s, "vel": vel, "acc": acc,
            "speed": np.linalg.norm(vel[:, dims], axis=1), "accel": np.linalg.norm(acc[:, dims], axis=1)}


def _within(p: dict[str, np.ndarray], lim: LimitsConfig) -> bool:
    return bool(p["accel"].max() <= lim.max_acceleration and np.abs(p["acc"][:, 3]).max() <= lim.max_yaw_acceleration)


def stop_along(control: np.ndarray, time_scale: float, start_progress: float, t0: float, t: float,
               limits: LimitsConfig, *, legged: bool = True, before_progress: float | None = None,
               rate_hz: float = 20.0) -> StopResult:
    """Bring a robot following a trajectory to rest along its path, as early as its limits allow.

    Args:
        control: (H, 4) control points of the executing uniform cubic B-spline, map frame.
        time_scale: its m = ds/dt, 1/s.
        start_progress: its progress s0 at ``t0``.
        t0: its start time, seconds (caller's clock).
        t: the switch time (the stop trajectory starts there, continuous in pose and velocity).
        limits: the robot's dynamic limits (acceleration and yaw acceleration are enforced).
        legged: position dimensions x, y (True) or x, y, z.
        before_progress: progress the robot should be at rest by (an obstacle's progress minus a
            margin); only reported (``stops_before``), the stop is as early as the limits allow.
        rate_hz: pose sampling rate.
    """
    control = np.asarray(control, dtype=np.float64)
    n_control = control.shape[0]
    s_end = float(n_control - 3)
    m = float(time_scale)
    dims = position_dims(legged)
    s_t = float(np.clip(start_progress + (t - t0) * m, start_progress, s_end))
    here = spline.evaluate(control, np.array([s_t]), 0)[0]

    def at_rest(msg: str) -> StopResult:
        return StopResult(np.r_[0.0, here][None], t, 0.0, s_t, 0.0,
                          before_progress is None or s_t <= before_progress, True, 0.0, 0.0, 0.0, 0.0, msg)

    speed0 = float(np.linalg.norm(spline.evaluate(control, np.array([s_t]), 1)[0, dims]) * m)
    yaw_rate0 = float(abs(spline.evaluate(control, np.array([s_t]), 1)[0, 3]) * m)
    if s_t >= s_end - 1e-9 or (speed0 < 1e-6 and yaw_rate0 < 1e-6 and s_end - s_t < 1e-6):
        return at_rest("at rest at the end of the trajectory")

    remaining = s_end - s_t
    n = max(16, int(math.ceil(_SAMPLES_PER_SEGMENT * remaining)))
    # the whole remaining path: the executing trajectory ends at rest, so the longest stop is
    # at most its end (checked with the same time law for uniformity)
    lo, hi = 0.0, remaining
    if not _within(_profile(control, m, s_t, hi, dims, n), limits):
        # braking over the whole remainder still breaks a limit (the executing trajectory is at
        # the limit here): the executing trajectory itself is the gentlest stop
        length = hi
        follow = True
    else:
        follow = False
        for _ in range(40):  # bisection on the stopping progress: the earliest feasible stop
            mid = 0.5 * (lo + hi)
            if mid > 1e-9 and _within(_profile(control, m, s_t, mid, dims, max(16, int(_SAMPLES_PER_SEGMENT * mid) + 16)), limits):
                hi = mid
            else:
                lo = mid
            if hi - lo < 1e-4:
                break
        length = hi
    if follow:  # keep the executing timing to its end (it ends at rest)
        duration = remaining / m
        k = max(int(math.ceil(duration * rate_hz)) + 1, 2)
        tau = np.linspace(0.0, duration, k)
        s = s_t + tau * m
        prof_vel = spline.evaluate(control, s, 1) * m
        prof_acc = spline.evaluate(control, s, 2) * m * m
        dense = {"speed": np.linalg.norm(prof_vel[:, dims], axis=1),
                 "accel": np.linalg.norm(prof_acc[:, dims], axis=1), "vel": prof_vel, "acc": prof_acc}
        msg = ("following the executing trajectory to its end (braking earlier breaks a limit"
               + ("" if _within(dense, limits) else "; the executing trajectory itself is at the limit here") + ")")
    else:
        duration = 2.0 * length / m
        k = max(int(math.ceil(duration * rate_hz)) + 1, 2)
        tau = np.linspace(0.0, duration, k)
        s = s_t + length * (1.0 - (1.0 - np.clip(m * tau / (2.0 * length), 0.0, 1.0)) ** 2)
        dense = _profile(control, m, s_t, length, dims, max(16, int(_SAMPLES_PER_SEGMENT * length) + 16))
        msg = f"braking to rest in {duration:.2f} s along the executing path"
    pose = spline.evaluate(control, s, 0)
    s_stop = float(s[-1])
    path_pts = spline.evaluate(control, np.linspace(s_t, s_stop, max(16, int(_SAMPLES_PER_SEGMENT * (s_stop - s_t)) + 2)), 0)
    dist = float(np.linalg.norm(np.diff(path_pts[:, dims], axis=0), axis=1).sum())
    stops_before = before_progress is None or s_stop <= before_progress + 1e-9
    if not stops_before:
        msg += f"; rest only at progress {s_stop:.3f}, past {before_progress:.3f}"
    return StopResult(np.c_[tau, pose], t, float(duration), s_stop, dist, stops_before,
                      _within(dense, limits),
                      float(dense["speed"].max()), float(dense["accel"].max()),
                      float(np.abs(dense["vel"][:, 3]).max()), float(np.abs(dense["acc"][:, 3]).max()), msg)
