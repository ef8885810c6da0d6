"""Tables and plots of ``foci eval``: per-method summaries, paired comparisons, failures, and
the top-down plots of example queries."""
from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Sequence

import numpy as np

from ..check import densify
from .eval_common import CHECK_SPACING_M, CHECK_SPACING_RAD, method_order

if TYPE_CHECKING:
    from .eval_common import SceneSetup


# ------------------------------------------------------------------------------------ tables
def _median(values: Iterable[float]) -> float:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    return float(np.median(v)) if len(v) else math.nan


def summarize(rows: Sequence[dict]) -> list[dict[str, Any]]:
    """One summary per (scene, method), plus ``scene='all'`` over every scene.

    Medians of path length (relative to the scene's bounding-box diagonal), min clearance and
    max yaw rate are over the method's successful queries; the median solve time is over all of
    its queries (for RRT* that is its budget).
    """
    out = []
    scene_names = list(dict.fromkeys(r["scene"] for r in rows)) + ["all"]
    for scene in scene_names:
        for method in method_order(rows):
            sel = [r for r in rows if r["method"] == method and (scene == "all" or r["scene"] == scene)]
            if not sel:
                continue
            ok = [r for r in sel if r["success"]]
            out.append({
                "scene": scene, "method": method, "n": len(sel), "n_success": len(ok),
                "success_rate": len(ok) / len(sel),
                "median_solve_time_s": _median(r["solve_time_s"] for r in sel),
                "median_first_solution_s": _median(r.get("time_to_first_solution_s") for r in ok)
                if method.startswith("rrtstar") else math.nan,
                "median_path_length_rel": _median(r["path_length_rel"] for r in ok),
                "median_path_length_m": _median(r["path_length_m"] for r in ok),
                "median_min_clearance_m": _median(r["min_clearance_m"] for r in ok),
                "median_max_yaw_rate_rps": _median(r["max_yaw_rate_rps"] for r in ok),
            })
    return out


def paired(rows: Sequence[dict], reference: str = "foci") -> list[dict[str, Any]]:
    """Per method: on queries both it and ``reference`` solved, median path-length ratio to the
    reference and median clearance difference (method - reference)."""
    ref = {(r["scene"], r["query"]): r for r in rows if r["method"] == reference and r["success"]}
    out = []
    for method in method_order(rows):
        if method == reference:
            continue
        both = [(r, ref[(r["scene"], r["query"])]) for r in rows
                if r["method"] == method and r["success"] and (r["scene"], r["query"]) in ref]
        out.append({"method": method, "n_common": len(both),
                    "median_length_ratio": _median(a["path_length_m"] / b["path_length_m"]
                                                   for a, b in both if b["path_length_m"] > 0),
                    "median_clearance_diff_m": _median(a["min_clearance_m"] - b["min_clearance_m"]
                                                       for a, b in both)})
    return out


def _fmt(v: float, digits: int) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def markdown_table(summary: Sequence[dict]) -> str:
    """The paper-style table (one row per scene and method) as GitHub markdown."""
    lines = ["| scene | method | success | solve time [s] (median) | RRT* first solution [s] | "
             "path length / scene diagonal | min safety distance [m] | max yaw rate [rad/s] |",
             "|---|---|---|---|---|---|---|---|"]
    for s in summary:
        lines.append(
            f"| {s['scene']} | {s['method']} | {s['n_success']}/{s['n']} "
            f"({100 * s['success_rate']:.0f}%) | {_fmt(s['median_solve_time_s'], 2)} | "
            f"{_fmt(s['median_first_solution_s'], 2)} | {_fmt(s['median_path_length_rel'], 3)} | "
            f"{_fmt(s['median_min_clearance_m'], 3)} | {_fmt(s['median_max_yaw_rate_rps'], 2)} |")
    return "\n".join(lines)


def markdown_paired(pairs: Sequence[dict], reference: str = "foci") -> str:
    """Paired comparison against the reference method as markdown."""
    lines = [f"| method | queries solved by both it and {reference} | median length ratio "
             f"(method / {reference}) | median clearance difference [m] |", "|---|---|---|---|"]
    for p in pairs:
        lines.append(f"| {p['method']} | {p['n_common']} | {_fmt(p['median_length_ratio'], 3)} | "
                     f"{_fmt(p['median_clearance_diff_m'], 3)} |")
    return "\n".join(lines)


