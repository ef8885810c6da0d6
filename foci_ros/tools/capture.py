"""What ``foci inspect`` and ``foci prepare`` share: up axis, ground plane and the map transform
of a raw capture.

A raw 3DGS capture comes in its reconstruction's frame (COLMAP: y down, arbitrary origin, not
metric). The planner wants the map frame: z up, the ground at z = 0, metres. This module finds the
up axis and the ground plane from the opaque Gaussians' means (a deterministic numpy RANSAC with a
normal constraint), and builds the similarity ``p_map = R (s p_file) + t`` that levels the ground
and puts it at z = 0.

Up axis by evidence (``up="auto"``, :func:`rank_up_axes`; every signed file axis is scored and
the runner-up reported; overridable with ``up=``). A room has a floor AND a ceiling, so "the
largest plane is the ground" is not enough. For each file axis the best plane within 15 degrees of
it is fitted at each end of the height distribution (the lowest and the highest 20 %); then

* axis evidence: the vertical extent is usually the smallest one (``extent``); the ground is
  among the largest planes (``ground plane``); an enclosing plane (nothing beyond it) at one end
  only is a ground under open space, not one of a pair of parallel walls (``open above``); where
  the scale is known (a point cloud from a sensor, or ``--scale``) and both ends are enclosing
  planes, their distance must be a room's height (``room height``, :data:`ROOM_HEIGHT_M`: a
  corridor's walls 1.4 m apart are no floor and ceiling, an 11 m hall length is unlikely); camera
  paths keep a nearly constant height (``camera path``);
* sign evidence: an end plane with nothing beyond it while the other end has none is the ground of
  an open scene (``one-sided ground``); the larger end plane is more often the floor (``floor
  plane``, weak: a phone scan sees more ceiling than occluded floor); horizontal surfaces between
  the two (table tops, seats, beds, shelves) lie mostly in the lower half of a room
  (``surfaces low``: what rests on a floor); a floor spans the capture's footprint, the tops of
  walls or furniture do not (``footprint``); a sensor (the origin of a single scan that lies
  inside it, or the cameras of a ``cameras.json`` beside a 3DGS file) lies above the floor and in
  its lower part (``sensor height``); and cameras are held upright (``camera up``, the strongest).

Each term is a clipped log-odds. An axis scores the sum of its axis terms; its two signs share it
and add ``log sigmoid(+-S)``, ``S`` the sum of the sign terms (``sign`` in the report), so sign
evidence separates the two directions of an axis but never lifts a wrong axis. Only a direction
with a ground plane at its floor end is a candidate (the only one of its axis takes the axis'
score). When the best score
leads the runner-up by less than :data:`MIN_UP_MARGIN`, the capture is refused naming the two
``--up`` values to try.

Ground plane: the plane within 15 degrees of the up axis, fitted in the lowest 20 % of the height
range, that holds the most Gaussians; it must hold at least 1 % of the opaque Gaussians and be
planar (at least :data:`PLANAR_RATIO` times as many means within the inlier band as in the equally
wide bands either side of it, and 4 times as many as in the band under it) and cover
:data:`MIN_GROUND_COVERAGE` of the capture's footprint, else the capture is refused.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CaptureError", "GroundEstimate", "UpCandidate", "AXES", "axis_vector", "fit_plane", "estimate_ground",
           "rank_up_axes", "frame_rotation", "map_transform", "scale_from_points", "apply_transform",
           "join_up_argument", "read_cameras", "gather_evidence", "metric_check", "Evidence", "MIN_UP_MARGIN"]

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
#: The ground plane must cover this fraction of the capture's footprint (seen along the up axis).
MIN_GROUND_COVERAGE: float = 0.1
#: The ground's normal must lie within this angle of the up axis, degrees.
MAX_GROUND_TILT_DEG: float = 15.0
#: A plane is planar when it holds this many times the means in the equally thick bands just off it
#: (a ground under cars, at 1 % of a street scan's extent, holds about 1.6 times).
PLANAR_RATIO: float = 1.5
#: RANSAC inlier distance, as a fraction of the robust extent (2nd-98th percentile diagonal).
INLIER_FRACTION: float = 0.01


#: The chosen up axis must lead the runner-up by this much (summed log-odds), else refused.
MIN_UP_MARGIN: float = 1.0
#: Points the up-axis evidence looks at (a deterministic subsample of the opaque means).
MAX_EVIDENCE_POINTS: int = 60_000
#: Floor-to-ceiling heights, metres, of the ``room height`` evidence: below the first no room (a
#: person stands), above the second less and less likely (halls and labs reach 4-6 m).
ROOM_HEIGHT_M: tuple[float, float] = (1.9, 4.5)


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
    #: every signed axis scored by :func:`rank_up_axes`, best first (empty when ``up`` was given
    #: and no evidence was asked for)
    candidates: list["UpCandidate"] = field(default_factory=list)

    @property
    def runner_up(self) -> "UpCandidate | None":
        """The best-scored axis other than the chosen one (None without candidates)."""
        return next((c for c in self.candidates if c.axis != self.up_axis), None)

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        ru = self.runner_up
        return {"up_axis": self.up_axis, "up_auto": self.up_auto,
                "normal": [round(float(v), 6) for v in self.normal], "height": float(self.height),
                "tilt_deg": float(self.tilt_deg), "ground_inliers": int(self.inliers),
                "n_opaque": int(self.n_opaque), "threshold": float(self.threshold),
                "extent": float(self.extent), "notes": list(self.notes),
                "runner_up": None if ru is None else ru.to_dict(),
                "candidates": [c.to_dict() for c in self.candidates]}


@dataclass
class UpCandidate:
    """One signed file axis as the up axis, with its evidence (file frame).

    Attributes:
        axis: ``"+x"`` ... ``"-z"``.
        score: summed log-odds (``-inf`` when no ground plane lies at its floor end).
        terms: the named log-odds that make up ``score`` (axis terms and sign terms).
        floor_inliers / top_inliers: opaque means on the plane at the floor / top end (0: none).
        span: distance from the floor plane to the top (ceiling plane, else the highest means),
            file units.
        valid: a ground plane lies at the floor end.
        ceiling: an enclosing plane (nothing beyond it) lies at the top end.
    """
    axis: str
    score: float
    terms: dict[str, float]
    floor_inliers: int
    top_inliers: int
    span: float
    valid: bool
    ceiling: bool = False

    def to_dict(self) -> dict:
        """JSON-ready summary (scores rounded to 0.001)."""
        return {"axis": self.axis, "score": None if not math.isfinite(self.score) else round(self.score, 3),
                "valid": bool(self.valid), "terms": {k: round(v, 3) for k, v in self.terms.items()},
                "floor_inliers": int(self.floor_inliers), "top_inliers": int(self.top_inliers),
                "span": float(self.span), "ceiling": bool(self.ceiling)}

    def describe(self) -> str:
        """``+z 2.55 (extent +0.00, surfaces low +2.45, ...)`` for reports."""
        sc = "no ground plane" if not self.valid else f"{self.score:+.2f}"
        terms = ", ".join(f"{k} {v:+.2f}" for k, v in self.terms.items() if abs(v) >= 0.005)
        return f"{self.axis} {sc}" + (f" ({terms})" if terms else "")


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

def _local_normals(pts: np.ndarray, k: int = 12) -> np.ndarray:
    """(N, 3) unit normals of the points' k-neighbour PCA (the axis of least spread)."""
    from scipy.spatial import cKDTree

    k = int(min(k, len(pts)))
    _, idx = cKDTree(pts).query(pts, k=k)
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    _, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vec[:, :, 0]


