"""launch/planner.launch.py and config/foci.rviz: what they name exists and is installed.

``launch`` / ``launch_ros`` are not on PyPI (the PyPI package called ``launch`` is unrelated):
here the file is compiled and read as source; where launch_ros imports (a ROS 2 install) the
launch description is also built and its arguments checked.
"""
import ast
import importlib.util
from pathlib import Path

import pytest
import yaml

from foci_ros.config import FociConfig, parameter_specs

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "planner.launch.py"
RVIZ = ROOT / "config" / "foci.rviz"
ARGS = {"params_file", "namespace", "use_sim_time", "autostart", "rviz"}


@pytest.fixture(scope="module")
def tree():
    source = LAUNCH.read_text()
    compile(source, str(LAUNCH), "exec")  # a syntax error fails here
    return ast.parse(source)


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, "id", getattr(n.func, "attr", None)) == name]


def _constants(tree):
    consts = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.Assign) and len(n.targets) == 1 and isinstance(n.value, ast.Constant):
            consts[getattr(n.targets[0], "id", None)] = n.value.value
    return consts


def _value(node, consts):
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.Name):
        return consts.get(node.id)
    return None


def test_launch_arguments(tree):
    declared = {c.args[0].value for c in _calls(tree, "DeclareLaunchArgument")}
    assert declared == ARGS
    assert "generate_launch_description" in {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_launch_names_the_installed_executable_and_config(tree):
    from test_packaging import _distribution
    consts = _constants(tree)
    nodes = [{kw.arg: _value(kw.value, consts) for kw in c.keywords} for c in _calls(tree, "Node")]
    planner = [n for n in nodes if n.get("executable") == "planner"]
    assert len(planner) == 1 and planner[0]["package"] == "foci_ros" and planner[0]["name"] == "planner"
    dist = _distribution()
    scripts = dict(e.split(" = ") for e in dist.entry_points["console_scripts"])
    assert scripts["planner"] == "foci_ros.ros.planner_node:main"
    installed = {dest: files for dest, files in dist.data_files}
    assert "launch/planner.launch.py" in installed["share/foci_ros/launch"]
    assert "config/planner.yaml" in installed["share/foci_ros/config"]
    assert "config/foci.rviz" in installed["share/foci_ros/config"]
    # the PathJoinSubstitution parts of the default params file and the RViz config
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert {"config", "planner.yaml", "foci.rviz"} <= strings
    assert (ROOT / "config" / "planner.yaml").is_file() and RVIZ.is_file()
    # the parameters it sets exist (node.autostart) or are ROS's own (use_sim_time)
    set_names = {k.value for d in ast.walk(tree) if isinstance(d, ast.Dict) for k in d.keys
                 if isinstance(k, ast.Constant)}
    assert set_names - {"use_sim_time"} <= set(parameter_specs())
    assert "node.autostart" in set_names


def test_launch_description_builds_where_launch_ros_imports():
    pytest.importorskip("launch_ros", reason="launch_ros is not on PyPI; runs on a ROS 2 install")
    from launch.actions import DeclareLaunchArgument
    spec = importlib.util.spec_from_file_location("planner_launch", LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    ld = module.generate_launch_description()
    names = {e.name for e in ld.entities if isinstance(e, DeclareLaunchArgument)}
    assert names == ARGS


def test_rviz_config_shows_map_plan_markers_and_has_the_goal_tool():
    doc = yaml.safe_load(RVIZ.read_text())
    vm = doc["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == FociConfig().node.global_frame
    displays = {d["Class"]: d for d in vm["Displays"]}
    clouds = {d["Topic"]["Value"]: d for d in vm["Displays"] if d["Class"] == "rviz_default_plugins/PointCloud2"}
    cloud = clouds["map_cloud"]
    assert cloud["Topic"]["Durability Policy"] == "Transient Local"  # the cloud is latched
    assert cloud["Channel Name"] == "opacity"  # a field of conversions.make_map_cloud
    assert clouds["live_obstacles"]["Topic"]["Durability Policy"] == "Transient Local"  # latched too
    assert displays["rviz_default_plugins/Path"]["Topic"]["Value"] == "plan"
    assert displays["rviz_default_plugins/MarkerArray"]["Topic"]["Value"] == "plan_markers"
    tools = {t["Class"]: t for t in vm["Tools"]}
    assert tools["rviz_default_plugins/SetGoal"]["Topic"]["Value"] == "goal_pose"
    assert tools["rviz_default_plugins/SetInitialPose"]["Topic"]["Value"] == "initialpose"


def test_map_cloud_fields_match_the_rviz_channel():
    from foci_ros.ros.pointcloud import make_map_cloud
    import numpy as np
    msg = make_map_cloud(np.zeros((3, 3)), np.ones(3), "map", 0.0)
    channel = yaml.safe_load(RVIZ.read_text())["Visualization Manager"]["Displays"][1]["Channel Name"]
    assert channel in [f.name for f in msg.fields]
