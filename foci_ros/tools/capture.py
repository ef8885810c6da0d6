"""What ``foci inspect`` and ``foci prepare`` share: up axis, ground plane and the map transform
of a raw capture.

A raw 3DGS capture comes in its reconstruction's frame (COLMAP: y down, arbitrary origin, not
metric). The planner wants the map frame: z up, the ground at z = 0, metres. This module finds the
up axis and the ground plane from the opaque Gaussians' means (a deterministic numpy RANSAC with a
normal constraint), and builds the similarity ``p_map = R (s p_file) + t`` that levels the ground
and puts it at z = 0.

Heuristics (documented, overridable with ``up=``):

* **up axis** (``up="auto"``): the normal of the largest plane among the opaque Gaussians (a floor,
  a table top) is taken as vertical. Its sign: the ground is the extreme of the height
  distribution that holds the denser layer (a floor is a wide flat layer; the top of a scene thins
  out: plant tops, tree crowns, ceilings seen from below are rarer).
* **ground plane**: the plane within 15 degrees of the up axis, fitted in the lowest 20 % of the
  height range, that holds the most Gaussians; it must hold at least 1 % of the opaque
  Gaussians and be planar (at least twice as many means within the inlier band as in the equally
  wide bands either side of it), else the capture is refused.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CaptureError", "GroundEstimate", "AXES", "axis_vector", "fit_plane", "estimate_ground",
           "frame_rotation", "map_transform", "scale_from_points", "apply_transform", "join_up_argument"]

#: Up-axis names accepted by ``--up``.
AXES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")


def join_up_argument(argv: list[str]) -> list[str]:
    """Return ``argv`` with ``--up -y`` (any axis of :data:`AXES`) joined to ``--up=-y``.

    argparse takes a value that starts with ``-`` for an option, so ``--up -y`` (the form the
    docs and ``foci inspect`` print) would fail with "expected one argument". Other arguments are
    unchanged; an ``--up`` without an axis after it is left for argparse to report.
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] == "--up" and i + 1 < len(argv) and argv[i + 1] in AXES:
            out.append(f"--up={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


#: Gaussians at least this opaque define the geometry (planes, extents).
OPAQUE: float = 0.3
#: A capture with fewer opaque Gaussians than this fraction is refused.
MIN_OPAQUE_FRACTION: float = 0.05
#: The ground plane must hold at least this fraction of the opaque Gaussians.
MIN_GROUND_FRACTION: float = 0.01
#: The ground's normal must lie within this angle of the up axis, degrees.
MAX_GROUND_TILT_DEG: float = 15.0
#: RANSAC inlier distance, as a fraction of the robust extent (2nd-98th percentile diagonal).
INLIER_FRACTION: float = 0.01


class CaptureError(ValueError):
    """The capture is not a usable map (one line: what is missing and the numbers)."""


@dataclass
class GroundEstimate:
    """The estimated vertical and ground of a capture, in the FILE frame (file units).

    Attributes:
        up_axis: the file axis closest to up, e.g. ``"-y"``.
        up_auto: whether the axis was estimated (True) or given (False).
        normal: ``(3,)`` unit ground normal pointing up (file frame).
        height: ground height along ``normal``: ``normal . p = height`` on the ground, file units.
        axis_height: ground height along the snapped axis (for a transform without levelling).
        tilt_deg: angle between ``normal`` and the snapped axis, degrees.
        inliers: number of opaque means within ``threshold`` of the ground plane.
        n_opaque: number of Gaussians with opacity >= OPAQUE; ``n``: all Gaussians.
        threshold: RANSAC inlier distance used, file units.
        extent: robust extent (2nd-98th percentile bbox diagonal) of the opaque means, file units.
    """
    up_axis: str
    up_auto: bool
    normal: np.ndarray
    height: float
    axis_height: float
    tilt_deg: float
    inliers: int
    n_opaque: int
    n: int
    threshold: float
    extent: float
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {"up_axis": self.up_axis, "up_auto": self.up_auto,
                "normal": [round(float(v), 6) for v in self.normal], "height": float(self.height),
                "tilt_deg": float(self.tilt_deg), "ground_inliers": int(self.inliers),
                "n_opaque": int(self.n_opaque), "threshold": float(self.threshold),
                "extent": float(self.extent), "notes": list(self.notes)}


def axis_vector(name: str) -> np.ndarray:
    """``"+x"`` ... ``"-z"`` -> (3,) float64 unit vector. Raises ValueError for anything else."""
    if name not in AXES:
        raise ValueError(f"unknown axis '{name}' (choose from {', '.join(AXES)})")
    v = np.zeros(3)
    v["xyz".index(name[1])] = 1.0 if name[0] == "+" else -1.0
    return v


def _snap(v: np.ndarray) -> str:
    i = int(np.argmax(np.abs(v)))
    return ("+" if v[i] > 0 else "-") + "xyz"[i]


def fit_plane(points: np.ndarray, threshold: float, rng: np.random.Generator, *,
              iterations: int = 600, axis: np.ndarray | None = None,
              max_angle_deg: float = 90.0, max_score_points: int = 30_000
              ) -> tuple[np.ndarray, float, np.ndarray] | None:
    """RANSAC plane ``n . p = d`` through (N, 3) points, optionally near-perpendicular to ``axis``.

    Args:
        points: (N, 3) float64, any frame and unit.
        threshold: inlier distance (same unit).
        rng: the random generator (deterministic for a seeded one).
        iterations: random 3-point hypotheses.
        axis: optional (3,) unit vector; hypotheses whose normal is more than ``max_angle_deg``
            from it are skipped, and the normal is returned oriented along it.
        max_angle_deg: see ``axis``.
        max_score_points: hypotheses are scored on a random subset of at most this many points.

    Returns:
        ``(normal (3,), d, inlier mask (N,))`` refined by a least-squares fit to the inliers, or
        None when no hypothesis qualifies.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 3:
        return None
    score = pts if n <= max_score_points else pts[rng.choice(n, max_score_points, replace=False)]
    tri = pts[rng.integers(0, n, size=(iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    normals = normals[ok] / norm[ok, None]
    base = tri[ok, 0]
    if axis is not None:
        cos = normals @ axis
        normals = normals * np.where(cos < 0, -1.0, 1.0)[:, None]
        keep = np.abs(cos) >= math.cos(math.radians(max_angle_deg))
        normals, base = normals[keep], base[keep]
    if len(normals) == 0:
        return None
    d = np.einsum("ij,ij->i", normals, base)
    best, best_count = -1, -1
    for start in range(0, len(normals), 64):  # chunks bound the (hypotheses x points) matrix
        dist = np.abs(score @ normals[start:start + 64].T - d[start:start + 64])
        counts = (dist < threshold).sum(axis=0)
        j = int(np.argmax(counts))
        if counts[j] > best_count:
            best, best_count = start + j, int(counts[j])
    nrm, dd = normals[best], d[best]
    for _ in range(2):  # least-squares refinement on the inliers
        inl = np.abs(pts @ nrm - dd) < threshold
        if inl.sum() < 3:
            break
        c = pts[inl].mean(axis=0)
        _, _, vt = np.linalg.svd(pts[inl] - c, full_matrices=False)
        cand = vt[2] * (1.0 if vt[2] @ nrm >= 0 else -1.0)
        if axis is not None and abs(cand @ axis) < math.cos(math.radians(max_angle_deg)):
            break
        nrm, dd = cand, float(cand @ c)
    return nrm, float(dd), np.abs(pts @ nrm - dd) < threshold


def estimate_ground(means: np.ndarray, opacities: np.ndarray, *, up: str = "auto",
                    seed: int = 0) -> GroundEstimate:
    """Up axis and ground plane of a capture (file frame, file units).

    Args:
        means: (N, 3) Gaussian means, file frame.
        opacities: (N,) opacities in [0, 1].
        up: ``"auto"`` or one of :data:`AXES` (the file axis that points up).
        seed: RANSAC seed (the result is deterministic).

    Returns:
        The GroundEstimate.

    Raises:
        CaptureError: almost all Gaussians faint, or no ground plane (one line, with numbers).
        ValueError: an unknown ``up``.
    """
    if up != "auto":
        axis_vector(up)  # validates
    means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    opac = np.asarray(opacities, dtype=np.float64).reshape(-1)
    n = len(means)
    pts = means[opac >= OPAQUE]
    if len(pts) < max(50, MIN_OPAQUE_FRACTION * n):
        raise CaptureError(f"not a usable map: only {len(pts)} of {n} Gaussians "
                           f"({100.0 * len(pts) / max(n, 1):.1f} %) have opacity >= {OPAQUE:g} "
                           f"(need {100 * MIN_OPAQUE_FRACTION:g} %): almost all are faint")
    rng = np.random.default_rng(seed)
    lo, hi = np.percentile(pts, [2.0, 98.0], axis=0)
    extent = float(np.linalg.norm(hi - lo))
    if not extent > 0:
        raise CaptureError(f"not a usable map: the {len(pts)} opaque Gaussians have no extent")
    thr = INLIER_FRACTION * extent
    notes: list[str] = []
    if up == "auto":
        plane = fit_plane(pts, thr, rng)
        if plane is None:
            raise CaptureError("not a usable map: no plane among the opaque Gaussians")
        n0 = plane[0]
        h = pts @ n0
        h_lo, h_hi = np.percentile(h, [0.5, 99.5])
        band = 0.05 * (h_hi - h_lo)
        c_low, c_high = int(np.sum(h < h_lo + band)), int(np.sum(h > h_hi - band))
        if c_high > c_low:
            n0 = -n0
        up_vec = axis_vector(_snap(n0))
        notes.append(f"up axis estimated from the largest plane (normal {np.round(n0, 3).tolist()}); "
                     f"{max(c_low, c_high)} vs {min(c_low, c_high)} Gaussians in the extreme 5 % "
                     "layers chose the ground side; pass --up to override")
    else:
        up_vec = axis_vector(up)
    h = pts @ up_vec
    h_lo, h_hi = np.percentile(h, [1.0, 99.0])
    low = pts[h <= h_lo + 0.2 * (h_hi - h_lo)]
    plane = fit_plane(low, thr, rng, axis=up_vec, max_angle_deg=MAX_GROUND_TILT_DEG)
    need = max(20, int(MIN_GROUND_FRACTION * len(pts)))
    if plane is None:
        raise CaptureError(f"not a usable map: no ground plane (no plane within "
                           f"{MAX_GROUND_TILT_DEG:g} deg of {_snap(up_vec)} among the lowest "
                           f"{len(low)} opaque Gaussians)")
    nrm, d, _ = plane
    for tight in (thr / 2.0, thr / 4.0):  # tighter least-squares passes: the floor, not what stands on it
        on = np.abs(pts @ nrm - d) < tight
        if on.sum() < 3:
            break
        c = pts[on].mean(axis=0)
        vt = np.linalg.svd(pts[on] - c, full_matrices=False)[2][2]
        vt = vt if vt @ up_vec >= 0 else -vt
        if vt @ up_vec >= math.cos(math.radians(MAX_GROUND_TILT_DEG)):
            nrm, d = vt, float(vt @ c)
    dist = pts @ nrm - d
    inl = int(np.sum(np.abs(dist) < thr))
    shell = int(np.sum((np.abs(dist) >= thr) & (np.abs(dist) < 2.0 * thr)))
    if inl < need or inl < 2 * shell:
        raise CaptureError(f"not a usable map: no ground plane (best plane within "
                           f"{MAX_GROUND_TILT_DEG:g} deg of {_snap(up_vec)} holds {inl} of {len(pts)} "
                           f"opaque Gaussians, need >= {need} and >= 2x the {shell} just off it)")
    tilt = math.degrees(math.acos(float(np.clip(nrm @ up_vec, -1.0, 1.0))))
    on = np.abs(dist) < thr / 4.0
    axis_h = float(np.median(pts[on] @ up_vec)) if on.any() else float(d)
    below = int(np.sum(dist < -3.0 * thr))
    if below > 0.05 * len(pts):
        notes.append(f"{below} opaque Gaussians ({100.0 * below / len(pts):.1f} %) lie more than "
                     f"{3 * thr:.3g} units below the ground plane")
    return GroundEstimate(up_axis=_snap(up_vec), up_auto=up == "auto", normal=nrm, height=float(d),
                          axis_height=axis_h, tilt_deg=tilt, inliers=inl, n_opaque=len(pts), n=n,
                          threshold=thr, extent=extent, notes=notes)


def frame_rotation(up: np.ndarray) -> np.ndarray:
    """Rotation R (3, 3) with ``R @ up = e_z``; the map x axis is the file x axis projected onto the
    horizontal plane (the file y axis where x is within 26 degrees of vertical)."""
    z = np.asarray(up, dtype=np.float64)
    z = z / np.linalg.norm(z)
    e = next(a for a in np.eye(3) if abs(a @ z) < 0.9)  # x unless x is (near) vertical, then y
    x = e - (e @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


def map_transform(est: GroundEstimate, scale: float = 1.0, level: bool = True) -> np.ndarray:
    """The 4 x 4 rigid transform ``[R | t]`` of ``p_map = R (scale p_file) + t`` (t in metres).

    With ``level`` the ground normal becomes +z (the tilt is removed); without it only the
    snapped axis is turned up. Either way the ground goes to z = 0. The scale is NOT in the
    matrix: it is ``scene.scale`` (applied first).
    """
    if not (scale > 0 and math.isfinite(scale)):
        raise ValueError(f"scale must be finite and > 0, got {scale}")
    up = est.normal if level else axis_vector(est.up_axis)
    h = est.height if level else est.axis_height
    t = np.eye(4)
    t[:3, :3] = frame_rotation(up)
    t[2, 3] = -scale * h
    return t


def scale_from_points(p1, p2, metres: float) -> float:
    """Scale (metres per file unit) from two file-frame points ``metres`` apart."""
    a, b = np.asarray(p1, dtype=np.float64), np.asarray(p2, dtype=np.float64)
    d = float(np.linalg.norm(b - a))
    if not (metres > 0 and math.isfinite(metres)):
        raise ValueError(f"--scale-from: the distance must be a positive number of metres, got {metres}")
    if not (d > 0 and math.isfinite(d)):
        raise ValueError("--scale-from: the two points coincide (or are not finite)")
    return metres / d


def apply_transform(scene, transform: np.ndarray, scale: float):
    """The scene in the map frame: ``p = R (scale p) + t``, sigmas x scale, rotations composed.

    Args:
        scene: GaussianScene (file frame).
        transform: (4, 4) ``[R | t]`` (a rotation; no scale in it).
        scale: uniform scale applied first.

    Returns:
        a new GaussianScene (map frame).
    """
    from ..geometry import quat_multiply, rotmat_to_quat
    from ..splat import GaussianScene

    rot = np.asarray(transform, dtype=np.float64)[:3, :3]
    t = np.asarray(transform, dtype=np.float64)[:3, 3]
    means = (scene.means.astype(np.float64) * scale) @ rot.T + t
    q = quat_multiply(rotmat_to_quat(rot)[None, :], scene.rotations.astype(np.float64))
    return GaussianScene(means, scene.scales.astype(np.float64) * scale, q, scene.opacities,
                         name=scene.name)
