"""``foci prepare IN.ply OUT.ply``: turn a raw capture into a map-frame splat (z up, ground at
z = 0, metres) plus the matching ROS parameter files.

Steps, each reported (how many Gaussians it removed, the angle levelled):

1. opacity filter (``--min-opacity``, faint floaters);
2. up axis and ground plane (:func:`foci_ros.tools.capture.estimate_ground`; ``--up``);
3. scale (``--scale S`` or ``--scale-from X1 Y1 Z1 X2 Y2 Z2 METRES``, file-frame points) and the
   transform (``--level`` removes the ground's tilt);
4. size filter (``--max-scale``, metres, after scaling);
5. crop (``--crop XMIN YMIN ZMIN XMAX YMAX ZMAX``, metres, map frame);
6. isolated Gaussians (``--outliers statistical|radius|none``, Open3D's outlier removal).

Writes ``OUT.ply`` (map frame, identity transform), ``OUT.yaml`` (``/**: ros__parameters:
scene:`` loading OUT.ply) and ``OUT.raw.yaml`` (loading IN.ply with ``scene.transform`` /
``scene.scale`` / crop / filters, which reproduce OUT.ply except step 6, which has no parameter).
A capture that is not a usable map (almost all faint, no ground plane, nothing left) is refused
with one line and exit code 2; nothing is written then.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from .capture import (AXES, CaptureError, apply_transform, estimate_ground, join_up_argument, map_transform,
                      scale_from_points)

__all__ = ["prepare", "main", "parameter_yaml"]

#: A prepared map must keep at least this many Gaussians.
MIN_KEPT = 100


def _outliers(means: np.ndarray, mode: str, nb: int, std_ratio: float, radius: float) -> np.ndarray:
    """Keep-mask (N,) of the outlier step (Open3D, imported here)."""
    if mode == "none":
        return np.ones(len(means), dtype=bool)
    import open3d as o3d  # lazy: only this step needs it

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(means.astype(np.float64)))
    if mode == "statistical":
        _, idx = pc.remove_statistical_outlier(nb_neighbors=nb, std_ratio=std_ratio)
    else:
        _, idx = pc.remove_radius_outlier(nb_points=nb, radius=radius)
    keep = np.zeros(len(means), dtype=bool)
    keep[np.asarray(idx, dtype=np.int64)] = True
    return keep


def parameter_yaml(scene_params: dict, comments: list[str]) -> str:
    """A ROS 2 parameter file (root key ``/**``) holding ``scene.*`` values."""
    import yaml

    body = yaml.safe_dump({"/**": {"ros__parameters": {"scene": scene_params}}},
                          default_flow_style=None, sort_keys=False, width=200)
    return "".join(f"# {c}\n" for c in comments) + body


def prepare(src: str, dst: str, *, up: str = "auto", level: bool = False, scale: float | None = None,
            scale_from: list[float] | None = None, crop: list[float] | None = None,
            min_opacity: float = 0.1, max_scale: float = 3.0, outliers: str = "statistical",
            nb_neighbors: int = 20, std_ratio: float = 2.0, radius: float = 0.1,
            log=print) -> dict:
    """Prepare ``src`` (raw capture PLY) into ``dst`` (map-frame PLY) + ``.yaml`` / ``.raw.yaml``.

    Args: as the CLI options (metres for ``max_scale``, ``crop`` and ``radius``).

    Returns:
        The report (JSON-ready): steps, counts, ground estimate, transform, scale, output paths.

    Raises:
        CaptureError: not a usable map (nothing is written).
        ValueError / SplatError: bad arguments or file.
    """
    from ..ply import load_ply, save_ply

    if up != "auto" and up not in AXES:
        raise ValueError(f"--up must be auto or one of {', '.join(AXES)}, got {up!r}")
    if scale is not None and scale_from is not None:
        raise ValueError("give --scale or --scale-from, not both")
    if scale is not None and not (scale > 0 and math.isfinite(scale)):
        raise ValueError(f"--scale must be a positive number, got {scale}")
    if crop is not None:
        c = np.asarray(crop, dtype=np.float64)
        if c.shape != (6,) or not np.all(np.isfinite(c)) or np.any(c[:3] >= c[3:]):
            raise ValueError("--crop needs XMIN YMIN ZMIN XMAX YMAX ZMAX with each min < max")
    if not 0.0 <= min_opacity <= 1.0:
        raise ValueError(f"--min-opacity must be in [0, 1], got {min_opacity}")
    if not max_scale > 0:
        raise ValueError(f"--max-scale must be positive, got {max_scale}")
    dst_p = Path(dst)
    if dst_p.suffix.lower() != ".ply":
        raise ValueError(f"output must be a .ply file, got {dst}")
    if Path(src).resolve() == dst_p.resolve():
        raise ValueError("output would overwrite the input")
    raw = load_ply(src)
    n0 = len(raw)
    steps: list[dict] = []

    def step(name: str, keep: np.ndarray, detail: str = "") -> None:
        nonlocal cur
        removed = int(np.count_nonzero(~keep))
        cur = cur.subset(keep) if removed else cur
        steps.append({"step": name, "removed": removed, "left": len(cur), "detail": detail})
        log(f"  {name:10s} removed {removed:8d}, {len(cur):8d} left{'  (' + detail + ')' if detail else ''}")
        if len(cur) < MIN_KEPT:
            raise CaptureError(f"not a usable map: only {len(cur)} of {n0} Gaussians left after "
                               f"the {name} step (need >= {MIN_KEPT})")

    log(f"{src}: {n0} Gaussians")
    cur = raw
    est = estimate_ground(raw.means, raw.opacities, up=up)   # on the unfiltered capture
    step("opacity", raw.opacities >= min_opacity, f"opacity >= {min_opacity:g}")
    if scale_from is not None:
        s = scale_from_points(scale_from[:3], scale_from[3:6], scale_from[6])
        s_detail = f"--scale-from: {scale_from[6]:g} m over {scale_from[6] / s:.4g} units"
    else:
        s = 1.0 if scale is None else float(scale)
        s_detail = "--scale" if scale is not None else "no scale given: file units taken as metres"
    t = map_transform(est, s, level=level)
    lev = est.tilt_deg if level else 0.0
    log(f"  up axis    {est.up_axis} ({'estimated' if est.up_auto else 'given'}); ground plane "
        f"holds {est.inliers} of {est.n_opaque} opaque Gaussians; tilt {est.tilt_deg:.2f} deg "
        f"({'levelled' if level else 'not levelled: pass --level'})")
    log(f"  scale      {s:.6g} m per unit ({s_detail})")
    cur = apply_transform(cur, t, s)
    step("max-scale", cur.scales.max(axis=1) <= max_scale, f"largest sigma <= {max_scale:g} m")
    if crop is not None:
        box = np.all((cur.means >= np.asarray(crop[:3])) & (cur.means <= np.asarray(crop[3:])), axis=1)
        step("crop", box, f"box {list(crop[:3])} - {list(crop[3:])} m")
    detail = {"statistical": f"{nb_neighbors} neighbours, std ratio {std_ratio:g}",
              "radius": f">= {nb_neighbors} neighbours within {radius:g} m", "none": "off"}.get(outliers)
    if detail is None:
        raise ValueError(f"--outliers must be statistical, radius or none, got {outliers!r}")
    step("outliers", _outliers(cur.means, outliers, nb_neighbors, std_ratio, radius), detail)
    cur.name = dst_p.stem
    dst_p.parent.mkdir(parents=True, exist_ok=True)
    save_ply(cur, dst_p)
    lo, hi = cur.bounds()
    identity = np.eye(4).reshape(-1).tolist()
    prepared = {"splat_path": str(dst_p.resolve()), "scale": 1.0, "transform": identity,
                "min_opacity": float(min_opacity), "max_scale": float(max_scale)}
    raw_params = {"splat_path": str(Path(src).resolve()), "scale": float(s),
                  "transform": [float(v) for v in t.reshape(-1)],
                  "min_opacity": float(min_opacity), "max_scale": float(max_scale)}
    if crop is not None:
        raw_params["crop_min"] = [float(v) for v in crop[:3]]
        raw_params["crop_max"] = [float(v) for v in crop[3:]]
    yaml_p, raw_yaml_p = dst_p.with_suffix(".yaml"), dst_p.with_suffix(".raw.yaml")
    head = [f"foci prepare {src} -> {dst}", f"map frame: z up, ground at z = 0, metres; bbox "
            f"{np.round(lo, 2).tolist()} - {np.round(hi, 2).tolist()}"]
    yaml_p.write_text(parameter_yaml(prepared, head + ["loads the prepared PLY (identity transform)"]))
    n_out = next(x["removed"] for x in steps if x["step"] == "outliers")
    raw_yaml_p.write_text(parameter_yaml(raw_params, head + [
        "loads the RAW capture with the same transform, scale, filters and crop",
        f"(the outlier step removed {n_out} Gaussians; it has no scene.* parameter, so this "
        "file keeps them)"]))
    log(f"wrote {dst_p} ({len(cur)} Gaussians, bbox {np.round(lo, 2).tolist()} - "
        f"{np.round(hi, 2).tolist()} m), {yaml_p}, {raw_yaml_p}")
    return {"input": str(src), "output": str(dst_p), "yaml": str(yaml_p), "raw_yaml": str(raw_yaml_p),
            "n_input": n0, "n_output": len(cur), "steps": steps, "ground": est.to_dict(),
            "levelled_deg": float(lev), "scale": float(s), "transform": t.tolist(),
            "bbox_min": lo.tolist(), "bbox_max": hi.tolist()}


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``foci prepare``."""
    p = argparse.ArgumentParser(prog="foci prepare", description=(
        "Turn a raw 3DGS capture into a map-frame splat (z up, ground at z = 0, metres) and the "
        "matching parameter YAML."))
    p.add_argument("input", help="raw capture (3DGS PLY)")
    p.add_argument("output", help="prepared PLY to write (OUT.yaml and OUT.raw.yaml next to it)")
    p.add_argument("--up", default="auto", choices=("auto",) + AXES,
                   help="file axis that points up (default: estimated)")
    p.add_argument("--level", action="store_true", help="remove the ground plane's tilt")
    p.add_argument("--scale", type=float, help="metres per file unit")
    p.add_argument("--scale-from", type=float, nargs=7, metavar=("X1", "Y1", "Z1", "X2", "Y2", "Z2", "METRES"),
                   help="scale from two file-frame points a known distance apart")
    p.add_argument("--crop", type=float, nargs=6, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                   help="keep means inside this map-frame box, metres")
    p.add_argument("--min-opacity", type=float, default=0.1, help="drop fainter Gaussians (default 0.1)")
    p.add_argument("--max-scale", type=float, default=3.0,
                   help="drop Gaussians whose largest sigma exceeds this, metres (default 3)")
    p.add_argument("--outliers", default="statistical", choices=("statistical", "radius", "none"),
                   help="isolated-Gaussian removal (Open3D; default statistical)")
    p.add_argument("--neighbours", type=int, default=20,
                   help="neighbours of the outlier test (default 20)")
    p.add_argument("--std-ratio", type=float, default=2.0, help="statistical: std ratio (default 2)")
    p.add_argument("--radius", type=float, default=0.1, help="radius: metres (default 0.1)")
    p.add_argument("--json", help="write the report as JSON")
    return p


def main(argv: list[str] | None = None) -> int:
    """``foci prepare``: 0 written, 2 refused or bad input (one line on stderr)."""
    args = build_parser().parse_args(join_up_argument(sys.argv[1:] if argv is None else list(argv)))
    from ..splat import SplatError
    try:
        if args.neighbours < 1:
            raise ValueError("--neighbours must be at least 1")
        report = prepare(args.input, args.output, up=args.up, level=args.level, scale=args.scale,
                         scale_from=args.scale_from, crop=args.crop, min_opacity=args.min_opacity,
                         max_scale=args.max_scale, outliers=args.outliers,
                         nb_neighbors=args.neighbours, std_ratio=args.std_ratio, radius=args.radius)
    except CaptureError as exc:
        print(f"foci prepare: refused: {exc}", file=sys.stderr)
        return 2
    except (SplatError, ValueError, OSError) as exc:
        print(f"foci prepare: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(report, indent=1))
        except OSError as exc:
            print(f"foci prepare: error: {exc}", file=sys.stderr)
            return 2
    return 0
