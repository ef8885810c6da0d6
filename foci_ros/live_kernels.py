"""Warp CPU kernels of the live layer: the per-point pass (:func:`classify_points`), the
free-space clearing slab tests (:func:`_misses_numpy`) and the seen-through test
(:func:`seen_through_numpy`), each one launch, equal to its numpy reference in
:mod:`foci_ros.live_rays` (the tests hold them to it). Warp loads lazily, on first use; where it
cannot build CPU kernels the layer runs the numpy references (:func:`warp_available`).

Frames and units as in :mod:`foci_ros.live_rays`.
"""
from __future__ import annotations

import math

import numpy as np

from .config import LiveConfig
from .live_rays import _N_AZ, _N_EL, UNBUILT, _SortedBeams
from .live_static import StaticExplainer

__all__ = ["warp_available"]

# ----------------------------------------------------------------------------- warp kernels
_WARP: dict | None = None


def _warp_kernels() -> dict:
    """The Warp CPU kernels of the per-point pass and the clearing, defined on first use (Warp
    loads lazily); raises where Warp cannot build CPU kernels."""
    global _WARP
    if _WARP is not None:
        return _WARP
    import warp as wp

    if getattr(wp.config, "log_level", 0) < getattr(wp, "LOG_WARNING", 30):
        wp.config.log_level = wp.LOG_WARNING                 # no start-up banner in the node's log
    f64 = wp.float64

    @wp.kernel
    def live_classify(pts: wp.array(dtype=wp.vec3f), o: wp.vec3d, minr2: f64, maxr2: f64, beam_min: f64,
                      ground: wp.array(dtype=f64), g_lo_x: f64, g_lo_y: f64, g_cell: f64, g_nx: f64,
                      g_ny: f64, gh: f64, mh: f64, h: f64, tdir: wp.array(dtype=wp.int32),
                      d_lo: wp.vec3d, d_shape: wp.vec3d, masks: wp.array(dtype=wp.uint8),
                      wanted: wp.array(dtype=wp.uint8), wanted_rows: wp.array(dtype=wp.uint8),
                      use_bins: int, n_el: f64, n_az: f64,
                      flags: wp.array(dtype=wp.int8), bins: wp.array(dtype=wp.int32)):
        """One thread per point: classify_points' flags and bins (UNBUILT where the point needs
        a tile of the explained grid that is not built yet)."""
        i = wp.tid()
        p = pts[i]
        px = f64(p[0])
        py = f64(p[1])
        pz = f64(p[2])
        dx = px - o[0]
        dy = py - o[1]
        dz = pz - o[2]
        r2 = dx * dx + dy * dy + dz * dz
        fl = int(0)
        b = int(-1)
        zero = f64(0.0)
        one = f64(1.0)
        if r2 >= minr2 and r2 < f64(1.0e30):
            fl = 1
            if use_bins != 0:
                r = wp.sqrt(r2)
                if r > beam_min:
                    e = wp.clamp(wp.floor((dz / r + one) * (n_el * f64(0.5))), zero, n_el - one)
                    if wanted_rows[int(e)] != wp.uint8(0):      # the azimuth only where it may matter
                        a = wp.clamp(wp.floor((wp.atan2(dy, dx) + f64(3.141592653589793))
                                              * (n_az / f64(6.283185307179586))), zero, n_az - one)
                        bid = int(e * n_az + a)
                        if wanted[bid] != wp.uint8(0):
                            b = bid
            if r2 <= maxr2:
                fl = 2
                gi = wp.clamp(wp.floor((px - g_lo_x) / g_cell), zero, g_nx - one)
                gj = wp.clamp(wp.floor((py - g_lo_y) / g_cell), zero, g_ny - one)
                hg = pz - ground[int(gi * g_ny + gj)]
                if hg >= gh and hg <= mh:
                    fx = wp.floor(px / h)
                    fy = wp.floor(py / h)
                    fz = wp.floor(pz / h)
                    t32 = f64(32.0)
                    tx = wp.floor(fx / t32)
                    ty = wp.floor(fy / t32)
                    tz = wp.floor(fz / t32)
                    rx = tx - d_lo[0]
                    ry = ty - d_lo[1]
                    rz = tz - d_lo[2]
                    fl = 3
                    if rx >= zero and ry >= zero and rz >= zero and rx < d_shape[0] and ry < d_shape[1] \
                            and rz < d_shape[2]:
                        slot = tdir[int((rx * d_shape[1] + ry) * d_shape[2] + rz)]
                        if slot < 0:
                            fl = 4
                        elif slot > 0:
                            li = int(((fx - t32 * tx) * t32 + (fy - t32 * ty)) * t32 + (fz - t32 * tz))
                            if masks[slot * 32768 + li] != wp.uint8(0):
                                fl = 2
        flags[i] = wp.int8(fl)
        bins[i] = b

    @wp.kernel
    def live_misses(rel: wp.array(dtype=wp.vec3d), cell_start: wp.array(dtype=wp.int32),
                    r_first: wp.array(dtype=wp.int32), r_last: wp.array(dtype=wp.int32),
                    boff: wp.array(dtype=wp.int32), u: wp.array(dtype=wp.vec3d), inv: wp.array(dtype=wp.vec3d),
                    length: wp.array(dtype=f64), voxel: f64, radius: f64, out: wp.array(dtype=wp.int32)):
        """One thread per voxel: the beams of its bins that pass through it (_misses_numpy)."""
        c = wp.tid()
        rl = rel[c]
        half = f64(0.5) * voxel
        dcx = rl[0] + half
        dcy = rl[1] + half
        dcz = rl[2] + half
        dist = wp.sqrt(dcx * dcx + dcy * dcy + dcz * dcz)
        cos_a = f64(-1.0)
        if dist > radius:
            q = wp.min(f64(1.0), radius / wp.max(dist, f64(1e-12)))
            cos_a = wp.sqrt(wp.max(f64(0.0), f64(1.0) - q * q))
        thr = cos_a * dist - f64(1e-9)
        near = dist - radius
        n = int(0)
        for k in range(cell_start[c], cell_start[c + 1]):
            for j in range(boff[r_first[k]], boff[r_last[k] + 1]):
                uu = u[j]
                dot = uu[0] * dcx + uu[1] * dcy + uu[2] * dcz
                ln = length[j]
                if dot < thr or ln < near:
                    continue
                iv = inv[j]
                t1 = rl[0] * iv[0]
                t2 = (rl[0] + voxel) * iv[0]
                tmin = wp.max(f64(0.0), wp.min(t1, t2))
                tmax = wp.max(t1, t2)
                t1 = rl[1] * iv[1]
                t2 = (rl[1] + voxel) * iv[1]
                tmin = wp.max(tmin, wp.min(t1, t2))
                tmax = wp.min(tmax, wp.max(t1, t2))
                t1 = rl[2] * iv[2]
                t2 = (rl[2] + voxel) * iv[2]
                tmin = wp.max(tmin, wp.min(t1, t2))
                tmax = wp.min(tmax, wp.max(t1, t2))
                if tmax >= tmin and tmax <= ln and tmax > f64(0.0):
                    n += 1
        out[c] = n

    @wp.kernel
    def live_seen_through(means: wp.array(dtype=wp.vec3d), a_core: wp.array(dtype=wp.mat33d),
                          a_near: wp.array(dtype=wp.mat33d), o: wp.vec3d, min_range: f64, max_range: f64,
                          margin: f64, boff: wp.array(dtype=wp.int32), u: wp.array(dtype=wp.vec3d),
                          length: wp.array(dtype=f64), k2: f64, n_el: f64, n_az: f64,
                          out: wp.array(dtype=wp.int8)):
        """One thread per static Gaussian: seen_through_numpy."""
        g = wp.tid()
        m = means[g]
        dx = m[0] - o[0]
        dy = m[1] - o[1]
        dz = m[2] - o[2]
        dist = wp.sqrt(dx * dx + dy * dy + dz * dz)
        res = int(0)
        if dist >= min_range and dist <= max_range and dist > f64(0.0):
            one = f64(1.0)
            zero = f64(0.0)
            e = wp.clamp(wp.floor((dz / dist + one) * (n_el * f64(0.5))), zero, n_el - one)
            a = wp.clamp(wp.floor((wp.atan2(dy, dx) + f64(3.141592653589793))
                                  * (n_az / f64(6.283185307179586))), zero, n_az - one)
            bid = int(e * n_az + a)
            A = a_core[g]
            N = a_near[g]
            w = o - m
            Aw = A * w
            qc = wp.dot(w, Aw) - one
            for j in range(boff[bid], boff[bid + 1]):
                uu = u[j]
                R = length[j] + margin
                dp = o + uu * R - m
                if wp.dot(dp, N * dp) <= k2:
                    res = 2
                    break
                Au = A * uu
                qa = wp.dot(uu, Au)
                qb = f64(2.0) * wp.dot(Au, w)
                disc = qb * qb - f64(4.0) * qa * qc
                if disc >= zero:
                    t_exit = (-qb + wp.sqrt(disc)) / (f64(2.0) * qa)
                    if t_exit > zero and t_exit <= R - margin:
                        res = 1
        out[g] = wp.int8(res)

    # compile now, so that a host without a CPU compiler fails here (the numpy path then serves)
    wp.load_module(device="cpu")
    _WARP = {"wp": wp, "classify": live_classify, "misses": live_misses, "seen_through": live_seen_through}
    return _WARP


