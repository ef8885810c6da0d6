"""PLY files of Gaussian splats: :func:`load_ply` and :func:`save_ply`.

ROS-free; numpy, and plyfile for the data section (imported where it is read or written). The
header is parsed by :mod:`foci_ros.ply_header` before any data is read.

The layout is the one written by the INRIA 3D Gaussian Splatting code:
one ``vertex`` element with properties ``x y z``, ``nx ny nz``,
``f_dc_0..2``, ``f_rest_*``, ``opacity`` (logit), ``scale_0..2``
(log standard deviation) and ``rot_0..3`` (``w, x, y, z``, not necessarily
normalised). A vertex element with ``x y z`` only is a point cloud (isotropic Gaussians).
Positions are metres in the file's frame; :func:`load_ply` returns a
:class:`foci_ros.splat.GaussianScene` in the map frame (after its optional similarity
transform).
"""

from __future__ import annotations

import os
from typing import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .geometry import ZERO_QUAT_NORM, quat_multiply, rotmat_to_quat
from .ply_header import PlyHeader, parse_header
from .splat import GaussianScene, SplatError, unitise_rotations

__all__ = [
    "read_vertex_columns",
    "load_ply",
    "save_ply",
    "MAX_ABS_COORD",
]

#: Largest accepted absolute coordinate / standard deviation (metres, after
#: the load-time transform). Anything larger is treated as corrupt input.
MAX_ABS_COORD: float = 1e5

#: Opacities are clipped to this range before taking the logit on save.
_OPACITY_CLIP: tuple[float, float] = (1e-6, 1.0 - 1e-6)

_POSITION_FIELDS: tuple[str, ...] = ("x", "y", "z")
_SCALE_FIELDS: tuple[str, ...] = ("scale_0", "scale_1", "scale_2")
_ROT_FIELDS: tuple[str, ...] = ("rot_0", "rot_1", "rot_2", "rot_3")
_GAUSSIAN_FIELDS: tuple[str, ...] = ("opacity",) + _SCALE_FIELDS + _ROT_FIELDS


# ---------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------


def _sigmoid(x: np.ndarray) -> np.ndarray:
    """Overflow-free logistic function in float64."""
    e = np.exp(-np.abs(x))
    return np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def _check_transform(transform: ArrayLike | None) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Split a 4x4 similarity into (rotation (3,3), uniform scale c, translation (3,))."""
    if transform is None:
        return None
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"transform must be a 4x4 matrix, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("transform contains non-finite values")
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"transform's last row must be [0, 0, 0, 1], got {t[3]}")
    m = t[:3, :3]
    det = float(np.linalg.det(m))
    if not det > 0:
        raise ValueError("transform's 3x3 part must be a rotation times a positive uniform "
                         f"scale (det = {det:g}; reflections/singular matrices are not allowed)")
    c = det ** (1.0 / 3.0)
    rot = m / c
    if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6):
        raise ValueError("transform's 3x3 part is not a rotation times a uniform scale "
                         "(shear or non-uniform scale)")
    # Re-orthonormalise (SVD) so the quaternion is exact to float64.
    u, _, vt = np.linalg.svd(rot)
    rot = u @ vt
    return rot, c, t[:3, 3].copy()


def _apply_similarity(
    means: np.ndarray, scales: np.ndarray, rotations: np.ndarray,
    transform: tuple[np.ndarray, float, np.ndarray] | None, scale: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p' = c R (scale p) + t on float64 means/scales; rotations composed (float32 out)."""
    if transform is None and scale == 1.0:
        return means, scales, rotations
    if transform is None:
        return means * scale, scales * scale, rotations
    rot, c, t = transform
    k = c * scale
    means = (means * k) @ rot.T + t
    scales = scales * k
    q_r = rotmat_to_quat(rot)
    q = quat_multiply(q_r[None, :], rotations.astype(np.float64))
    return means, scales, unitise_rotations(q)