def failures(rows: Sequence[dict], method: str = "foci") -> list[dict]:
    """Failed queries of ``method`` with what every other method did on the same query."""
    out = []
    for r in rows:
        if r["method"] != method or r["success"]:
            continue
        others = {o["method"]: o["success"] for o in rows
                  if o["scene"] == r["scene"] and o["query"] == r["query"] and o["method"] != method}
        out.append({"scene": r["scene"], "query": r["query"], "code": r["code"],
                    "message": r["message"], "min_clearance_m": r["min_clearance_m"],
                    "solve_time_s": r["solve_time_s"], "others": others})
    return out


# ------------------------------------------------------------------------------------ plots
#: Colours per method in the plots.


# ------------------------------------------------------------------------------------ plots
#: Colours per method in the plots.
COLOURS = {"foci": "tab:blue", "fixed_orientation": "tab:orange", "astar": "tab:green",
           "rrtstar_same": "tab:purple"}


_EXTRA_COLOURS = ("tab:red", "tab:brown", "tab:pink", "tab:olive")


def _box_outline(pose: np.ndarray, size: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(5, 2) closed outline of the body box footprint at pose [x, y, z, yaw]."""
    c, s = math.cos(pose[3]), math.sin(pose[3])
    hx, hy = size[0] / 2, size[1] / 2
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy], [hx, hy]]) + offset[:2]
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + pose[:2]


def plot_scene(path: str | Path, setup: SceneSetup, rows: Sequence[dict], title: str = "",
               max_points: int = 40_000, box_every_m: float = 1.0,
               view_margin_m: float = 1.5,
               view: tuple[Sequence[float], Sequence[float]] | None = None) -> None:
    """Top-down PNG of one query: Gaussians near body height and every method's path.

    Args:
        path: output PNG.
        setup: the scene.
        rows: the rows of ONE query (one per method).
        title: figure title.
        max_points: Gaussians drawn at most (random subset).
        box_every_m: the optimisers' body box is drawn every this many metres of their path.
        view_margin_m: the view spans every path, start and goal plus this margin, metres.
        view: explicit (lo (2,), hi (2,)) x-y window instead, metres.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = setup.foci.scene
    h = setup.height
    box = setup.foci.robot.box_size
    off = setup.foci.robot.box_offset
    # view: every path, start and goal plus a margin, inside the scene's bounds
    xy = [np.asarray(r["poses"], dtype=np.float64).reshape(-1, 4)[:, :2] for r in rows]
    xy.append(np.array([rows[0]["start"][:2], rows[0]["goal"][:2]]))
    xy = np.vstack(xy)
    lo_s, hi_s = setup.foci.bounds
    lo = np.maximum(xy.min(axis=0) - view_margin_m, lo_s[:2])
    hi = np.minimum(xy.max(axis=0) + view_margin_m, hi_s[:2])
    if view is not None:
        lo, hi = np.asarray(view[0], dtype=np.float64), np.asarray(view[1], dtype=np.float64)
    for a, b in ((1, 0), (0, 1)):  # keep the view's aspect ratio within [0.45, 1 / 0.45]
        need = 0.45 * (hi[b] - lo[b]) - (hi[a] - lo[a])
        if need > 0:
            lo[a] = max(lo[a] - need / 2, lo_s[a])
            hi[a] = min(hi[a] + need / 2, hi_s[a])
    band = np.abs(sc.means[:, 2] - h) <= box[2] / 2 + 0.1
    pts = sc.means[band & (sc.opacities >= setup.foci.config.scene.min_opacity), :2]
    pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    aspect = (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9)
    fig, ax = plt.subplots(figsize=(6.5, max(2.5, min(6.5, 6.5 * aspect))), dpi=80)
    ax.scatter(pts[:, 0], pts[:, 1], s=1.5, c="0.45", linewidths=0, rasterized=True,
               label="Gaussians near body height")
    extra = iter(_EXTRA_COLOURS)
    for r in rows:
        poses = np.asarray(r["poses"], dtype=np.float64).reshape(-1, 4)
        colour = COLOURS.get(r["method"]) or next(extra, "k")
        if len(poses) == 0:
            ax.plot([], [], " ", label=f"{r['method']} ({r['code']}, no path)")
            continue
        style = "-" if r["success"] else ":"
        label = f"{r['method']} ({'ok' if r['success'] else r['code']}, " \
                f"clear. {_fmt(r['min_clearance_m'], 2)} m)"
        ax.plot(poses[:, 0], poses[:, 1], style, c=colour, lw=1.6, label=label)
        if r["method"] in ("foci", "fixed_orientation"):
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1))])
            marks = np.searchsorted(s, np.arange(0.0, s[-1] + 1e-9, box_every_m))
            for i in np.unique(np.r_[marks.clip(0, len(poses) - 1), len(poses) - 1]):
                o = _box_outline(poses[i], box, off)
                ax.plot(o[:, 0], o[:, 1], "-", c=colour, lw=0.6, alpha=0.8)
    q = rows[0]
    for p, mk, c, name in ((q["start"], "o", "k", "start"), (q["goal"], "*", "tab:red", "goal")):
        ax.plot(p[0], p[1], mk, c=c, ms=8, label=name)
        ax.arrow(p[0], p[1], 0.6 * math.cos(p[3]), 0.6 * math.sin(p[3]), width=0.03, color=c)
    ax.set_aspect("equal")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def _query_rows(rows: Sequence[dict], scene: str, query: int) -> list[dict]:
    return [r for r in rows if r["scene"] == scene and r["query"] == query]


