"""Live obstacle layer: what the LiDAR sees and the static map does not, as voxel Gaussians.

Each accepted scan (points in the map frame, the sensor origin, the scan time) updates a sparse
voxel layer of edge ``voxel_size``:

* **Evidence.** A point is obstacle evidence when it is within ``max_range`` of the sensor (and
  beyond ``min_range``), higher than ``ground_height`` above the ground under it and lower than
  ``max_height``, and the static map does not explain it: it is farther than ``static_distance``
  from every kept static Gaussian's ``sigma_extent`` ellipsoid (:class:`StaticExplainer`).
  Ground: the lower of the planning floor (map z = ``floor_z``, where a legged robot's planning
  height is measured from) and the lowest kept static Gaussian mean in the point's
  ``ground_cell`` column (the nearest mapped column where a column is empty). On mapped uneven
  terrain (a ramp or a pit below the floor, a KITTI-like map whose road is at z = -1.7) the band
  follows the terrain; unmapped terrain above the floor counts as an obstacle (conservative: the
  legs may not manage it). With a robot model and the scan's base pose, points inside the robot's
  own footprint (body box grown by ``self_margin``, from the ground up) are no evidence either.
* **Hits.** Every evidence point adds 1 to its voxel's evidence (capped at ``max_hits``); a voxel
  is an obstacle from ``min_hits`` on, and stays one until its evidence falls to 0.
* **Free-space clearing.** A beam (sensor origin -> return, every return of the scan) passes
  through a voxel when it enters and leaves it at least one voxel before its return (the voxel of
  the return and its grazing neighbours are excluded). A voxel that no return of the scan hits
  loses one evidence per beam that passed through it; at 0 it is dropped. A voxel hit in the scan
  is not cleared by it (as OctoMap: occupied wins), so beams grazing past an obstacle's edge do
  not erode it. Exact ray/voxel slab tests of the beams whose direction can reach each voxel
  (:func:`beam_misses`): the cost grows with the layer, not with the scan's ranges.
* **Decay.** Voxels not hit for ``decay_time`` seconds are dropped.
* **Opened doors** (``remove_static``, off by default: +9-19 ms per scan measured). A kept static
  Gaussian whose own direction bin holds a beam that crosses its 1-sigma core and returns at
  least a voxel beyond it, in ``remove_scans`` scans since the last return near it (inside its
  ellipsoid widened by ``static_distance``), is reported removed; a return near it restores it.
  Points a removed Gaussian would explain still add no evidence (the explained grid keeps it), so
  a closing door comes back as static Gaussians, not as live voxels.
* **Export.** Obstacle voxels become Gaussians of opacity 1 (``shape = "cell"``: isotropic at
  the voxel centre with its ``sigma_extent`` sphere circumscribing the voxel; ``"points"``: mean
  and covariance of the voxel's points, std devs floored at ``min_sigma``).
  :meth:`LiveLayer.update` returns a :class:`LiveChanges` that lists the voxel ids that stopped
  being obstacles (``removed_ids``) and those that became one (``added_*``); a voxel whose
  Gaussian was refreshed (``"points"`` only) is in both: apply ``removed`` first.

Frames and units: map frame, metres, seconds. Voxel ids are int64 packings of the voxel's integer
coordinates ``floor(x / voxel_size)`` (21 bits per axis), stable for the layer's lifetime.

Speed: the per-point pass over the scan (:func:`classify_points`) and the clearing slab tests
(:func:`_misses_numpy`) run as Warp CPU kernels where Warp builds them (``backend = "auto"``),
else in numpy; the two give the same flags, counts and change reports (the tests hold them to it).
Measured on the 2-core CPU (``foci_ros.tools.bench_live``, ~29k-point scans, thread CPU time per
update): static scene ~2.5 ms with Warp (numpy ~5-7 ms); with ~200 live voxels ~5-9 ms.

numpy + scipy, Warp optional (no ROS, no Open3D).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .config import LiveConfig

__all__ = ["LiveLayer", "LiveChanges", "LiveGaussians", "StaticExplainer", "beam_misses",
           "beam_misses_reference", "beam_misses_sampled", "classify_points", "seen_through_numpy",
           "pack_keys", "unpack_keys", "warp_available"]

_BITS = 21
#: per-point work runs in chunks of this many points: arrays of (8192, 3) float64 stay off fresh
#: mmap pages (a full 30k-point temporary costs ~1 ms of page faults per operation on this machine)
_CHUNK = 8192
_HALF = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def pack_keys(ijk: np.ndarray) -> np.ndarray:
    """(N, 3) integer voxel coordinates (each in [-2^20, 2^20)) -> (N,) int64 keys, order-preserving
    in (i, j, k) lexicographic order."""
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3) + _HALF
    return (ijk[:, 0] << (2 * _BITS)) | (ijk[:, 1] << _BITS) | ijk[:, 2]


def unpack_keys(keys: np.ndarray) -> np.ndarray:
    """(N,) int64 keys -> (N, 3) int64 voxel coordinates (inverse of :func:`pack_keys`)."""
    k = np.asarray(keys, dtype=np.int64).reshape(-1)
    return np.stack([(k >> (2 * _BITS)) & _MASK, (k >> _BITS) & _MASK, k & _MASK], axis=1) - _HALF


def _sym_inv6(cov: np.ndarray) -> np.ndarray:
    """(N, 3, 3) symmetric positive definite -> (N, 6) inverse [xx, yy, zz, xy, xz, yz]."""
    inv = np.linalg.inv(cov)
    return np.stack([inv[:, 0, 0], inv[:, 1, 1], inv[:, 2, 2], inv[:, 0, 1], inv[:, 0, 2],
                     inv[:, 1, 2]], axis=1)


def _ranges(starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated ``arange(s, s + c)`` for every (s, c): (values, owner index) int64."""
    counts = np.maximum(np.asarray(counts, dtype=np.int64), 0)
    total = int(counts.sum())
    owner = np.repeat(np.arange(len(counts)), counts)
    if total == 0:
        return np.zeros(0, np.int64), owner
    first = np.cumsum(counts) - counts
    return np.asarray(starts, dtype=np.int64)[owner] + (np.arange(total) - first[owner]), owner


