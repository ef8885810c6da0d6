"""The walkable surface of a capture and the Gaussians that belong to it (terrain).

A legged robot stands on the ground: the Gaussians that model the ground are no obstacles for
its body, however large they are. A real capture models a paved yard or a floor with flat
Gaussians lying in it, and some of them are big (a sigma of 0.3-1 m) and a little tilted, so
their 2-sigma ellipsoids reach up into the body's height band although nothing rises there.

The surface is a height map over x, y (map frame, metres): per ``cell`` x ``cell`` column, the
median height of the *ground candidates* in it (opaque, flat, normal within ``max_tilt`` of up,
mean within ``max_offset`` of the map's ground plane z = 0, which ``foci prepare --level`` puts
there and the planning height is measured from); a column with fewer than ``min_count``
candidates takes the plane's height 0. A Gaussian is **terrain** when

* its mean lies at or below the surface under it (plus ``tolerance``), and
* it is flat (smallest sigma <= ``flatness`` x middle sigma) with its normal (the axis of the
  smallest sigma) within ``max_tilt`` of up, or, whatever its shape, its ``sigma_extent``
  ellipsoid stays below the body's underside (a legged robot's body never touches it; the
  ground of the truck yard is mostly such tilted plates and blobs).

Everything else stays what it was: a vertical plate or a needle standing on the ground, a blob
below the ground that reaches up, anything whose mean is above the surface. The classification
is ROS-free and reads only means, covariances and opacities, so static scenes and live layers
are classified alike (:class:`foci_ros.world.World` applies it to the cost, the A* grid and
the check).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["HeightMap", "shape_of", "ground_candidates", "surface_height_map", "classify_terrain"]


@dataclass(frozen=True)
class HeightMap:
    """Surface height over a regular x-y grid (map frame).

    Attributes:
        origin: (2,) float64 metres: the x, y corner of column (0, 0).
        cell: column edge, metres.
        heights: (nx, ny) float64 metres: the surface height of each column.
        measured: (nx, ny) bool: the column had enough ground candidates (else it holds the
            plane's height 0).
    """
    origin: np.ndarray
    cell: float
    heights: np.ndarray
    measured: np.ndarray

    @classmethod
    def plane(cls) -> "HeightMap":
        """The map's ground plane z = 0 everywhere."""
        return cls(np.zeros(2), 1.0, np.zeros((1, 1)), np.zeros((1, 1), dtype=bool))

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) surface height under the points ``xy`` (N, 2) metres; points outside the grid take
        the nearest column's height."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        idx = np.floor((xy - self.origin) / self.cell).astype(np.int64)
        ix = np.clip(idx[:, 0], 0, self.heights.shape[0] - 1)
        iy = np.clip(idx[:, 1], 0, self.heights.shape[1] - 1)
        return self.heights[ix, iy]


def shape_of(covariances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sigmas and normals of Gaussians.

    Args:
        covariances: (N, 3, 3) m^2, map frame.
    Returns:
        (sigmas (N, 3) metres, ascending; normals (N, 3) unit vectors of the smallest sigma's
        axis, sign arbitrary).
    """
    c = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
    if len(c) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    ev, vec = np.linalg.eigh(0.5 * (c + c.transpose(0, 2, 1)))
    return np.sqrt(np.maximum(ev, 0.0)), vec[:, :, 0]


def _flat_and_up(covariances: np.ndarray, flatness: float, max_tilt_deg: float) -> np.ndarray:
    sig, normal = shape_of(covariances)
    flat = sig[:, 0] <= flatness * sig[:, 1]
    up = np.abs(normal[:, 2]) >= math.cos(math.radians(max_tilt_deg))
    return flat & up


def ground_candidates(means: np.ndarray, covariances: np.ndarray, opacities: np.ndarray, *,
                      min_opacity: float, flatness: float, max_tilt_deg: float,
                      max_offset: float) -> np.ndarray:
    """(N,) bool: Gaussians that may model the ground: opacity >= ``min_opacity``, flat with the
    normal near up (see the module doc) and the mean within ``max_offset`` metres of z = 0."""
    means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    opac = np.asarray(opacities, dtype=np.float64).reshape(-1)
    near = (opac >= min_opacity) & (np.abs(means[:, 2]) <= max_offset)
    out = np.zeros(len(means), dtype=bool)
    idx = np.flatnonzero(near)
    out[idx] = _flat_and_up(np.asarray(covariances)[idx], flatness, max_tilt_deg)
    return out


def surface_height_map(means: np.ndarray, candidates: np.ndarray, *, cell: float,
                       min_count: int) -> HeightMap:
    """The surface under the ground candidates: per column the median height of the candidates'
    means (columns with fewer than ``min_count`` take 0).

    Args:
        means: (N, 3) metres, map frame.
        candidates: (N,) bool, from :func:`ground_candidates`.
        cell: column edge, metres (> 0).
        min_count: candidates a column needs to be measured (>= 1).
    """
    if cell <= 0 or min_count < 1:
        raise ValueError(f"cell must be > 0 and min_count >= 1, got {cell}, {min_count}")
    m = np.asarray(means, dtype=np.float64).reshape(-1, 3)[np.asarray(candidates, dtype=bool)]
    if len(m) == 0:
        return HeightMap.plane()
    origin = m[:, :2].min(axis=0)
    idx = np.floor((m[:, :2] - origin) / cell).astype(np.int64)
    shape = tuple(idx.max(axis=0) + 1)
    flat = idx[:, 0] * shape[1] + idx[:, 1]
    order = np.lexsort((m[:, 2], flat))          # by column, then by height
    flat, z = flat[order], m[order, 2]
    cols, first, count = np.unique(flat, return_index=True, return_counts=True)
    med = 0.5 * (z[first + (count - 1) // 2] + z[first + count // 2])
    heights = np.zeros(shape[0] * shape[1])
    measured = np.zeros(shape[0] * shape[1], dtype=bool)
    ok = count >= min_count
    heights[cols[ok]] = med[ok]
    measured[cols[ok]] = True
    return HeightMap(origin, float(cell), heights.reshape(shape), measured.reshape(shape))


def classify_terrain(means: np.ndarray, covariances: np.ndarray, surface: HeightMap, *,
                     flatness: float, max_tilt_deg: float, tolerance: float,
                     body_bottom: float | None = None, sigma_extent: float = 2.0) -> np.ndarray:
    """(N,) bool: the Gaussians that belong to the walkable surface (see the module doc).

    Args:
        means: (N, 3) metres, map frame. covariances: (N, 3, 3) m^2.
        surface: the height map.
        flatness: smallest / middle sigma at most this.
        max_tilt_deg: normal within this many degrees of up.
        tolerance: a mean may lie this far above the surface, metres.
        body_bottom: metres, map frame: a Gaussian with its mean at the surface whose
            ``sigma_extent`` ellipsoid stays below this (the body's underside) is terrain too,
            whatever its shape: the ground of a real capture is also modelled by tilted plates
            and blobs, which the body never touches and the legs walk on. None: flat ones only.
        sigma_extent: k of that ellipsoid.
    """
    means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(means), dtype=bool)
    if len(means) == 0:
        return out
    cov = np.asarray(covariances)
    low = np.flatnonzero(means[:, 2] <= surface.height_at(means[:, :2]) + tolerance)
    out[low] = _flat_and_up(cov[low], flatness, max_tilt_deg)
    if body_bottom is not None:
        top = means[low, 2] + sigma_extent * np.sqrt(np.maximum(cov[low, 2, 2].astype(np.float64), 0.0))
        out[low] |= top < body_bottom
    return out