def pick_examples(rows: Sequence[dict], scene: str) -> list[tuple[str, int]]:
    """Queries to plot for a scene: ``[("example", q), ("foci_fail", q)?, ("fixed_fail", q)?]``.

    The example is the query (among those with the most methods run) where FOCI succeeded and
    the most other methods differ from it; then FOCI's first failure and the first query FOCI
    solved but the fixed-orientation variant did not, if any.
    """
    queries = sorted({r["query"] for r in rows if r["scene"] == scene})
    if not queries:
        return []

    def score(q: int) -> tuple:
        qr = _query_rows(rows, scene, q)
        foci = next((r for r in qr if r["method"] == "foci"), None)
        ok = bool(foci and foci["success"])
        differ = sum(1 for r in qr if r["method"] != "foci" and r["success"] != ok)
        return (len(qr), ok, differ, -q)

    out = [("example", max(queries, key=score))]
    fail = [r["query"] for r in rows if r["scene"] == scene and r["method"] == "foci" and not r["success"]]
    if fail:
        out.append(("foci_fail", min(fail)))
    ok = {r["query"] for r in rows if r["scene"] == scene and r["method"] == "foci" and r["success"]}
    fixed_fail = [r for r in rows if r["scene"] == scene and r["method"] == "fixed_orientation"
                  and not r["success"] and r["query"] in ok and r["poses"]
                  and r["min_clearance_m"] is not None and math.isfinite(r["min_clearance_m"])]
    if fixed_fail:
        out.append(("fixed_fail", min(fixed_fail, key=lambda r: r["min_clearance_m"])["query"]))
    return out


def write_plots(report_dir: str | Path, rows: Sequence[dict], setups: dict[str, SceneSetup]) -> list[Path]:
    """``eval_<scene>.png`` in ``report_dir``, plus ``eval_<scene>_foci_fail.png`` (FOCI's first
    failure) and ``eval_<scene>_fixed_fail.png`` (a close-up of the worst fixed-orientation
    collision on a query FOCI solved) where there are such queries."""
    d = Path(report_dir)
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for scene, setup in setups.items():
        tag = "".join(c if c.isalnum() or c in "-_" else "_" for c in scene)
        for kind, q in pick_examples(rows, scene):
            qr = _query_rows(rows, scene, q)
            if kind == "fixed_fail":
                # close-up of where the fixed-orientation body collides, next to FOCI's pass
                qr = [r for r in qr if r["method"] in ("foci", "fixed_orientation")]
                fixed = next(r for r in qr if r["method"] == "fixed_orientation")
                rep = setup.checker.check(densify(np.asarray(fixed["poses"]), CHECK_SPACING_M,
                                                  CHECK_SPACING_RAD))
                c = rep.worst_pose[:2]
                name = f"eval_{tag}_fixed_fail.png"
                plot_scene(d / name, setup, qr, box_every_m=0.25, view=(c - 1.5, c + 1.5),
                           title=f"{scene}, query {q}: fixed orientation collides "
                                 f"({rep.min_clearance_m:.3f} m at x = {c[0]:.2f}, y = {c[1]:.2f}); "
                                 f"FOCI passes")
            else:
                name = f"eval_{tag}.png" if kind == "example" else f"eval_{tag}_foci_fail.png"
                plot_scene(d / name, setup, qr, title=f"{scene}, query {q}" +
                           (" (a FOCI failure)" if kind == "foci_fail" else ""))
            written.append(d / name)
    return written


# -------------------------------------------------------------------------------------- CLI
