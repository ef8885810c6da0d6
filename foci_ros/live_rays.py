"""The live layer's beams: direction bins, free-space clearing (how many beams of a scan pass
through each voxel), the per-point pass of an update and the seen-through test of static
Gaussians; numpy, the references of the Warp kernels in :mod:`foci_ros.live_kernels`.

Beams run from the sensor origin to each return, map frame, metres. Directions are binned
uniformly in sin(elevation) (180 rows) x azimuth (360 columns); a voxel is tested only against
the beams of the bins its circumscribed sphere can fall in, so the cost grows with the layer, not
with the scan's ranges.

numpy (no ROS, no Open3D).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import LiveConfig
from .live_static import _CHUNK, StaticExplainer, _ranges, pack_keys

__all__ = ["beam_misses", "beam_misses_reference", "beam_misses_sampled", "classify_points",
           "seen_through_numpy", "INVALID", "BEYOND", "IN_RANGE", "EVIDENCE", "UNBUILT",
           "NOT_SEEN", "SEEN_THROUGH", "SEEN_HIT"]

# ----------------------------------------------------------------------------- free-space clearing
#: beam direction bins: uniform in sin(elevation) (180 rows) x azimuth (360 columns, 1 degree)
_N_EL, _N_AZ = 180, 360


def _cell_bin_ranges(origin: np.ndarray, centres: np.ndarray, radius: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Direction bins that a beam from ``origin`` meeting the sphere of ``radius`` about each
    centre can fall in: (cell index, first bin, last bin) of runs of consecutive bin ids (one or
    two per elevation row: azimuth wraps around)."""
    dc = centres - origin
    dist = np.sqrt(np.einsum("ij,ij->i", dc, dc))
    near = dist <= radius * 1.0001
    safe = np.where(near, 1.0, dist)
    alpha = np.where(near, math.pi, np.arcsin(np.minimum(1.0, radius / safe)))
    el = np.arcsin(np.clip(dc[:, 2] / safe, -1.0, 1.0))
    az = np.arctan2(dc[:, 1], dc[:, 0])
    pad = 1e-9
    zlo = np.sin(np.maximum(el - alpha, -math.pi / 2)) - pad
    zhi = np.sin(np.minimum(el + alpha, math.pi / 2)) + pad
    e0 = np.clip(np.floor((zlo + 1.0) * (_N_EL / 2)), 0, _N_EL - 1).astype(np.int64)
    e1 = np.clip(np.floor((zhi + 1.0) * (_N_EL / 2)), 0, _N_EL - 1).astype(np.int64)
    sa = np.sin(np.minimum(alpha, math.pi / 2))
    cmax = np.cos(np.minimum(math.pi / 2, np.abs(el) + alpha))
    full = near | (cmax <= sa + 1e-12)
    w = np.where(full, math.pi, np.arcsin(np.clip(sa / np.maximum(cmax, 1e-12), 0.0, 1.0)))
    scale = _N_AZ / (2 * math.pi)
    a0 = np.where(full, 0, np.floor((az - w - pad + math.pi) * scale)).astype(np.int64)
    a1 = np.where(full, _N_AZ - 1, np.floor((az + w + pad + math.pi) * scale)).astype(np.int64)
    rows, cell = _ranges(e0, e1 - e0 + 1)
    r0, r1 = a0[cell], a1[cell]
    lo_wrap, hi_wrap = r0 < 0, r1 >= _N_AZ
    cells = np.concatenate([cell, cell[lo_wrap], cell[hi_wrap]])
    base = np.concatenate([rows, rows[lo_wrap], rows[hi_wrap]]) * _N_AZ
    first = np.concatenate([np.clip(r0, 0, _N_AZ - 1), r0[lo_wrap] + _N_AZ, np.zeros(int(hi_wrap.sum()), np.int64)])
    last = np.concatenate([np.clip(r1, 0, _N_AZ - 1), np.full(int(lo_wrap.sum()), _N_AZ - 1, np.int64),
                           r1[hi_wrap] - _N_AZ])
    return cells, base + first, base + last