@dataclass
class _EndPlane:
    """The plane at one end of the height distribution along an axis (file frame)."""
    normal: np.ndarray
    d: float
    height: float        # median height of its inliers along the axis normal
    inliers: int
    shell: int
    beyond: float        # fraction of the means more than 3 thresholds beyond it (outside)
    strong: bool         # >= 1 % of the means and planar (inliers >= PLANAR_RATIO x shell)
    coverage: float      # fraction of the capture's footprint (cells seen along the axis) it covers

    @property
    def enclosing(self) -> bool:
        """A strong plane with (almost) nothing beyond it: a floor, a ceiling, an outer wall (not a
        table top under a plant)."""
        return self.strong and self.beyond < 0.015


def _end_plane(pts: np.ndarray, axis: np.ndarray, low_end: bool, thr: float, rng: np.random.Generator,
               need: int) -> _EndPlane | None:
    """Fit the plane within 15 degrees of ``axis`` in the lowest (``low_end``) or highest 20 % of the
    heights, refined by tighter least-squares passes (the floor, not what stands on it)."""
    h = pts @ axis
    h_lo, h_hi = np.percentile(h, [1.0, 99.0])
    band = h <= h_lo + 0.2 * (h_hi - h_lo) if low_end else h >= h_hi - 0.2 * (h_hi - h_lo)
    plane = fit_plane(pts[band], thr, rng, axis=axis, max_angle_deg=MAX_GROUND_TILT_DEG)
    if plane is None:
        return None
    nrm, d, _ = plane
    for tight in (thr / 2.0, thr / 4.0):
        on = np.abs(pts @ nrm - d) < tight
        if on.sum() < 3:
            break
        c = pts[on].mean(axis=0)
        vt = np.linalg.svd(pts[on] - c, full_matrices=False)[2][2]
        vt = vt if vt @ axis >= 0 else -vt
        if vt @ axis >= math.cos(math.radians(MAX_GROUND_TILT_DEG)):
            nrm, d = vt, float(vt @ c)
    dist = pts @ nrm - d
    on = np.abs(dist) < thr
    inl = int(on.sum())
    ring = (np.abs(dist) >= thr) & (np.abs(dist) < 2.0 * thr)
    shell = int(np.sum(ring))
    outside = int(np.sum(ring & ((dist < 0) if low_end else (dist > 0))))
    height = float(np.median(h[on])) if inl else float(d)
    beyond = float(np.mean(dist < -3.0 * thr)) if low_end else float(np.mean(dist > 3.0 * thr))
    # planar: the band holds PLANAR_RATIO x the bands either side of it, and 4 x the one outside it
    # (a floor has nothing under it; the end of a blob of points does), and it is a surface, not a
    # patch: it covers a tenth of the capture's footprint
    cover = _coverage(pts, nrm, on)
    strong = inl >= need and inl >= PLANAR_RATIO * shell and inl >= 4 * outside and cover >= MIN_GROUND_COVERAGE
    return _EndPlane(nrm, float(d), height, inl, shell, beyond, strong, cover)


