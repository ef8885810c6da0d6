"""Tests of foci_ros.state: odometry extrapolation, transform composition, staleness, sources."""
from __future__ import annotations

import math

import numpy as np
import pytest

from foci_ros.geometry import matrix_to_xyzyaw, xyzyaw_to_matrix
from foci_ros.state import NoStateError, RobotState


def walking(rs: RobotState, t0: float, t1: float, v: float = 0.5, rate: float = 50.0, yaw: float = 0.0):
    """Odometry of a robot walking at v m/s along its x axis (yaw fixed), from x = 0 at t0."""
    for t in np.arange(t0, t1 + 1e-9, 1.0 / rate):
        rs.add_odometry(float(t), xyzyaw_to_matrix([v * (t - t0) * math.cos(yaw), v * (t - t0) * math.sin(yaw),
                                                  0.55, yaw]), [v, 0, 0, 0, 0, 0])


def test_odometry_extrapolated_over_the_planning_time():
    """The reference case: at 0.5 m/s the start 0.74 s later is 0.37 m ahead, moving at 0.5 m/s."""
    rs = RobotState(max_age=5.0, odom_timeout=1.0)
    walking(rs, 10.0, 12.0)
    T_map_odom = xyzyaw_to_matrix([3.0, -1.0, 0.0, math.pi / 2])
    rs.set_correction(11.9, T_map_odom)
    pose, vel, src = rs.state_at(12.74)
    assert src == "odometry+localization"
    expect = T_map_odom @ xyzyaw_to_matrix([0.5 * 2.74, 0, 0.55, 0])
    np.testing.assert_allclose(pose, matrix_to_xyzyaw(expect), atol=1e-9)
    np.testing.assert_allclose(vel, [0.0, 0.5, 0.0, 0.0], atol=1e-12)   # +x of odom is +y of map
    # inside the history: interpolated (a scan stamp between two samples)
    T, _ = rs.odometry_at(11.111)
    np.testing.assert_allclose(T[0, 3], 0.5 * 1.111, atol=1e-9)
    # odometry that stopped: refused after odom_timeout, with the reason
    with pytest.raises(NoStateError, match="odometry is 1.50 s old"):
        rs.state_at(13.5)
    # a query 1.5 s in the future of fresh odometry (a long planning time) is extrapolated
    pose, _, _ = rs.state_at(13.5, now=12.0)
    np.testing.assert_allclose(pose, matrix_to_xyzyaw(T_map_odom @ xyzyaw_to_matrix([0.5 * 3.5, 0, 0.55, 0])),
                               atol=1e-9)


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_localization_estimate_expires_and_scene_change_invalidates():
    rs = RobotState(max_age=2.0)
    walking(rs, 0.0, 10.0)
    rs.set_correction(8.0, np.eye(4))
    assert rs.state_at(9.5)[2] == "odometry+localization"
    assert rs.estimate_age(9.5) == pytest.approx(1.5)
    walking(rs, 10.0, 50.0)
    # the user's 42 s old pose: refused, saying how old
    with pytest.raises(NoStateError, match=r"42\.0 s old \(> localization.max_age 2.0 s\)"):
        rs.state_at(50.0)
    rs.set_correction(49.5, np.eye(4))
    assert rs.state_at(50.0)[2] == "odometry+localization"
    rs.invalidate("scene changed to 'pillars'")
    with pytest.raises(NoStateError, match="scene changed to 'pillars'"):
        rs.state_at(50.0)
    assert rs.has_odometry and rs.correction is None
    # an operator pose after the switch: with odometry it becomes the correction (never expires)
    rs.set_operator_pose(50.0, xyzyaw_to_matrix([1.0, 1.0, 0.55, 0.0]))
    stamp, T, source = rs.correction
    assert source == "initialpose"
    np.testing.assert_allclose(T @ rs.odometry_at(50.0)[0], xyzyaw_to_matrix([1.0, 1.0, 0.55, 0.0]), atol=1e-9)
    pose, vel, src = rs.state_at(50.0)
    assert src == "odometry+initialpose"
    np.testing.assert_allclose(pose, [1.0, 1.0, 0.55, 0.0], atol=1e-9)


