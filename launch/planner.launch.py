"""Launch the FOCI planner node (``ros2 launch foci_ros planner.launch.py``).

Arguments:
  params_file   ROS parameter file (default: the installed config/planner.yaml; its root key
                ``/**`` matches the node under any namespace)
  namespace     node namespace, e.g. ``anymal`` (topics become /anymal/goal_pose, ...)
  use_sim_time  use /clock
  autostart     configure and activate at start-up (false: leave it to a lifecycle manager,
                e.g. Nav2's lifecycle_manager with ``node_names: [planner]``)
  rviz          also start RViz with the installed config/foci.rviz

The planner is a lifecycle node; with autostart true it needs no manager.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = "foci_ros"
EXECUTABLE = "planner"  # console script foci_ros.ros.planner_node:main (setup.py)


def generate_launch_description() -> LaunchDescription:
    """The planner node (and optionally RViz) with the launch arguments above."""
    share = FindPackageShare(PACKAGE)
    params_file = LaunchConfiguration("params_file")
    namespace = LaunchConfiguration("namespace")
    use_sim_time = LaunchConfiguration("use_sim_time")
    autostart = LaunchConfiguration("autostart")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=PathJoinSubstitution([share, "config", "planner.yaml"]),
                              description="ROS parameter file for the planner"),
        DeclareLaunchArgument("namespace", default_value="", description="Node namespace"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="Use /clock"),
        DeclareLaunchArgument("autostart", default_value="true",
                              description="Configure and activate without a lifecycle manager"),
        DeclareLaunchArgument("rviz", default_value="false", description="Start RViz with config/foci.rviz"),
        Node(package=PACKAGE, executable=EXECUTABLE, name="planner", namespace=namespace, output="screen",
             parameters=[params_file,
                         {"use_sim_time": ParameterValue(use_sim_time, value_type=bool),
                          "node.autostart": ParameterValue(autostart, value_type=bool)}]),
        Node(package="rviz2", executable="rviz2", name="rviz2", namespace=namespace, output="screen",
             arguments=["-d", PathJoinSubstitution([share, "config", "foci.rviz"])],
             parameters=[{"use_sim_time": ParameterValue(use_sim_time, value_type=bool)}],
             condition=IfCondition(LaunchConfiguration("rviz"))),
    ])
