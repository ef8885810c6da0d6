"""The robot's own state (REP 105): odometry, the map -> odom correction, and the start of a plan.

ROS-free (numpy only); :mod:`foci_ros.ros.robot_state` feeds it from messages.

Frames (REP 105): ``map`` (the splat), ``odom`` (the robot's state estimator: continuous, drifts),
``base`` (the robot). ``T_a_b`` is a (4, 4) float64 transform taking coordinates in ``b`` to ``a``
(the pose of ``b`` in ``a``). Twists are body-frame (``base``) ``[vx, vy, vz, wx, wy, wz]``
(m/s, rad/s), as ``nav_msgs/Odometry.twist`` carries them (in ``child_frame_id``).

:class:`RobotState` answers :meth:`RobotState.state_at`: where the robot is in the map at time
``t`` (seconds, the node's clock) and how fast it moves, from

* ``odometry+localization``: ``T_map_odom`` (the correction, from the last accepted LiDAR scan)
  composed with the odometry at ``t`` (interpolated in its history, or extrapolated from the
  newest sample with its twist);
* ``odometry+initialpose``: the same with the correction from an operator's pose estimate;
* ``odometry``: with ``start_source = "odometry"`` and no correction: odom taken as map;
* ``localization``: no odometry; the last localized pose, extrapolated with the velocity between
  the last two localized poses;
* ``initialpose``: no odometry, no localization: the operator's pose, standing;
* ``fixed``: ``start_source = "fixed"``: the configured start pose, standing.

A localization estimate expires ``max_age`` seconds after its scan; a scene change
(:meth:`RobotState.invalidate`) drops the correction and the poses (odometry is the robot's and
stays). Without a usable source, :meth:`RobotState.state_at` raises :class:`NoStateError` with the
reason.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .geometry import (integrate_twist, interpolate_pose, matrix_to_xyzyaw, rigid_inverse,
                       twist_to_map_velocity, wrap_angle, xyzyaw_to_matrix)

__all__ = ["NoStateError", "OdometrySample", "RobotState", "START_SOURCES"]

#: accepted values of ``start_source``
START_SOURCES = ("auto", "odometry", "fixed")


class NoStateError(RuntimeError):
    """No usable robot state; the message says why (no odometry and no localization, expired,
    invalidated by a scene change, ...)."""


# ----------------------------------------------------------------------------- pose checks
def _check_pose(T: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(T, dtype=np.float64)
    if a.shape == (4,):
        a = xyzyaw_to_matrix(a)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: expected a finite (4, 4) transform or [x, y, z, yaw]")
    if not np.allclose(a[:3, :3] @ a[:3, :3].T, np.eye(3), atol=1e-4) or not np.allclose(a[3], [0, 0, 0, 1]):
        raise ValueError(f"{what}: not a rigid transform")
    return a


# ----------------------------------------------------------------------------- state
@dataclass(frozen=True)
class OdometrySample:
    """One odometry message: ``T_odom_base`` (4, 4) at ``stamp`` (seconds) with its body twist
    (6,) ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s, base frame)."""
    stamp: float
    pose: np.ndarray
    twist: np.ndarray


@dataclass(frozen=True)
class _Stamped:
    stamp: float
    pose: np.ndarray     # (4, 4)
    source: str


class RobotState:
    """Odometry history, the ``map -> odom`` correction and the localized / operator poses.

    Args:
        max_age: a localization estimate (correction or pose) expires this many seconds after its
            scan (``localization.max_age``).
        odom_timeout: odometry older than this (newest sample vs the query time) is not used, s.
        start_source: ``"auto"`` (odometry with a correction, else localization, else the
            operator's pose, else :class:`NoStateError`), ``"odometry"`` (as auto, but odometry
            without a correction is taken as map-frame), ``"fixed"`` (always ``fixed_start``).
        fixed_start: (4,) ``[x, y, z, yaw]`` map frame, for ``start_source = "fixed"``.
        history_s: seconds of odometry kept for lookups at past stamps (scan times).

    Not thread-safe by itself: the ROS wrapper serialises calls.
    """

    def __init__(self, max_age: float = 5.0, odom_timeout: float = 1.0, start_source: str = "auto",
                 fixed_start: Sequence[float] | None = None, history_s: float = 10.0) -> None:
        if start_source not in START_SOURCES:
            raise ValueError(f"start_source must be one of {START_SOURCES}, got {start_source!r}")
        if not (max_age > 0 and odom_timeout > 0 and history_s > 0):
            raise ValueError("max_age, odom_timeout and history_s must be > 0")
        self.max_age = float(max_age)
        self.odom_timeout = float(odom_timeout)
        self.start_source = start_source
        self.fixed_start = (np.asarray(fixed_start, dtype=np.float64).reshape(4) if fixed_start is not None
                            else np.zeros(4))
        self.history_s = float(history_s)
        self._odom: list[OdometrySample] = []
        self._correction: _Stamped | None = None       # T_map_odom
        self._localized: list[_Stamped] = []            # last two T_map_base from scans (no odometry)
        self._manual: _Stamped | None = None            # operator pose without odometry
        self._invalid_reason = ""

    # ---------------------------------------------------------------- inputs
    def add_odometry(self, stamp: float, T_odom_base: np.ndarray, twist: Sequence[float] | np.ndarray) -> None:
        """Record one odometry sample. Out-of-order samples are inserted in place; samples older
        than ``history_s`` before the newest are dropped. Raises ValueError on bad input."""
        T = _check_pose(T_odom_base, "odometry pose")
        tw = np.asarray(twist, dtype=np.float64).reshape(-1)
        if tw.shape != (6,) or not np.all(np.isfinite(tw)) or not math.isfinite(stamp):
            raise ValueError("odometry twist must be 6 finite numbers and the stamp finite")
        s = OdometrySample(float(stamp), T, tw)
        stamps = [o.stamp for o in self._odom]
        i = bisect.bisect_right(stamps, s.stamp)
        if i > 0 and stamps[i - 1] == s.stamp:
            self._odom[i - 1] = s
        else:
            self._odom.insert(i, s)
        newest = self._odom[-1].stamp
        while self._odom and self._odom[0].stamp < newest - self.history_s:
            self._odom.pop(0)

    @property
    def has_odometry(self) -> bool:
        """Whether any odometry sample was received."""
        return bool(self._odom)

    def odometry_at(self, t: float, now: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(T_odom_base (4, 4), body twist (6,))`` at time ``t``.

        Inside the history: interpolated between the two samples around ``t`` (twist of the
        earlier). After the newest sample: extrapolated with its twist, if the newest is at most
        ``odom_timeout`` old at ``now`` (default ``t``; the query may lie in the future, e.g. the
        time a plan will be published). Before the oldest: extrapolated back from it (within
        ``odom_timeout``). Raises :class:`NoStateError` otherwise.
        """
        if not self._odom:
            raise NoStateError("no odometry received on 'odom'")
        stamps = [o.stamp for o in self._odom]
        i = bisect.bisect_right(stamps, t)
        if i == len(stamps):
            last = self._odom[-1]
            age = (t if now is None else now) - last.stamp
            if age > self.odom_timeout:
                raise NoStateError(f"odometry is {age:.2f} s old (> node.odom_timeout {self.odom_timeout} s)")
            return integrate_twist(last.pose, last.twist, t - last.stamp), last.twist.copy()
        if i == 0:
            first = self._odom[0]
            if first.stamp - t > self.odom_timeout:
                raise NoStateError(f"no odometry as old as t = {t:.3f} s (oldest {first.stamp:.3f} s)")
            return integrate_twist(first.pose, first.twist, t - first.stamp), first.twist.copy()
        a, b = self._odom[i - 1], self._odom[i]
        s = (t - a.stamp) / (b.stamp - a.stamp)
        return interpolate_pose(a.pose, b.pose, s), a.twist.copy()

    def set_correction(self, stamp: float, T_map_odom: np.ndarray, source: str = "localization") -> None:
        """A new ``T_map_odom`` at ``stamp`` (``source``: ``"localization"`` -- expires after
        ``max_age`` -- or ``"initialpose"``). Supersedes an operator pose without odometry; clears a
        previous invalidation."""
        self._correction = _Stamped(float(stamp), _check_pose(T_map_odom, "map->odom"), source)
        self._manual = None
        self._invalid_reason = ""

    def set_localized(self, stamp: float, T_map_base: np.ndarray) -> None:
        """A localized map pose at ``stamp`` without robot odometry (the localizer's own
        prediction); the last two give the velocity used for extrapolation. Supersedes an operator
        pose (it does not come back when this estimate expires)."""
        s = _Stamped(float(stamp), _check_pose(T_map_base, "localized pose"), "localization")
        self._localized = [p for p in self._localized if p.stamp < s.stamp][-1:] + [s]
        self._manual = None
        self._invalid_reason = ""

    def set_operator_pose(self, stamp: float, T_map_base: np.ndarray) -> None:
        """An operator's pose estimate (``initialpose``) at ``stamp``. With odometry it becomes
        the correction (``T_map_base @ inv(T_odom_base(stamp))``); without, the start pose."""
        T = _check_pose(T_map_base, "initialpose")
        self._localized = []
        try:
            odom, _ = self.odometry_at(stamp)
        except NoStateError:
            self._manual = _Stamped(float(stamp), T, "initialpose")
            self._correction = None
        else:
            self._manual = None
            self._correction = _Stamped(float(stamp), T @ rigid_inverse(odom), "initialpose")
        self._invalid_reason = ""

    def invalidate(self, reason: str) -> None:
        """Drop the correction, the localized and the operator's pose (e.g. the scene changed);
        odometry stays. Later :meth:`state_at` calls say ``reason`` until a new estimate."""
        self._correction = None
        self._localized = []
        self._manual = None
        self._invalid_reason = reason

    # ---------------------------------------------------------------- queries
    @property
    def correction(self) -> tuple[float, np.ndarray, str] | None:
        """``(stamp, T_map_odom (4, 4), source)`` or None."""
        c = self._correction
        return None if c is None else (c.stamp, c.pose.copy(), c.source)

    def map_from_odom(self, now: float) -> np.ndarray:
        """``T_map_odom`` (4, 4) valid at ``now`` (seconds): the correction (a localization one
        expires after ``max_age``); with ``start_source = "odometry"`` and none, the identity
        (odom taken as map, as for the plan's start). Raises :class:`NoStateError` otherwise."""
        corr = self._correction
        if corr is not None and not (corr.source == "localization" and now - corr.stamp > self.max_age):
            return corr.pose.copy()
        if self.start_source == "odometry":
            return np.eye(4)
        if corr is not None:
            raise NoStateError(f"the map->odom correction is {now - corr.stamp:.1f} s old "
                               f"(> localization.max_age {self.max_age} s)")
        raise NoStateError(self._invalid_reason or "no map->odom correction yet (no accepted scan, no initialpose)")

    def estimate_age(self, t: float) -> float | None:
        """Seconds since the newest localization / operator estimate at ``t`` (None: none)."""
        stamps = [p.stamp for p in self._localized]
        for x in (self._correction, self._manual):
            if x is not None:
                stamps.append(x.stamp)
        return (t - max(stamps)) if stamps else None

    def state_at(self, t: float, now: float | None = None) -> tuple[np.ndarray, np.ndarray, str]:
        """Where the robot is at time ``t`` and how it moves.

        Args:
            t: seconds on the node's clock (e.g. the time the plan will be published).
            now: the current time, seconds, for the staleness checks (odometry timeout,
                ``max_age``); default ``t``. Extrapolation always runs to ``t``.

        Returns:
            ``(pose (4,) [x, y, z, yaw] map frame (metres, rad), velocity (4,) [vx, vy, vz,
            yaw_rate] map frame (m/s, rad/s), source)``; ``source`` is one of the names in the
            module docstring.

        Raises:
            NoStateError: no usable source, with the reason.
        """
        if self.start_source == "fixed":
            return self.fixed_start.copy(), np.zeros(4), "fixed"
        odom_err = ""
        now = t if now is None else float(now)
        corr = self._correction
        if corr is not None and corr.source == "localization" and now - corr.stamp > self.max_age:
            expired = (f"the localization estimate is {now - corr.stamp:.1f} s old "
                       f"(> localization.max_age {self.max_age} s)")
            corr = None
        else:
            expired = ""
        if self._odom:
            try:
                T_odom_base, twist = self.odometry_at(t, now)
            except NoStateError as exc:
                odom_err = str(exc)
            else:
                if corr is not None:
                    T = corr.pose @ T_odom_base
                    return matrix_to_xyzyaw(T), twist_to_map_velocity(T, twist), f"odometry+{corr.source}"
                if self.start_source == "odometry":
                    return (matrix_to_xyzyaw(T_odom_base), twist_to_map_velocity(T_odom_base, twist),
                            "odometry")
        if self._localized:
            last = self._localized[-1]
            age = t - last.stamp
            if now - last.stamp <= self.max_age:
                vel = np.zeros(4)
                pose = matrix_to_xyzyaw(last.pose)
                if len(self._localized) == 2:
                    prev = self._localized[0]
                    dt = last.stamp - prev.stamp
                    if 0 < dt <= self.max_age:
                        p0 = matrix_to_xyzyaw(prev.pose)
                        vel = (pose - p0) / dt
                        vel[3] = wrap_angle(pose[3] - p0[3]) / dt
                pose = pose + vel * age
                pose[3] = wrap_angle(pose[3])
                return pose, vel, "localization"
            expired = expired or (f"the localization estimate is {now - last.stamp:.1f} s old "
                                  f"(> localization.max_age {self.max_age} s)")
        if self._manual is not None:
            return matrix_to_xyzyaw(self._manual.pose), np.zeros(4), "initialpose"
        reasons = [r for r in (self._invalid_reason, expired, odom_err) if r]
        if not reasons:
            reasons = ["no odometry on 'odom' and no localization (no accepted scan, no initialpose)"
                       if not self._odom else
                       "odometry but no map->odom correction yet (no accepted scan, no initialpose)"]
        raise NoStateError("no robot state: " + "; ".join(reasons))
