"""Maps: turn what the configuration names (a built-in scene or a splat/point-cloud file) into a
:class:`~foci_ros.splat.GaussianScene` in the map frame.

This is the one loader the CLI, the node, the demo, the soak and the evaluation share.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import scenes
from .geometry import rotmat_to_quat
from .ply import load_ply
from .ply_header import read_ply_header
from .splat import GaussianScene, SplatError

__all__ = ["load_configured", "load_point_map", "point_map_points", "gaussians_from_points", "knn_gaussians",
           "is_point_map", "check_map_format",
           "POINT_EXTENSIONS", "MAP_FORMATS"]

#: Point-map file types (a ``.ply`` counts when its vertices have no Gaussian fields).
POINT_EXTENSIONS: tuple[str, ...] = (".pcd", ".bin", ".npy", ".npz", ".vtk")
#: What :func:`load_configured` reads, for messages that name the formats.
MAP_FORMATS: str = (".ply (3DGS, or x y z points), .pcd, .bin (float32 records: kitti 4, nuscenes 5, "
                    "scannet 6 values per point; scene.point_layout), .npy / .npz ((N, >=3) array), "
                    ".vtk (legacy POINTS), or a built-in scene name")


def load_configured(scene_config, name_or_path: str | None = None
                    ) -> tuple[GaussianScene, "scenes.BuiltinScene | None"]:
    """Load the scene a :class:`foci_ros.config.SceneConfig` names: a built-in name or a PLY path.

    The PLY goes through every loading option of the config (opacity and scale filters, crop box,
    similarity transform, point-only sigma, Gaussian-count cap). A point-only map (a PLY with only
    x y z, ``.pcd``, ``.bin`` in ``scene.point_layout``, ``.npy``) gets kNN covariances
    (:func:`load_point_map`) unless ``scene.knn`` is 0. ``name_or_path`` overrides
    ``scene_config.splat_path``. Returns ``(GaussianScene, BuiltinScene | None)``; the second
    carries the built-in scene's default start and goal. Raises SplatError / ValueError.
    """
    sc = scene_config
    src = name_or_path or sc.splat_path
    if src in scenes.NAMES:
        built = scenes.build(src, seed=sc.seed)
        return built.scene, built
    transform = np.asarray(sc.transform, dtype=np.float64).reshape(4, 4)
    check_map_format(src)
    if is_point_map(src) and (sc.knn > 0 or Path(src).suffix.lower() != ".ply"):
        return load_point_map(src, sc), None
    scene = load_ply(src, min_opacity=sc.min_opacity, max_scale=sc.max_scale,
                     crop_min=np.asarray(sc.crop_min), crop_max=np.asarray(sc.crop_max),
                     transform=transform, scale=sc.scale, default_sigma=sc.default_sigma,
                     max_gaussians=sc.max_gaussians)
    return scene, None


def check_map_format(path: str | os.PathLike[str]) -> None:
    """Refuse a file that no reader here takes, naming the formats that are read.

    A file that starts with the ``ply`` magic is a PLY whatever its name. Missing files pass (the
    reader reports them). Raises SplatError.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext == ".ply" or ext in POINT_EXTENSIONS or not p.is_file():
        return
    try:
        with open(p, "rb") as fh:
            if fh.read(3) == b"ply":
                return
    except OSError:
        return
    raise SplatError(f"{p}: unknown map format '{ext or p.name}' (read are {MAP_FORMATS})")


