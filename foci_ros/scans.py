"""Point files on disk: LiDAR scans and point-cloud maps as (N, 3) arrays.

Formats: ``.pcd`` (ASCII parsed here; binary via Open3D, with the point count checked against the
header), ``.ply`` (x, y, z of the vertex element, through :mod:`foci_ros.splat`'s PLY reader),
KITTI ``.bin`` (float32 x, y, z, intensity) and ``.npy`` ((N, >=3) array). Open3D is imported only
for binary PCD files.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .ply import read_vertex_columns
from .ply_header import read_ply_header
from .splat import SplatError

__all__ = ["load_scan", "BIN_LAYOUTS"]


def _read_ply_xyz(p: Path) -> np.ndarray:
    """x, y, z of a PLY's vertex element, (N, 3) float64, via splat's strict PLY reader."""
    try:
        n, names, fmt = read_ply_header(p)
        if not all(k in names for k in ("x", "y", "z")):
            raise SplatError(f"vertex element has no x, y, z (fields: {', '.join(names)})")
        cols = read_vertex_columns(p, ("x", "y", "z"), n, text=fmt == "ascii")
    except SplatError as e:
        raise ValueError(f"{p}: bad PLY ({e})") from None
    return np.column_stack([cols["x"], cols["y"], cols["z"]])


def _pcd_header(p: Path) -> tuple[int, list[str], str, int]:
    """Parse a PCD header: (declared point count, FIELDS, DATA kind, byte offset of the data).

    The count is POINTS, else WIDTH * HEIGHT; the header must name x, y and z.
    """
    fields: list[str] = []
    points = width = height = None
    kind = ""
    with open(p, "rb") as fh:
        for _ in range(64):
            raw = fh.readline(4096)
            if not raw:
                break
            line = raw.decode("ascii", errors="replace").strip()
            if not line or line.startswith("#"):
                continue
            key, _, rest = line.partition(" ")
            key = key.upper()
            try:
                if key == "FIELDS":
                    fields = rest.split()
                elif key == "POINTS":
                    points = int(rest)
                elif key == "WIDTH":
                    width = int(rest)
                elif key == "HEIGHT":
                    height = int(rest)
                elif key == "DATA":
                    kind = rest.strip().lower()
                    break
                elif key not in ("VERSION", "SIZE", "TYPE", "COUNT", "VIEWPOINT"):
                    raise ValueError(key)
            except ValueError:
                raise ValueError(f"{p}: not a PCD file (bad header line {line[:40]!r})") from None
        else:
            raise ValueError(f"{p}: not a PCD file (no DATA line)")
        offset = fh.tell()
    if key != "DATA":
        raise ValueError(f"{p}: not a PCD file (no DATA line)")
    if not all(k in fields for k in ("x", "y", "z")):
        raise ValueError(f"{p}: PCD has no x, y, z fields (FIELDS {' '.join(fields)})")
    n = points if points is not None else (width or 0) * (height or 1)
    if n <= 0:
        raise ValueError(f"{p}: no points (PCD header declares {n})")
    return n, fields, kind, offset


def _read_pcd_xyz(p: Path) -> np.ndarray:
    """x, y, z of a PCD file, (N, 3) float64, with the point count checked against the header.

    ASCII data is parsed here (Open3D 0.20 returns uninitialised memory for the missing points of
    a truncated ASCII PCD); binary and binary_compressed data go through Open3D.
    """
    n, fields, kind, offset = _pcd_header(p)
    if kind == "ascii":
        with open(p, "rb") as fh:
            fh.seek(offset)
            rows = [ln.split() for ln in fh.read().decode("ascii", errors="replace").splitlines()
                    if ln.strip()]
        cols = [fields.index(k) for k in ("x", "y", "z")]
        try:
            pts = np.array([[float(r[c]) for c in cols] for r in rows], dtype=np.float64).reshape(-1, 3)
        except (ValueError, IndexError):
            raise ValueError(f"{p}: malformed ASCII PCD data") from None
    else:
        import open3d as o3d  # lazy

        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            pcd = o3d.io.read_point_cloud(str(p), format="pcd", remove_nan_points=False,
                                          remove_infinite_points=False, print_progress=False)
        pts = np.asarray(pcd.points, dtype=np.float64)
    if len(pts) != n:
        raise ValueError(f"{p}: unreadable or truncated PCD (header declares {n} points, read {len(pts)})")
    return pts


#: ``.bin`` record layouts: name -> (float32 values per point, description).
BIN_LAYOUTS: dict[str, tuple[int, str]] = {"kitti": (4, "x, y, z, intensity"),
                                           "scannet": (6, "x, y, z, r, g, b")}


def load_scan(path: str | os.PathLike[str], layout: str = "kitti") -> np.ndarray:
    """Read a LiDAR scan.

    Formats: ``.pcd`` (``open3d.io.read_point_cloud``, after checking the header and, afterwards,
    the point count: Open3D returns partial clouds for truncated files), ``.ply`` (x, y, z of the
    vertex element, via plyfile, which rejects truncated files), KITTI ``.bin`` (float32 records
    x, y, z, intensity) and ``.npy`` ((N, >=3) array).

    Args:
        path: the file.
        layout: ``.bin`` records: ``"kitti"`` (float32 x, y, z, intensity) or ``"scannet"``
            (float32 x, y, z, r, g, b, as mmdetection3d's ScanNet points).

    Returns:
        (N, 3) float64 points, metres, in the scan's own (lidar) frame; non-finite rows dropped.

    Raises:
        ValueError: missing/unreadable file, unknown extension, malformed content, or no points.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"scan file not found: {p}")
    ext = p.suffix.lower()
    if ext == ".bin":
        if layout not in BIN_LAYOUTS:
            raise ValueError(f"unknown .bin layout '{layout}' (use {' or '.join(BIN_LAYOUTS)})")
        k, what = BIN_LAYOUTS[layout]
        size = p.stat().st_size
        if size == 0 or size % (4 * k) != 0:
            raise ValueError(f"{p}: not a {layout} .bin point file (size {size} bytes is not a positive "
                             f"multiple of {4 * k} = {k} float32 {what})")
        pts = np.fromfile(p, dtype="<f4").reshape(-1, k)[:, :3].astype(np.float64)
    elif ext == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - any numpy failure is a bad file
            raise ValueError(f"{p}: unreadable .npy ({e})") from None
        if a.ndim != 2 or a.shape[1] < 3 or not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"{p}: expected an (N, >=3) numeric array, got {a.shape} {a.dtype}")
        pts = a[:, :3].astype(np.float64)
    elif ext == ".ply":
        pts = _read_ply_xyz(p)
    elif ext == ".pcd":
        pts = _read_pcd_xyz(p)
    else:
        raise ValueError(f"{p}: unknown scan format '{ext}' (use .pcd, .ply, .bin (KITTI) or .npy)")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise ValueError(f"{p}: no (finite) points")
    return pts