class _WarpBuffers:
    """Warp views of the arrays a layer's launches reuse (the static map's grids, the output
    buffers), re-made only when the numpy array behind one changes."""

    def __init__(self) -> None:
        self._views: dict[str, tuple[object, object]] = {}

    def view(self, name: str, arr: np.ndarray, dtype) -> object:
        held = self._views.get(name)
        if held is None or held[0] is not arr:
            wp = _warp_kernels()["wp"]
            held = (arr, wp.array(arr, dtype=dtype, device="cpu", copy=False))
            self._views[name] = held
        return held[1]

    def buffer(self, name: str, n: int, np_dtype, dtype) -> tuple[np.ndarray, object]:
        """A reused output array of at least n elements: (numpy view of n, warp view of n)."""
        held = self._views.get(name)
        if held is None or len(held[0]) < n:
            arr = np.empty(max(n, 1024) * 5 // 4, np_dtype)
            wp = _warp_kernels()["wp"]
            held = (arr, wp.array(arr, dtype=dtype, device="cpu", copy=False))
            self._views[name] = held
        arr, w = held
        return arr[:n], (w if len(arr) == n else w[:n])


def _classify_warp(points: np.ndarray, origin: np.ndarray, config: LiveConfig, static: StaticExplainer,
                   wanted: np.ndarray | None, margin: float, buffers: _WarpBuffers) -> tuple[np.ndarray, np.ndarray]:
    """:func:`classify_points` as one Warp CPU launch (relaunched once tiles it needed are built)."""
    k = _warp_kernels()
    wp = k["wp"]
    c = config
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int8), np.zeros(0, np.int32)
    flags, w_flags = buffers.buffer("flags", n, np.int8, wp.int8)
    bins, w_bins = buffers.buffer("bins", n, np.int32, wp.int32)
    pts = wp.array(points, dtype=wp.vec3f, device="cpu", copy=False)
    if wanted is None:
        w_wanted = w_rows = buffers.view("no_bins", _NO_BINS, wp.uint8)
    else:
        w_wanted = wp.array(wanted.view(np.uint8), dtype=wp.uint8, device="cpu", copy=False)
        rows = np.ascontiguousarray(wanted.reshape(_N_EL, _N_AZ).any(axis=1)).view(np.uint8)
        w_rows = wp.array(rows, dtype=wp.uint8, device="cpu", copy=False)
    g = static._ground
    for _ in range(2):
        wp.launch(k["classify"], dim=n, device="cpu", inputs=[
            pts, wp.vec3d(*origin), c.min_range ** 2, c.max_range ** 2, max(margin, c.min_range),
            buffers.view("ground", static._ground_flat, wp.float64),
            float(static._g_lo[0]), float(static._g_lo[1]), float(static.ground_cell), float(g.shape[0]),
            float(g.shape[1]), c.ground_height, c.max_height, static.resolution,
            buffers.view("dir", static._dir_flat, wp.int32),
            wp.vec3d(*[float(v) for v in static._dir_lo]), wp.vec3d(*[float(v) for v in static._dir_shape]),
            buffers.view("masks", static._masks_flat, wp.uint8), w_wanted, w_rows, int(wanted is not None),
            float(_N_EL), float(_N_AZ), w_flags, w_bins])
        unbuilt = np.flatnonzero(flags == UNBUILT)
        if len(unbuilt) == 0:
            break
        static.explained(np.asarray(points[unbuilt], dtype=np.float64))     # builds their tiles
    return flags, bins


