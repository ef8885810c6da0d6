"""The static map's side of the live layer: which scan points the splat explains, and the
ground under a point (:class:`StaticExplainer`), plus the voxel keys the layer's modules share.

Voxel ids are int64 packings of a voxel's integer coordinates ``floor(x / voxel_size)`` (21 bits
per axis): :func:`pack_keys`, :func:`unpack_keys`. Map frame, metres.

numpy + scipy (no ROS, no Open3D).
"""
from __future__ import annotations

import math
import time

import numpy as np

__all__ = ["StaticExplainer", "pack_keys", "unpack_keys"]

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

    def unbuilt_tiles(self) -> int:
        """Tiles the map reaches that are not built yet."""
        return int(np.count_nonzero(self._dir == -1))

    def prepare_step(self, max_tiles: int, near: np.ndarray | None = None) -> int:
        """Build at most ``max_tiles`` of the tiles not built yet, nearest to ``near`` (3,) map
        frame first (None: in directory order): :meth:`prepare` in slices, for a background
        builder that lets scans in between. Returns the tiles still unbuilt."""
        todo = np.flatnonzero(self._dir_flat == -1)
        if len(todo) and near is not None:
            span = self.resolution * self.TILE
            centres = (np.stack(np.unravel_index(todo, self._dir_shape), axis=1) + self._dir_lo + 0.5) * span
            todo = todo[np.argsort(np.linalg.norm(centres - np.asarray(near, float).reshape(3), axis=1),
                                   kind="stable")]
        self._build_tiles(todo[:max(int(max_tiles), 0)])
        return max(len(todo) - max(int(max_tiles), 0), 0)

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