# ----------------------------------------------------------------------------- static map
class StaticExplainer:
    """Which map-frame points the static map explains, and the ground height under a point.

    A point is explained when it lies within ``distance`` of the ``sigma_extent`` ellipsoid of a
    kept static Gaussian (opacity >= ``min_opacity``), resolved on a grid of edge ``h =
    resolution`` (default ``distance / 2``, clipped to [0.02, 0.1] m): a grid voxel is marked
    when its centre lies in a Gaussian's ellipsoid (covariance widened by ``(h / 2)^2`` so thin
    surface Gaussians are not missed) or holds its mean, and a point is explained when a marked
    voxel centre is within ``distance`` of its voxel's centre. So points closer than about
    ``distance - h sqrt 3`` to an ellipsoid are always explained, points farther than ``distance
    + h (sqrt 3 + 1)`` never (0.013 / 0.24 m at the defaults; the tests pin both).

    The grid is built in tiles of 32^3 voxels (1.6 m at the default), lazily as scan points reach
    them (2-6 ms a tile on the 2-core CPU), or all at once by :meth:`prepare` (measured: 68 tiles
    0.5-1 s for the corridor, 318 tiles 1-2.6 s for pillars, 1177 tiles 7.5 s for the hall); a
    lookup is one gather per point. Memory: 32 KB per tile that holds map.

    Args:
        means: (N, 3) float, metres, map frame.
        covariances: (N, 3, 3) float, m^2, map frame.
        opacities: (N,) float in [0, 1].
        distance: metres, >= 0.
        sigma_extent: ellipsoid size in std devs (the clearance check's ``check.sigma_extent``).
        min_opacity: Gaussians fainter than this are not part of the map here.
        ground_cell: column edge of the ground height map, metres (raised so that the map holds
            at most 4M columns).
        floor_z: the planning floor, map z, metres: the ground is never above it.
        resolution: grid edge, metres (None: from ``distance``).
    """

    TILE = 32

    def __init__(self, means: np.ndarray, covariances: np.ndarray, opacities: np.ndarray, *,
                 distance: float, sigma_extent: float = 2.0, min_opacity: float = 0.3,
                 ground_cell: float = 0.5, floor_z: float = 0.0, resolution: float | None = None) -> None:
        means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
        cov = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
        opac = np.asarray(opacities, dtype=np.float64).reshape(-1)
        if not (len(means) == len(cov) == len(opac)):
            raise ValueError(f"static map: {len(means)} means, {len(cov)} covariances, {len(opac)} opacities")
        if distance < 0 or sigma_extent <= 0 or ground_cell <= 0:
            raise ValueError("distance must be >= 0, sigma_extent and ground_cell > 0")
        keep = (opac >= min_opacity) & np.all(np.isfinite(means), axis=1) & np.all(np.isfinite(cov), axis=(1, 2))
        self.means = means[keep]
        self.index = np.flatnonzero(keep)                    # kept -> the map's own index
        self.covariances = None                              # set below (kept, symmetrised)
        cov = 0.5 * (cov[keep] + cov[keep].transpose(0, 2, 1))
        self.covariances = cov
        self.distance = float(distance)
        self.sigma_extent = float(sigma_extent)
        self.floor_z = float(floor_z)
        h = float(resolution) if resolution is not None else float(np.clip(distance / 2.0, 0.02, 0.1))
        self.resolution = h
        self._reach = self.distance / h                      # dilation radius, voxels
        pad = int(math.ceil(self._reach))
        self._pad = pad
        o = np.arange(-pad, pad + 1)
        off = np.stack(np.meshgrid(o, o, o, indexing="ij"), axis=-1).reshape(-1, 3)
        self._offsets = off[np.einsum("ij,ij->i", off, off) <= self._reach ** 2 + 1e-9]
        # the same ball as xy offsets with their largest |oz|
        disc = {}
        for ox, oy, oz in self._offsets:
            disc[(ox, oy)] = max(disc.get((ox, oy), 0), abs(int(oz)))
        self._disc = [(int(ox), int(oy), hz) for (ox, oy), hz in sorted(disc.items())]
        g4 = np.arange(4)
        self._stencil = np.stack(np.meshgrid(g4, g4, g4, indexing="ij"), axis=-1).reshape(-1, 3)
        sh = self._stencil * h
        self._stencil_h = sh                                  # (64, 3) offsets, metres
        self._stencil_q = np.stack([sh[:, 0] ** 2, sh[:, 1] ** 2, sh[:, 2] ** 2, 2 * sh[:, 0] * sh[:, 1],
                                    2 * sh[:, 0] * sh[:, 2], 2 * sh[:, 1] * sh[:, 2]], axis=1)
        covr = cov + np.eye(3) * (0.5 * h) ** 2
        self._ext = self.sigma_extent * np.sqrt(np.einsum("nii->ni", covr))     # AABB half extents
        self._inv6 = _sym_inv6(covr) if len(covr) else np.zeros((0, 6))
        self._index_tiles()
        T = self.TILE
        self._masks = np.zeros((8, T, T, T), dtype=bool)     # slot 0 stays all False
        self._masks_flat = self._masks.reshape(-1).view(np.uint8)
        self._n_slots = 1
        self.n_tiles_built = 0
        self.tile_time_s = 0.0
        self._build_ground(float(ground_cell))

    # -- ground
    def _build_ground(self, cell: float) -> None:
        if len(self.means) == 0:
            self.ground_cell = cell
            self._g_lo = np.zeros(2)
            self._ground = np.full((1, 1), self.floor_z)
            self._ground_flat = self._ground.reshape(-1)
            return
        lo, hi = self.means[:, :2].min(axis=0), self.means[:, :2].max(axis=0)
        while np.prod(np.floor((hi - lo) / cell) + 1) > 4_000_000:
            cell *= 2.0
        self.ground_cell = cell
        ij = np.floor((self.means[:, :2] - lo) / cell).astype(np.int64)
        shape = tuple(ij.max(axis=0) + 1)
        g = np.full(shape, np.inf)
        np.minimum.at(g, (ij[:, 0], ij[:, 1]), self.means[:, 2])
        empty = ~np.isfinite(g)
        if empty.any():                            # an empty column takes its nearest mapped one's
            from scipy.spatial import cKDTree

            full = np.argwhere(~empty)
            _, near = cKDTree(full).query(np.argwhere(empty))
            g[empty] = g[full[near, 0], full[near, 1]]
        self._g_lo = lo
        self._ground = np.minimum(g, self.floor_z)
        self._ground_flat = np.ascontiguousarray(self._ground.reshape(-1))

    def ground(self, xy: np.ndarray) -> np.ndarray:
        """Ground height under map-frame points: (P, >=2) -> (P,) float64 z, metres."""
        xy = np.asarray(xy, dtype=np.float64)
        ny = self._ground.shape[1]
        i = np.clip(np.floor((xy[:, 0] - self._g_lo[0]) / self.ground_cell), 0, self._ground.shape[0] - 1)
        j = np.clip(np.floor((xy[:, 1] - self._g_lo[1]) / self.ground_cell), 0, ny - 1)
        return self._ground_flat[(i * ny + j).astype(np.int64)]

    # -- explained grid
    def _index_tiles(self) -> None:
        """Sorted (tile key, Gaussian) pairs: every tile a Gaussian's reach (ellipsoid AABB +
        distance + one voxel) overlaps."""
        h, T = self.resolution, self.TILE
        if len(self.means) == 0:
            self._pair_tile = np.zeros(0, np.int64)
            self._pair_g = np.zeros(0, np.int64)
            self._dir_lo = np.zeros(3, np.int64)
            self._dir_shape = (1, 1, 1)
            self._dir = np.zeros(self._dir_shape, dtype=np.int32)
            self._dir_flat = self._dir.reshape(-1)
            return
        reach = self._ext + self.distance + h
        t0 = np.floor((self.means - reach) / (h * T)).astype(np.int64)
        t1 = np.floor((self.means + reach) / (h * T)).astype(np.int64)
        n = t1 - t0 + 1
        cnt = n[:, 0] * n[:, 1] * n[:, 2]
        flat, g = _ranges(np.zeros(len(cnt), np.int64), cnt)
        nyz = (n[:, 1] * n[:, 2])[g]
        tx = t0[g, 0] + flat // nyz
        rem = flat % nyz
        ty = t0[g, 1] + rem // n[g, 2]
        tz = t0[g, 2] + rem % n[g, 2]
        keys = pack_keys(np.stack([tx, ty, tz], axis=1))
        order = np.argsort(keys, kind="stable")
        self._pair_tile = keys[order]
        self._pair_g = g[order]
        # dense directory over the tiles the map reaches: -1 not built yet, 0 nothing, else a slot
        self._dir_lo = t0.min(axis=0)
        self._dir_shape = tuple(int(v) for v in t1.max(axis=0) - self._dir_lo + 1)
        if np.prod(self._dir_shape, dtype=np.float64) > 64e6:
            raise ValueError(f"static map spans {self._dir_shape} tiles of {h * T:g} m: too large for the "
                             "explained grid (raise live.static_distance)")
        self._dir = np.zeros(self._dir_shape, dtype=np.int32)
        t = unpack_keys(np.unique(keys)) - self._dir_lo
        self._dir[t[:, 0], t[:, 1], t[:, 2]] = -1
        self._dir_flat = self._dir.reshape(-1)

    def _build_tile(self, tkey: int) -> np.ndarray | None:
        """The (T, T, T) explained mask of one tile, or None when nothing reaches it."""
        a = np.searchsorted(self._pair_tile, tkey, side="left")
        b = np.searchsorted(self._pair_tile, tkey, side="right")
        if a == b:
            return None
        gs = self._pair_g[a:b]
        h, T, pad = self.resolution, self.TILE, self._pad
        lo = unpack_keys(np.array([tkey]))[0] * T - pad           # voxel index of the padded box
        S = T + 2 * pad
        mu = self.means[gs]
        v0 = np.maximum(np.floor((mu - self._ext[gs]) / h).astype(np.int64), lo) - lo
        v1 = np.minimum(np.floor((mu + self._ext[gs]) / h).astype(np.int64), lo + S - 1) - lo
        n = v1 - v0 + 1
        grid = np.zeros(S * S * S, dtype=bool)
        live = np.all(n > 0, axis=1)
        small = live & np.all(n <= 4, axis=1)
        k2 = self.sigma_extent ** 2
        mu_l = mu - (lo + 0.5) * h                                 # means relative to voxel (0,0,0)'s centre
        A = self._inv6[gs]
        if small.any():                                            # most: a fixed 4^3 stencil each
            # q(s) = (b + s)^T A (b + s) = b^T A b + 2 (A b) . s + s^T A s: two small matrix products
            ss = np.flatnonzero(small)
            As = A[ss]
            bs = v0[ss] * h - mu_l[ss]
            Ab = np.stack([As[:, 0] * bs[:, 0] + As[:, 3] * bs[:, 1] + As[:, 4] * bs[:, 2],
                           As[:, 3] * bs[:, 0] + As[:, 1] * bs[:, 1] + As[:, 5] * bs[:, 2],
                           As[:, 4] * bs[:, 0] + As[:, 5] * bs[:, 1] + As[:, 2] * bs[:, 2]], axis=1)
            q = np.einsum("ga,ga->g", bs, Ab)[:, None] + 2.0 * (Ab @ self._stencil_h.T) + As @ self._stencil_q.T
            q[~np.all(self._stencil[None] < n[ss][:, None, :], axis=2)] = np.inf
            gi, si = np.nonzero(q <= k2)
            sel = v0[ss[gi]] + self._stencil[si]
            grid[(sel[:, 0] * S + sel[:, 1]) * S + sel[:, 2]] = True
        big = np.flatnonzero(live & ~small)
        if len(big):                                               # the rest: their own box each
            cnt = n[big, 0] * n[big, 1] * n[big, 2]
            flat, gi = _ranges(np.zeros(len(big), np.int64), cnt)
            g = big[gi]
            nyz = n[g, 1] * n[g, 2]
            vox = np.stack([v0[g, 0] + flat // nyz, v0[g, 1] + (flat % nyz) // n[g, 2],
                            v0[g, 2] + flat % n[g, 2]], axis=1)
            d = vox * h - mu_l[g]
            Ag = A[g]
            q = (Ag[:, 0] * d[:, 0] ** 2 + Ag[:, 1] * d[:, 1] ** 2 + Ag[:, 2] * d[:, 2] ** 2
                 + 2.0 * (Ag[:, 3] * d[:, 0] * d[:, 1] + Ag[:, 4] * d[:, 0] * d[:, 2] + Ag[:, 5] * d[:, 1] * d[:, 2]))
            sel = vox[q <= k2]
            grid[(sel[:, 0] * S + sel[:, 1]) * S + sel[:, 2]] = True
        mv = np.floor(mu / h).astype(np.int64) - lo                # every mean's own voxel
        mv = mv[np.all((mv >= 0) & (mv < S), axis=1)]
        grid[(mv[:, 0] * S + mv[:, 1]) * S + mv[:, 2]] = True
        grid = grid.reshape(S, S, S)
        # dilate by the distance (the ball of offsets |o| <= reach): z-runs of every half length,
        # then one OR per offset of the ball's xy disc with that column's half length
        zrun = [grid[:, :, pad:pad + T]]
        for k in range(1, pad + 1):
            zrun.append(zrun[-1] | grid[:, :, pad + k:pad + k + T] | grid[:, :, pad - k:pad - k + T])
        mask = np.zeros((T, T, T), dtype=bool)
        for ox, oy, hz in self._disc:
            mask |= zrun[hz][pad + ox:pad + ox + T, pad + oy:pad + oy + T]
        return mask if mask.any() else None

    def _build_tiles(self, flat: np.ndarray) -> None:
        """Build the directory's tiles ``flat`` (indices into the raveled directory, all -1)."""
        t0 = time.perf_counter()
        T = self.TILE
        coords = np.stack(np.unravel_index(flat, self._dir_shape), axis=1) + self._dir_lo
        for f, key in zip(flat, pack_keys(coords)):
            m = self._build_tile(int(key))
            slot = 0
            if m is not None:
                if self._n_slots == len(self._masks):
                    self._masks = np.concatenate([self._masks, np.zeros((len(self._masks), T, T, T), bool)])
                    self._masks_flat = self._masks.reshape(-1).view(np.uint8)
                self._masks[self._n_slots] = m
                slot = self._n_slots
                self._n_slots += 1
            self._dir_flat[f] = slot
        self.n_tiles_built += len(flat)
        self.tile_time_s += time.perf_counter() - t0

    def prepare(self, lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> int:
        """Build every tile the map reaches inside the box [lo, hi] (map frame, metres; default:
        all), so later scans there cost no tile building. Returns the tiles built."""
        span = (self.resolution * self.TILE)
        a = np.zeros(3, np.int64) if lo is None else np.clip(
            np.floor(np.asarray(lo, float) / span).astype(np.int64) - self._dir_lo, 0, None)
        b = np.array(self._dir_shape) if hi is None else np.minimum(
            np.floor(np.asarray(hi, float) / span).astype(np.int64) - self._dir_lo + 1, self._dir_shape)
        sub = np.zeros(self._dir_shape, dtype=bool)
        sub[a[0]:b[0], a[1]:b[1], a[2]:b[2]] = True
        todo = np.flatnonzero((self._dir == -1) & sub)
        self._build_tiles(todo)
        return len(todo)

    def explained(self, points: np.ndarray) -> np.ndarray:
        """(P, 3) map-frame points -> (P,) bool: the static map explains the point."""
        out = np.zeros(len(points), dtype=bool)
        if len(self.means) == 0:
            return out
        for a in range(0, len(points), _CHUNK):
            out[a:a + _CHUNK] = self._explained(np.asarray(points[a:a + _CHUNK], dtype=np.float64))
        return out

    def _explained(self, p: np.ndarray) -> np.ndarray:
        vi = np.floor(p / self.resolution).astype(np.int64)   # voxel
        t = (vi >> 5) - self._dir_lo                           # tile, in the directory (TILE = 32)
        shape = self._dir_shape
        inside = np.all((t >= 0) & (t < shape), axis=1)
        di = (t[:, 0] * shape[1] + t[:, 1]) * shape[2] + t[:, 2]
        di[~inside] = 0
        dflat = self._dir.reshape(-1)
        slot = dflat[di]
        slot[~inside] = 0
        if (slot < 0).any():
            self._build_tiles(np.unique(di[slot < 0]))
            slot = dflat[di]
            slot[~inside] = 0
        lv = vi & 31
        li = (lv[:, 0] << 10) | (lv[:, 1] << 5) | lv[:, 2]
        return self._masks.reshape(-1)[(slot.astype(np.int64) << 15) | li]

    def reference_explained(self, points: np.ndarray) -> np.ndarray:
        """Plain per-Gaussian evaluation of the same rule as :meth:`explained` (the test oracle:
        slow, O(points x Gaussians))."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        h = self.resolution
        pc = (np.floor(p / h) + 0.5) * h                          # the point's voxel centre
        out = np.zeros(len(p), dtype=bool)
        r = self._reach * h + 1e-9 * h
        for g in range(len(self.means)):
            mu, ext, A = self.means[g], self._ext[g], self._inv6[g]
            near = np.all(np.abs(pc - mu) <= ext + r + h, axis=1) & ~out
            if not near.any():
                continue
            v0 = np.floor((mu - ext) / h).astype(np.int64)
            v1 = np.floor((mu + ext) / h).astype(np.int64)
            grids = np.stack(np.meshgrid(*[np.arange(v0[a], v1[a] + 1) for a in range(3)], indexing="ij"),
                             axis=-1).reshape(-1, 3)
            d = (grids + 0.5) * h - mu
            M = np.array([[A[0], A[3], A[4]], [A[3], A[1], A[5]], [A[4], A[5], A[2]]])
            inside = grids[np.einsum("ni,ij,nj->n", d, M, d) <= self.sigma_extent ** 2]
            marked = np.vstack([inside, np.floor(mu / h).astype(np.int64)[None]])
            centres = (marked + 0.5) * h
            idx = np.flatnonzero(near)
            dist = np.linalg.norm(pc[idx, None, :] - centres[None], axis=2).min(axis=1)
            out[idx[dist <= r]] = True
        return out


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


# ----------------------------------------------------------------------------- the layer
@dataclass
class LiveGaussians:
    """Obstacle voxels as Gaussians (map frame).

    Attributes:
        ids: (L,) int64 voxel ids, sorted.
        means: (L, 3) float32, metres.
        covariances: (L, 3, 3) float32, m^2.
        opacities: (L,) float32 (all 1).
    """

    ids: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    opacities: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


@dataclass
class LiveChanges:
    """What one :meth:`LiveLayer.update` (or :meth:`LiveLayer.clear`) changed.

    Attributes:
        stamp: scan time, seconds.
        accepted: the scan was inserted (False: rejected, the layer is unchanged; see reason).
        reason: "ok" or why the scan was not inserted.
        removed_ids: (R,) int64 voxel ids that are no longer obstacles (or whose Gaussian was
            refreshed: then also in added): apply first.
        added: the voxels that became obstacles (or were refreshed), as Gaussians.
        n_points: returns used (finite, beyond min_range).
        n_evidence: returns that were obstacle evidence.
        n_cleared: voxels dropped by beams passing through them.
        n_decayed: voxels dropped by decay.
        n_cells: voxels held after the update (evidence + obstacles); n_obstacles of them obstacles.
        unexplained_fraction: n_evidence / returns in range (the max_unexplained_fraction gate).
        static_removed, static_restored: (K,) int64 indices into the static map given to the
            layer: Gaussians seen through (``remove_static``) and, later, seen again.
        time_s: wall time of the update, seconds; timings: its parts, seconds: classify (the
            per-point pass: range, ground band, explained test, direction bins), clear (the beams
            through the voxels held before the scan), insert (hits), export (the change report).
    """

    stamp: float
    accepted: bool
    reason: str
    removed_ids: np.ndarray
    added: LiveGaussians
    n_points: int = 0
    n_evidence: int = 0
    n_cleared: int = 0
    n_decayed: int = 0
    n_cells: int = 0
    n_obstacles: int = 0
    unexplained_fraction: float = 0.0
    time_s: float = 0.0
    timings: dict = field(default_factory=dict)
    static_removed: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    static_restored: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def changed(self) -> bool:
        """Some voxel became, or stopped being, an obstacle (or a static Gaussian was removed or
        restored)."""
        return bool(len(self.removed_ids) or len(self.added) or len(self.static_removed)
                    or len(self.static_restored))


def _empty_gaussians() -> LiveGaussians:
    return LiveGaussians(np.zeros(0, np.int64), np.zeros((0, 3), np.float32),
                         np.zeros((0, 3, 3), np.float32), np.zeros(0, np.float32))


class LiveLayer:
    """The live obstacle layer over one static map (see the module doc).

    Args:
        static: the static map: an object with ``means (N, 3)``, ``covariances (N, 3, 3)`` and
            ``opacities (N,)`` (a GaussianScene), metres, map frame; or a prebuilt
            :class:`StaticExplainer`.
        config: the ``live.*`` parameters (validated here).
        sigma_extent: the clearance check's ellipsoid size in std devs (``check.sigma_extent``):
            the static map's ellipsoids for the explained test, and the size the ``cell``
            Gaussians are made for.
        min_opacity: static Gaussians fainter than this are not map (``check.min_opacity``).
        floor_z: the planning floor (map z of the ground a legged robot's planning height is
            measured from), metres.
        backend: "auto" (Warp CPU kernels where they build, else numpy), "warp" or "numpy".
        robot: the :class:`~foci_ros.robot.RobotModel` whose footprint ``update(base_pose=...)``
            removes from the evidence (None: no self filter).
    """

    _STAT_CAP = 64.0         # points remembered per voxel (older ones fade) for shape = points

    def __init__(self, static, config: LiveConfig | None = None, *, sigma_extent: float = 2.0,
                 min_opacity: float = 0.3, floor_z: float = 0.0, backend: str = "auto",
                 robot=None) -> None:
        self.config = config if config is not None else LiveConfig()
        self.config.validate()
        c = self.config
        if backend not in ("auto", "warp", "numpy"):
            raise ValueError(f"backend must be 'auto', 'warp' or 'numpy', got {backend!r}")
        self.backend, self.backend_note = "numpy", ""
        if backend != "numpy":
            ok, why = warp_available()
            if ok:
                self.backend = "warp"
            elif backend == "warp":
                raise RuntimeError(f"the Warp CPU kernels of the live layer do not build here: {why}")
            else:
                self.backend_note = f"numpy (Warp CPU kernels unavailable: {why})"
        self._buffers = _WarpBuffers() if self.backend == "warp" else None
        self._misses = _misses_warp if self.backend == "warp" else _misses_numpy
        self.sigma_extent = float(sigma_extent)
        if isinstance(static, StaticExplainer):
            self.static = static
        else:
            self.static = StaticExplainer(static.means, static.covariances, static.opacities,
                                          distance=c.static_distance, sigma_extent=sigma_extent,
                                          min_opacity=min_opacity, ground_cell=c.ground_cell,
                                          floor_z=floor_z)
        self._cell_sigma = 0.5 * math.sqrt(3.0) * c.voxel_size / self.sigma_extent
        self.robot = robot
        self.last_stamp: float | None = None
        if c.remove_static:
            cov = self.static.covariances
            eye = np.eye(3)
            self._st_means = np.ascontiguousarray(self.static.means)
            self._st_core = np.ascontiguousarray(np.linalg.inv(cov + eye * 1e-12))
            rho = max(c.static_distance, 1e-3) / self.sigma_extent
            self._st_near = np.ascontiguousarray(np.linalg.inv(cov + eye * rho ** 2))
        self._reset()

    def _reset(self) -> None:
        self.keys = np.zeros(0, np.int64)          # sorted voxel ids
        self.evidence = np.zeros(0, np.int64)
        self.last_hit = np.zeros(0)                # seconds
        self.first_seen = np.zeros(0)              # seconds: when it became an obstacle (nan: not yet)
        self.obstacle = np.zeros(0, dtype=bool)
        self._n = np.zeros(0)                      # shape = points: point statistics
        self._sum = np.zeros((0, 3))
        self._sq = np.zeros((0, 6))
        self._exp_mean = np.zeros((0, 3))          # shape = points: the exported Gaussian
        self._exp_cov = np.zeros((0, 3, 3))
        n_st = len(self.static.means) if self.config.remove_static else 0
        self._st_count = np.zeros(n_st, np.int32)  # remove_static: seen-through scans since a return
        self._st_removed = np.zeros(n_st, dtype=bool)

    # -- public API
    def size(self) -> int:
        """Obstacle voxels (exported Gaussians)."""
        return int(np.count_nonzero(self.obstacle))

    @property
    def n_cells(self) -> int:
        """Voxels held (evidence below min_hits included)."""
        return len(self.keys)

    def stats(self, now: float | None = None) -> dict:
        """Diagnostics: voxels, obstacles, and obstacle ages (seconds since each became one, at
        ``now``, default the last scan's time): min / median / max (0 without obstacles)."""
        now = self.last_stamp if now is None else float(now)
        ages = (now - self.first_seen[self.obstacle]) if (now is not None and self.size()) else np.zeros(0)
        return {"cells": self.n_cells, "obstacles": self.size(),
                "age_min_s": float(ages.min()) if len(ages) else 0.0,
                "age_median_s": float(np.median(ages)) if len(ages) else 0.0,
                "age_max_s": float(ages.max()) if len(ages) else 0.0,
                "static_tiles": int(self.static.n_tiles_built)}

    def obstacles(self) -> LiveGaussians:
        """Every obstacle voxel as a Gaussian, sorted by id."""
        return self._gaussians(np.flatnonzero(self.obstacle))

    def cloud(self) -> np.ndarray:
        """(L, 3) float32 obstacle Gaussian means (map frame, metres), for a PointCloud2."""
        return self.obstacles().means

    def clear(self, stamp: float | None = None) -> LiveChanges:
        """Drop every voxel (and restore every removed static Gaussian); the change report lists
        what that changed."""
        removed = self.keys[self.obstacle].copy()
        restored = self.static.index[self._st_removed]
        self._reset()
        st = float(stamp) if stamp is not None else (self.last_stamp if self.last_stamp is not None else 0.0)
        return LiveChanges(st, True, "cleared", removed, _empty_gaussians(), static_restored=restored)

    def removed_static(self) -> np.ndarray:
        """(K,) int64 indices into the static map of the Gaussians removed now (remove_static)."""
        return self.static.index[self._st_removed]

    def update(self, points: np.ndarray, origin: np.ndarray, stamp: float,
               base_pose: np.ndarray | None = None) -> LiveChanges:
        """Insert one accepted scan.

        Args:
            points: (P, 3) float, metres, map frame (non-finite rows are dropped).
            origin: (3,) sensor origin at the scan, metres, map frame.
            stamp: scan time, seconds (not older than the last update's).
            base_pose: (4,) [x, y, z, yaw] of the robot's base at the scan, metres / rad, map frame:
                with a ``robot``, evidence inside its footprint (``live.self_margin``) is dropped.

        Returns:
            The :class:`LiveChanges`. Raises ValueError (the layer unchanged) on bad input.
        """
        t_start = time.perf_counter()
        c = self.config
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3 or not np.issubdtype(pts.dtype, np.number):
            raise ValueError(f"points must be (P, 3), got shape {pts.shape}")
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise ValueError(f"origin must be 3 finite numbers, got {origin!r}")
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise ValueError(f"stamp must be finite, got {stamp}")
        if self.last_stamp is not None and stamp < self.last_stamp:
            raise ValueError(f"scan at {stamp:.3f} s is older than the last update ({self.last_stamp:.3f} s); "
                             "clear() the layer after a time jump")
        if base_pose is not None:
            base_pose = np.asarray(base_pose, dtype=np.float64).reshape(-1)
            if base_pose.shape != (4,) or not np.all(np.isfinite(base_pose)):
                raise ValueError(f"base_pose must be 4 finite numbers [x, y, z, yaw], got {base_pose!r}")
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        pts = np.ascontiguousarray(pts[:, :3], dtype=np.float32)
        v = c.voxel_size
        margin = v
        existing = unpack_keys(self.keys)
        ranges = _cell_bin_ranges(o, existing * v + 0.5 * v, 0.5 * math.sqrt(3.0) * v) if len(existing) else None
        if c.remove_static:
            wanted = _ALL_BINS
        else:
            wanted = _wanted_bins(ranges) if ranges is not None else None
        if self._buffers is not None:
            flags, bins = _classify_warp(pts, o, c, self.static, wanted, margin, self._buffers)
        else:
            flags, bins = classify_points(pts, o, c, self.static, wanted, margin)
        ev = pts[flags == EVIDENCE].astype(np.float64)
        if base_pose is not None and self.robot is not None and len(ev):
            ev = ev[~self._on_robot(ev, base_pose)]
        n_valid = int(np.count_nonzero(flags))
        n_range = int(np.count_nonzero(flags >= IN_RANGE))
        timings["classify"] = time.perf_counter() - t0
        frac = len(ev) / n_range if n_range else 0.0
        if frac > c.max_unexplained_fraction:
            self.last_stamp = stamp
            return LiveChanges(stamp, False, f"{100 * frac:.0f} % of the scan's points in range are not "
                               f"explained by the map (> live.max_unexplained_fraction "
                               f"{c.max_unexplained_fraction:g}): not inserted (localization error?)",
                               np.zeros(0, np.int64), _empty_gaussians(), n_points=n_valid,
                               n_evidence=len(ev), n_cells=self.n_cells, n_obstacles=self.size(),
                               unexplained_fraction=frac, time_s=time.perf_counter() - t_start,
                               timings=timings)
        was_obstacle_keys = self.keys[self.obstacle]
        # -- free-space clearing of the voxels held before this scan that no return hit
        t0 = time.perf_counter()
        hk, inv, hcount = np.unique(pack_keys(np.floor(ev / v).astype(np.int64)), return_inverse=True,
                                    return_counts=True)
        old_keys = self.keys
        old_misses = np.zeros(len(old_keys), np.int64)
        beams = _SortedBeams.of(pts, o, bins, margin) if c.remove_static else None
        if len(old_keys):
            idle = ~np.isin(old_keys, hk, assume_unique=True)
            if idle.any():
                rc, rf, rl = ranges
                keep = idle[rc]
                remap = np.cumsum(idle) - 1
                sub = (remap[rc[keep]], rf[keep], rl[keep])
                beams = beams if beams is not None else _SortedBeams.of(pts, o, bins, margin)
                old_misses[idle] = self._misses(o, existing[idle], v, sub, beams)
        timings["clear"] = time.perf_counter() - t0
        st_removed = st_restored = np.zeros(0, np.int64)
        if c.remove_static:
            t0 = time.perf_counter()
            st_removed, st_restored = self._static_step(o, beams, margin)
            timings["static"] = time.perf_counter() - t0
        # -- hits
        t0 = time.perf_counter()
        self._merge(hk, o, stamp)
        pos = np.searchsorted(self.keys, hk)
        present = (pos < len(self.keys)) & (self.keys[np.minimum(pos, len(self.keys) - 1)] == hk)
        hits = np.zeros(len(self.keys), np.int64)
        hits[pos[present]] = hcount[present]
        misses = np.zeros(len(self.keys), np.int64)
        if len(old_keys):
            misses[np.searchsorted(self.keys, old_keys)] = old_misses
        if c.shape == "points" and len(ev):
            self._accumulate(pos, present, inv, ev)
        timings["insert"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        e = np.minimum(self.evidence + hits - misses, c.max_hits)
        self.evidence = e
        hit = hits > 0
        self.last_hit[hit] = stamp
        cleared = (e <= 0) & ~hit
        decayed = ~cleared & (stamp - self.last_hit > c.decay_time)
        newly = ~self.obstacle & (e >= c.min_hits)
        self.obstacle |= newly
        self.first_seen[newly] = stamp
        refreshed = self._refresh(hit) if c.shape == "points" else np.zeros(len(self.keys), dtype=bool)
        keep = ~(cleared | decayed)
        n_cleared, n_decayed = int(cleared.sum()), int(decayed.sum())
        self._select(keep)
        self.last_stamp = stamp
        now_keys = self.keys[self.obstacle]
        removed = np.setdiff1d(was_obstacle_keys, now_keys, assume_unique=True)
        refreshed = refreshed[keep] & self.obstacle
        if refreshed.any():
            removed = np.union1d(removed, np.intersect1d(self.keys[refreshed], was_obstacle_keys,
                                                         assume_unique=True))
        added_idx = np.flatnonzero(self.obstacle & (newly[keep] | refreshed))
        added = self._gaussians(added_idx)
        timings["export"] = time.perf_counter() - t0
        return LiveChanges(stamp, True, "ok", removed, added, n_points=n_valid, n_evidence=len(ev),
                           n_cleared=n_cleared, n_decayed=n_decayed, n_cells=self.n_cells,
                           n_obstacles=self.size(), unexplained_fraction=frac,
                           time_s=time.perf_counter() - t_start, timings=timings,
                           static_removed=st_removed, static_restored=st_restored)

    # -- internals
    def _on_robot(self, p: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """(K,) bool: points inside the robot's footprint prism at ``pose`` (self_margin)."""
        m = self.config.self_margin
        half = 0.5 * np.asarray(self.robot.box_size, dtype=np.float64)
        off = np.asarray(self.robot.box_offset, dtype=np.float64)
        c, s = math.cos(pose[3]), math.sin(pose[3])
        cx = pose[0] + c * off[0] - s * off[1]
        cy = pose[1] + s * off[0] + c * off[1]
        top = pose[2] + off[2] + half[2] + m
        rx, ry = p[:, 0] - cx, p[:, 1] - cy
        lx, ly = c * rx + s * ry, -s * rx + c * ry
        return (np.abs(lx) <= half[0] + m) & (np.abs(ly) <= half[1] + m) & (p[:, 2] <= top)

    def _static_step(self, o: np.ndarray, beams: "_SortedBeams", margin: float) -> tuple[np.ndarray, np.ndarray]:
        """remove_static: count the scans that saw through each static Gaussian since its last
        return; (removed now, restored now) as indices into the static map."""
        c = self.config
        args = (o, self._st_means, self._st_core, self._st_near, beams, margin, c.min_range, c.max_range,
                self.sigma_extent ** 2)
        seen = _seen_through_warp(*args, self._buffers) if self._buffers is not None else seen_through_numpy(*args)
        hit = seen == SEEN_HIT
        restored = self._st_removed & hit
        self._st_removed &= ~hit
        self._st_count[hit] = 0
        self._st_count[seen == SEEN_THROUGH] += 1
        newly = ~self._st_removed & (self._st_count >= c.remove_scans)
        self._st_removed |= newly
        return self.static.index[newly], self.static.index[restored]

    def _arrays(self) -> list[str]:
        return ["keys", "evidence", "last_hit", "first_seen", "obstacle", "_n", "_sum", "_sq",
                "_exp_mean", "_exp_cov"]

    def _select(self, idx: np.ndarray) -> None:
        for name in self._arrays():
            setattr(self, name, getattr(self, name)[idx])

    def _merge(self, hk: np.ndarray, origin: np.ndarray, stamp: float) -> None:
        """Add the voxels of ``hk`` (sorted unique ids) that the layer does not hold yet (at most
        up to max_cells, nearest to the sensor first)."""
        pos = np.searchsorted(self.keys, hk)
        known = (pos < len(self.keys)) & (self.keys[np.minimum(pos, max(len(self.keys) - 1, 0))] == hk) \
            if len(self.keys) else np.zeros(len(hk), dtype=bool)
        new = hk[~known]
        room = self.config.max_cells - len(self.keys)
        if len(new) > room:
            if room <= 0:
                return
            centres = (unpack_keys(new) + 0.5) * self.config.voxel_size
            near = np.argsort(np.linalg.norm(centres - origin, axis=1), kind="stable")[:room]
            new = np.sort(new[near])
        if len(new) == 0:
            return
        n = len(new)
        fresh = {"keys": new, "evidence": np.zeros(n, np.int64), "last_hit": np.full(n, stamp),
                 "first_seen": np.full(n, np.nan), "obstacle": np.zeros(n, dtype=bool),
                 "_n": np.zeros(n), "_sum": np.zeros((n, 3)), "_sq": np.zeros((n, 6)),
                 "_exp_mean": np.zeros((n, 3)), "_exp_cov": np.zeros((n, 3, 3))}
        order = np.argsort(np.concatenate([self.keys, new]), kind="stable")
        for name in self._arrays():
            setattr(self, name, np.concatenate([getattr(self, name), fresh[name]])[order])

    def _accumulate(self, pos: np.ndarray, present: np.ndarray, inv: np.ndarray, ev: np.ndarray) -> None:
        """shape = points: add the evidence points to their voxels' statistics."""
        ok = present[inv]
        cell = pos[inv][ok]
        p = ev[ok]
        m = len(self.keys)
        self._n += np.bincount(cell, minlength=m)
        for a in range(3):
            self._sum[:, a] += np.bincount(cell, p[:, a], minlength=m)
        for col, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            self._sq[:, col] += np.bincount(cell, p[:, a] * p[:, b], minlength=m)
        over = self._n > self._STAT_CAP
        if over.any():
            f = self._STAT_CAP / self._n[over]
            self._n[over] *= f
            self._sum[over] *= f[:, None]
            self._sq[over] *= f[:, None]

    def _moments(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """shape = points: (mean (K, 3), covariance (K, 3, 3)) of the voxels' points, floored."""
        n = np.maximum(self._n[idx], 1e-12)[:, None]
        mean = self._sum[idx] / n
        sq = self._sq[idx] / n
        cov = np.empty((len(idx), 3, 3))
        for col, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            cov[:, a, b] = cov[:, b, a] = sq[:, col] - mean[:, a] * mean[:, b]
        w, vec = np.linalg.eigh(cov)
        w = np.maximum(w, self.config.min_sigma ** 2)
        cov = np.einsum("kab,kb,kcb->kac", vec, w, vec)
        return mean, cov

    def _refresh(self, hit: np.ndarray) -> np.ndarray:
        """shape = points: export the Gaussians of obstacle voxels never exported, and refresh
        those hit in this scan whose export is stale (mean moved > voxel / 4, or the spread
        changed by > 25 %). Returns (K,) bool over the voxels: refreshed (not first exports)."""
        idx = np.flatnonzero(self.obstacle & hit)
        out = np.zeros(len(self.keys), dtype=bool)
        if len(idx) == 0:
            return out
        mean, cov = self._moments(idx)
        scale = np.sqrt(np.einsum("kii->k", cov))
        old = np.sqrt(np.einsum("kii->k", self._exp_cov[idx]))
        new = old == 0
        stale = new | (np.linalg.norm(mean - self._exp_mean[idx], axis=1) > 0.25 * self.config.voxel_size) \
            | (np.abs(scale - old) > 0.25 * np.maximum(old, 1e-12))
        upd = idx[stale]
        self._exp_mean[upd] = mean[stale]
        self._exp_cov[upd] = cov[stale]
        out[upd] = ~new[stale]
        return out

    def _gaussians(self, idx: np.ndarray) -> LiveGaussians:
        idx = np.asarray(idx, dtype=np.int64)
        v = self.config.voxel_size
        if self.config.shape == "points":
            mean, cov = self._exp_mean[idx], self._exp_cov[idx]
        else:
            mean = (unpack_keys(self.keys[idx]) + 0.5) * v
            cov = np.broadcast_to(np.eye(3) * self._cell_sigma ** 2, (len(idx), 3, 3))
        return LiveGaussians(self.keys[idx].copy(), mean.astype(np.float32),
                             np.ascontiguousarray(cov, dtype=np.float32), np.ones(len(idx), np.float32))