def _coverage(pts: np.ndarray, normal: np.ndarray, on: np.ndarray, cells: int = 32) -> float:
    """Fraction of the grid cells the points occupy, seen along ``normal``, that hold an ``on`` point."""
    if not on.any():
        return 0.0
    uv = pts @ frame_rotation(normal)[:2].T
    lo, hi = np.percentile(uv, [1.0, 99.0], axis=0)
    size = np.maximum((hi - lo) / cells, 1e-12)
    ij = np.clip(((uv - lo) / size).astype(np.int64), 0, cells - 1)
    flat = ij[:, 0] * cells + ij[:, 1]
    all_cells = np.unique(flat)
    return float(len(np.unique(flat[on])) / max(len(all_cells), 1))


def rank_up_axes(means: np.ndarray, *, sensors: np.ndarray | None = None,
                 camera_up: np.ndarray | None = None, metres_per_unit: float | None = None,
                 seed: int = 0) -> list[UpCandidate]:
    """Score the six signed file axes as the up axis of a capture (module doc: the evidence).

    Args:
        means: (N, 3) opaque Gaussian means / points, file frame, file units.
        sensors: optional (M, 3) sensor or camera positions, file frame.
        camera_up: optional (3,) mean up direction of the cameras (unit), file frame.
        metres_per_unit: the scale when known (enables the ``room height`` evidence).
        seed: RANSAC seed (deterministic).

    Returns:
        The six candidates, best first (invalid ones, without a ground plane, last).
    """
    pts = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    if len(pts) > MAX_EVIDENCE_POINTS:
        pts = pts[np.sort(rng.choice(len(pts), MAX_EVIDENCE_POINTS, replace=False))]
    n = len(pts)
    lo, hi = np.percentile(pts, [2.0, 98.0], axis=0)
    thr = INLIER_FRACTION * float(np.linalg.norm(hi - lo))
    need = max(20, int(MIN_GROUND_FRACTION * n))
    eps = 0.01 * n
    normals = _local_normals(pts)
    per_axis = []
    for a in range(3):
        e = np.eye(3)[a]
        plane = fit_plane(pts, thr, rng, axis=e, max_angle_deg=MAX_GROUND_TILT_DEG)
        nrm = plane[0] if plane is not None else e
        ends = (_end_plane(pts, nrm, True, thr, rng, need), _end_plane(pts, nrm, False, thr, rng, need))
        h = pts @ nrm
        per_axis.append((nrm, h, float(np.subtract(*np.percentile(h, [99.0, 1.0]))), ends))
    d_min = max(min(x[2] for x in per_axis), 1e-12)
    biggest = max((p.inliers for x in per_axis for p in x[3] if p is not None), default=0)
    sens = None if sensors is None else np.asarray(sensors, dtype=np.float64).reshape(-1, 3)
    spread = None
    if sens is not None and len(sens) >= 8:
        spread = [float(np.std(sens @ x[0])) for x in per_axis]
    cands: list[UpCandidate] = []
    for a, (nrm, h, extent, ends) in enumerate(per_axis):
        # axis evidence (the same for both signs)
        ax_terms: dict[str, float] = {}
        ax_terms["extent"] = float(np.clip(-1.5 * math.log(max(extent, 1e-12) / d_min), -3.0, 0.0))
        best_end = max((p.inliers for p in ends if p is not None and p.strong), default=0)
        ax_terms["ground plane"] = float(np.clip(1.5 * math.log((best_end + eps) / (biggest + eps)), -3.0, 0.0))
        if spread is not None:
            ax_terms["camera path"] = float(np.clip(-math.log(max(spread[a], 1e-12) / max(min(spread), 1e-12)),
                                                    -2.0, 0.0))
        if camera_up is not None:
            cu = np.asarray(camera_up, dtype=np.float64)
            cos_up = float((cu @ nrm) / max(np.linalg.norm(cu), 1e-12))
            ax_terms["camera up"] = 4.0 * (abs(cos_up) - 1.0)
        both = all(p is not None and p.enclosing for p in ends)
        if sum(p is not None and p.enclosing for p in ends) == 1:
            # a plane with nothing beyond it at one end only: a ground under open space, not one of
            # a pair of parallel walls
            ax_terms["open above"] = 1.5
        if metres_per_unit and both:
            room = abs(ends[1].height - ends[0].height) * metres_per_unit
            lo_m, hi_m = ROOM_HEIGHT_M
            ax_terms["room height"] = -4.0 if room < lo_m else float(
                np.clip(-3.0 * max(0.0, math.log(room / hi_m)), -4.0, 0.0))
        # sign evidence: log-odds that the low end (+axis) is the floor rather than the high end
        sg: dict[str, float] = {}
        lo_p, hi_p = ends
        lo_enc, hi_enc = (lo_p is not None and lo_p.enclosing), (hi_p is not None and hi_p.enclosing)
        if lo_enc != hi_enc:
            sg["one-sided ground"] = 2.0 if lo_enc else -2.0
        lo_in = lo_p.inliers if lo_p is not None and lo_p.strong else 0
        hi_in = hi_p.inliers if hi_p is not None and hi_p.strong else 0
        sg["floor plane"] = float(np.clip(0.3 * math.log((lo_in + eps) / (hi_in + eps)), -1.0, 1.0))
        if lo_in and hi_in:
            # a floor (or a ceiling) spans the footprint; the tops of walls or of furniture do not
            sg["footprint"] = float(np.clip(0.7 * math.log(max(lo_p.coverage, 0.02) / max(hi_p.coverage, 0.02)),
                                            -1.5, 1.5))
        f_h = lo_p.height if lo_p is not None else float(np.percentile(h, 1.0))
        t_h = hi_p.height if hi_p is not None else float(np.percentile(h, 99.0))
        span = max(t_h - f_h, 1e-12)
        rel = (h - f_h) / span
        flat = np.abs(normals @ nrm) > math.cos(math.radians(25.0))
        mid = flat & (rel > 0.05) & (rel < 0.95)
        n_low, n_high = int(np.sum(mid & (rel < 0.5))), int(np.sum(mid & (rel >= 0.5)))
        w = 1.0 if both else 0.2                        # in a room (floor and ceiling) it is strong
        sg["surfaces low"] = float(np.clip(w * math.log((n_low + 0.002 * n) / (n_high + 0.002 * n)), -2.5, 2.5))
        if sens is not None and len(sens):
            frac = float(np.median((sens @ nrm - f_h) / span))      # from the low end
            if frac < -0.02:
                sg["sensor height"] = -4.0                          # below the low end: it is the top
            elif frac > 1.02:
                sg["sensor height"] = 4.0
            else:
                sg["sensor height"] = float(np.clip((1.0 - 2.0 * frac) / 0.35, -1.5, 1.5))
        if camera_up is not None:
            sg["camera up"] = 4.0 * cos_up
        s_sum = float(sum(sg.values()))
        a_sum = float(sum(ax_terms.values()))
        for sgn in (1.0, -1.0):
            floor, top = (lo_p, hi_p) if sgn > 0 else (hi_p, lo_p)
            valid = floor is not None and floor.strong
            other = hi_p if sgn > 0 else lo_p
            other_valid = other is not None and other.strong
            # log P(this sign | axis): log sigmoid(+-S); the only valid sign of an axis takes it all
            if valid and not other_valid:
                sign_lp = 0.0
            else:
                x = sgn * s_sum
                sign_lp = -math.log1p(math.exp(-x)) if x > -30 else x
            terms = dict(ax_terms)
            terms.update({k: sgn * v for k, v in sg.items()})
            terms["sign"] = sign_lp
            cands.append(UpCandidate(("+" if sgn > 0 else "-") + "xyz"[a], a_sum + sign_lp if valid else -math.inf,
                                     terms, floor.inliers if floor is not None else 0,
                                     top.inliers if top is not None and top.strong else 0,
                                     float(span), bool(valid), bool(top is not None and top.enclosing)))
    cands.sort(key=lambda c: (not c.valid, -c.score if c.valid else 0.0))
    return cands


