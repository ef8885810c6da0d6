"""Extent occupancy: which cells of a grid a Gaussian's k-sigma ellipsoid reaches.

Used by :func:`foci_ros.guess.build_occupancy` (A* grid) so that large and flat Gaussians block
every cell they reach, not only the one holding their mean. All coordinates are metres in the
map frame.

Extent test of a column (exact, vectorised over (Gaussian, cell) pairs): for the cell centre
``c`` (x, y) the Mahalanobis square is minimised over z at the conditional mean
``z* = mu_z + Sigma_zp Sigma_pp^-1 (c - mu_p)`` with the marginal value
``(c - mu_p)^T Sigma_pp^-1 (c - mu_p)``; z* is clamped to the slab, which adds
``(z_c - z*)^2 / sigma_z|p^2`` (the conditional variance). Only cells whose centre lies in the
bounding box of the marginal ellipse are visited. The 2D marking is one Warp CPU launch, one
thread per Gaussian (:func:`mark_extents_warp`); :func:`mark_extents` is the numpy version (3D,
and the reference the tests compare the kernel with). A cell that an ellipsoid reaches only
between cell centres (a sliver thinner than a cell) is marked through the cell of its mean only.
"""
from __future__ import annotations

import numpy as np

__all__ = ["column_reaches_band", "mark_extents", "mark_extents_warp"]


def _cell_pairs(c_lo: np.ndarray, c_hi: np.ndarray, ndim: int, max_pairs: int):
    """Yield (gaussian index (E,), cell index (E, ndim)) over every cell of every box.

    ``c_lo``/``c_hi``: (G, ndim) int64 inclusive cell ranges (empty where c_hi < c_lo), in
    chunks of about ``max_pairs`` pairs (a single larger box is yielded alone).
    """
    span = np.maximum(c_hi - c_lo + 1, 0)
    counts = np.prod(span, axis=1)
    csum = np.cumsum(counts)
    start = 0
    while start < len(counts):
        base = csum[start - 1] if start else 0
        stop = max(int(np.searchsorted(csum, base + max_pairs, side="right")), start + 1)
        cnt = counts[start:stop]
        total = int(cnt.sum())
        if total:
            owner = np.repeat(np.arange(start, stop), cnt)
            local = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            cells = np.empty((total, ndim), dtype=np.int64)
            rest = local
            for a in range(ndim - 1, -1, -1):     # last axis fastest
                s_a = span[owner, a]
                cells[:, a] = c_lo[owner, a] + rest % s_a
                rest = rest // s_a
            yield owner, cells
        start = stop


def column_reaches_band(means: np.ndarray, covariances: np.ndarray, z_band: tuple[float, float],
                        sigma_extent: float) -> np.ndarray:
    """Whether each k-sigma ellipsoid meets the z band in the vertical line through its own mean.

    On that line the Mahalanobis square is ``(z - mu_z)^2 / var_z|p`` (the variance of z given
    x, y = the mean's), so the test is exact there: ``clip(mu_z, band) - mu_z`` within
    ``k sqrt(var_z|p)``. Catches Gaussians thinner than a cell whose mean lies outside the band.

    Args:
        means: (G, 3) metres; covariances: (G, 3, 3) m^2, map frame.
        z_band: (zmin, zmax) metres. sigma_extent: k.

    Returns:
        (G,) bool.
    """
    if len(means) == 0:
        return np.zeros(0, dtype=bool)
    c = np.asarray(covariances, dtype=np.float64)
    eps = 1e-12
    spp = c[:, :2, :2] + eps * np.eye(2)
    spz = c[:, :2, 2]
    w = np.linalg.solve(spp, spz[:, :, None])[:, :, 0]
    var = np.maximum(c[:, 2, 2] - np.einsum("ga,ga->g", spz, w), 1e-18)
    mz = np.asarray(means, dtype=np.float64)[:, 2]
    dz = np.clip(mz, z_band[0], z_band[1]) - mz
    return dz * dz <= sigma_extent * sigma_extent * var


