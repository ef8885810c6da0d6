"""ROS 2 side of foci_ros: message conversions and the planner node.

The planning core (``foci_ros.*`` outside this package) never imports rclpy; this package is the
only place that knows about ROS message types.
"""
