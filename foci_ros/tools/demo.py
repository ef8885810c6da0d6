"""``make demo``: run the installed planner exactly as ``ros2 run`` does, and ask it for a path.

1. starts ``<prefix>/lib/foci_ros/planner --ros-args --params-file config/planner.yaml`` as a
   subprocess (the default scene: the corridor);
2. from a second node (this process) sends the scene's default goal as Nav2's bt_navigator
   would: a ``compute_path_to_pose`` action goal (nav2_msgs/action/ComputePathToPose), and prints
   the result code; where nav2_msgs does not import it publishes the goal on ``goal_pose``
   instead, as RViz would (and says so);
3. waits for the result and ``plan`` (and ``plan_markers``), prints a one-screen summary, writes
   a top-down plot;
4. stops the planner with SIGINT and checks it exits with code 0.

The process must run with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a private
``ROS_DOMAIN_ID`` (the Makefile sets both); it refuses to start otherwise.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..ros.client import (PlanClient, goal_status_name, installed_config, installed_executable,
                          installed_setup_script, require_localhost_env, start_planner, stop_planner)
from ..ros.conversions import path_to_array


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default=None, help="params file (default: the installed config/planner.yaml)")
    ap.add_argument("--plot", default="out/demo.png")
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args(argv)
    require_localhost_env()
    from ..check import ClearanceChecker, densify
    from ..config import load_config
    from ..maps import load_configured
    from ..robot import load_robot
    from .plot import plot_plan

    params = Path(args.params or installed_config())
    exe = installed_executable()
    cfg = load_config(params)
    scene, built = load_configured(cfg.scene)
    goal = built.goal if built is not None else None
    if goal is None:
        print("demo: the configured scene is a PLY without a default goal; use a built-in scene")
        return 2
    log = Path(os.environ.get("ROS_LOG_DIR", "/tmp")) / "planner_demo.log"
    print(f"demo: starting {exe} --ros-args --params-file {params}  (log: {log})")
    t0 = time.time()
    # no robot here: the built-in scene's default start stands in for its state
    proc = start_planner(exe, params, ["-p", "node.use_scene_start:=true"], log_path=log,
                         setup_script=installed_setup_script())
    client = PlanClient()
    use_action = client.action_client() is not None
    code = 1
    try:
        if not client.wait_for_planner(60.0, action=use_action):
            print("demo: the planner did not come up within 60 s; see the log")
            return 1
        t_goal = time.time()
        if use_action:
            from ..ros.nav2_action import ACTION_NAME
            print(f"demo: planner up after {time.time() - t0:.1f} s; sending goal {np.round(goal, 3).tolist()} "
                  f"as a {ACTION_NAME} action goal (nav2_msgs/action/ComputePathToPose)")
            status, result = client.compute_path(goal, args.timeout)
            if result is None:
                print(f"demo: no action result within {args.timeout} s; see {log}")
                return 1
            from ..result_codes import ResultCode
            names = {int(c): c.name for c in ResultCode}
            print(f"demo: action result: error_code {result.error_code} "
                  f"({names.get(result.error_code, '?')}), status {goal_status_name(status)}, planning_time "
                  f"{result.planning_time.sec + 1e-9 * result.planning_time.nanosec:.2f} s: {result.error_msg}")
            if result.error_code != 0 or not result.path.poses:
                return 1
            msg = result.path
        else:
            print(f"demo: nav2_msgs not importable, so no compute_path_to_pose action here; sending goal "
                  f"{np.round(goal, 3).tolist()} on goal_pose")
            client.send_goal(goal)
            msg = client.wait_path(1, args.timeout)
            if msg is None:
                print(f"demo: no path within {args.timeout} s; see {log}")
                return 1
        latency = time.time() - t_goal
        client.wait_path(1, 5.0)  # the same path on the latched plan topic (and plan_markers)
        poses = path_to_array(msg)
        time.sleep(0.3)
        guess = None
        for arr in client.markers[-1:]:
            for m in arr.markers:
                if m.ns == "astar_guess":
                    guess = np.array([[p.x, p.y, p.z] for p in m.points])
        robot = load_robot(cfg.robot.model_file)
        keep = scene.opacities >= cfg.scene.min_opacity
        rep = ClearanceChecker(scene.subset(keep), robot).check(densify(poses[:, 1:5], 0.02))
        yaw = np.unwrap(poses[:, 4])
        speed = np.linalg.norm(np.diff(poses[:, 1:3], axis=0), axis=1) / np.maximum(np.diff(poses[:, 0]), 1e-9)
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_plan(args.plot, scene.subset(keep), robot, poses, guess, height=cfg.robot.planning_height,
                  title=f"foci_ros demo: {cfg.scene.splat_path}, goal -> Path in {latency:.2f} s")
        print("-" * 72)
        print(f" scene           {cfg.scene.splat_path}: {len(scene)} Gaussians (min opacity {cfg.scene.min_opacity})")
        print(f" path            {len(msg.poses)} poses in frame '{msg.header.frame_id}', "
              f"{poses[-1, 0]:.2f} s long, {float(np.sum(np.linalg.norm(np.diff(poses[:, 1:4], axis=0), axis=1))):.2f} m")
        print(f" start -> end    {np.round(poses[0, 1:5], 3).tolist()} -> {np.round(poses[-1, 1:5], 3).tolist()}")
        print(f" goal error      {np.linalg.norm(poses[-1, 1:3] - goal[:2]):.3f} m")
        print(f" yaw             from {np.degrees(yaw[0]):.0f} to {np.degrees(yaw[-1]):.0f} deg, range "
              f"{np.degrees(np.ptp(yaw)):.0f} deg (turns to pass the doorway)")
        print(f" max speed       {speed.max():.2f} m/s")
        print(f" clearance       {rep.min_clearance_m:.3f} m (independent box vs 2-sigma check): "
              f"{'collision-free' if rep.collision_free else 'COLLISION'}")
        print(f" goal -> path    {latency:.2f} s (planner start-up {t_goal - t0:.1f} s)")
        print(f" plot            {args.plot}")
        print("-" * 72)
        code = 0 if rep.collision_free else 1
    finally:
        client.close()
        rc = stop_planner(proc)
        print(f"demo: planner stopped with SIGINT, exit code {rc}")
        if rc != 0:
            code = 1
    return code


if __name__ == "__main__":
    sys.exit(main())
