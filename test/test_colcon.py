"""Build the package with colcon in a temporary workspace and run the installed executable.

This is exactly what a user does: colcon build, then ``ros2 run foci_ros planner --ros-args
--params-file ...`` (which executes ``install/lib/foci_ros/planner``).
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import ros_domain_id
from foci_ros.ros.client import PlanClient, start_planner, stop_planner
from foci_ros.ros.conversions import path_to_array

ROOT = Path(__file__).resolve().parent.parent
PACKAGE_FILES = ["package.xml", "setup.py", "setup.cfg", "resource", "foci_ros", "config"]


@pytest.mark.slow
def _nav2_msgs_available() -> bool:
    try:
        import nav2_msgs.action  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.slow
def test_colcon_build_run_goal_path_sigint(tmp_path):
    src = tmp_path / "ws" / "src" / "foci_ros"
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        p = ROOT / name
        (shutil.copytree if p.is_dir() else shutil.copy2)(p, src / name, **(
            {"ignore": shutil.ignore_patterns("__pycache__")} if p.is_dir() else {}))
    ws = tmp_path / "ws"
    colcon = Path(sys.executable).parent / "colcon"
    env = dict(os.environ)
    env["PATH"] = f"{colcon.parent}:{env['PATH']}"
    r = subprocess.run([str(colcon), "build", "--merge-install"], cwd=ws, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    exe = ws / "install" / "lib" / "foci_ros" / "planner"
    params = ws / "install" / "share" / "foci_ros" / "config" / "planner.yaml"
    assert exe.exists() and params.exists()
    log = tmp_path / "planner.log"
    proc = start_planner(exe, params, ["-p", "localization.enabled:=false", "-p", "node.use_scene_start:=true"],
                         log_path=log,
                         setup_script=ws / "install" / "setup.bash")
    client = PlanClient(ros_domain_id())
    try:
        assert client.wait_for_planner(90.0), log.read_text()
        goal = np.array([1.5, 0.0, 0.55, np.pi / 2])
        client.send_goal(goal)
        msg = client.wait_path(1, 120.0)
        assert msg is not None, log.read_text()
        poses = path_to_array(msg)
        assert msg.header.frame_id == "map"
        assert np.linalg.norm(poses[-1, 1:3] - goal[:2]) < 0.1
        if _nav2_msgs_available():  # make test sources the nav2_msgs stand-in (test_ws/)
            assert client.wait_for_planner(30.0, action=True), log.read_text()
            status, result = client.compute_path(np.array([2.5, -1.5, 0.55, 0.0]), 120.0)
            assert result is not None and result.error_code == 0, log.read_text()
            assert np.linalg.norm(path_to_array(result.path)[-1, 1:3] - [2.5, -1.5]) < 0.1
    finally:
        client.close()
        rc = stop_planner(proc)
    assert rc == 0, log.read_text()
