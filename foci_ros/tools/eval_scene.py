"""``foci eval --scene FILE [--scene FILE ...] [--config YAML] [--queries N] [--measures M ...]``:
FOCI on the maps users bring (a prepared capture, a point-cloud map), judged like ``foci eval``.

Per scene: N start/goal pairs sampled free over mapped ground
(:func:`foci_ros.tools.eval_queries.sample_queries` with ``over_ground``: from ``foci inspect``'s
free-pose grid, box clearance >= 0.15 m, mapped ground under both ends, in the free region with
the most ground) at least a third of the scene's bounding-box diagonal apart (at most half the
extent of the free ground: a room holds no pairs a third of its scan's diagonal apart otherwise);
each planned by FOCI once per collision measure (``collision.measure``; the configured one is the
method ``foci``, every other one ``foci_<measure>``) and by the A* guess alone, and judged by the
same independent clearance check. The tables are ``foci eval``'s, plus the queries whose free
space admits the body (:func:`admits_body`) and FOCI's success on those.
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
from .eval_queries import ground_cells, ground_test, queries_over_ground, sample_queries

__all__ = ["evaluate_scenes", "measures_available", "offender", "offender_table", "admits_body", "admit_table",
           "scene_tables"]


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


def admits_body(setup: SceneSetup, q, voxel: float = 0.05, n_yaw: int = 32) -> bool:
    """Whether the free space admits the body between a query's start and goal: they are joined
    through cells (``voxel`` metres) over mapped ground (``foci inspect``'s test) where the body
    box fits at some yaw of ``n_yaw`` (:func:`foci_ros.passage.configuration_space` over the
    whole map, the planner's obstacles and body band), each end within a cell of such a cell. A
    necessary condition for a plan that stays in the mapped rooms, independent of how the
    planner searches."""
    import numpy as np
    from scipy import ndimage

    from ..guess import mapped_ground
    from ..passage import configuration_space, passage_occupancy
    from .inspect import GROUND_RADIUS_M
    p = setup.foci
    grid = p.world.grid
    means, covs, use = p.world.obstacles()
    lo, hi = p.bounds
    v = voxel
    while np.prod(np.ceil((hi[:2] - lo[:2]) / v)) * n_yaw > 8_000_000:
        v *= 1.5
    occ = passage_occupancy(means, covs, use, lo=lo[:2], hi=hi[:2], voxel=v, z_band=grid.z_band,
                            sigma_extent=p.config.check.sigma_extent)
    some = (~configuration_space(occ, n_yaw, p.robot.box_size, p.robot.box_offset)).any(axis=0)
    g_use, g_reach = p.world.ground()
    some &= mapped_ground(means, g_use, occ.origin, occ.voxel, occ.shape, GROUND_RADIUS_M, ground_reach=g_reach)  # over the floor
    labels, _ = ndimage.label(some, structure=np.ones((3, 3), bool))

    def label_near(xy) -> set:
        c = occ.cell_of(xy)[0]
        sl = tuple(slice(max(int(a) - 1, 0), int(a) + 2) for a in c)
        return set(np.unique(labels[sl]).tolist()) - {0}
    return bool(label_near(q.start[:2]) & label_near(q.goal[:2]))


def admit_table(rows: Sequence[dict]) -> str:
    """Markdown: per scene and FOCI method, queries over mapped ground, queries whose free space
    admits the body, and the method's collision-free successes among those."""
    lines = ["| scene | method | queries over mapped ground | free space admits the body | "
             "collision-free among those | of which over mapped ground all the way |", "|---|---|---|---|---|---|"]
    keys = list(dict.fromkeys((r["scene"], r["method"]) for r in rows if r["method"].startswith("foci")))
    for scene, method in keys:
        sel = [r for r in rows if r["scene"] == scene and r["method"] == method]
        adm = [r for r in sel if r.get("admits_body")]
        ok = [r for r in adm if r["success"]]
        pct = f" ({100 * len(ok) / len(adm):.0f} %)" if adm else ""
        inside = sum(1 for r in ok if (r.get("path_over_ground") or 0.0) >= 1.0)
        lines.append(f"| {scene} | {method} | {sum(1 for r in sel if r.get('over_ground'))}/{len(sel)} | "
                     f"{len(adm)}/{len(sel)} | {len(ok)}/{len(adm)}{pct} | {inside}/{len(ok)} |")
    return "\n".join(lines)


def scene_tables(rows: Sequence[dict]) -> str:
    """The tables ``foci eval --scene`` adds to the suite's: :func:`offender_table` and
    :func:`admit_table`."""
    return offender_table(rows) + "\n\n" + admit_table(rows)


def evaluate_scenes(paths: Sequence[str], cfg: FociConfig, n: int, *, seed: int = 0,
                    measures: Sequence[str] | None = None, astar: bool = True,
                    log: Callable[[str], None] | None = None,
                    over_ground: bool = True) -> tuple[list[dict], dict, dict]:
    """Plan ``n`` sampled queries on each scene file, once per measure.

    Args:
        paths: scene files (PLY splats or point maps, loaded by :func:`foci_ros.maps.load_configured`).
        cfg: the configuration (its ``collision.measure`` is the method ``foci``).
        n: queries per scene (>= 1).
        seed: sampling seed.
        measures: measures to run (default: the configured one only).
        astar: also judge the A* guess alone.
        log: progress sink.
        over_ground: sample over mapped ground (False: anywhere in the bounding box, as before;
            kept to measure what that sampler gave).

    Returns:
        ``(rows, setups by scene label (configured measure), meta)``.

    Raises:
        ValueError: bad arguments; RuntimeError: too few free queries in a scene.
    """
    import numpy as np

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
        apart = ref.diagonal_m / 3.0
        if over_ground:
            cells, _ = ground_cells(ref)
            if len(cells):
                apart = min(apart, 0.5 * float(np.linalg.norm(np.ptp(cells, axis=0))))
        queries = sample_queries(ref, n, seed, min_distance=apart, max_tries=MAX_TRIES, over_ground=over_ground)
        inside = queries_over_ground(ref, queries)
        ground = ground_test(ref)
        admits = [admits_body(ref, q) for q in queries]
        ref.extra.update(queries_over_ground=inside, queries_admit_body=int(sum(admits)), min_distance_m=apart)
        log(f"{label}: {len(ref.foci.scene)} Gaussians, diagonal {ref.diagonal_m:.2f} m, "
            f"{len(queries)} queries >= {apart:.2f} m apart ({'over mapped ground' if over_ground else 'anywhere'}"
            f": {inside} with mapped ground under start and goal; {sum(admits)} whose free space admits the "
            f"body); measures {', '.join(str(m) for m in measures)}")
        for q, adm in zip(queries, admits):
            out = []
            for m, st in per.items():
                r = run_foci(st, q, "foci")
                r["method"] = "foci" if m == base or m is None else f"foci_{m}"
                r["measure"] = m
                r["offender"] = offender(st, r["poses"]) if not r["collision_free"] else None
                out.append(r)
            if astar:
                out.append(run_astar(ref, q))
            on = queries_over_ground(ref, [q]) == 1
            for r in out:
                r["admits_body"], r["over_ground"] = adm, on
                poses = np.asarray(r["poses"], dtype=np.float64).reshape(-1, 4)
                r["path_over_ground"] = float(ground(poses[:, :2]).mean()) if len(poses) else None
            rows.extend(out)
            log(f"  q{q.index}: " + " | ".join(
                f"{r['method']} {'ok' if r['success'] else r['code']} {r['solve_time_s']:.2f}s"
                for r in out))
    meta = run_meta(rows, setups, t_all, load_start, ompl=None, ompl_error="not run (--scene)",
                    seed=seed, measures=measures, queries=n, sampler="over_ground" if over_ground else "bbox",
                    queries_over_ground={k: v.extra.get("queries_over_ground") for k, v in setups.items()},
                    queries_admit_body={k: v.extra.get("queries_admit_body") for k, v in setups.items()})
    return rows, setups, meta
