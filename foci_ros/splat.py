"""3D Gaussian Splat scenes: the data model (:class:`GaussianScene`) and its validation.

This module is ROS-free and depends only on numpy. Reading and writing PLY files is
:mod:`foci_ros.ply`; quaternion and rotation math is :mod:`foci_ros.geometry`.

Conventions (used throughout ``foci_ros``):

* Positions and standard deviations are in metres, in the *map* frame
  unless stated otherwise.
* Quaternions are ``(w, x, y, z)`` (scalar first, Hamilton convention) and
  rotate vectors from the Gaussian's local frame into the map frame.
* A Gaussian ``i`` has covariance ``Sigma_i = R_i diag(s_i^2) R_i^T`` where
  ``s_i`` are the per-axis standard deviations (NOT their logarithms).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .geometry import ZERO_QUAT_NORM, quat_to_rotmat, rotmat_to_quat

__all__ = [
    "SplatError",
    "GaussianScene",
    "covariances_from",
    "flat_surface_rotation",
    "unitise_rotations",
]

#: Quaternions whose norm is within this of 1 are kept bit-for-bit, so that
#: float32 unit quaternions survive a save/load round trip unchanged.
_UNIT_QUAT_TOL: float = 1e-6


class SplatError(ValueError):
    """Malformed or unusable splat input.

    The message names the offending field or problem and, where it applies,
    how many Gaussians are affected.
    """


# ---------------------------------------------------------------------------
# Covariances and rotations of Gaussians
# ---------------------------------------------------------------------------


def covariances_from(scales: ArrayLike, rotations: ArrayLike) -> NDArray[np.float64]:
    """Covariance matrices ``R diag(s^2) R^T``.

    Args:
        scales: ``(N, 3)`` standard deviations along the Gaussian's local axes
            (metres).
        rotations: ``(N, 4)`` quaternions ``(w, x, y, z)``, local -> map
            (normalised internally).

    Returns:
        ``(N, 3, 3)`` float64 symmetric covariance matrices (m^2, map frame).
    """
    s = np.asarray(scales, dtype=np.float64)
    r = quat_to_rotmat(rotations)
    s2 = s * s
    cov = np.empty(r.shape, dtype=np.float64)
    # Sigma_ij = sum_k R_ik R_jk s_k^2; upper triangle computed once, mirrored
    # so that the result is exactly symmetric.
    for i in range(3):
        ri = r[..., i, :] * s2
        for j in range(i, 3):
            v = np.einsum("...k,...k->...", ri, r[..., j, :])
            cov[..., i, j] = v
            cov[..., j, i] = v
    return cov


def flat_surface_rotation(
    normals: ArrayLike,
    angles: ArrayLike | None = None,
    tangents: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Quaternions that put a Gaussian's local z axis (index 2) along a normal.

    Use with scales ``(s_t1, s_t2, s_n)`` (smallest last) to make flat
    Gaussians lying in a surface. The local x axis is the in-plane direction
    ``cos(a) u + sin(a) v`` where ``u`` is ``tangents`` (projected onto the
    plane) or an arbitrary fixed tangent, ``v = n x u`` and ``a`` is ``angles``.

    Args:
        normals: ``(N, 3)`` surface normals (need not be unit length).
        angles: ``(N,)`` in-plane rotation angles (rad); default 0.
        tangents: ``(N, 3)`` reference in-plane directions; default: derived
            from the normal.

    Returns:
        ``(N, 4)`` float64 unit quaternions ``(w, x, y, z)``.
    """
    n = np.atleast_2d(np.asarray(normals, dtype=np.float64))
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    if tangents is None:
        helper = np.zeros_like(n)
        use_z = np.abs(n[:, 2]) < 0.9
        helper[use_z, 2] = 1.0
        helper[~use_z, 0] = 1.0
        u = np.cross(helper, n)
    else:
        t = np.broadcast_to(np.asarray(tangents, dtype=np.float64), n.shape)
        u = t - np.sum(t * n, axis=1, keepdims=True) * n
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    if angles is None:
        a = np.zeros(len(n))
    else:
        a = np.broadcast_to(np.asarray(angles, dtype=np.float64), (len(n),))
    c, s = np.cos(a)[:, None], np.sin(a)[:, None]
    e1 = c * u + s * v
    e2 = np.cross(n, e1)
    r = np.stack([e1, e2, n], axis=2)  # columns = local axes in the map frame
    return rotmat_to_quat(r)


def unitise_rotations(q: np.ndarray) -> np.ndarray:
    """float32 unit quaternions; already-unit (to 1e-6) ones are kept bit-exactly.

    Raises ValueError on zero-norm quaternions (callers convert to SplatError).
    """
    q64 = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q64, axis=1)
    if np.any(~(n > ZERO_QUAT_NORM)):
        raise ValueError("zero-norm quaternion")
    out = np.array(q, dtype=np.float32, copy=True)
    fix = np.abs(n - 1.0) > _UNIT_QUAT_TOL
    if np.any(fix):
        out[fix] = (q64[fix] / n[fix, None]).astype(np.float32)
    return out


# ---------------------------------------------------------------------------
# Data model
# ---------------------------------------------------------------------------


