"""The node's record of the executing trajectory (ROS-free): stop, continuation, idle."""
import math

import numpy as np
import pytest

from foci_ros import spline
from foci_ros.config import LimitsConfig
from foci_ros.ros.execution import Execution


def _straight(length=4.0, n=12):
    """Control points of a rest-to-rest straight line along +x (three repeated at each end)."""
    x = np.r_[np.zeros(3), np.linspace(0.0, length, n - 6), np.full(3, length)]
    return np.c_[x, np.zeros(n), np.full(n, 0.55), np.zeros(n)]


def test_idle_stop_and_stopping():
    ex = Execution()
    lim = LimitsConfig()
    assert ex.stop(0.0, lim, legged=True) == ("idle", None)      # nothing published yet
    q = _straight()
    ex.record_plan(q, 8.0, 0.0, 100.0)
    cur = ex.current()
    assert cur.t0 == 100.0 and cur.end_time == 108.0 and cur.time_scale == pytest.approx(9 / 8)
    what, res = ex.stop(104.0, lim, legged=True)                  # mid-way, at speed
    assert what == "stop" and res.stop_time_s > 0 and res.limits_ok
    here = spline.evaluate(q, np.array([cur.time_scale * 4.0]), 0)[0]
    np.testing.assert_allclose(res.poses[0, 1:], here, atol=1e-9)  # it starts where the robot is
    assert np.all(np.diff(res.poses[:, 1]) >= -1e-12)               # along the path, no reversing
    assert ex.current().kind == "stop" and ex.current().end_time == pytest.approx(104.0 + res.stop_time_s)
    assert ex.stop(104.1, lim, legged=True) == ("stopping", None)   # the stop stays
    assert ex.stop(104.0 + res.stop_time_s + 0.01, lim, legged=True) == ("idle", None)
    ex.record_plan(q, 8.0, 0.0, 200.0)
    assert ex.stop(300.0, lim, legged=True) == ("idle", None)       # it has ended
    ex.clear()
    assert ex.current() is None


def test_continuation_follows_the_plan_while_the_robot_does():
    ex = Execution()
    q = _straight()
    ex.record_plan(q, 8.0, 0.0, 100.0)
    cur = ex.current()
    now, t_start = 103.0, 103.7
    on_path, _ = cur.state(now)
    got = ex.continuation(t_start, now, on_path + np.array([0.05, -0.03, 0.0, 0.02]), 0.25)
    assert got is not None
    pose, vel = got
    s = np.array([cur.time_scale * 3.7])
    np.testing.assert_allclose(pose, spline.evaluate(q, s, 0)[0], atol=1e-12)
    np.testing.assert_allclose(vel, spline.evaluate(q, s, 1)[0] * cur.time_scale, atol=1e-12)
    assert vel[0] > 0.3
    # the robot is elsewhere (pushed off, or another plan's robot): measured, not continued
    assert ex.continuation(t_start, now, on_path + np.array([0.4, 0.0, 0.0, 0.0]), 0.25) is None
    assert ex.continuation(t_start, now, on_path + np.array([0.0, 0.0, 0.0, 0.5]), 0.25) is None
    # after the end: the end, at rest (not the odometry run on past it)
    end, end_vel = ex.continuation(109.0, 107.5, cur.state(107.5)[0], 0.25)
    np.testing.assert_allclose(end, spline.evaluate(q, np.array([q.shape[0] - 3.0]), 0)[0], atol=1e-9)
    assert np.abs(end_vel).max() < 1e-9
    # on a stop trajectory: no continuation
    ex.stop(103.0, LimitsConfig(), legged=True)
    assert ex.continuation(103.5, 103.2, on_path, 0.25) is None
    assert math.isfinite(cur.time_scale)