def load_ply(
    path: str | os.PathLike[str],
    *,
    min_opacity: float = 0.0,
    max_scale: float = float("inf"),
    crop_min: ArrayLike | None = None,
    crop_max: ArrayLike | None = None,
    transform: ArrayLike | None = None,
    scale: float = 1.0,
    default_sigma: float = 0.05,
    max_gaussians: int = 5_000_000,
    name: str | None = None,
) -> GaussianScene:
    """Load a 3D Gaussian Splat (INRIA layout) or a plain point cloud PLY.

    Binary little/big endian and ASCII PLY files are accepted. A file whose
    vertex element has only ``x y z`` (none of ``opacity``, ``scale_*``,
    ``rot_*``) becomes isotropic Gaussians with standard deviation
    ``default_sigma``, opacity 1 and identity rotation.

    Processing order: parse header -> checks from the header (vertex count,
    fields, types, file size) -> read data -> validate values -> similarity
    transform -> filters.

    Args:
        path: PLY file.
        min_opacity: keep Gaussians with ``opacity >= min_opacity`` (opacity
            after the sigmoid, in [0, 1]).
        max_scale: keep Gaussians whose largest standard deviation (metres,
            after the transform) is ``<= max_scale``.
        crop_min, crop_max: optional ``(3,)`` corners (metres, map frame,
            after the transform); keep means with ``crop_min <= mean <= crop_max``.
        transform: optional ``(4, 4)`` similarity, file frame -> map frame,
            whose upper 3x3 block is ``c * R`` (rotation R, uniform scale c > 0).
        scale: extra uniform scale applied to the file's coordinates first;
            overall ``p_map = c R (scale * p_file) + t`` and standard
            deviations are multiplied by ``c * scale``; rotations are
            composed with ``R``.
        default_sigma: standard deviation (metres, file units) for point-only PLYs.
        max_gaussians: refuse files declaring more vertices than this (checked
            from the header before any data is read).
        name: scene name; default: the file stem.

    Returns:
        The GaussianScene (float32 arrays, map frame).

    Raises:
        SplatError: for any malformed or unusable file content (missing file,
            bad header, missing/partial/list-typed fields, truncated data,
            non-finite values, zero quaternions, absurd coordinates, too many
            vertices, nothing left after filtering).
        ValueError: for invalid arguments (e.g. a transform with shear).
    """
    # 1. arguments, before the file is touched
    cmin, cmax = _check_load_arguments(scale, default_sigma, min_opacity, max_scale, crop_min, crop_max)
    sim = _check_transform(transform)
    if name is None:
        name = os.path.splitext(os.path.basename(os.fspath(path)))[0]
    # 2. what the header promises (no data read yet): vertex count, fields, file size
    hdr = parse_header(path)
    n, is_splat, used = _vertex_fields(path, hdr, max_gaussians)
    # 3. the data (plyfile), validated into float64 means/scales, opacities and unit quaternions
    cols = read_vertex_columns(path, used, n, text=hdr.format == "ascii")
    means, scales, opac, rot = _gaussians_from_columns(path, cols, used, n, is_splat, default_sigma)
    # 4. the similarity transform into the map frame
    with np.errstate(over="ignore", invalid="ignore"):
        means, scales, rot = _apply_similarity(means, scales, rot, sim, float(scale))
    means32, scales32, opac32 = _check_map_frame_values(path, means, scales, opac, n)
    # 5. the filters (opacity, size, crop box)
    keep = _filter_mask(path, means32, scales32, opac32, n, min_opacity, max_scale, cmin, cmax)
    if not keep.all():
        means32, scales32, rot, opac32 = means32[keep], scales32[keep], rot[keep], opac32[keep]
    return GaussianScene(means32, scales32, rot, opac32, name=name)