def mark_extents(occupied: np.ndarray, lo: np.ndarray, voxel: float, means: np.ndarray,
                 covariances: np.ndarray, sigma_extent: float,
                 z_band: tuple[float, float] | None, max_pairs: int = 4_000_000) -> None:
    """Mark (in place) the cells whose centre a k-sigma ellipsoid reaches (see the module doc).

    Args:
        occupied: bool (nx, ny) with ``z_band`` (2D: a cell is the column over its centre
            restricted to the band) or (nx, ny, nz) without (3D: the voxel centre).
        lo: (ndim,) float64 grid minimum corner, metres, map frame.
        voxel: cell edge, metres.
        means: (G, 3) float64 metres; covariances (G, 3, 3) m^2 (symmetric, any float type), map
            frame.
        sigma_extent: k.
        z_band: (zmin, zmax) metres in 2D, None in 3D.
        max_pairs: (Gaussian, cell) pairs evaluated per chunk (bounds memory).
    """
    if len(means) == 0:
        return
    k2 = sigma_extent * sigma_extent
    ndim = occupied.ndim
    shape = np.asarray(occupied.shape)
    eps = 1e-12                                   # degenerate (flat) splats stay invertible
    zz = covariances[:, 2, 2].astype(np.float64) + eps
    mz = means[:, 2]
    if z_band is not None:                        # the ellipsoid's z range must meet the band
        kz = sigma_extent * np.sqrt(zz)
        sel = np.flatnonzero((mz + kz >= z_band[0]) & (mz - kz <= z_band[1]))
    else:
        sel = np.arange(len(means))
    if len(sel) == 0:
        return
    mu = np.asarray(means[sel], dtype=np.float64)
    c = {(a, b): covariances[sel, a, b].astype(np.float64) for a, b in
         ((0, 0), (1, 1), (0, 1), (0, 2), (1, 2))}
    sxx, syy, sxy, sxz, syz, szz = c[0, 0] + eps, c[1, 1] + eps, c[0, 1], c[0, 2], c[1, 2], zz[sel]
    ext = sigma_extent * np.sqrt(np.column_stack([sxx, syy, szz][:ndim]))
    # cells whose centre lo + (i + 0.5) v lies in [mu - ext, mu + ext]
    c_lo = np.maximum(np.ceil((mu[:, :ndim] - ext - lo) / voxel - 0.5), 0).astype(np.int64)
    c_hi = np.minimum(np.floor((mu[:, :ndim] + ext - lo) / voxel - 0.5), shape - 1).astype(np.int64)
    some = np.flatnonzero(np.all(c_hi >= c_lo, axis=1))     # boxes holding at least one centre
    if len(some) == 0:
        return
    mu, c_lo, c_hi = mu[some], c_lo[some], c_hi[some]
    sxx, syy, sxy, sxz, syz, szz = (v[some] for v in (sxx, syy, sxy, sxz, syz, szz))
    if ndim == 2:
        det = sxx * syy - sxy * sxy
        ia, ib, ic = syy / det, -sxy / det, sxx / det          # Sigma_pp^-1 = [[ia, ib], [ib, ic]]
        wx, wy = sxz * ia + syz * ib, sxz * ib + syz * ic      # Sigma_zp Sigma_pp^-1
        var_z = np.maximum(szz - (wx * sxz + wy * syz), 1e-18)
    else:
        cov = np.stack([np.stack([sxx, sxy, sxz], -1), np.stack([sxy, syy, syz], -1),
                        np.stack([sxz, syz, szz], -1)], axis=1)
        inv = np.linalg.inv(cov)
    for g, cells in _cell_pairs(c_lo, c_hi, ndim, max_pairs):
        d = lo + (cells + 0.5) * voxel - mu[g, :ndim]
        if ndim == 2:
            dx, dy = d[:, 0], d[:, 1]
            q = ia[g] * dx * dx + 2.0 * ib[g] * dx * dy + ic[g] * dy * dy
            zs = mu[g, 2] + wx[g] * dx + wy[g] * dy
            dz = np.clip(zs, z_band[0], z_band[1]) - zs
            q += dz * dz / var_z[g]
        else:
            q = np.einsum("ea,eab,eb->e", d, inv[g], d)
        hit = q <= k2
        if hit.any():
            occupied[tuple(cells[hit].T)] = True


_EXTENT_KERNELS: dict | None = None


