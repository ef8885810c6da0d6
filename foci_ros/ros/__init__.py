"""ROS 2 side of foci_ros: the planner node, its message conversions, and a client of the node.

The planning core (``foci_ros.*`` outside this package) never imports rclpy or a message type;
this package is the only place that does: the tools (``foci_ros.tools``: the demo, the soak
test) reach the node through :mod:`foci_ros.ros.client`. ``test/test_imports.py`` checks both.
"""
