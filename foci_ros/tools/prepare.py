"""``foci prepare IN OUT.ply``: turn a raw capture (a 3DGS PLY or a point map) into a map-frame
splat (z up, ground at z = 0, metres) plus the matching ROS parameter files.

Steps, each reported (how many Gaussians it removed, the angle levelled):

1. opacity filter (``--min-opacity``, faint floaters; 3DGS only);
2. up axis and ground plane (:func:`foci_ros.tools.capture.estimate_ground`, by evidence; ``--up``);
3. scale (``--scale S`` or ``--scale-from X1 Y1 Z1 X2 Y2 Z2 METRES``, file-frame points) and the
   transform (``--level`` removes the ground's tilt);
4. size filter (``--max-scale``, metres, after scaling);
5. crop (``--crop XMIN YMIN ZMIN XMAX YMAX ZMAX``, metres, map frame);
6. a point map's Gaussians: ``scene.knn`` neighbour covariances with the ``scene.min_sigma`` floor,
   fitted in the map frame after the crop (:func:`foci_ros.maps.gaussians_from_points`, the
   loader's own function), so the written map is the one the planner loads from the raw points;
7. isolated Gaussians (``--outliers statistical|radius|none``, Open3D's outlier removal).

Writes ``OUT.ply`` (map frame, identity transform; its header carries :data:`PREPARED_COMMENT`, so
``foci inspect`` takes it as it is), ``OUT.yaml`` (``/**: ros__parameters: scene:`` loading OUT.ply)
and ``OUT.raw.yaml`` (loading IN with ``scene.transform`` / ``scene.scale`` / crop / filters and, for a
point map, ``scene.knn`` / ``min_sigma`` / ``point_layout``, which reproduce OUT.ply except step 7,
which has no parameter). A capture that is not a usable map (almost all faint, an unclear up axis,
no ground plane, nothing left) is refused with one line and exit code 2; nothing is written then.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from .capture import (AXES, CaptureError, apply_transform, estimate_ground, gather_evidence, join_up_argument,
                      map_transform, metric_check, scale_from_points)

__all__ = ["prepare", "main", "parameter_yaml", "mark_prepared", "prepared_reason", "PREPARED_COMMENT"]

#: A prepared map must keep at least this many Gaussians.
MIN_KEPT = 100
#: The PLY header comment that marks a map written by ``foci prepare`` (its frame is the map frame).
PREPARED_COMMENT = "foci_ros prepared map: map frame, z up, ground at z = 0, metres"


def mark_prepared(path: str | Path) -> None:
    """Add :data:`PREPARED_COMMENT` to the header of the PLY at ``path`` (after its format line).

    The file is rewritten through a temporary file beside it and replaced atomically.
    """
    import os
    import shutil

    p = Path(path)
    with open(p, "rb") as src:
        head = src.read(1 << 16)
        cut = head.find(b"\n", head.find(b"format ")) + 1
        if not head.startswith(b"ply") or cut <= 0:
            raise ValueError(f"{p}: not a PLY file")
        tmp = p.with_name(p.name + ".tmp")
        with open(tmp, "wb") as dst:
            dst.write(head[:cut] + f"comment {PREPARED_COMMENT}\n".encode("ascii") + head[cut:])
            shutil.copyfileobj(src, dst, 1 << 20)
    os.replace(tmp, p)


def prepared_reason(path: str | Path) -> str | None:
    """Why ``path`` is a map ``foci prepare`` wrote (taken as it is: z up, ground at z = 0,
    metres), or None: its PLY header carries :data:`PREPARED_COMMENT`, or the ``.yaml`` beside it
    loads it with scale 1 and the identity transform (as prepare writes it)."""
    p = Path(path)
    if p.suffix.lower() != ".ply" or not p.is_file():
        return None
    try:
        with open(p, "rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return None
    end = head.find(b"end_header")
    if head.startswith(b"ply") and end > 0 and f"comment {PREPARED_COMMENT}".encode() in head[:end]:
        return "its PLY header says foci prepare wrote it"
    side = p.with_suffix(".yaml")
    if side.is_file():
        import yaml

        try:
            scene = yaml.safe_load(side.read_text())["/**"]["ros__parameters"]["scene"]
            same = Path(scene["splat_path"]).resolve() == p.resolve()
            ident = np.allclose(np.asarray(scene.get("transform", np.eye(4).ravel()), float).reshape(4, 4),
                                np.eye(4)) and float(scene.get("scale", 1.0)) == 1.0
        except (OSError, ValueError, KeyError, TypeError, AttributeError, yaml.YAMLError):
            return None
        if same and ident:
            return f"{side.name} beside it loads it in the map frame (identity transform)"
    return None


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
            config=None, log=print) -> dict:
    """Prepare ``src`` (raw capture) into ``dst`` (map-frame PLY) + ``.yaml`` / ``.raw.yaml``.

    ``src`` is a 3DGS PLY or a point map (a PLY of x y z, ``.pcd``, ``.bin``, ``.npy`` / ``.npz``,
    ``.vtk``). A point map becomes the Gaussians the planner would load from it: ``scene.knn``
    neighbour covariances with the ``scene.min_sigma`` floor (``config``'s scene section,
    default the built-in defaults), fitted in the map frame after the transform and the crop, so
    that ``OUT.yaml`` (the written Gaussians) and ``OUT.raw.yaml`` (the raw points with the same
    transform, scale, crop, ``scene.knn``, ``scene.min_sigma`` and ``scene.point_layout``) load the
    same map.

    Args: as the CLI options (metres for ``max_scale``, ``crop`` and ``radius``); ``config``: a
    FociConfig (its scene section for point maps).

    Returns:
        The report (JSON-ready): steps, counts, ground estimate, transform, scale, output paths.

    Raises:
        CaptureError: not a usable map (nothing is written).
        ValueError / SplatError: bad arguments or file.
    """
    from ..config import FociConfig
    from ..maps import check_map_format, gaussians_from_points, is_point_map, point_map_points
    from ..ply import load_ply, save_ply
    from ..scans import load_scan
    from ..splat import SplatError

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
    check_map_format(src)
    point_map = is_point_map(src)
    scene_cfg = (config or FociConfig()).scene
    if point_map:
        try:
            pts = load_scan(src, layout=scene_cfg.point_layout)
        except ValueError as exc:
            raise SplatError(str(exc)) from None
        means, opac = pts, np.ones(len(pts))
        raw = None
    else:
        raw = load_ply(src)
        means, opac = raw.means, raw.opacities
    n0 = len(means)
    steps: list[dict] = []

    def record(name: str, removed: int, left: int, detail: str = "") -> None:
        steps.append({"step": name, "removed": int(removed), "left": int(left), "detail": detail})
        log(f"  {name:10s} removed {removed:8d}, {left:8d} left{'  (' + detail + ')' if detail else ''}")
        if left < MIN_KEPT:
            raise CaptureError(f"not a usable map: only {left} of {n0} Gaussians left after "
                               f"the {name} step (need >= {MIN_KEPT})")

    def step(name: str, keep: np.ndarray, detail: str = "") -> None:
        nonlocal cur
        removed = int(np.count_nonzero(~keep))
        cur = cur.subset(keep) if removed else cur
        record(name, removed, len(cur), detail)

    log(f"{src}: {n0} {'points' if point_map else 'Gaussians'}")
    if scale_from is not None:
        s = scale_from_points(scale_from[:3], scale_from[3:6], scale_from[6])
        s_detail = f"--scale-from: {scale_from[6]:g} m over {scale_from[6] / s:.4g} units"
    else:
        s = 1.0 if scale is None else float(scale)
        s_detail = "--scale" if scale is not None else "no scale given: file units taken as metres"
    scale_given = scale is not None or scale_from is not None
    opaque = means[opac >= 0.3]
    ev = gather_evidence(src, opaque if len(opaque) else means, point_map=point_map,
                         metres_per_unit=s if scale_given else None)
    est = estimate_ground(means, opac, up=up, sensors=ev.sensors, camera_up=ev.camera_up,
                          metres_per_unit=ev.metres_per_unit)   # on the unfiltered capture
    t = map_transform(est, s, level=level)
    lev = est.tilt_deg if level else 0.0
    ru = est.runner_up
    log(f"  up axis    {est.up_axis} ({'by evidence' if est.up_auto else 'given'}); ground plane "
        f"holds {est.inliers} of {est.n_opaque} opaque Gaussians; tilt {est.tilt_deg:.2f} deg "
        f"({'levelled' if level else 'not levelled: pass --level'})"
        + (f"; runner-up {ru.axis} {ru.score:+.2f}" if ru is not None and ru.valid else ""))
    log(f"  scale      {s:.6g} m per unit ({s_detail})")
    why = metric_check(est, s)
    if why:
        log(f"  scale      does not look metric at {s:.6g} m per unit: {why}")
    if point_map:
        pcfg = scene_cfg.__class__(**{**scene_cfg.__dict__, "splat_path": str(src), "scale": float(s),
                                     "transform": [float(v) for v in t.reshape(-1)],
                                     "crop_min": [float(v) for v in crop[:3]] if crop is not None else [-1e4] * 3,
                                     "crop_max": [float(v) for v in crop[3:]] if crop is not None else [1e4] * 3,
                                     "max_scale": float(max_scale)})
        mp = point_map_points(src, pcfg)
        if crop is not None:
            record("crop", n0 - len(mp), len(mp), f"box {list(crop[:3])} - {list(crop[3:])} m")
        cur = gaussians_from_points(mp, pcfg, name=dst_p.stem, source=str(src))
        what = (f"{pcfg.knn} neighbours, sigma >= {pcfg.min_sigma:g} m" if pcfg.knn > 0
                else f"isotropic sigma {pcfg.default_sigma:g} (scene.knn 0)")
        record("gaussians", len(mp) - len(cur), len(cur),
               f"kNN covariances: {what}; largest sigma <= {max_scale:g} m")
    else:
        cur = raw
        step("opacity", raw.opacities >= min_opacity, f"opacity >= {min_opacity:g}")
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
    mark_prepared(dst_p)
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
    if point_map:
        raw_params.update({"knn": int(scene_cfg.knn), "min_sigma": float(scene_cfg.min_sigma),
                           "default_sigma": float(scene_cfg.default_sigma),
                           "point_layout": str(scene_cfg.point_layout)})
    yaml_p, raw_yaml_p = dst_p.with_suffix(".yaml"), dst_p.with_suffix(".raw.yaml")
    head = [f"foci prepare {src} -> {dst}", f"map frame: z up, ground at z = 0, metres; bbox "
            f"{np.round(lo, 2).tolist()} - {np.round(hi, 2).tolist()}"]
    if point_map:
        head.append(f"from a point map: {len(cur)} Gaussians with kNN covariances ({what}), as "
                    "the raw file loads with the .raw.yaml")
    yaml_p.write_text(parameter_yaml(prepared, head + ["loads the prepared PLY (identity transform)"]))
    n_out = next(x["removed"] for x in steps if x["step"] == "outliers")
    raw_yaml_p.write_text(parameter_yaml(raw_params, head + [
        "loads the RAW capture with the same transform, scale, filters and crop"
        + (", scene.knn, scene.min_sigma and scene.point_layout" if point_map else ""),
        f"(the outlier step removed {n_out} Gaussians; it has no scene.* parameter, so this "
        "file keeps them)"]))
    log(f"wrote {dst_p} ({len(cur)} Gaussians, bbox {np.round(lo, 2).tolist()} - "
        f"{np.round(hi, 2).tolist()} m), {yaml_p}, {raw_yaml_p}")
    return {"input": str(src), "output": str(dst_p), "yaml": str(yaml_p), "raw_yaml": str(raw_yaml_p),
            "n_input": n0, "n_output": len(cur), "steps": steps, "ground": est.to_dict(),
            "levelled_deg": float(lev), "scale": float(s), "transform": t.tolist(),
            "bbox_min": lo.tolist(), "bbox_max": hi.tolist(), "point_map": bool(point_map),
            "evidence": list(ev.notes), "scale_warning": why}


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``foci prepare``."""
    p = argparse.ArgumentParser(prog="foci prepare", description=(
        "Turn a raw 3DGS capture into a map-frame splat (z up, ground at z = 0, metres) and the "
        "matching parameter YAML."))
    p.add_argument("input", help="raw capture: a 3DGS PLY, or a point map (PLY of x y z, .pcd, .bin, .npy, "
                   ".npz, .vtk), which becomes kNN Gaussians (scene.knn, scene.min_sigma, scene.point_layout "
                   "of --config)")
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
    p.add_argument("--config", help="parameter YAML whose scene section a point map uses (knn, min_sigma, "
                   "point_layout; default config/planner.yaml)")
    p.add_argument("--json", help="write the report as JSON")
    return p


def main(argv: list[str] | None = None) -> int:
    """``foci prepare``: 0 written, 2 refused or bad input (one line on stderr)."""
    args = build_parser().parse_args(join_up_argument(sys.argv[1:] if argv is None else list(argv)))
    from ..config import ConfigError, default_config_path, load_config
    from ..splat import SplatError
    try:
        if args.neighbours < 1:
            raise ValueError("--neighbours must be at least 1")
        cfg = load_config(args.config or default_config_path())
        report = prepare(args.input, args.output, up=args.up, level=args.level, scale=args.scale,
                         scale_from=args.scale_from, crop=args.crop, min_opacity=args.min_opacity,
                         max_scale=args.max_scale, outliers=args.outliers,
                         nb_neighbors=args.neighbours, std_ratio=args.std_ratio, radius=args.radius,
                         config=cfg)
    except CaptureError as exc:
        print(f"foci prepare: refused: {exc}", file=sys.stderr)
        return 2
    except (SplatError, ConfigError, ValueError, OSError) as exc:
        print(f"foci prepare: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(report, indent=1))
        except OSError as exc:
            print(f"foci prepare: error: {exc}", file=sys.stderr)
            return 2
    return 0