_NO_BINS = np.zeros(1, np.uint8)
_ALL_BINS = np.ones(_N_EL * _N_AZ, dtype=bool)


def _misses_warp(o: np.ndarray, cells: np.ndarray, voxel: float, ranges, beams: _SortedBeams) -> np.ndarray:
    """:func:`_misses_numpy` as one Warp CPU launch, one thread per voxel."""
    k = _warp_kernels()
    wp = k["wp"]
    if len(beams.bins) == 0 or len(cells) == 0:
        return np.zeros(len(cells), np.int64)
    rc, rfirst, rlast = ranges
    order = np.argsort(rc, kind="stable")
    ints = np.empty(len(cells) + 1 + 2 * len(rc) + len(beams.offsets), np.int32)   # one array, four parts
    n_c, n_r = len(cells), len(rc)
    ints[0] = 0
    np.cumsum(np.bincount(rc, minlength=n_c), out=ints[1:n_c + 1])
    ints[n_c + 1:n_c + 1 + n_r] = rfirst[order]
    ints[n_c + 1 + n_r:n_c + 1 + 2 * n_r] = rlast[order]
    ints[n_c + 1 + 2 * n_r:] = beams.offsets
    w_ints = wp.array(ints, dtype=wp.int32, device="cpu", copy=False)
    rel = np.ascontiguousarray(cells * voxel - o, dtype=np.float64)
    out = np.zeros(n_c, np.int32)
    wp.launch(k["misses"], dim=n_c, device="cpu", inputs=[
        wp.array(rel, dtype=wp.vec3d, device="cpu", copy=False),
        w_ints[0:n_c + 1], w_ints[n_c + 1:n_c + 1 + n_r], w_ints[n_c + 1 + n_r:n_c + 1 + 2 * n_r],
        w_ints[n_c + 1 + 2 * n_r:],
        wp.array(beams.u, dtype=wp.vec3d, device="cpu", copy=False),
        wp.array(beams.inv, dtype=wp.vec3d, device="cpu", copy=False),
        wp.array(beams.length, dtype=wp.float64, device="cpu", copy=False),
        float(voxel), 0.5 * math.sqrt(3.0) * voxel,
        wp.array(out, dtype=wp.int32, device="cpu", copy=False)])
    return out.astype(np.int64)