@dataclass(eq=False, repr=False)
class GaussianScene:
    """A set of 3D Gaussians in the map frame.

    Attributes:
        means: ``(N, 3)`` float32, metres, map frame.
        scales: ``(N, 3)`` float32, metres; standard deviations along the
            local axes (NOT logs), all > 0.
        rotations: ``(N, 4)`` float32 unit quaternions ``(w, x, y, z)``,
            Gaussian frame -> map frame. Inputs are normalised in
            ``__post_init__`` (those already unit to 1e-6 are kept bit-exactly).
        opacities: ``(N,)`` float32 in ``[0, 1]`` (already sigmoid-ed).
        name: free-form label (e.g. the file stem).
        covariances: ``(N, 3, 3)`` float32, m^2, map frame; derived in
            ``__post_init__`` as ``R diag(s^2) R^T`` (computed in float64).

    Raises:
        SplatError: on inconsistent shapes, non-finite values, non-positive
            scales, opacities outside [0, 1] or zero quaternions.
    """

    means: np.ndarray
    scales: np.ndarray
    rotations: np.ndarray
    opacities: np.ndarray
    name: str = ""
    covariances: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                means = np.ascontiguousarray(self.means, dtype=np.float32)
                scales = np.ascontiguousarray(self.scales, dtype=np.float32)
                rotations = np.asarray(self.rotations, dtype=np.float64)
                opacities = np.ascontiguousarray(self.opacities, dtype=np.float32)
        except (TypeError, ValueError) as e:
            raise SplatError(f"GaussianScene arrays must be numeric: {e}") from None
        if means.ndim != 2 or means.shape[1] != 3:
            raise SplatError(f"means must have shape (N, 3), got {means.shape}")
        n = means.shape[0]
        if scales.shape != (n, 3):
            raise SplatError(f"scales must have shape ({n}, 3), got {scales.shape}")
        if rotations.shape != (n, 4):
            raise SplatError(f"rotations must have shape ({n}, 4), got {rotations.shape}")
        if opacities.shape != (n,):
            raise SplatError(f"opacities must have shape ({n},), got {opacities.shape}")
        for label, arr in (("means", means), ("scales", scales), ("rotations", rotations),
                           ("opacities", opacities)):
            bad = int(np.count_nonzero(~np.isfinite(arr)))
            if bad:
                raise SplatError(f"{label}: {bad} non-finite values")
        bad = int(np.count_nonzero(~(scales > 0)))
        if bad:
            raise SplatError(f"scales: {bad} non-positive values")
        bad = int(np.count_nonzero((opacities < 0) | (opacities > 1)))
        if bad:
            raise SplatError(f"opacities: {bad} values outside [0, 1]")
        try:
            rot32 = unitise_rotations(rotations) if n else rotations.astype(np.float32)
        except ValueError:
            cnt = int(np.count_nonzero(~(np.linalg.norm(rotations, axis=1) > ZERO_QUAT_NORM)))
            raise SplatError(
                f"rotations: {cnt} zero quaternions (norm < {ZERO_QUAT_NORM:g})") from None
        self.means = means
        self.scales = scales
        self.rotations = np.ascontiguousarray(rot32, dtype=np.float32)
        self.opacities = opacities
        if n:
            self.covariances = covariances_from(scales, self.rotations).astype(np.float32)
        else:
            self.covariances = np.zeros((0, 3, 3), dtype=np.float32)

    # -- container protocol ------------------------------------------------
    def __len__(self) -> int:
        """Number of Gaussians N."""
        return int(self.means.shape[0])

    def __repr__(self) -> str:
        return f"GaussianScene(name={self.name!r}, n={len(self)})"

    # -- derived quantities ------------------------------------------------
    def normals(self) -> NDArray[np.float32]:
        """Unit vector of each Gaussian's smallest-scale axis.

        Returns:
            ``(N, 3)`` float32 unit vectors, map frame. The sign is that of the
            corresponding rotation-matrix column (arbitrary for a splat).
        """
        r = quat_to_rotmat(self.rotations) if len(self) else np.zeros((0, 3, 3))
        k = np.argmin(self.scales, axis=1)
        cols = r[np.arange(len(self)), :, k]
        cols /= np.linalg.norm(cols, axis=1, keepdims=True) if len(self) else 1.0
        return cols.astype(np.float32)

    def max_sigma(self) -> NDArray[np.float32]:
        """Largest standard deviation of each Gaussian: ``(N,)`` float32, metres."""
        return self.scales.max(axis=1) if len(self) else np.zeros(0, np.float32)

    def bounds(self, n_sigma: float = 0.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Axis-aligned bounds of the scene, map frame, metres.

        Args:
            n_sigma: 0 gives the bounds of the means; > 0 inflates each
                Gaussian by ``n_sigma`` times its per-axis standard deviation
                ``sqrt(Sigma_kk)`` (the exact extent of its n-sigma ellipsoid).

        Returns:
            ``(min, max)``, each ``(3,)`` float64.

        Raises:
            SplatError: for an empty scene.
        """
        if len(self) == 0:
            raise SplatError("bounds of an empty scene (0 Gaussians)")
        m = self.means.astype(np.float64)
        if n_sigma > 0:
            ext = n_sigma * np.sqrt(np.maximum(
                np.diagonal(self.covariances, axis1=1, axis2=2).astype(np.float64), 0.0))
            return (m - ext).min(axis=0), (m + ext).max(axis=0)
        return m.min(axis=0), m.max(axis=0)

    def subset(self, mask_or_index: ArrayLike) -> "GaussianScene":
        """A new scene with the selected Gaussians (arrays are copied).

        Args:
            mask_or_index: ``(N,)`` bool mask or integer index array.

        Returns:
            GaussianScene with the same name; covariances are sliced, not
            recomputed.
        """
        sel = np.asarray(mask_or_index)
        if sel.dtype == bool and sel.shape != (len(self),):
            raise IndexError(f"boolean mask must have shape ({len(self)},), got {sel.shape}")
        out = object.__new__(GaussianScene)
        out.means = self.means[sel].copy()
        out.scales = self.scales[sel].copy()
        out.rotations = self.rotations[sel].copy()
        out.opacities = self.opacities[sel].copy()
        out.covariances = self.covariances[sel].copy()
        out.name = self.name
        return out
