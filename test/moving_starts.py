"""Moving starts for full plans: the robot walking fast, heading away from a new goal.

What a preempting goal meets: the robot at 0.5 - 1.0 m/s (the limit is 1.0), its velocity 90 -
180 degrees away from the direction to the goal, with room ahead to brake (the straight stop at
half the acceleration limit, plus 0.3 m, is free for the robot's box). Shared by
test_moving_start.py; run it as a script for the whole measurement:

    python test/moving_starts.py [--per-scene 20] [--scenes corridor pillars hall]
"""
from __future__ import annotations

import math
import time

import numpy as np

from foci_ros import scenes
from foci_ros.check import densify
from foci_ros.config import FociConfig
from foci_ros.planner import Planner


def sample_starts(planner: Planner, goal: np.ndarray, n: int, seed: int, *,
                  speeds=(0.5, 1.0), away_deg=(90.0, 180.0), min_goal_distance=2.0):
    """``n`` (start (4,), velocity (4,)) pairs, map frame: free, with free braking room ahead,
    moving at a speed in ``speeds`` (m/s) along the heading (yaw = travel direction), the
    heading ``away_deg`` from the direction to ``goal`` (either side)."""
    rng = np.random.default_rng(seed)
    lo, hi = planner.bounds
    a_half = 0.5 * planner.config.limits.max_acceleration
    h = planner.config.robot.planning_height
    out = []
    for _ in range(20000):
        if len(out) == n:
            break
        xy = rng.uniform(lo[:2] + 0.5, hi[:2] - 0.5)
        to_goal = goal[:2] - xy
        if np.linalg.norm(to_goal) < min_goal_distance:
            continue
        away = math.radians(rng.uniform(*away_deg)) * rng.choice([-1.0, 1.0])
        heading = math.atan2(to_goal[1], to_goal[0]) + away
        v = float(rng.uniform(*speeds))
        brake = v * v / (2 * a_half) + 0.3
        d = np.linspace(0.0, brake, max(2, int(brake / 0.05) + 1))
        line = np.c_[xy[0] + d * math.cos(heading), xy[1] + d * math.sin(heading), np.full(len(d), h),
                     np.full(len(d), heading)]
        if not all(planner.in_bounds(p[:3]) for p in line[[0, -1]]):
            continue
        if not planner.world.check(densify(line, 0.05)).collision_free:
            continue
        start = line[0].copy()
        vel = np.array([v * math.cos(heading), v * math.sin(heading), 0.0, 0.0])
        out.append((start, vel))
    return out


def goals_of(built, name: str) -> list[np.ndarray]:
    """The scene's default goal and start as goals (both kept free by the layouts)."""
    return [np.asarray(built.goal, dtype=np.float64), np.asarray(built.start, dtype=np.float64)]


def run(per_scene: int = 20, names=("corridor", "pillars", "hall"), seed: int = 0, verbose: bool = True):
    """Plan every sampled moving start; returns [(scene, start, vel, goal, PlanResult, seconds)]."""
    rows = []
    for name in names:
        built = scenes.build(name)
        planner = Planner(built.scene, FociConfig())
        goals = goals_of(built, name)
        k = 0
        for gi, goal in enumerate(goals):
            m = per_scene // len(goals) + (1 if gi < per_scene % len(goals) else 0)
            for start, vel in sample_starts(planner, goal, m, seed + 17 * gi):
                t0 = time.perf_counter()
                r = planner.plan(start, goal, start_velocity=vel)
                dt = time.perf_counter() - t0
                rows.append((name, start, vel, goal, r, dt))
                k += 1
                if verbose:
                    print(f"{name:8s} #{k:2d} start {np.round(start[[0, 1, 3]], 2).tolist()} "
                          f"v {np.linalg.norm(vel[:2]):.2f} -> {np.round(goal[[0, 1, 3]], 2).tolist()}: "
                          f"{r.code} {dt:.2f} s {'' if r.success else r.message[:90]}", flush=True)
    return rows


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-scene", type=int, default=20)
    ap.add_argument("--scenes", nargs="+", default=["corridor", "pillars", "hall"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plain-guess", action="store_true",
                    help="without the braking prefix (the guess before moving starts were handled)")
    a = ap.parse_args()
    if a.plain_guess:
        Planner._braking_prefix = lambda self, *args: None
    rows = run(a.per_scene, a.scenes, a.seed)
    for name in a.scenes:
        rs = [r for r in rows if r[0] == name]
        ok = sum(r[4].success for r in rs)
        print(f"{name}: {ok}/{len(rs)} succeeded; median {np.median([r[5] for r in rs]):.2f} s")
    print(f"all: {sum(r[4].success for r in rows)}/{len(rows)}")
