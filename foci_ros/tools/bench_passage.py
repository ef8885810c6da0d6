"""``python -m foci_ros.tools.bench_passage [--json FILE] [--methods M ...]``: the guesses for
narrow passages compared on rooms where the 1.0 x 0.5 m body passes only turned along them.

Scenes (:func:`passage_scene`, :func:`corner_scene`): a 6 x 4 m room split by a block with one
passage (0.55-0.8 m wide; 0.2 m long like a doorway or 1.5 m long like a corridor; centred at two
offsets, since whether the coarse A* grid has a cell through a passage depends on where its cells
fall), and an L-shaped corridor (0.8, 0.9 m) whose corner the body turns through. The start and goal
yaws lie across the passage: the body must turn to enter it and again after it.

Methods (each a configuration of the same planner):

* ``astar`` - the A* grid as it was (inflation half width + ``guess.inflation``, 0.2 m cells, yaw
  along the path; ``guess.passage`` off): the reference;
* ``half_width`` - inflation by the half width only (``guess.inflation`` 0), yaw along the path;
* ``half_width_fine`` - the same on 0.1 m cells;
* ``yaw_lattice`` - where the grid has no path, the passage search's own (x, y, yaw) guess, which
  turns in place where a passage needs it, from the first attempt;
* ``passage`` - the default (``guess.passage``): where the grid has no path, the passage search's
  route with the yaw along it; after a failed attempt through a passage, its turning guess; a
  turning guess that passes the check when the optimised trajectories fail is the plan.

Every answer is judged by the planner's own verdict (the independent clearance check included);
times are wall clock on this machine.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
from typing import Callable

import numpy as np

__all__ = ["box_surface", "passage_scene", "corner_scene", "cases", "run", "main"]

H = 0.55
METHODS = ("astar", "half_width", "half_width_fine", "yaw_lattice", "passage")


def box_surface(lo, hi, spacing: float = 0.05):
    """Flat Gaussians on the side and top faces of the box [lo, hi] (metres, map frame): (means
    (N, 3), scales (N, 3), rotations (N, 4)); means 8 mm inside the faces, normal sigma 4 mm, so
    the 2-sigma discs reach the faces."""
    from ..splat import flat_surface_rotation
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    means, normals = [], []
    for ax in range(3):
        for sign in (-1.0, 1.0):
            if ax == 2 and sign < 0:
                continue
            a, b = [i for i in range(3) if i != ax]
            ga, gb = np.meshgrid(np.arange(lo[a] + spacing / 2, hi[a], spacing),
                                 np.arange(lo[b] + spacing / 2, hi[b], spacing), indexing="ij")
            p = np.zeros((ga.size, 3))
            p[:, a], p[:, b] = ga.ravel(), gb.ravel()
            p[:, ax] = (hi[ax] if sign > 0 else lo[ax]) - sign * 0.008
            n = np.zeros(3)
            n[ax] = sign
            means.append(p)
            normals.append(np.tile(n, (len(p), 1)))
    means, normals = np.vstack(means), np.vstack(normals)
    scales = np.tile([0.3 * spacing, 0.3 * spacing, 0.004], (len(means), 1))
    return means, scales, flat_surface_rotation(normals)


def floor_surface(lo, hi, spacing: float = 0.1):
    """Flat ground Gaussians over [lo, hi] (x, y metres) just below z = 0: (means, scales,
    rotations), as a scan maps a floor."""
    from ..splat import flat_surface_rotation
    gx, gy = np.meshgrid(np.arange(lo[0] + spacing / 2, hi[0], spacing),
                         np.arange(lo[1] + spacing / 2, hi[1], spacing), indexing="ij")
    m = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, -0.008)])
    return (m, np.tile([0.3 * spacing, 0.3 * spacing, 0.004], (len(m), 1)),
            flat_surface_rotation(np.tile([0.0, 0.0, 1.0], (len(m), 1))))


def _scene(boxes, name: str, floor: tuple | None = None):
    from ..splat import GaussianScene
    parts = [box_surface(lo, hi) for lo, hi in boxes]
    if floor is not None:
        parts.append(floor_surface(*floor))
    m, s, q = (np.vstack([p[i] for p in parts]) for i in range(3))
    return GaussianScene(m, s, q, np.full(len(m), 0.9), name=name)


def _room(x0: float, x1: float, y0: float, y1: float, t: float = 0.1, h: float = 1.0) -> list:
    return [([x0 - t, y0 - t, 0], [x1 + t, y0, h]), ([x0 - t, y1, 0], [x1 + t, y1 + t, h]),
            ([x0 - t, y0, 0], [x0, y1, h]), ([x1, y0, 0], [x1 + t, y1, h])]


def passage_scene(width: float, centre: float, length: float = 1.5):
    """A 6 x 4 m room (1 m walls, a mapped floor) split at x = 0 by a block ``length`` thick with
    one passage of ``width`` metres at y = ``centre``; (scene, start, goal), start and goal 2 m
    either side with the yaw along the block."""
    boxes = _room(-3.0, 3.0, -2.0, 2.0) + [([-length / 2, -2.0, 0], [length / 2, centre - width / 2, 1.0]),
                                          ([-length / 2, centre + width / 2, 0], [length / 2, 2.0, 1.0])]
    start = np.array([-2.0, centre, H, math.pi / 2])
    goal = np.array([2.0, centre, H, math.pi / 2])
    return _scene(boxes, f"passage {width:g} x {length:g} m at y {centre:g}", ((-3.0, -2.0), (3.0, 2.0))), start, goal


def corner_scene(width: float):
    """An L-shaped corridor ``width`` metres wide: along x (y in [0, w]) from x = -3, then along
    y (x in [0, w]) to y = 3; (scene, start, goal), both yaws along their legs."""
    w = width
    boxes = _room(-3.5, 1.5, -0.5, 3.5) + [([-3.5, w, 0], [0, 3.5, 1.0]), ([w, w, 0], [1.5, 3.5, 1.0]),
                                          ([-3.5, -0.5, 0], [1.5, 0, 1.0]), ([w, 0, 0], [1.5, w, 1.0])]
    return (_scene(boxes, f"L corner {w:g} m", ((-3.5, -0.5), (1.5, 3.5))), np.array([-2.6, w / 2, H, 0.0]),
            np.array([w / 2, 2.9, H, math.pi / 2]))


def cases() -> list[tuple[str, Callable]]:
    """(label, builder) of every benchmark case."""
    out = []
    for length in (0.2, 1.5):
        for width in (0.55, 0.6, 0.65, 0.7, 0.8):
            for centre in (0.0, 0.1):
                out.append((f"{'door' if length < 1 else 'corridor'} {width:g} m, y {centre:g}",
                            lambda w=width, c=centre, L=length: passage_scene(w, c, L)))
    for width in (0.8, 0.9):
        out.append((f"L corner {width:g} m", lambda w=width: corner_scene(w)))
    return out


def _config(method: str):
    from ..config import FociConfig
    cfg = FociConfig()
    cfg.guess.passage = method in ("yaw_lattice", "passage")
    if method in ("half_width", "half_width_fine"):
        cfg.guess.inflation = 0.0
    if method == "half_width_fine":
        cfg.guess.voxel_size = 0.1
    return cfg


def run(methods=METHODS, log: Callable[[str], None] = print) -> list[dict]:
    """Plan every case with every method (interleaved: the load they see is alike); one row per
    (case, method)."""
    from ..planner import Planner
    rows = []
    plain = Planner._passage_guess

    def turning_first(self, start, goal, cleared, turning=False):
        return plain(self, start, goal, cleared, turning=True)

    for label, build in cases():
        scene, start, goal = build()
        for method in methods:
            Planner._passage_guess = turning_first if method == "yaw_lattice" else plain
            try:
                p = Planner(scene, _config(method))
                t0 = time.perf_counter()
                r = p.plan(start, goal)
                wall = time.perf_counter() - t0
            finally:
                Planner._passage_guess = plain
            row = {"case": label, "method": method, "success": bool(r.success), "code": str(r.code),
                   "time_s": wall, "guess_time_s": r.initial_guess_time_s, "duration_s": r.duration_s,
                   "guess": p.guess_kind, "guess_is_plan": "guess itself" in r.message,
                   "message": r.message, "load": os.getloadavg()[0]}
            rows.append(row)
            log(f"{label:28s} {method:16s} {r.code:14s} {wall:6.2f} s  guess {p.guess_kind:15s} "
                f"duration {r.duration_s:5.1f} s")
    return rows


def table(rows: list[dict]) -> str:
    """Markdown: per method, successes, median / max time, median guess time."""
    lines = ["| method | success | median time [s] | max time [s] | median trajectory duration [s] | failures |",
             "|---|---|---|---|---|---|"]
    for m in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == m]
        t = np.array([r["time_s"] for r in sel])
        g = np.array([r["duration_s"] for r in sel if r["success"]] or [np.nan])
        fails = {}
        for r in sel:
            if not r["success"]:
                fails[r["code"]] = fails.get(r["code"], 0) + 1
        lines.append(f"| {m} | {sum(r['success'] for r in sel)}/{len(sel)} | {np.median(t):.2f} | {t.max():.2f} | "
                     f"{np.median(g):.1f} | {', '.join(f'{k} {v}' for k, v in fails.items()) or '-'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m foci_ros.tools.bench_passage", description=__doc__.split("\n")[0])
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    rows = run(args.methods)
    print(table(rows))
    print(f"load average {load0[0]:.2f} at start, {os.getloadavg()[0]:.2f} at end, {os.cpu_count()} CPUs")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