def _seen_through_warp(o: np.ndarray, means: np.ndarray, a_core: np.ndarray, a_near: np.ndarray,
                       beams: _SortedBeams, margin: float, min_range: float, max_range: float,
                       k2: float, buffers: "_WarpBuffers") -> np.ndarray:
    """:func:`seen_through_numpy` as one Warp CPU launch, one thread per static Gaussian."""
    k = _warp_kernels()
    wp = k["wp"]
    out = np.zeros(len(means), np.int8)
    if len(beams.bins) == 0 or len(means) == 0:
        return out
    wp.launch(k["seen_through"], dim=len(means), device="cpu", inputs=[
        buffers.view("st_means", means, wp.vec3d), buffers.view("st_core", a_core, wp.mat33d),
        buffers.view("st_near", a_near, wp.mat33d), wp.vec3d(*o), float(min_range), float(max_range),
        float(margin), wp.array(beams.offsets.astype(np.int32), dtype=wp.int32, device="cpu"),
        wp.array(beams.u, dtype=wp.vec3d, device="cpu", copy=False),
        wp.array(beams.length, dtype=wp.float64, device="cpu", copy=False), float(k2),
        float(_N_EL), float(_N_AZ), wp.array(out, dtype=wp.int8, device="cpu", copy=False)])
    return out


def warp_available() -> tuple[bool, str]:
    """(True, "") where the Warp CPU kernels build, else (False, why)."""
    try:
        _warp_kernels()
        return True, ""
    except Exception as exc:  # noqa: BLE001 - no Warp, or no CPU compiler for its kernels
        return False, f"{type(exc).__name__}: {exc}"
