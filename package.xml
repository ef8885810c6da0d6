<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>foci_ros</name>
  <version>0.1.0</version>
  <description>
    FOCI orientation-aware trajectory planning for legged robots on 3D Gaussian Splats:
    a ROS 2 planner node, message conversions and a command line tool.
  </description>
  <maintainer email="foci_ros@example.com">foci_ros maintainers</maintainer>
  <license>MIT</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <!-- ComputePathToPose action (loaded lazily: without it only the topic interface runs) -->
  <exec_depend>nav2_msgs</exec_depend>
  <!-- launch/planner.launch.py (not on PyPI; present in every ROS 2 install) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosdep keys from rosdistro's rosdep/python.yaml (pip installers). -->
  <exec_depend>casadi-pip</exec_depend>
  <exec_depend>python3-open3d-pip</exec_depend>
  <!-- No rosdep key exists in rosdistro for these (checked rosdep/python.yaml); the
       pip-style keys below need a local rosdep source, or install them with
       `pip install -r requirements.txt` (warp-lang, kiss-icp, plyfile). -->
  <exec_depend>python3-warp-lang-pip</exec_depend>
  <exec_depend>python3-kiss-icp-pip</exec_depend>
  <exec_depend>python3-plyfile-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
