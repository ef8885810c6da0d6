"""``foci eval --scene FILE [--scene FILE ...] [--config YAML] [--queries N] [--measures M ...]``:
FOCI on the maps users bring (a prepared capture, a point-cloud map), judged like ``foci eval``.

Per scene: N start/goal pairs sampled free (:func:`foci_ros.tools.eval_queries.sample_queries`: box
clearance >= 0.15 m in the largest free region) at least a third of the scene's bounding-box
diagonal apart; each planned by FOCI once per collision measure (``collision.measure``; the
configured one is the method ``foci``, every other one ``foci_<measure>``) and by the A* guess
alone, and judged by the same independent clearance check. The tables are ``foci eval``'s.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable, Sequence

from ..config import FociConfig, parameter_specs
from ..planner import Planner
from .eval_common import SceneSetup, run_meta
from .eval_methods import run_astar, run_foci
from .eval_queries import sample_queries

__all__ = ["evaluate_scenes", "measures_available", "offender", "offender_table"]


def measures_available() -> tuple[str, ...]:
    """The values ``collision.measure`` accepts (empty if this build has no such parameter)."""
    spec = parameter_specs().get("collision.measure")
    return tuple(spec.choices) if spec is not None and spec.choices else ()


def _setup(name: str, scene, cfg: FociConfig) -> SceneSetup:
    t0 = time.perf_counter()
    p = Planner(scene, cfg)
    lo, hi = p.bounds
    import numpy as np
    return SceneSetup(name=name, foci=p, fixed=p, checker=p.checker,
                      diagonal_m=float(np.linalg.norm(hi - lo)), setup_time_s=time.perf_counter() - t0)


#: Pose samples per scene before the sampler gives up (a map without room for the robot fails
#: in seconds, not after the default suite's 200,000 exact checks).
MAX_TRIES = 50_000
#: Offender classes of a rejected trajectory (the Gaussian of its smallest clearance).
FAINT_OPACITY = 0.5
BIG_SIGMA_M = 0.25


def offender(setup: SceneSetup, poses) -> dict | None:
    """The Gaussian a (colliding) trajectory comes closest to, by the independent check.

    Returns:
        ``{"class": "faint" | "big" | "surface", "opacity", "max_sigma_m", "min_sigma_m", "z_m",
        "clearance_m"}`` (faint: opacity < 0.5; big: largest sigma > 0.25 m; else surface), or
        None without poses.
    """
    import numpy as np

    from ..check import densify
    from .eval_common import CHECK_SPACING_M, CHECK_SPACING_RAD

    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    if len(poses) == 0:
        return None
    rep = setup.checker.check(densify(poses, CHECK_SPACING_M, CHECK_SPACING_RAD))
    if rep.worst_gaussian < 0:
        return None
    sc = setup.foci.scene
    g = int(rep.worst_gaussian)
    op, smax, smin = float(sc.opacities[g]), float(sc.scales[g].max()), float(sc.scales[g].min())
    cls = "faint" if op < FAINT_OPACITY else ("big" if smax > BIG_SIGMA_M else "surface")
    return {"class": cls, "opacity": op, "max_sigma_m": smax, "min_sigma_m": smin,
            "z_m": float(sc.means[g, 2]), "clearance_m": float(rep.min_clearance_m)}


def offender_table(rows: Sequence[dict]) -> str:
    """Markdown: per scene and FOCI method, queries whose final trajectory the check rejected (or
    that failed on a colliding best trajectory), by the offending Gaussian's class."""
    lines = ["| scene | method | colliding final trajectories | faint (opacity < 0.5) | big (sigma > 0.25 m) "
             "| surface |", "|---|---|---|---|---|---|"]
    keys = list(dict.fromkeys((r["scene"], r["method"]) for r in rows if r["method"].startswith("foci")))
    for scene, method in keys:
        sel = [r for r in rows if r["scene"] == scene and r["method"] == method]
        off = [r["offender"] for r in sel if r.get("offender")]
        cnt = {c: sum(1 for o in off if o["class"] == c) for c in ("faint", "big", "surface")}
        lines.append(f"| {scene} | {method} | {len(off)}/{len(sel)} | {cnt['faint']} | {cnt['big']} | "
                     f"{cnt['surface']} |")
    return "\n".join(lines)


def evaluate_scenes(paths: Sequence[str], cfg: FociConfig, n: int, *, seed: int = 0,
                    measures: Sequence[str] | None = None, astar: bool = True,
                    log: Callable[[str], None] | None = None) -> tuple[list[dict], dict, dict]:
    """Plan ``n`` sampled queries on each scene file, once per measure.

    Args:
        paths: scene files (PLY splats or point maps, loaded by :func:`foci_ros.maps.load_configured`).
        cfg: the configuration (its ``collision.measure`` is the method ``foci``).
        n: queries per scene (>= 1).
        seed: sampling seed.
        measures: measures to run (default: the configured one only).
        astar: also judge the A* guess alone.
        log: progress sink.

    Returns:
        ``(rows, setups by scene label (configured measure), meta)``.

    Raises:
        ValueError: bad arguments; RuntimeError: too few free queries in a scene.
    """
    from ..maps import load_configured

    log = log or (lambda s: None)
    if n < 1:
        raise ValueError("--queries must be at least 1")
    have = measures_available()
    base = cfg.collision.measure if have else None
    measures = list(dict.fromkeys(measures or ([base] if base else [None])))
    for m in measures:
        if m is not None and m not in have:
            raise ValueError(f"unknown collision measure '{m}' (this build has: "
                             f"{', '.join(have) or 'none'})")
    t_all, load_start = time.perf_counter(), os.getloadavg()
    rows: list[dict] = []
    setups: dict[str, SceneSetup] = {}
    for path in paths:
        scene, _ = load_configured(cfg.scene, path)
        label = Path(path).name
        per = {}
        for m in measures:
            c = cfg if m is None or m == base else cfg.updated({"collision.measure": m})
            per[m] = _setup(label, scene, c)
        ref = per[measures[0]] if base not in per else per[base]
        setups[label] = ref
        queries = sample_queries(ref, n, seed, min_distance=ref.diagonal_m / 3.0, max_tries=MAX_TRIES)
        log(f"{label}: {len(ref.foci.scene)} Gaussians, diagonal {ref.diagonal_m:.2f} m, "
            f"{len(queries)} queries >= {ref.diagonal_m / 3:.2f} m apart; measures "
            f"{', '.join(str(m) for m in measures)}")
        for q in queries:
            out = []
            for m, st in per.items():
                r = run_foci(st, q, "foci")
                r["method"] = "foci" if m == base or m is None else f"foci_{m}"
                r["measure"] = m
                r["offender"] = offender(st, r["poses"]) if not r["collision_free"] else None
                out.append(r)
            if astar:
                out.append(run_astar(ref, q))
            rows.extend(out)
            log(f"  q{q.index}: " + " | ".join(
                f"{r['method']} {'ok' if r['success'] else r['code']} {r['solve_time_s']:.2f}s"
                for r in out))
    meta = run_meta(rows, setups, t_all, load_start, ompl=None, ompl_error="not run (--scene)",
                    seed=seed, measures=measures, queries=n)
    return rows, setups, meta
