"""Node with localization: PointCloud2 in -> localized_pose out -> the next plan starts there."""
import math
import time

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from conftest import NodeHarness
from foci_ros import scenes
from foci_ros.tools.lidar_sim import LidarSimulator
from foci_ros.localization import xyzyaw_to_matrix
from foci_ros.ros.conversions import (make_pose_with_cov, pose_with_cov_to_array, xyz_to_pointcloud2)
from test_node import path_array


def test_scan_localizes_and_the_next_plan_starts_there():
    h = NodeHarness({"localization.enabled": True})
    try:
        assert h.node.localizer is not None
        poses = []
        h.client.create_subscription(PoseWithCovarianceStamped, "localized_pose",
                                     lambda m: poses.append(pose_with_cov_to_array(m)), 10)
        scan_pub = h.client.create_publisher(PointCloud2, "points", qos_profile_sensor_data)
        init_pub = h.client.create_publisher(PoseWithCovarianceStamped, "initialpose", 5)
        assert h.wait_until(lambda: scan_pub.get_subscription_count() > 0
                            and init_pub.get_subscription_count() > 0)
        built = scenes.build("corridor")
        truth = np.array([-1.2, 0.4, 0.55, 1.3])
        # seed 0.3 m / 6 degrees off, as RViz's 2D Pose Estimate would
        init = truth + np.array([0.25, -0.15, 0.0, math.radians(6)])
        stamp = h.client.get_clock().now().to_msg()
        init_pub.publish(make_pose_with_cov(*[float(v) for v in init], np.eye(6) * 0.1, "map", stamp))
        time.sleep(0.5)
        sim = LidarSimulator(built.mesh_vertices, built.mesh_triangles)
        pts = sim.scan(xyzyaw_to_matrix(truth), seed=1)
        for _ in range(3):
            scan_pub.publish(xyz_to_pointcloud2(pts, "base", h.client.get_clock().now().to_msg()))
            time.sleep(0.7)
        assert h.wait_until(lambda: poses, 20.0), "no localized_pose"
        est = poses[-1]
        assert np.linalg.norm(est[:2] - truth[:2]) < 0.05, (est, truth)
        assert abs((est[3] - truth[3] + math.pi) % (2 * math.pi) - math.pi) < math.radians(1)
        # the next plan starts at the localized pose, not the initialpose or the scene default
        h.paths.clear()
        h.send(1.5, 0.0, math.pi / 2)
        paths = h.wait_paths(1, 60.0, nonempty=True)
        assert paths, "no plan"
        first = path_array(paths[-1])[0]
        np.testing.assert_allclose(first[:2], est[:2], atol=1e-3)
    finally:
        h.close()
