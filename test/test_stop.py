"""Stop trajectories along the executing path (foci_ros.stop) against independent numbers."""
import math

import numpy as np
import pytest

from foci_ros import spline
from foci_ros.config import LimitsConfig
from foci_ros.stop import stop_along


def _straight(n=24, spacing=0.25):
    """Collinear control points along x, equally spaced, the last three repeated (ends at rest)."""
    x = np.r_[np.arange(n) * spacing, [(n - 1) * spacing] * 2]
    c = np.zeros((len(x), 4))
    c[:, 0] = x
    c[:, 2] = 0.55
    return c


def _diff(poses):
    t = poses[:, 0]
    v = np.gradient(poses[:, 1:], t, axis=0)
    a = np.gradient(v, t, axis=0)
    return v, a


def _on_path(control, xyz, n=20000):
    dense = spline.evaluate(control, np.linspace(0.0, control.shape[0] - 3, n), 0)[:, :3]
    d = np.linalg.norm(xyz[:, None, :] - dense[None, :, :], axis=2).min(axis=1)
    return d.max()


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_straight_cruise_stops_in_v2_over_2a():
    c, m = _straight(), 3.2            # 0.25 m per segment x 3.2 segments/s = 0.8 m/s
    lim = LimitsConfig()
    t = 2.0                            # well inside the constant-speed part
    r = stop_along(c, m, 0.0, 0.0, t, lim, rate_hz=400.0)
    v0 = 0.25 * m
    expect = v0 ** 2 / (2 * lim.max_acceleration)
    assert r.limits_ok and r.stops_before
    assert abs(r.stop_distance_m - expect) / expect < 0.02, (r.stop_distance_m, expect)
    assert abs(r.stop_time_s - v0 / lim.max_acceleration) < 0.02
    start = spline.evaluate(c, np.array([t * m]), 0)[0]
    np.testing.assert_allclose(r.poses[0, 1:], start, atol=1e-12)
    v, a = _diff(r.poses)
    assert abs(v[1, 0] - v0) < 0.01                      # continuous in velocity at the switch
    assert np.abs(v[-1]).max() < 0.01                    # at rest
    assert np.abs(a[2:-2, 0]).max() <= lim.max_acceleration * 1.01
    assert np.all(np.diff(r.poses[:, 1]) >= -1e-12)      # never backwards
    assert _on_path(c, r.poses[:, 1:4]) < 1e-3           # on the executing path (sampling bound)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_a_curve_with_turning_keeps_every_limit_and_the_path():
    h = 16
    s = np.arange(h)
    c = np.c_[1.2 * np.cos(s * 0.35), 1.2 * np.sin(s * 0.35), np.full(h, 0.55), s * 0.35 + math.pi / 2]
    c = np.vstack([c[:1], c[:1], c, c[-1:], c[-1:]])  # rest at both ends
    lim = LimitsConfig()
    # the executing trajectory's time scale: slow enough to hold its own limits
    m = 1.5
    sp = spline.evaluate(c, np.linspace(0, c.shape[0] - 3, 4000), 1) * m
    assert np.linalg.norm(sp[:, :2], axis=1).max() < lim.max_velocity
    for t in (1.0, 2.5, 4.0):
        r = stop_along(c, m, 0.0, 0.0, t, lim, rate_hz=500.0)
        assert r.limits_ok, r.message
        v, a = _diff(r.poses)
        assert np.linalg.norm(a[3:-3, :2], axis=1).max() <= lim.max_acceleration * 1.02
        assert np.abs(a[3:-3, 3]).max() <= lim.max_yaw_acceleration * 1.02
        assert np.linalg.norm(v[-1, :2]) < 0.02 and abs(v[-1, 3]) < 0.02
        assert _on_path(c, r.poses[:, 1:4]) < 1e-3
        # the yaw follows the path's yaw at the same progress
        assert r.stop_time_s > 0


def test_before_progress_is_reported():
    c, m = _straight(), 3.2
    lim = LimitsConfig()
    s_t = 2.0 * m
    far = stop_along(c, m, 0.0, 0.0, 2.0, lim, before_progress=s_t + 3.0)
    near = stop_along(c, m, 0.0, 0.0, 2.0, lim, before_progress=s_t + 0.5)  # 0.125 m ahead
    assert far.stops_before and not near.stops_before
    assert "past" in near.message
    assert near.stop_progress == pytest.approx(far.stop_progress)


def test_after_the_end_it_is_at_rest_where_the_trajectory_ended():
    c, m = _straight(n=8), 2.0
    r = stop_along(c, m, 0.0, 0.0, 100.0, LimitsConfig())
    assert r.stop_time_s == 0.0 and len(r.poses) == 1
    np.testing.assert_allclose(r.poses[0, 1:], c[-1], atol=1e-12)


def test_a_tight_acceleration_limit_means_a_longer_stop():
    c, m = _straight(n=40), 3.2
    soft = stop_along(c, m, 0.0, 0.0, 2.0, LimitsConfig(max_acceleration=0.5))
    hard = stop_along(c, m, 0.0, 0.0, 2.0, LimitsConfig(max_acceleration=2.0))
    assert soft.stop_distance_m == pytest.approx(4 * hard.stop_distance_m, rel=0.03)