def _beam_bins(d: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Direction bin id of beams ``d`` (n, 3) of length ``r`` (n,)."""
    e = np.clip(np.floor((d[:, 2] / r + 1.0) * (_N_EL / 2)), 0, _N_EL - 1)
    a = np.clip(np.floor((np.arctan2(d[:, 1], d[:, 0]) + math.pi) * (_N_AZ / (2 * math.pi))), 0, _N_AZ - 1)
    return (e * _N_AZ + a).astype(np.int64)


def _pass_through(o: np.ndarray, u: np.ndarray, length: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray) -> np.ndarray:
    """Slab test, vectorised over pairs: the beam ``o + t u, 0 <= t <= length`` enters the box
    [lo, hi] and leaves it before ``length``: (K,) bool."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(u == 0.0, 1e-300, u)
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    tmin = np.minimum(t1, t2).max(axis=1)
    tmax = np.maximum(t1, t2).min(axis=1)
    return (tmax >= np.maximum(tmin, 0.0)) & (tmax <= length) & (tmax > 0.0)


def beam_misses(origin: np.ndarray, points: np.ndarray, cells: np.ndarray, voxel: float,
                margin: float | None = None, min_range: float = 0.0) -> np.ndarray:
    """How many beams of a scan pass through each voxel (see the module doc).

    The beams are binned by direction, only those in bins that can reach a voxel's circumscribed
    sphere are kept, and each (voxel, candidate beam) pair gets an exact slab test.

    Args:
        origin: (3,) sensor origin, metres, map frame.
        points: (P, 3) returns, metres, map frame.
        cells: (C, 3) int64 voxel coordinates (``floor(x / voxel)``).
        voxel: voxel edge, metres.
        margin: a beam passes a voxel only when it leaves it at least this far before its return
            (default: one voxel edge).
        min_range: returns closer than this to the origin are no beams (the robot's body);
            non-finite rows neither.

    Returns:
        (C,) int64 counts.
    """
    margin = voxel if margin is None else float(margin)
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
    if len(cells) == 0 or len(points) == 0:
        return np.zeros(len(cells), np.int64)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    ranges = _cell_bin_ranges(o, cells * voxel + 0.5 * voxel, 0.5 * math.sqrt(3.0) * voxel)
    wanted = _wanted_bins(ranges)
    pts = np.asarray(points)
    bins = np.full(len(pts), -1, np.int32)
    for a in range(0, len(pts), _CHUNK):          # bounded temporaries
        d = np.asarray(pts[a:a + _CHUNK, :3], dtype=np.float64) - o
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        ok = np.flatnonzero((r > max(margin, min_range)) & (r < 1e30))
        bid = _beam_bins(d[ok], r[ok])
        keep = wanted[bid]
        bins[a + ok[keep]] = bid[keep]
    beams = _SortedBeams.of(pts, o, bins, margin)
    return _misses_numpy(o, cells, voxel, ranges, beams)


def _wanted_bins(ranges: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """(N_EL * N_AZ,) bool: the bins of the runs of :func:`_cell_bin_ranges`."""
    _, first, last = ranges
    bins, _ = _ranges(first, last - first + 1)
    wanted = np.zeros(_N_EL * _N_AZ, dtype=bool)
    wanted[bins] = True
    return wanted


@dataclass
class _SortedBeams:
    """The beams that may clear voxels, sorted by direction bin: (B,) bins, (B, 3) unit
    directions and their inverses, (B,) clearing lengths (range - margin), (N_EL * N_AZ + 1,)
    start of every bin."""

    bins: np.ndarray
    u: np.ndarray
    inv: np.ndarray
    length: np.ndarray
    offsets: np.ndarray

    @classmethod
    def of(cls, points: np.ndarray, origin: np.ndarray, bins: np.ndarray, margin: float) -> "_SortedBeams":
        """From ``bins`` (P,) int32, -1 for the points that are no beam of interest."""
        sel = np.flatnonzero(bins >= 0)
        b = bins[sel].astype(np.int64)
        order = np.argsort(b, kind="stable")
        sel, b = sel[order], b[order]
        d = np.asarray(points[sel, :3], dtype=np.float64) - origin
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        u = d / r[:, None] if len(r) else np.zeros((0, 3))
        with np.errstate(divide="ignore"):
            inv = 1.0 / np.where(u == 0.0, 1e-300, u)
        offsets = np.zeros(_N_EL * _N_AZ + 1, np.int64)
        np.cumsum(np.bincount(b, minlength=_N_EL * _N_AZ), out=offsets[1:])
        return cls(b, u, inv, r - margin, offsets)


def _cone(rel: np.ndarray, voxel: float, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel centres from the origin (C, 3), their distance (C,) and the cosine of their
    circumscribed spheres' half angle seen from the origin (C,; -1 when the origin is inside)."""
    dc = rel + 0.5 * voxel
    dist = np.sqrt(np.einsum("ij,ij->i", dc, dc))
    cos_a = np.sqrt(np.maximum(0.0, 1.0 - np.minimum(1.0, radius / np.maximum(dist, 1e-12)) ** 2))
    cos_a[dist <= radius] = -1.0
    return dc, dist, cos_a


def _misses_numpy(o: np.ndarray, cells: np.ndarray, voxel: float, ranges, beams: _SortedBeams) -> np.ndarray:
    """Beams through each voxel (C,) int64: every (voxel, beam of its bins) pair, a cone and a
    length rejection, then the slab test."""
    out = np.zeros(len(cells), np.int64)
    if len(beams.bins) == 0:
        return out
    rc, rfirst, rlast = ranges
    radius = 0.5 * math.sqrt(3.0) * voxel
    b_idx, seg = _ranges(beams.offsets[rfirst], beams.offsets[rlast + 1] - beams.offsets[rfirst])
    ci = rc[seg]
    rel = cells * voxel - o                          # each voxel's low corner, from the origin
    dc, dist, cos_a = _cone(rel, voxel, radius)
    u, length = beams.u, beams.length
    for a in range(0, len(ci), 4 * _CHUNK):           # bounded temporaries
        c_, b_ = ci[a:a + 4 * _CHUNK], b_idx[a:a + 4 * _CHUNK]
        dot = u[b_, 0] * dc[c_, 0] + u[b_, 1] * dc[c_, 1] + u[b_, 2] * dc[c_, 2]
        ok = (dot >= cos_a[c_] * dist[c_] - 1e-9) & (length[b_] >= dist[c_] - radius)
        c_, b_ = c_[ok], b_[ok]
        ok = _pass_through_cols(rel[c_], beams.inv[b_], length[b_], voxel)
        out += np.bincount(c_[ok], minlength=len(cells))
    return out


def _pass_through_cols(rel: np.ndarray, inv: np.ndarray, length: np.ndarray, voxel: float) -> np.ndarray:
    """:func:`_pass_through` for boxes ``[rel, rel + voxel]`` relative to the beam origins, with the
    beams' inverse directions, one axis at a time (the same arithmetic, in 1-D arrays)."""
    tmin = np.zeros(len(rel))
    tmax = np.full(len(rel), np.inf)
    for ax in range(3):
        t1 = rel[:, ax] * inv[:, ax]
        t2 = (rel[:, ax] + voxel) * inv[:, ax]
        np.maximum(tmin, np.minimum(t1, t2), out=tmin)
        np.minimum(tmax, np.maximum(t1, t2), out=tmax)
    return (tmax >= tmin) & (tmax <= length) & (tmax > 0.0)


def beam_misses_reference(origin: np.ndarray, points: np.ndarray, cells: np.ndarray, voxel: float,
                          margin: float | None = None, min_range: float = 0.0) -> np.ndarray:
    """:func:`beam_misses` by brute force: every beam against every voxel (the test oracle)."""
    margin = voxel if margin is None else float(margin)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
    d = p - o
    with np.errstate(invalid="ignore"):
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        ok = (r > max(margin, min_range)) & (r < 1e30)
    u, length = d[ok] / r[ok, None], r[ok] - margin
    out = np.zeros(len(cells), np.int64)
    for c in range(len(cells)):
        lo = cells[c] * voxel
        out[c] = int(_pass_through(o, u, length, np.broadcast_to(lo, u.shape).astype(np.float64),
                                   np.broadcast_to(lo + voxel, u.shape).astype(np.float64)).sum())
    return out


def beam_misses_sampled(origin: np.ndarray, points: np.ndarray, cells: np.ndarray, voxel: float,
                        margin: float | None = None, step: float | None = None) -> np.ndarray:
    """Ray-centric alternative to :func:`beam_misses` (for the benchmark): every beam sampled at
    ``step`` (default voxel / 2) up to its range minus ``margin``, each sample's voxel looked up
    among ``cells``; a voxel counts a beam once. Approximate (a beam clipping a voxel corner may
    be missed) and O(sum of ranges / step) whatever the layer holds."""
    margin = voxel if margin is None else float(margin)
    step = 0.5 * voxel if step is None else float(step)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    keys = pack_keys(np.asarray(cells, dtype=np.int64).reshape(-1, 3))
    out = np.zeros(len(keys), np.int64)
    if len(keys) == 0:
        return out
    order = np.argsort(keys)
    sk = keys[order]
    d = p - o
    r = np.linalg.norm(d, axis=1)
    n = np.maximum(np.floor((r - margin) / step).astype(np.int64), 0)
    for a in range(0, len(p), 4096):          # bounded memory
        nn = n[a:a + 4096]
        s, beam = _ranges(np.zeros(len(nn), np.int64), nn)
        beam = beam + a
        t = (s + 0.5) * step / r[beam]
        x = o + d[beam] * t[:, None]
        k = pack_keys(np.floor(x / voxel).astype(np.int64))
        pos = np.minimum(np.searchsorted(sk, k), len(sk) - 1)
        hit = sk[pos] == k
        pair = np.unique(np.stack([beam[hit], pos[hit]], axis=1), axis=0)
        np.add.at(out, order[pair[:, 1]], 1)
    return out


# ----------------------------------------------------------------------------- the per-point pass
#: per-point outcome of :func:`classify_points`
INVALID, BEYOND, IN_RANGE, EVIDENCE, UNBUILT = 0, 1, 2, 3, 4


def classify_points(points: np.ndarray, origin: np.ndarray, config: LiveConfig, static: StaticExplainer,
                    wanted: np.ndarray | None, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The per-point pass of an update, numpy (the reference of the Warp kernel).

    Args:
        points: (P, 3) float32, metres, map frame.
        origin: (3,) sensor origin, metres, map frame.
        config: the live parameters (ranges, ground band).
        static: the static map's explained grid and ground (tiles are built as needed).
        wanted: (N_EL * N_AZ,) bool direction bins of the voxels to clear, or None.
        margin: a beam clears only voxels it leaves this far before its return, metres.

    Returns:
        flags (P,) int8: INVALID (non-finite, within min_range), BEYOND (beyond max_range),
        IN_RANGE (in range, not evidence), EVIDENCE; bins (P,) int32: the direction bin of every
        beam in a wanted bin (longer than margin and min_range), else -1.
    """
    c = config
    minr2, maxr2 = c.min_range ** 2, c.max_range ** 2
    beam_min = max(margin, c.min_range)
    flags = np.zeros(len(points), np.int8)
    bins = np.full(len(points), -1, np.int32)
    for a in range(0, len(points), _CHUNK):           # bounded temporaries
        p = np.asarray(points[a:a + _CHUNK], dtype=np.float64)
        d = p - origin
        r2 = np.einsum("ij,ij->i", d, d)
        valid = (r2 >= minr2) & (r2 < 1e30)          # NaN and inf compare false
        f = valid.astype(np.int8)
        inr = np.flatnonzero(valid & (r2 <= maxr2))
        f[inr] = IN_RANGE
        pc = p[inr]
        hg = pc[:, 2] - static.ground(pc)
        band = (hg >= c.ground_height) & (hg <= c.max_height)
        idx = inr[band]
        if len(idx):
            f[idx[~static.explained(pc[band])]] = EVIDENCE
        flags[a:a + _CHUNK] = f
        if wanted is not None:
            r = np.sqrt(r2)
            ok = np.flatnonzero(valid & (r > beam_min))
            bid = _beam_bins(d[ok], r[ok])
            keep = wanted[bid]
            bins[a + ok[keep]] = bid[keep]
    return flags, bins


# ----------------------------------------------------------------------------- seen-through static Gaussians
NOT_SEEN, SEEN_THROUGH, SEEN_HIT = 0, 1, 2


def seen_through_numpy(o: np.ndarray, means: np.ndarray, a_core: np.ndarray, a_near: np.ndarray,
                       beams: "_SortedBeams", margin: float, min_range: float, max_range: float,
                       k2: float) -> np.ndarray:
    """What one scan says about each static Gaussian (``remove_static``), numpy reference.

    Only the beams of the Gaussian's own direction bin are looked at. SEEN_HIT: a return of them
    lies in the Gaussian's widened ellipsoid ``(p - mu)^T a_near (p - mu) <= k2``; else
    SEEN_THROUGH: one of them crosses its 1-sigma core (``a_core``, the inverse covariance) and
    leaves it ``margin`` before its return; else NOT_SEEN (also beyond [min_range, max_range]).

    Args:
        o: (3,) sensor origin; means (G, 3); a_core, a_near (G, 3, 3) inverse matrices, map frame.
        beams: every beam of the scan, sorted by direction bin.
    Returns:
        (G,) int8.
    """
    out = np.zeros(len(means), np.int8)
    d = means - o
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    g = np.flatnonzero((dist >= min_range) & (dist <= max_range) & (dist > 0))
    if len(g) == 0 or len(beams.bins) == 0:
        return out
    bid = _beam_bins(d[g], dist[g])
    j, seg = _ranges(beams.offsets[bid], beams.offsets[bid + 1] - beams.offsets[bid])
    gg = g[seg]
    u = beams.u[j]
    R = beams.length[j] + margin
    dp = o + u * R[:, None] - means[gg]
    near = np.einsum("ka,kab,kb->k", dp, a_near[gg], dp) <= k2
    w = o - means[gg]
    Au = np.einsum("kab,kb->ka", a_core[gg], u)
    qa = np.einsum("ka,ka->k", u, Au)
    qb = 2.0 * np.einsum("ka,ka->k", Au, w)
    qc = np.einsum("ka,kab,kb->k", w, a_core[gg], w) - 1.0
    disc = qb * qb - 4.0 * qa * qc
    t_exit = (-qb + np.sqrt(np.maximum(disc, 0.0))) / (2.0 * qa)
    through = (disc >= 0) & (t_exit > 0) & (t_exit <= R - margin)
    res = np.where(near, SEEN_HIT, np.where(through, SEEN_THROUGH, NOT_SEEN)).astype(np.int8)
    np.maximum.at(out, gg, res)
    return out
