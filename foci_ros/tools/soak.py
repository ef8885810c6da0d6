"""Soak test: many goals in a row, with random preemption, to a running planner node.

``python -m foci_ros.tools.soak --goals 300 --start-node`` starts the installed planner on the pillars
scene (or talks to one already running without ``--start-node``) and checks:

* every goal is answered (one ``/diagnostics`` status carrying its stamp and a result code);
* every published Path belongs to a goal answered ``NONE`` (no stale path), reaches that goal and
  passes an independent clearance check (no colliding path); after a failed goal the node
  publishes a stop along the previous path (counted as ``stop_paths``: every pose on it) or an
  empty Path (``empty_paths``), and ``paths`` counts the plans;
* the node process survives, and its RSS grows by less than ``--max-rss-growth-mb``.

Runs only with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a private ``ROS_DOMAIN_ID``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def free_poses(planner, n: int, rng: np.random.Generator, margin: float = 0.2) -> np.ndarray:
    """(n, 4) random poses whose box clears every Gaussian by ``margin`` metres."""
    lo, hi = planner.bounds
    out = []
    while len(out) < n:
        p = np.array([*rng.uniform(lo[:2] + 1.0, hi[:2] - 1.0), planner.config.robot.planning_height,
                      rng.uniform(-np.pi, np.pi)])
        if planner.checker.check(p[None]).min_clearance_m > margin:
            out.append(p)
    return np.array(out)


def run_soak(n_goals: int, scene: str = "pillars", seed: int = 0, start_node: bool = True,
             preempt_prob: float = 0.3, answer_timeout: float = 60.0, log_dir: Path | None = None) -> dict:
    """Send ``n_goals`` goals and return the report dict (see the module doc for the checks)."""
    import psutil

    from ..check import densify
    from ..config import default_config_path, load_config
    from ..maps import load_configured
    from ..planner import Planner
    from ..ros.client import (PlanClient, installed_executable, installed_setup_script, require_localhost_env,
                              start_planner, stop_planner)
    from ..ros.conversions import path_to_array

    require_localhost_env()
    rng = np.random.default_rng(seed)
    cfg = load_config(default_config_path(), {"scene.splat_path": scene, "localization.enabled": False})
    planner = Planner(load_configured(cfg.scene)[0], cfg)  # for sampling goals and the independent check
    goals = free_poses(planner, n_goals, rng)
    proc = None
    log_dir = Path(log_dir or os.environ.get("ROS_LOG_DIR", "/tmp"))
    log = log_dir / "planner_soak.log"
    if start_node:
        proc = start_planner(installed_executable(), Path(default_config_path()),
                             ["-p", f"scene.splat_path:={scene}", "-p", "localization.enabled:=false",
                              "-p", "node.use_scene_start:=true"],  # no robot: the scene's start
                             log_path=log, setup_script=installed_setup_script())
    client = PlanClient()
    answers = client.answers  # goal stamp -> the planner's /diagnostics answer
    report: dict = {"goals": n_goals, "scene": scene}
    try:
        if not client.wait_for_planner(120.0):
            raise RuntimeError(f"planner did not come up (log: {log})")
        time.sleep(0.5)
        sent: list[tuple[str, np.ndarray]] = []
        rss = []
        t0 = time.time()
        for i, goal in enumerate(goals):
            key = client.send_goal(goal, "map")
            sent.append((key, goal))
            if rng.random() < preempt_prob and i + 1 < n_goals:
                time.sleep(float(rng.uniform(0.0, 0.3)))  # preempt: the next goal comes mid-solve
            else:
                client.wait_answers([key], answer_timeout)
            if proc is not None and (i == min(9, n_goals - 1) or (i + 1) % 50 == 0 or i == n_goals - 1):
                rss.append((i + 1, psutil.Process(proc.pid).memory_info().rss / 2**20))
        client.wait_answers([k for k, _ in sent], answer_timeout)
        time.sleep(1.0)
        wall = time.time() - t0
        unanswered = [k for k, _ in sent if k not in answers]
        codes: dict[str, int] = {}
        for k, _ in sent:
            c = answers.get(k, {}).get("goal_code", "UNANSWERED")
            codes[c] = codes.get(c, 0) + 1
        goal_of = {k: g for k, g in sent}
        stale, colliding, unmatched, stops, empty = 0, 0, 0, 0, 0
        none_keys = {k for k, _ in sent if answers.get(k, {}).get("goal_code") == "NONE"}
        matched = set()
        min_clear = np.inf
        previous = None  # the last non-empty path: a failed goal's stop runs along it
        for msg in client.paths:
            if not msg.poses:  # a failed goal with nothing on its way
                empty += 1
                continue
            poses = path_to_array(msg)
            end = poses[-1, 1:3]
            cands = [k for k in none_keys if np.linalg.norm(goal_of[k][:2] - end) < 0.1]
            on_previous = previous is not None and _on_polyline(poses[:, 1:3], previous[:, 1:3], 0.01)
            previous = poses
            if not cands and on_previous:  # a stop trajectory: the robot brought to rest on its path
                stops += 1
            elif not cands:
                near = [k for k, g in goal_of.items() if np.linalg.norm(g[:2] - end) < 0.1]
                stale += 1 if near else 0
                unmatched += 0 if near else 1
            matched.update(cands)
            rep = planner.checker.check(densify(poses[:, 1:5], 0.05))
            min_clear = min(min_clear, rep.min_clearance_m)
            colliding += 0 if rep.collision_free else 1
        alive = proc is None or proc.poll() is None
        report.update({
            "wall_s": wall, "paths": len(client.paths) - stops - empty, "answered": n_goals - len(unanswered),
            "unanswered": len(unanswered), "codes": codes, "stale_paths": stale,
            "unmatched_paths": unmatched, "stop_paths": stops, "empty_paths": empty,
            "colliding_paths": colliding,
            "none_without_path": len(none_keys - matched), "min_clearance_m": float(min_clear),
            "node_alive": alive, "rss_mb_by_goal": rss,
            "rss_growth_mb": (rss[-1][1] - rss[0][1]) if len(rss) >= 2 else None})
    finally:
        client.close()
        if proc is not None:
            report["exit_code"] = stop_planner(proc)
            text = log.read_text() if log.exists() else ""
            report["tracebacks_in_log"] = text.count("Traceback")
    return report


def _on_polyline(points: np.ndarray, line: np.ndarray, tol: float) -> bool:
    """Whether every point (P, 2) lies within ``tol`` metres of the polyline ``line`` (L, 2)."""
    if len(line) < 2:
        return False
    a, d = line[:-1], np.diff(line, axis=0)                       # segments a + u d, u in [0, 1]
    u = np.clip(np.einsum("pkj,kj->pk", points[:, None, :] - a[None], d) / np.maximum(
        np.einsum("kj,kj->k", d, d), 1e-18), 0.0, 1.0)
    dist = np.linalg.norm(points[:, None, :] - (a[None] + u[..., None] * d[None]), axis=2).min(axis=1)
    return bool(dist.max() <= tol)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="soak test of the planner node")
    ap.add_argument("--goals", type=int, default=300)
    ap.add_argument("--scene", default="pillars")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start-node", action="store_true", help="start the installed planner")
    ap.add_argument("--max-rss-growth-mb", type=float, default=50.0)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    rep = run_soak(args.goals, args.scene, args.seed, args.start_node)
    print(json.dumps(rep, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1))
    ok = (rep["unanswered"] == 0 and rep["stale_paths"] == 0 and rep["colliding_paths"] == 0
          and rep["unmatched_paths"] == 0 and rep["none_without_path"] == 0 and rep["node_alive"]
          and rep.get("exit_code", 0) == 0 and rep.get("tracebacks_in_log", 0) == 0
          and (rep["rss_growth_mb"] is None or rep["rss_growth_mb"] < args.max_rss_growth_mb))
    print("soak:", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
