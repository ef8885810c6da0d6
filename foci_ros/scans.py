"""Point files on disk: LiDAR scans and point-cloud maps as (N, 3) arrays.

Formats (:data:`SCAN_FORMATS`): ``.pcd`` (ASCII parsed here; binary via Open3D, with the point
count checked against the header), ``.ply`` (x, y, z of the vertex element, through
:mod:`foci_ros.splat`'s PLY reader), ``.bin`` (raw float32 records, :data:`BIN_LAYOUTS`: KITTI 4,
nuScenes 5, ScanNet 6 values per point; the layout is detected from the file's size and the value
ranges of its attribute columns, or given), ``.npy`` / ``.npz`` ((N, >=3) numeric array) and legacy
``.vtk`` (ASCII or BINARY, the ``POINTS`` of a POLYDATA / UNSTRUCTURED_GRID data set, as PCL and
libpointmatcher write). Rows at exactly (0, 0, 0) are dropped: LiDAR drivers (Livox, Ouster) write
them for beams with no return, and no real return lies at the sensor. Open3D is imported only for
binary PCD files.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .ply import read_vertex_columns
from .ply_header import read_ply_header
from .splat import SplatError

__all__ = ["load_scan", "BIN_LAYOUTS", "SCAN_FORMATS", "SCAN_EXTENSIONS", "detect_bin_layout"]

#: What :func:`load_scan` reads, for messages that name the formats.
SCAN_FORMATS: str = (".ply (x y z), .pcd, .bin (float32 records: kitti 4, nuscenes 5, scannet 6 values "
                     "per point, scene.point_layout), .npy / .npz ((N, >=3) array), .vtk (legacy POINTS)")
#: File extensions :func:`load_scan` reads.
SCAN_EXTENSIONS: tuple[str, ...] = (".ply", ".pcd", ".bin", ".npy", ".npz", ".vtk")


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


#: ``.bin`` record layouts: name -> (float32 values per point, description). ``auto`` (the
#: default of :func:`load_scan`) detects kitti, nuscenes or scannet; ``xyz`` is never guessed.
BIN_LAYOUTS: dict[str, tuple[int, str]] = {"kitti": (4, "x, y, z, intensity"),
                                           "nuscenes": (5, "x, y, z, intensity, ring"),
                                           "scannet": (6, "x, y, z, r, g, b"),
                                           "xyz": (3, "x, y, z")}
#: Fraction of rows whose attribute values must fit a layout's ranges for it to be plausible.
_FIT = 0.999


def _integral(v: np.ndarray) -> np.ndarray:
    return np.abs(v - np.round(v)) < 1e-4


def _layout_fit(a: np.ndarray, layout: str) -> str | None:
    """Why the (N, k) records ``a`` do NOT look like ``layout`` (None when they do)."""
    xyz = a[:, :3]
    finite = np.all(np.isfinite(a), axis=1)
    if finite.mean() < _FIT:
        return f"{100 * (1 - finite.mean()):.1f} % of the records hold NaN/inf"
    a, xyz = a[finite], xyz[finite]
    if np.mean(np.all(np.abs(xyz) < 1e4, axis=1)) < _FIT:
        return "coordinates beyond 10 km"
    if layout == "kitti":
        v = a[:, 3]
        unit = np.mean((v >= 0) & (v <= 1)) >= _FIT
        byte = np.mean((v >= 0) & (v <= 255) & _integral(v)) >= _FIT
        return None if unit or byte else "its intensity column is neither in [0, 1] nor integers 0-255"
    if layout == "nuscenes":
        v, ring = a[:, 3], a[:, 4]
        if np.mean((v >= 0) & (v <= 255)) < _FIT:
            return "its intensity column is not in [0, 255]"
        if np.mean((ring >= 0) & (ring <= 255) & _integral(ring)) < _FIT:
            return "its ring column is not integers 0-255"
        return None
    if layout == "scannet":
        c = a[:, 3:6]
        unit = np.mean(np.all((c >= 0) & (c <= 1), axis=1)) >= _FIT
        byte = np.mean(np.all((c >= 0) & (c <= 255) & _integral(c), axis=1)) >= _FIT
        return None if unit or byte else "its colour columns are neither in [0, 1] nor integers 0-255"
    return None


def detect_bin_layout(path: str | os.PathLike[str]) -> tuple[str, str]:
    """The record layout of a raw float32 ``.bin`` point file: ``(layout, evidence)``.

    A layout fits when the file size is a multiple of its record and its attribute columns hold
    what they should (KITTI: intensity in [0, 1] or integers 0-255; nuScenes: intensity in
    [0, 255] and an integer ring index; ScanNet: colours in [0, 1] or integers 0-255) in 99.9 % of
    the records. Read with the wrong record size the columns mix (x, y, z land in the attribute
    columns), so exactly one layout fits a real scan.

    Raises:
        ValueError: no layout or several fit (the message names ``scene.point_layout``).
    """
    p = Path(path)
    size = p.stat().st_size
    flat = np.fromfile(p, dtype="<f4", count=size // 4)
    fits, why = [], []
    for name in ("kitti", "nuscenes", "scannet"):
        k = BIN_LAYOUTS[name][0]
        if size == 0 or size % (4 * k):
            why.append(f"{name}: {size} bytes is not a multiple of {4 * k}")
            continue
        reason = _layout_fit(flat.reshape(-1, k), name)
        if reason is None:
            fits.append(name)
        else:
            why.append(f"{name}: {reason}")
    if len(fits) == 1:
        k = BIN_LAYOUTS[fits[0]][0]
        return fits[0], (f"{size // (4 * k)} records of {k} float32 ({BIN_LAYOUTS[fits[0]][1]}); "
                         + "; ".join(why))
    if not fits:
        raise ValueError(f"{p}: cannot tell the .bin record layout ({'; '.join(why)}); set "
                         f"scene.point_layout to one of {', '.join(BIN_LAYOUTS)}")
    raise ValueError(f"{p}: the .bin record layout is ambiguous ({' and '.join(fits)} both fit); set "
                     f"scene.point_layout to one of {', '.join(BIN_LAYOUTS)}")


def _read_bin_xyz(p: Path, layout: str) -> np.ndarray:
    """x, y, z of a raw float32 ``.bin`` file in ``layout`` (``auto``: detected)."""
    if layout not in BIN_LAYOUTS and layout != "auto":
        raise ValueError(f"unknown .bin layout '{layout}' (use auto, {', '.join(BIN_LAYOUTS)})")
    size = p.stat().st_size
    if layout == "auto":
        layout, _ = detect_bin_layout(p)
    k, what = BIN_LAYOUTS[layout]
    if size == 0 or size % (4 * k) != 0:
        raise ValueError(f"{p}: not a {layout} .bin point file (size {size} bytes is not a positive "
                         f"multiple of {4 * k} = {k} float32 {what})")
    a = np.fromfile(p, dtype="<f4").reshape(-1, k)
    if k > 3 and _layout_fit(a, layout) is not None:
        others = []
        for name in ("kitti", "nuscenes", "scannet"):
            kk = BIN_LAYOUTS[name][0]
            if name != layout and size % (4 * kk) == 0 and _layout_fit(a.reshape(-1)[: size // 4].reshape(-1, kk),
                                                                       name) is None:
                others.append(name)
        if len(others) == 1:
            raise ValueError(f"{p}: read as {layout} ({what}), {_layout_fit(a, layout)}, but it reads as "
                             f"{others[0]} ({BIN_LAYOUTS[others[0]][1]}): set scene.point_layout: "
                             f"{others[0]} (or auto)")
    return a[:, :3].astype(np.float64)


def _read_npz_xyz(p: Path) -> np.ndarray:
    """The (N, >=3) numeric array of an ``.npz``: its only array, or the one named points / xyz."""
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001 - any numpy/zip failure is a bad file
        raise ValueError(f"{p}: unreadable .npz ({e})") from None
    cand = {k: a for k, a in arrays.items()
            if a.ndim == 2 and a.shape[1] >= 3 and np.issubdtype(a.dtype, np.number)}
    named = [k for k in ("points", "xyz", "pos", "positions", "coord", "coords") if k in cand]
    if named:
        return cand[named[0]][:, :3].astype(np.float64)
    if len(cand) == 1:
        return next(iter(cand.values()))[:, :3].astype(np.float64)
    shapes = ", ".join(f"{k} {a.shape} {a.dtype}" for k, a in arrays.items()) or "no arrays"
    raise ValueError(f"{p}: .npz needs one (N, >=3) numeric array or one named points / xyz "
                     f"(it holds {shapes})")


#: VTK legacy scalar type -> numpy dtype (BINARY data is big-endian).
_VTK_TYPES: dict[str, str] = {"float": "f4", "double": "f8", "int": "i4", "unsigned_int": "u4",
                              "short": "i2", "unsigned_short": "u2", "long": "i8", "unsigned_long": "u8",
                              "char": "i1", "unsigned_char": "u1"}


def _read_vtk_xyz(p: Path) -> np.ndarray:
    """``POINTS`` of a legacy VTK file (ASCII or BINARY), (N, 3) float64."""
    data = p.read_bytes()
    lines = data.split(b"\n", 4)
    if len(lines) < 5 or not lines[0].lower().startswith(b"# vtk datafile"):
        raise ValueError(f"{p}: not a legacy VTK file (no '# vtk DataFile' line; XML .vtp/.vtu are not read)")
    kind = lines[2].strip().upper()
    if kind not in (b"ASCII", b"BINARY"):
        raise ValueError(f"{p}: VTK file type must be ASCII or BINARY, got {lines[2][:20]!r}")
    if not lines[3].strip().upper().startswith(b"DATASET"):
        raise ValueError(f"{p}: VTK file has no DATASET line")
    pos = data.find(b"POINTS", len(data) - len(lines[4]))
    if pos < 0:
        raise ValueError(f"{p}: VTK file has no POINTS section")
    end = data.find(b"\n", pos)
    tok = data[pos:end if end >= 0 else len(data)].split()
    try:
        n, typ = int(tok[1]), tok[2].decode("ascii").lower()
        dt = _VTK_TYPES[typ]
    except (IndexError, ValueError, KeyError, UnicodeDecodeError):
        raise ValueError(f"{p}: malformed VTK POINTS line {data[pos:pos + 40]!r}") from None
    if n <= 0:
        raise ValueError(f"{p}: no points (VTK POINTS {n})")
    body = data[end + 1:]
    if kind == b"ASCII":
        vals = body.split(None, 3 * n)[: 3 * n]
        try:
            pts = np.array(vals, dtype=np.float64)
        except ValueError:
            raise ValueError(f"{p}: malformed ASCII VTK point data") from None
    else:
        need = 3 * n * np.dtype(dt).itemsize
        pts = np.frombuffer(body[:need], dtype=">" + dt).astype(np.float64) if len(body) >= need else np.zeros(0)
    if len(pts) != 3 * n:
        raise ValueError(f"{p}: truncated VTK file (POINTS declares {n}, read {len(pts) // 3})")
    return pts.reshape(n, 3)


def load_scan(path: str | os.PathLike[str], layout: str = "auto") -> np.ndarray:
    """Read a LiDAR scan or a point-cloud map (:data:`SCAN_FORMATS`).

    Formats: ``.pcd`` (``open3d.io.read_point_cloud``, after checking the header and, afterwards,
    the point count: Open3D returns partial clouds for truncated files), ``.ply`` (x, y, z of the
    vertex element, via plyfile, which rejects truncated files), ``.bin`` (float32 records, see
    :data:`BIN_LAYOUTS` and :func:`detect_bin_layout`), ``.npy`` / ``.npz`` ((N, >=3) array) and
    legacy ``.vtk`` (POINTS, ASCII or BINARY).

    Args:
        path: the file.
        layout: ``.bin`` records: ``"auto"`` (detected; refused when not clear), ``"kitti"``
            (float32 x, y, z, intensity), ``"nuscenes"`` (x, y, z, intensity, ring),
            ``"scannet"`` (x, y, z, r, g, b, as mmdetection3d's ScanNet points) or ``"xyz"``. A
            given layout whose attribute columns do not fit while exactly one other does is refused
            (naming that one).

    Returns:
        (N, 3) float64 points, metres, in the scan's own (lidar) frame; non-finite rows and rows at
        exactly (0, 0, 0) (no-return markers) dropped.

    Raises:
        ValueError: missing/unreadable file, unknown extension (the message lists the formats),
            malformed content, an unclear ``.bin`` layout, or no points.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"scan file not found: {p}")
    ext = p.suffix.lower()
    if ext == ".bin":
        pts = _read_bin_xyz(p, layout)
    elif ext == ".npz":
        pts = _read_npz_xyz(p)
    elif ext == ".vtk":
        pts = _read_vtk_xyz(p)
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
        raise ValueError(f"{p}: unknown scan format '{ext}' (read are {SCAN_FORMATS})")
    pts = pts[np.all(np.isfinite(pts), axis=1) & np.any(pts != 0.0, axis=1)]
    if len(pts) == 0:
        raise ValueError(f"{p}: no (finite, non-zero) points")
    return pts