def is_point_map(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a point-only map: ``.pcd`` / ``.bin`` / ``.npy``, or a PLY whose vertex
    element has no ``opacity`` field (x y z only). Unreadable PLYs count as splats (load_ply then
    reports what is wrong)."""
    ext = Path(path).suffix.lower()
    if ext in POINT_EXTENSIONS:
        return True
    if ext != ".ply" or not Path(path).is_file():
        return False
    try:
        _, names, _ = read_ply_header(path)
    except (SplatError, OSError, ValueError):
        return False
    return "opacity" not in names


def knn_gaussians(points: np.ndarray, k: int = 12, min_sigma: float = 0.01,
                  max_sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-point Gaussians from the k nearest neighbours (the point itself included).

    Each point's covariance is that of its k nearest neighbours' positions (so a point on a
    surface gets a Gaussian flat along the surface, thin along its normal), eigen-decomposed and
    with every standard deviation floored at ``min_sigma`` (and capped at ``max_sigma``).

    Args:
        points: (N, 3) float64, metres, map frame (N >= 2).
        k: neighbours, >= 2 (clipped to N).
        min_sigma: floor on each standard deviation, metres.
        max_sigma: optional cap on each standard deviation, metres.

    Returns:
        ``(scales (N, 3), quaternions (N, 4) w, x, y, z)``: standard deviations (metres) along the
        principal axes and the rotations whose columns are those axes (map frame).
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    if n < 2:
        raise ValueError(f"a point map needs at least 2 points, got {n}")
    k = int(min(max(k, 2), n))
    _, idx = cKDTree(pts).query(pts, k=k)
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)          # (N, k, 3)
    cov = np.einsum("nki,nkj->nij", nb, nb) / k
    ev, vec = np.linalg.eigh(cov)                                   # ascending, columns = axes
    sig = np.sqrt(np.maximum(ev, 0.0))
    sig = np.maximum(sig, min_sigma)
    if max_sigma is not None:
        sig = np.minimum(sig, max_sigma)
    det = np.linalg.det(vec)
    vec[:, :, 0] *= np.where(det < 0, -1.0, 1.0)[:, None]          # proper rotations
    return sig, rotmat_to_quat(vec)


def load_point_map(path: str | os.PathLike[str], scene_config) -> GaussianScene:
    """A point-only map as Gaussians with kNN covariances, in the map frame.

    Reads the points (:func:`foci_ros.scans.load_scan`, ``.bin`` records in
    ``scene_config.point_layout``), applies ``scene.scale`` and ``scene.transform``, crops to
    ``scene.crop_min`` / ``crop_max`` (:func:`point_map_points`), then fits ``scene.knn``-neighbour
    covariances with the ``scene.min_sigma`` floor (metres, map frame; ``scene.knn: 0``: isotropic
    ``scene.default_sigma`` spheres) and drops Gaussians whose largest sigma exceeds
    ``scene.max_scale`` (:func:`gaussians_from_points`). Opacity 1.

    Raises:
        SplatError: unreadable file, too many points, or nothing left.
    """
    pts = point_map_points(path, scene_config)
    return gaussians_from_points(pts, scene_config, name=Path(path).stem, source=str(path))


def point_map_points(path: str | os.PathLike[str], scene_config) -> np.ndarray:
    """The points of a point map in the map frame: (N, 3) float64, metres, after ``scene.scale``,
    ``scene.transform`` and the crop box. Raises SplatError (unreadable, too many, none left)."""
    from .scans import load_scan
    from .ply import _check_transform

    sc = scene_config
    try:
        pts = load_scan(path, layout=sc.point_layout)
    except ValueError as exc:
        raise SplatError(str(exc)) from None
    n = len(pts)
    if n > sc.max_gaussians:
        raise SplatError(f"{path}: {n} points, more than max_gaussians={sc.max_gaussians}")
    sim = _check_transform(np.asarray(sc.transform, dtype=np.float64).reshape(4, 4))
    rot, c, t = sim if sim is not None else (np.eye(3), 1.0, np.zeros(3))
    pts = (pts * (c * sc.scale)) @ rot.T + t
    keep = np.all((pts >= np.asarray(sc.crop_min)) & (pts <= np.asarray(sc.crop_max)), axis=1)
    pts = pts[keep]
    if len(pts) < 2:
        raise SplatError(f"{path}: {len(pts)} of {n} points left after the crop box")
    return pts


def gaussians_from_points(pts: np.ndarray, scene_config, name: str = "", source: str = "points"
                          ) -> GaussianScene:
    """Gaussians of map-frame points (N, 3), metres: ``scene.knn``-neighbour covariances with the
    ``scene.min_sigma`` floor (``scene.knn: 0``: isotropic ``scene.default_sigma`` spheres, in the
    file's units times ``scene.scale``), opacity 1, those whose largest sigma exceeds
    ``scene.max_scale`` dropped. The one place point maps become Gaussians (the loader and
    ``foci prepare`` both call it, so a prepared map and its raw file agree). Raises SplatError."""
    from .ply import _check_transform

    sc = scene_config
    if sc.knn > 0:
        sig, quat = knn_gaussians(pts, sc.knn, sc.min_sigma)
    else:  # isotropic spheres, as load_ply gives a point-only PLY (default_sigma in file units)
        sim = _check_transform(np.asarray(sc.transform, dtype=np.float64).reshape(4, 4))
        c = sim[1] if sim is not None else 1.0
        sig = np.full((len(pts), 3), float(sc.default_sigma) * c * sc.scale)
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(pts), 1))
    ok = sig.max(axis=1) <= sc.max_scale
    if not ok.any():
        raise SplatError(f"{source}: no points left after max_scale={sc.max_scale:g}")
    return GaussianScene(pts[ok], sig[ok], quat[ok], np.ones(int(ok.sum())), name=name)