def read_cameras(path: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Camera positions and mean up direction from a ``cameras.json`` beside a 3DGS PLY (the INRIA
    training output: per camera ``position`` and ``rotation``, camera-to-world, OpenCV axes: the
    image's y axis points down), or None when there is none or it does not parse.

    Returns:
        ``(positions (M, 3), up (3,))``, file frame.
    """
    import json
    from pathlib import Path

    for cand in (Path(path).with_name("cameras.json"), Path(path).parent.parent.parent / "cameras.json"):
        if not cand.is_file():
            continue
        try:
            cams = json.loads(cand.read_text())
            pos = np.array([c["position"] for c in cams], dtype=np.float64).reshape(-1, 3)
            rot = np.array([c["rotation"] for c in cams], dtype=np.float64).reshape(-1, 3, 3)
        except (ValueError, KeyError, TypeError, OSError):
            return None
        if len(pos) == 0 or not np.all(np.isfinite(pos)) or not np.all(np.isfinite(rot)):
            return None
        up = -rot[:, :, 1].mean(axis=0)
        return pos, up / max(np.linalg.norm(up), 1e-12)
    return None


@dataclass
class Evidence:
    """What a capture offers beyond its geometry for the up axis (file frame).

    Attributes:
        sensors: (M, 3) sensor / camera positions or None.
        camera_up: (3,) mean camera up direction or None.
        metres_per_unit: the scale when known or plausibly metric (point clouds from sensors)
            or None.
        notes: one line per piece of evidence used (for the report).
    """
    sensors: np.ndarray | None = None
    camera_up: np.ndarray | None = None
    metres_per_unit: float | None = None
    notes: list[str] = field(default_factory=list)


def gather_evidence(path: str, means: np.ndarray, *, point_map: bool,
                    metres_per_unit: float | None = None) -> Evidence:
    """Sensor, camera and scale evidence of a capture file.

    * a 3DGS PLY with the INRIA ``cameras.json`` of its training beside it: the camera positions
      and their mean up direction (:func:`read_cameras`);
    * a point cloud (a scan or a fused map from a sensor): its origin as the sensor position when it
      lies inside the points' 2-98 % box (a single scan keeps the sensor frame), and the points
      taken as metres unless they span more than 2 km (millimetres, say);
    * ``metres_per_unit`` (``--scale`` / ``--scale-from``) wins over that guess.
    """
    ev = Evidence()
    pts = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    lo, hi = np.percentile(pts, [2.0, 98.0], axis=0)
    if point_map:
        if np.all((lo < 0.0) & (hi > 0.0)):
            ev.sensors = np.zeros((1, 3))
            ev.notes.append("the origin lies inside the points: taken as the sensor position")
        if metres_per_unit is None and float(np.linalg.norm(hi - lo)) < 2000.0:
            ev.metres_per_unit = 1.0
            ev.notes.append("a point cloud from a sensor: units taken as metres for the room-height evidence")
    else:
        cams = read_cameras(path)
        if cams is not None:
            ev.sensors, ev.camera_up = cams
            ev.notes.append(f"{len(cams[0])} cameras of the cameras.json beside the capture: positions and "
                            "up direction")
    if metres_per_unit is not None:
        ev.metres_per_unit = float(metres_per_unit)
    return ev


def metric_check(est: "GroundEstimate", metres_per_unit: float) -> str | None:
    """Why the capture does not look metric at ``metres_per_unit`` (None when it does).

    Evidence: the 2-98 % extent of the opaque means (a room or a street is 1-2000 m across) and,
    where the chosen up axis has a ceiling, the floor-to-ceiling height (1.9-6 m).
    """
    ext = est.extent * metres_per_unit
    why = []
    if ext > 2000.0:
        why.append(f"it spans {ext:.4g} m (a building or a street spans 1-2000 m: millimetres?)")
    elif ext < 1.0:
        why.append(f"it spans {ext:.3g} m (a room spans 3-30 m)")
    best = next((c for c in est.candidates if c.axis == est.up_axis), None)
    if best is not None and best.valid and best.ceiling:
        room = best.span * metres_per_unit
        if not 1.9 <= room <= 6.0:
            why.append(f"floor to ceiling is {room:.3g} m (a room is 2.2-4 m high)")
    return "; ".join(why) or None


def estimate_ground(means: np.ndarray, opacities: np.ndarray, *, up: str = "auto", seed: int = 0,
                    sensors: np.ndarray | None = None, camera_up: np.ndarray | None = None,
                    metres_per_unit: float | None = None) -> GroundEstimate:
    """Up axis and ground plane of a capture (file frame, file units).

    Args:
        means: (N, 3) Gaussian means, file frame.
        opacities: (N,) opacities in [0, 1].
        up: ``"auto"`` (by evidence, :func:`rank_up_axes`) or one of :data:`AXES` (the file axis
            that points up; the evidence is still computed and reported).
        seed: RANSAC seed (the result is deterministic).
        sensors, camera_up, metres_per_unit: extra evidence, see :func:`rank_up_axes`.

    Returns:
        The GroundEstimate (``candidates``: every signed axis with its evidence, best first).

    Raises:
        CaptureError: almost all Gaussians faint, an unclear up axis, or no ground plane (one line,
            with numbers and the ``--up`` values to try).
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
    cands = rank_up_axes(pts, sensors=sensors, camera_up=camera_up, metres_per_unit=metres_per_unit,
                         seed=seed)
    valid = [c for c in cands if c.valid]
    if up == "auto":
        if not valid:
            big = max(cands, key=lambda c: max(c.floor_inliers, c.top_inliers))
            raise CaptureError(f"not a usable map: no ground plane (no plane within {MAX_GROUND_TILT_DEG:g} deg "
                               f"of an axis at the end of the opaque Gaussians holds >= "
                               f"{MIN_GROUND_FRACTION * 100:g} % of them, is planar and spans "
                               f"{MIN_GROUND_COVERAGE * 100:g} % of the footprint); the largest end plane lies "
                               f"across {big.axis[1]} ({max(big.floor_inliers, big.top_inliers)} Gaussians): try "
                               f"--up={big.axis} or --up={_opposite(big.axis)}")
        best = valid[0]
        second = next(c for c in cands if c.axis != best.axis)
        margin = best.score - second.score
        if margin < MIN_UP_MARGIN:
            raise CaptureError(f"not a usable map: the up axis is unclear: {best.describe()} leads "
                               f"{second.describe()} by {margin:.2f} (need {MIN_UP_MARGIN:g}): try "
                               f"--up={best.axis} or --up={second.axis}")
        up_vec = axis_vector(best.axis)
        notes.append(f"up axis {best.axis} by evidence: {best.describe()}")
        notes.append(f"runner-up {second.describe()}, {margin:.2f} lower; pass --up to override")
    else:
        up_vec = axis_vector(up)
        given = next((c for c in cands if c.axis == up), None)
        if valid and valid[0].axis != up:
            sc = "no ground plane" if given is None or not given.valid else f"{given.score:+.2f}"
            notes.append(f"the evidence ranks {valid[0].describe()} above the given {up} ({sc})")
    need = max(20, int(MIN_GROUND_FRACTION * len(pts)))
    ground = _end_plane(pts, up_vec, True, thr, rng, need)
    hint = ""
    alt = [c for c in valid if c.axis != _snap(up_vec)]
    if alt:
        hint = f"; the evidence ranks {alt[0].describe()}: try --up={alt[0].axis}"
    if ground is None:
        raise CaptureError(f"not a usable map: no ground plane (no plane within "
                           f"{MAX_GROUND_TILT_DEG:g} deg of {_snap(up_vec)} among the lowest 20 % of the "
                           f"opaque Gaussians){hint}")
    if not ground.strong:
        raise CaptureError(f"not a usable map: no ground plane (best plane within "
                           f"{MAX_GROUND_TILT_DEG:g} deg of {_snap(up_vec)} holds {ground.inliers} of {len(pts)} "
                           f"opaque Gaussians over {100 * ground.coverage:.0f} % of the footprint, need >= "
                           f"{need}, >= {PLANAR_RATIO:g}x the {ground.shell} just off it, 4x those just under "
                           f"it, over {100 * MIN_GROUND_COVERAGE:g} %){hint}")
    nrm, d = ground.normal, ground.d
    dist = pts @ nrm - d
    tilt = math.degrees(math.acos(float(np.clip(nrm @ up_vec, -1.0, 1.0))))
    on = np.abs(dist) < thr / 4.0
    axis_h = float(np.median(pts[on] @ up_vec)) if on.any() else float(d)
    below = int(np.sum(dist < -3.0 * thr))
    if below > 0.05 * len(pts):
        notes.append(f"{below} opaque Gaussians ({100.0 * below / len(pts):.1f} %) lie more than "
                     f"{3 * thr:.3g} units below the ground plane")
    return GroundEstimate(up_axis=_snap(up_vec), up_auto=up == "auto", normal=nrm, height=float(d),
                          axis_height=axis_h, tilt_deg=tilt, inliers=ground.inliers, n_opaque=len(pts), n=n,
                          threshold=thr, extent=extent, notes=notes, candidates=cands)


def _opposite(axis: str) -> str:
    return ("-" if axis[0] == "+" else "+") + axis[1]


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