def _extent_kernels() -> dict:
    """The Warp kernels of :func:`mark_extents_warp`, defined on first use (Warp loads lazily)."""
    global _EXTENT_KERNELS
    if _EXTENT_KERNELS is not None:
        return _EXTENT_KERNELS
    import warp as wp

    wp.config.quiet = True

    @wp.kernel
    def extent_columns(means: wp.array(dtype=wp.vec3d), covs: wp.array(dtype=wp.mat33f),
                       use: wp.array(dtype=wp.int32), lo_x: wp.float64, lo_y: wp.float64,
                       voxel: wp.float64, z0: wp.float64, z1: wp.float64, k: wp.float64,
                       occ: wp.array2d(dtype=wp.int32)):
        """One thread per Gaussian: mark the columns (x, y cell centre, z in [z0, z1]) its
        k-sigma ellipsoid reaches (the module doc's exact slab test)."""
        i = wp.tid()
        if use[i] == 0:
            return
        c = covs[i]
        eps = wp.float64(1e-12)
        sxx = wp.float64(c[0, 0]) + eps
        syy = wp.float64(c[1, 1]) + eps
        szz = wp.float64(c[2, 2]) + eps
        sxy = wp.float64(c[0, 1])
        sxz = wp.float64(c[0, 2])
        syz = wp.float64(c[1, 2])
        mu = means[i]
        kz = k * wp.sqrt(szz)
        if mu[2] + kz < z0 or mu[2] - kz > z1:
            return
        half = wp.float64(0.5)
        ex = k * wp.sqrt(sxx)
        ey = k * wp.sqrt(syy)
        nx = occ.shape[0]
        ny = occ.shape[1]
        x_lo = wp.max(int(wp.ceil((mu[0] - ex - lo_x) / voxel - half)), 0)
        x_hi = wp.min(int(wp.floor((mu[0] + ex - lo_x) / voxel - half)), nx - 1)
        y_lo = wp.max(int(wp.ceil((mu[1] - ey - lo_y) / voxel - half)), 0)
        y_hi = wp.min(int(wp.floor((mu[1] + ey - lo_y) / voxel - half)), ny - 1)
        if x_hi < x_lo or y_hi < y_lo:
            return
        det = sxx * syy - sxy * sxy
        ia = syy / det
        ib = -sxy / det
        ic = sxx / det
        wx = sxz * ia + syz * ib
        wy = sxz * ib + syz * ic
        var_z = wp.max(szz - (wx * sxz + wy * syz), wp.float64(1e-18))
        k2 = k * k
        for ix in range(x_lo, x_hi + 1):
            dx = lo_x + (wp.float64(ix) + half) * voxel - mu[0]
            for iy in range(y_lo, y_hi + 1):
                dy = lo_y + (wp.float64(iy) + half) * voxel - mu[1]
                q = ia * dx * dx + wp.float64(2.0) * ib * dx * dy + ic * dy * dy
                if q > k2:
                    continue
                zs = mu[2] + wx * dx + wy * dy
                dz = wp.clamp(zs, z0, z1) - zs
                if q + dz * dz / var_z <= k2:
                    occ[ix, iy] = 1

    _EXTENT_KERNELS = {"wp": wp, "extent_columns": extent_columns}
    return _EXTENT_KERNELS


def mark_extents_warp(occupied: np.ndarray, lo: np.ndarray, voxel: float, means: np.ndarray,
                      covariances: np.ndarray, sigma_extent: float, z_band: tuple[float, float],
                      use: np.ndarray | None = None) -> None:
    """:func:`mark_extents` for the 2D (column) case as one Warp CPU launch, one thread per
    Gaussian (the numpy version is its reference in the tests).

    Args:
        occupied: bool (nx, ny), marked in place.
        lo: (2,) grid minimum corner, metres. voxel: cell edge, metres.
        means: (N, 3) metres; covariances (N, 3, 3) m^2 (symmetric), map frame.
        sigma_extent: k. z_band: (zmin, zmax) metres.
        use: (N,) bool, the Gaussians to consider (None: all).
    """
    if len(means) == 0:
        return
    kk = _extent_kernels()
    wp = kk["wp"]
    n = len(means)
    mask = np.ones(n, np.int32) if use is None else np.asarray(use, dtype=np.int32)
    occ = wp.array(occupied.astype(np.int32), dtype=wp.int32, device="cpu")
    wp.launch(kk["extent_columns"], dim=n, device="cpu", inputs=[
        wp.array(np.ascontiguousarray(means, dtype=np.float64), dtype=wp.vec3d, device="cpu"),
        wp.array(np.ascontiguousarray(covariances, dtype=np.float32), dtype=wp.mat33f, device="cpu"),
        wp.array(mask, dtype=wp.int32, device="cpu"), float(lo[0]), float(lo[1]), float(voxel),
        float(z_band[0]), float(z_band[1]), float(sigma_extent), occ])
    occupied |= occ.numpy().astype(bool)