def _check_load_arguments(scale: float, default_sigma: float, min_opacity: float, max_scale: float,
                          crop_min: ArrayLike | None, crop_max: ArrayLike | None
                          ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Validate :func:`load_ply`'s numeric arguments; the crop corners as (3,) float64 (or None)."""
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale must be finite and > 0, got {scale}")
    if not np.isfinite(default_sigma) or default_sigma <= 0:
        raise ValueError(f"default_sigma must be finite and > 0, got {default_sigma}")
    if np.isnan(min_opacity) or np.isnan(max_scale):
        raise ValueError("min_opacity and max_scale must not be NaN")
    cmin = None if crop_min is None else np.asarray(crop_min, dtype=np.float64)
    cmax = None if crop_max is None else np.asarray(crop_max, dtype=np.float64)
    for label, c in (("crop_min", cmin), ("crop_max", cmax)):
        if c is not None and (c.shape != (3,) or np.any(np.isnan(c))):
            raise ValueError(f"{label} must be a (3,) array without NaN, got {c}")
    return cmin, cmax


def _vertex_fields(path: str | os.PathLike[str], hdr: PlyHeader,
                   max_gaussians: int) -> tuple[int, bool, tuple[str, ...]]:
    """Checks from the header alone: ``(n vertices, is a splat, the fields to read)``.

    Raises SplatError for no/empty/too large a vertex element, missing positions, partial
    Gaussian fields, list-typed fields, or fewer data bytes than the header declares.
    """
    vert = hdr.element("vertex")
    if vert is None:
        raise SplatError(f"{path}: no 'vertex' element in the PLY header")
    n = vert.count
    if n == 0:
        raise SplatError(f"{path}: the vertex element has 0 rows")
    if n > max_gaussians:
        raise SplatError(f"{path}: header declares {n} vertices, more than "
                         f"max_gaussians={max_gaussians}; refusing to load")
    props = {p.name: p for p in vert.properties}
    missing_xyz = [f for f in _POSITION_FIELDS if f not in props]
    if missing_xyz:
        raise SplatError(f"{path}: vertex element lacks position fields {missing_xyz}")
    present = [f for f in _GAUSSIAN_FIELDS if f in props]
    if present and len(present) != len(_GAUSSIAN_FIELDS):
        missing = [f for f in _GAUSSIAN_FIELDS if f not in props]
        raise SplatError(f"{path}: partial Gaussian fields: has {present} but is missing "
                         f"{missing} (need all of {list(_GAUSSIAN_FIELDS)} or none)")
    is_splat = bool(present)
    used = _POSITION_FIELDS + (_GAUSSIAN_FIELDS if is_splat else ())
    wrong = [f for f in used if props[f].is_list]
    if wrong:
        raise SplatError(f"{path}: fields {wrong} are list properties; they must be scalars")
    needed = sum(e.count * e.min_row_bytes(hdr.format) for e in hdr.elements)
    if hdr.format == "ascii":
        needed -= 1  # the last line may lack its newline
    available = hdr.file_bytes - hdr.header_bytes
    if available < needed:
        raise SplatError(f"{path}: truncated file: the header declares {n} vertices "
                         f"(at least {needed} data bytes) but only {available} bytes follow it")
    return n, is_splat, used


def _gaussians_from_columns(path: str | os.PathLike[str], cols: dict[str, np.ndarray],
                            used: Sequence[str], n: int, is_splat: bool, default_sigma: float
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The file's columns -> ``(means (n, 3), scales (n, 3) float64 file units, opacities (n,)
    in [0, 1], float32 unit quaternions (n, 4))``; a point-only file gets ``default_sigma``,
    opacity 1 and the identity rotation.

    Raises SplatError for non-finite values, log scales out of float32 range and zero quaternions.
    """
    bad = {f: int(np.count_nonzero(~np.isfinite(cols[f]))) for f in used}
    bad = {f: c for f, c in bad.items() if c}
    if bad:
        desc = ", ".join(f"{f}: {c}" for f, c in bad.items())
        raise SplatError(f"{path}: non-finite values (NaN/inf) in fields ({desc}) of {n} vertices")
    means = np.stack([cols[f] for f in _POSITION_FIELDS], axis=1)
    if not is_splat:
        scales = np.full((n, 3), float(default_sigma))
        opac = np.ones(n)
        rot = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (n, 1))
        return means, scales, opac, rot
    logs = np.stack([cols[f] for f in _SCALE_FIELDS], axis=1)
    with np.errstate(over="ignore", under="ignore"):
        scales = np.exp(logs)
        s32 = scales.astype(np.float32)
    bad_s = ~np.isfinite(s32) | ~(s32 > 0)
    if np.any(bad_s):
        desc = ", ".join(f"{f}: {int(np.count_nonzero(bad_s[:, i]))}"
                         for i, f in enumerate(_SCALE_FIELDS) if np.any(bad_s[:, i]))
        raise SplatError(f"{path}: log scales out of float32 range (exp overflows or gives 0) "
                         f"in {int(np.count_nonzero(bad_s.any(axis=1)))} Gaussians ({desc})")
    opac = _sigmoid(cols["opacity"])
    q = np.stack([cols[f] for f in _ROT_FIELDS], axis=1)
    qn = np.linalg.norm(q, axis=1)
    zero = int(np.count_nonzero(~(qn > ZERO_QUAT_NORM)))
    if zero:
        raise SplatError(f"{path}: {zero} zero quaternions (rot_0..3 with norm < "
                         f"{ZERO_QUAT_NORM:g}) of {n} Gaussians")
    return means, scales, opac, unitise_rotations(q)


def _check_map_frame_values(path: str | os.PathLike[str], means: np.ndarray, scales: np.ndarray,
                            opac: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refuse absurd coordinates / scales after the transform; float32 means, scales, opacities."""
    far = ~(np.abs(means) <= MAX_ABS_COORD).all(axis=1)
    if np.any(far):
        raise SplatError(f"{path}: {int(np.count_nonzero(far))} of {n} Gaussians have absurd "
                         f"coordinates (|coord| > {MAX_ABS_COORD:g} m after the transform)")
    huge = ~(scales <= MAX_ABS_COORD).all(axis=1)
    if np.any(huge):
        raise SplatError(f"{path}: {int(np.count_nonzero(huge))} of {n} Gaussians have absurd "
                         f"scales (> {MAX_ABS_COORD:g} m after the transform)")
    means32 = means.astype(np.float32)
    scales32 = scales.astype(np.float32)
    opac32 = opac.astype(np.float32)
    if np.any(~(scales32 > 0)):
        raise SplatError(f"{path}: {int(np.count_nonzero(~(scales32 > 0).all(axis=1)))} Gaussians "
                         "have non-positive scales")
    return means32, scales32, opac32


def _filter_mask(path: str | os.PathLike[str], means32: np.ndarray, scales32: np.ndarray,
                 opac32: np.ndarray, n: int, min_opacity: float, max_scale: float,
                 cmin: np.ndarray | None, cmax: np.ndarray | None) -> np.ndarray:
    """(n,) bool: the Gaussians :func:`load_ply`'s filters keep; SplatError if none is left (the
    message counts what each filter removed)."""
    keep = np.ones(n, dtype=bool)
    report: list[str] = []

    def apply(mask: np.ndarray, label: str) -> None:
        nonlocal keep
        removed = int(np.count_nonzero(keep & ~mask))
        keep &= mask
        report.append(f"{label} removed {removed}")

    if min_opacity > 0:
        apply(opac32 >= min_opacity, f"min_opacity={min_opacity:g}")
    if max_scale < float("inf"):
        apply(scales32.max(axis=1) <= max_scale, f"max_scale={max_scale:g}")
    if cmin is not None or cmax is not None:
        box = np.ones(n, dtype=bool)
        if cmin is not None:
            box &= (means32 >= cmin).all(axis=1)
        if cmax is not None:
            box &= (means32 <= cmax).all(axis=1)
        apply(box, "crop box")
    if not np.any(keep):
        raise SplatError(f"{path}: no Gaussians left after filtering (of {n} Gaussians: "
                         f"{', '.join(report)})")
    return keep


def read_vertex_columns(path: str | os.PathLike[str], fields: Sequence[str],
                         n: int, text: bool) -> dict[str, np.ndarray]:
    """Read the named vertex columns as float64 with plyfile (errors -> SplatError).

    ASCII files are opened as text streams here (so that no stream wrapper is
    left unclosed); binary ones are memory-mapped by plyfile.
    """
    import plyfile

    try:
        with (open(path, "r", encoding="ascii", newline="") if text else open(path, "rb")) as f:
            with np.errstate(all="ignore"):  # e.g. 'nan' cast into an integer property
                ply = plyfile.PlyData.read(f)
            vert = ply["vertex"]
            if vert.count != n:
                raise SplatError(f"{path}: vertex count mismatch between header parsers "
                                 f"({vert.count} vs {n})")
            data = vert.data
            with np.errstate(all="ignore"):  # the same values as float64 (non-finite: checked below)
                cols = {fname: np.array(data[fname], dtype=np.float64) for fname in fields}
            del data, vert, ply
    except SplatError:
        raise
    except Exception as e:  # plyfile/numpy/OS errors on malformed input
        raise SplatError(f"{path}: cannot parse PLY data ({type(e).__name__}: {e})") from e
    for fname, c in cols.items():
        if c.shape != (n,):
            raise SplatError(f"{path}: field {fname!r} has shape {c.shape}, expected ({n},)")
    return cols


# ---------------------------------------------------------------------------
# Saving
# ---------------------------------------------------------------------------


def _exact_inverse(target: np.ndarray, guess: np.ndarray,
                   forward: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """float32 ``x`` near ``guess`` such that ``float32(forward(float64(x))) == target``.

    Tries the float32 rounding of ``guess`` and its neighbours (+-2 ulp); where
    none reproduces ``target`` the plain rounding is kept.
    """
    x0 = guess.astype(np.float32)
    out = x0.copy()
    done = forward(x0.astype(np.float64)).astype(np.float32) == target
    cand_up, cand_dn = x0.copy(), x0.copy()
    for _ in range(2):
        cand_up = np.nextafter(cand_up, np.float32(np.inf))
        cand_dn = np.nextafter(cand_dn, np.float32(-np.inf))
        for cand in (cand_dn, cand_up):
            ok = ~done & (forward(cand.astype(np.float64)).astype(np.float32) == target)
            out[ok] = cand[ok]
            done |= ok
    return out


def save_ply(
    scene: GaussianScene,
    path: str | os.PathLike[str],
    *,
    binary: bool = True,
    byte_order: str = "<",
) -> None:
    """Write a scene as an INRIA-layout 3DGS PLY (all properties float32).

    Written per vertex: ``x y z``, ``nx ny nz`` (zeros), ``f_dc_0..2`` (zeros,
    i.e. mid-grey), ``opacity`` (logit of the opacity clipped to
    [1e-6, 1 - 1e-6]), ``scale_0..2`` (natural log of the standard
    deviations), ``rot_0..3`` (``w, x, y, z``). No ``f_rest_*``.

    Round trip with :func:`load_ply` (no transform/filters): means and
    rotations are bitwise identical; scales and opacities agree to float32
    log/logit quantisation (rtol ~1e-6). The log/logit values are chosen so
    that a scene that itself came from ``load_ply`` round-trips bitwise.

    Args:
        scene: the scene to write.
        path: output file (overwritten).
        binary: binary (True) or ASCII (False).
        byte_order: ``"<"`` little endian or ``">"`` big endian (binary only).
    """
    import plyfile

    if byte_order not in ("<", ">"):
        raise ValueError(f"byte_order must be '<' or '>', got {byte_order!r}")
    n = len(scene)
    s32 = scene.scales.astype(np.float32)
    log_s = _exact_inverse(s32, np.log(s32.astype(np.float64)), np.exp)
    o32 = scene.opacities.astype(np.float32)
    oc = np.clip(o32.astype(np.float64), *_OPACITY_CLIP)
    logit = _exact_inverse(o32, np.log(oc) - np.log1p(-oc), _sigmoid)

    names = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
             + list(_SCALE_FIELDS) + list(_ROT_FIELDS))
    arr = np.zeros(n, dtype=[(k, "f4") for k in names])
    for i, k in enumerate(_POSITION_FIELDS):
        arr[k] = scene.means[:, i]
    arr["opacity"] = logit
    for i, k in enumerate(_SCALE_FIELDS):
        arr[k] = log_s[:, i]
    for i, k in enumerate(_ROT_FIELDS):
        arr[k] = scene.rotations[:, i]
    el = plyfile.PlyElement.describe(arr, "vertex")
    label = "".join(ch if 32 <= ord(ch) < 127 else "_" for ch in str(scene.name))
    ply = plyfile.PlyData([el], text=not binary, byte_order=byte_order,
                          comments=[f"foci_ros GaussianScene {label}".strip()])
    ply.write(os.fspath(path))