def test_no_odometry_no_localization_says_so():
    rs = RobotState()
    with pytest.raises(NoStateError, match="no odometry on 'odom' and no localization"):
        rs.state_at(0.0)
    walking(rs, 0.0, 1.0)
    with pytest.raises(NoStateError, match="no map->odom correction"):
        rs.state_at(1.0)
    # start_source = odometry: the odometry frame is taken as the map frame
    rs.start_source = "odometry"
    pose, vel, src = rs.state_at(1.2)
    assert src == "odometry"
    np.testing.assert_allclose(pose, [0.6, 0.0, 0.55, 0.0], atol=1e-9)
    # start_source = fixed: always the configured pose, standing
    fixed = RobotState(start_source="fixed", fixed_start=[1, 2, 0.55, 0.3])
    pose, vel, src = fixed.state_at(123.0)
    assert src == "fixed" and np.allclose(pose, [1, 2, 0.55, 0.3]) and not vel.any()


def test_localization_without_odometry_extrapolates_and_expires():
    rs = RobotState(max_age=1.0)
    rs.set_localized(10.0, xyzyaw_to_matrix([0.0, 0.0, 0.55, 0.1]))
    rs.set_localized(10.2, xyzyaw_to_matrix([0.1, 0.0, 0.55, 0.12]))
    pose, vel, src = rs.state_at(10.5)
    assert src == "localization"
    np.testing.assert_allclose(vel, [0.5, 0.0, 0.0, 0.1], atol=1e-9)
    np.testing.assert_allclose(pose, [0.25, 0.0, 0.55, 0.15], atol=1e-9)
    with pytest.raises(NoStateError, match="s old"):
        rs.state_at(11.5)
    # an operator pose is superseded by localization: it does not come back on expiry
    rs.set_operator_pose(11.5, xyzyaw_to_matrix([5.0, 0.0, 0.55, 0.0]))
    rs.set_localized(11.6, xyzyaw_to_matrix([0.0, 0.0, 0.55, 0.0]))
    with pytest.raises(NoStateError, match="s old"):
        rs.state_at(13.0)
    # an operator pose without odometry: the start, standing, until a new estimate
    rs.set_operator_pose(11.5, xyzyaw_to_matrix([2.0, 0.0, 0.55, 0.0]))
    pose, vel, src = rs.state_at(100.0)
    assert src == "initialpose" and np.allclose(pose, [2.0, 0.0, 0.55, 0.0]) and not vel.any()


def test_bad_inputs_rejected():
    rs = RobotState()
    with pytest.raises(ValueError):
        rs.add_odometry(0.0, np.full((4, 4), np.nan), np.zeros(6))
    with pytest.raises(ValueError):
        rs.add_odometry(0.0, np.eye(4), np.zeros(5))
    with pytest.raises(ValueError):
        rs.set_correction(0.0, 2 * np.eye(4))
    with pytest.raises(ValueError):
        RobotState(start_source="anywhere")
    assert not rs.has_odometry
    # out-of-order odometry lands in place; history is bounded
    rs = RobotState(history_s=1.0)
    for t in (0.0, 0.4, 0.2, 3.0):
        rs.add_odometry(t, xyzyaw_to_matrix([t, 0, 0, 0]), np.zeros(6))
    with pytest.raises(NoStateError, match="no odometry as old"):
        rs.odometry_at(0.3)
    np.testing.assert_allclose(rs.odometry_at(3.0)[0][0, 3], 3.0)


def test_map_from_odom_for_goals_in_the_odom_frame():
    """The transform a goal in 'odom' goes through: the correction while valid, the identity when
    odometry is taken as map, else NoStateError saying why."""
    rs = RobotState(max_age=2.0, odom_timeout=1.0)
    with pytest.raises(NoStateError, match="no map->odom correction yet"):
        rs.map_from_odom(1.0)
    T = xyzyaw_to_matrix([3.0, -1.0, 0.0, 0.4])
    rs.set_correction(10.0, T)                                   # from localization: expires
    np.testing.assert_allclose(rs.map_from_odom(11.9), T)
    with pytest.raises(NoStateError, match="correction is 2.5 s old"):
        rs.map_from_odom(12.5)
    rs.set_correction(10.0, T, source="initialpose")             # an operator's: does not expire
    np.testing.assert_allclose(rs.map_from_odom(100.0), T)
    rs.invalidate("scene changed to 'x'")
    with pytest.raises(NoStateError, match="scene changed"):
        rs.map_from_odom(100.0)
    rs.start_source = "odometry"                                 # odom taken as map
    np.testing.assert_allclose(rs.map_from_odom(100.0), np.eye(4))
