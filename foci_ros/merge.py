"""The overlap cost's Gaussians at one resolution: small ones merged, big ones split.

A real capture covers its surfaces with many tiny Gaussians (the truck yard: a largest sigma
of 0.02-0.03 m, tens of thousands within a metre of a path), while the robot's Gaussians are
0.1-0.2 m wide. Against a robot Gaussian ``j`` the peak measure of a small Gaussian ``i`` is
about ``c_j exp(-|mu_i - mu_j|^2_{C_j} / 2)``: the robot's density sampled at ``mu_i``. A cluster
of such samples in a cube much smaller than the robot's sigmas is, to second order, one Gaussian
with the cluster's weight, mean and second moment (moment matching). So the cost reads one
Gaussian per cube instead of dozens, and its value changes by about 1 % (``collision.merge_size``
0.1 m on the truck yard, counting members: median per-point change 0.9 %, gradients within 2.6
degrees; a cube densely full of Gaussians comes out ~6 % higher: the merged amplitude is the
count, its covariance the cube's spread).

A big Gaussian is the opposite case: the check judges its whole k-sigma ellipsoid as solid, but
against a robot Gaussian its peak measure barely grows towards the ellipsoid's ends (its length
adds to the summed covariance) and it counts once, like one tiny Gaussian of a wall. So the
optimiser pushes through a big flat ground Gaussian or a thin rail that reaches into the body
band while it keeps away from the densely covered truck next to it. :func:`split_gaussians`
replaces it by pieces of the resolution's size that fill its k-sigma ellipsoid: a big Gaussian
then weighs as much as the small ones that would cover the same space.

Only the cost is approximated this way; the clearance check judges every Gaussian as it is.
"""
from __future__ import annotations

import numpy as np

__all__ = ["merge_gaussians", "split_gaussians"]


def merge_gaussians(means: np.ndarray, covariances: np.ndarray, weights: np.ndarray, size: float,
                    classes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Merge the small Gaussians of every ``size`` cube into one (moment-matched).

    Args:
        means: (N, 3) metres, map frame. covariances: (N, 3, 3) m^2.
        weights: (N,) > 0: each Gaussian's weight (its count in the cost).
        size: cube edge, metres (cubes aligned to the map origin); Gaussians whose largest sigma
            exceeds it stay as they are. <= 0: nothing is merged.
        classes: (N,) int: Gaussians of different classes are never merged (None: one class).
    Returns:
        (means (M, 3), covariances (M, 3, 3), weights (M,) float64, owner (N,) int64: the output
        Gaussian each input went into). A cube holding one Gaussian gives it back unchanged;
        a merged Gaussian has the summed weight, the weighted mean and the weighted second
        moment ``sum w_i (Sigma_i + d_i d_i^T) / sum w_i`` (``d_i`` its member's offset).
    """
    m = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    n = len(m)
    if n == 0 or size <= 0:
        return m.copy(), c.copy(), w.copy(), np.arange(n, dtype=np.int64)
    sigma_max = np.sqrt(np.maximum(np.linalg.eigvalsh(c)[:, -1], 0.0))
    small = sigma_max <= size
    idx = np.flatnonzero(small)
    key = np.floor(m[idx] / size).astype(np.int64)
    if classes is not None:
        key = np.c_[key, np.asarray(classes, dtype=np.int64).reshape(-1)[idx]]
    _, cube, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    cube = cube.reshape(-1)
    alone = count[cube] == 1
    single, multi = idx[alone], idx[~alone]
    _, group = np.unique(cube[~alone], return_inverse=True)
    group = group.reshape(-1)
    k = int(group.max()) + 1 if len(group) else 0
    wg = w[multi]
    total = np.bincount(group, wg, k)
    mu = np.stack([np.bincount(group, wg * m[multi, a], k) for a in range(3)], axis=1) / total[:, None]
    d = m[multi] - mu[group]
    second = c[multi] + d[:, :, None] * d[:, None, :]
    cov = np.empty((k, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(group, wg * second[:, a, b], k) / total
    keep = np.r_[np.flatnonzero(~small), single]
    owner = np.empty(n, dtype=np.int64)
    owner[keep] = np.arange(len(keep))
    owner[multi] = len(keep) + group
    return (np.r_[m[keep], mu], np.r_[c[keep], cov], np.r_[w[keep], total], owner)


def split_gaussians(means: np.ndarray, covariances: np.ndarray, size: float,
                    sigma_extent: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split every Gaussian with a sigma above ``size`` into pieces that fill its ellipsoid.

    Along each axis whose sigma ``s`` exceeds ``size``, the pieces have sigma ``size`` and lie
    ``sigma_extent * size`` apart within ``+-sigma_extent (s - size)`` of the mean (the pieces'
    ``sigma_extent`` ellipsoids overlap by half and reach the original's ends); pieces outside the
    original's ellipsoid (shrunk by the piece size) are dropped. Axes with a sigma up to ``size``
    keep it.

    Args:
        means: (N, 3) metres. covariances: (N, 3, 3) m^2. size: the pieces' largest sigma,
            metres (> 0). sigma_extent: k of the ellipsoids.
    Returns:
        (means (M, 3), covariances (M, 3, 3), owner (M,) int64: the input each output came
        from); a Gaussian with no sigma above ``size`` comes back unchanged (one output).
    """
    m = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
    if len(m) == 0 or size <= 0:
        return m.copy(), c.copy(), np.arange(len(m), dtype=np.int64)
    ev, vec = np.linalg.eigh(0.5 * (c + c.transpose(0, 2, 1)))
    sig = np.sqrt(np.maximum(ev, 0.0))
    big = np.flatnonzero(sig.max(axis=1) > size)
    out_m, out_c, out_o = [m], [c], [np.arange(len(m), dtype=np.int64)]
    keep = np.ones(len(m), dtype=bool)
    keep[big] = False
    step = sigma_extent * size
    for i in big:
        s = sig[i]
        piece = np.minimum(s, size)
        half = sigma_extent * np.maximum(s - size, 0.0)              # centres within +-half
        axes = [np.arange(-np.floor(h / step), np.floor(h / step) + 1) * step if h > 0 else np.zeros(1)
                for h in half]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        inside = np.sum(np.where(half > 0, grid / np.where(half > 0, half, 1.0), 0.0) ** 2, axis=1) <= 1.0 + 1e-9
        grid = grid[inside]
        out_m.append(m[i] + grid @ vec[i].T)
        out_c.append(np.broadcast_to(vec[i] @ np.diag(piece ** 2) @ vec[i].T, (len(grid), 3, 3)))
        out_o.append(np.full(len(grid), i, dtype=np.int64))
    out_m[0], out_c[0], out_o[0] = m[keep], c[keep], out_o[0][keep]
    return np.vstack(out_m), np.concatenate(out_c), np.concatenate(out_o)
