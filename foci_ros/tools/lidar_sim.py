"""Simulated spinning LiDAR: ray casting against a triangle mesh (for tests and benchmarks).

The simulated sensor is an ideal multi-beam spinning LiDAR (Velodyne/Ouster-like): ``n_beams``
rings spread evenly over ``vertical_fov`` and one column of rays every ``horizontal_res_deg`` of
azimuth over a full turn. All rays of a scan are cast from one pose (no motion during the sweep),
ranges get Gaussian noise along the ray, and misses / returns beyond ``max_range`` are dropped.

Lidar frame convention: x forward, y left, z up; azimuth is measured from +x towards +y,
elevation from the xy-plane towards +z.

Open3D is imported lazily (inside :class:`LidarSimulator`), so importing this module is cheap and
does not need Open3D.
"""
from __future__ import annotations

import numpy as np

__all__ = ["LidarSimulator", "beam_directions", "simulate_scan"]


def beam_directions(n_beams: int = 32, vertical_fov: tuple[float, float] = (-15.0, 15.0),
                    horizontal_res_deg: float = 0.4) -> np.ndarray:
    """Unit ray directions of one full sweep, in the lidar frame.

    Args:
        n_beams: number of rings (vertical channels), >= 1.
        vertical_fov: (lowest, highest) ring elevation in degrees; rings are evenly spaced and
            include both ends (a single ring sits at the lower end).
        horizontal_res_deg: azimuth step in degrees, > 0; ``round(360 / step)`` columns.

    Returns:
        (n_beams * n_columns, 3) float64 unit vectors, lidar frame, ring-major (all columns of
        ring 0 first).
    """
    if n_beams < 1:
        raise ValueError(f"n_beams must be >= 1, got {n_beams}")
    if not horizontal_res_deg > 0.0:
        raise ValueError(f"horizontal_res_deg must be > 0, got {horizontal_res_deg}")
    lo, hi = float(vertical_fov[0]), float(vertical_fov[1])
    if hi < lo:
        raise ValueError(f"vertical_fov must be (low, high) with low <= high, got {vertical_fov}")
    n_cols = max(1, int(round(360.0 / horizontal_res_deg)))
    elev = np.radians(np.linspace(lo, hi, n_beams) if n_beams > 1 else np.array([lo]))
    azim = np.arange(n_cols) * (2.0 * np.pi / n_cols)
    e, a = np.meshgrid(elev, azim, indexing="ij")
    ce = np.cos(e)
    return np.stack([ce * np.cos(a), ce * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)


class LidarSimulator:
    """A ray-casting LiDAR simulator over a fixed triangle mesh.

    The Open3D ``RaycastingScene`` (a BVH over the triangles) is built once in the constructor;
    :meth:`scan` can then be called for many poses.

    Args:
        mesh_vertices: (V, 3) float, metres, map frame.
        mesh_triangles: (T, 3) int, vertex indices.
    """

    def __init__(self, mesh_vertices: np.ndarray, mesh_triangles: np.ndarray) -> None:
        import open3d as o3d  # lazy: the core must import without Open3D

        v = np.ascontiguousarray(mesh_vertices, dtype=np.float32)
        t = np.ascontiguousarray(mesh_triangles, dtype=np.uint32)
        if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
            raise ValueError("mesh_vertices must be (V, 3) and mesh_triangles (T, 3) with T >= 1, "
                             f"got {np.shape(mesh_vertices)} and {np.shape(mesh_triangles)}")
        if t.max() >= len(v):
            raise ValueError("mesh_triangles index a vertex that does not exist")
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t))
        self.n_triangles = len(t)

    def cast(self, T_map_lidar: np.ndarray, directions_lidar: np.ndarray) -> np.ndarray:
        """Distances along rays from the lidar origin to the first hit.

        Args:
            T_map_lidar: (4, 4) pose of the lidar in the map frame.
            directions_lidar: (R, 3) unit ray directions, lidar frame.

        Returns:
            (R,) float64 hit distances in metres; ``inf`` where the ray misses.
        """
        T = np.asarray(T_map_lidar, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_map_lidar must be (4, 4), got {T.shape}")
        d_map = directions_lidar @ T[:3, :3].T
        rays = np.empty((len(d_map), 6), dtype=np.float32)
        rays[:, :3] = T[:3, 3]
        rays[:, 3:] = d_map
        hit = self._scene.cast_rays(self._o3d.core.Tensor(rays))
        return hit["t_hit"].numpy().astype(np.float64)

    def scan(self, T_map_lidar: np.ndarray, *, n_beams: int = 32,
             vertical_fov: tuple[float, float] = (-15.0, 15.0), horizontal_res_deg: float = 0.4,
             max_range: float = 30.0, min_range: float = 0.0, range_noise_std: float = 0.01,
             seed: int | None = 0, return_rays: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Simulate one sweep from ``T_map_lidar``.

        Args:
            T_map_lidar: (4, 4) pose of the lidar in the map frame (metres).
            n_beams, vertical_fov, horizontal_res_deg: beam pattern, see :func:`beam_directions`.
                The defaults (32 x 900 = 28,800 rays) give up to ~29k points per scan.
            max_range, min_range: returns outside [min_range, max_range] metres are dropped
                (the range test uses the true distance, before noise).
            range_noise_std: std dev of Gaussian range noise, metres (0 = noise free).
            seed: RNG seed of the noise (None = fresh entropy).
            return_rays: also return the index of each point's ray in :func:`beam_directions`.

        Returns:
            (N, 3) float64 points, metres, lidar frame (N <= number of rays); with
            ``return_rays``, also (N,) int64 ray indices.
        """
        dirs = beam_directions(n_beams, vertical_fov, horizontal_res_deg)
        t = self.cast(T_map_lidar, dirs)
        keep = np.isfinite(t) & (t <= max_range) & (t >= min_range)
        r = t[keep]
        if range_noise_std > 0.0:
            r = r + np.random.default_rng(seed).normal(0.0, range_noise_std, size=r.shape)
        if return_rays:
            return dirs[keep] * r[:, None], np.flatnonzero(keep)
        return dirs[keep] * r[:, None]


def simulate_scan(mesh_vertices: np.ndarray, mesh_triangles: np.ndarray, T_map_lidar: np.ndarray, *,
                  n_beams: int = 32, vertical_fov: tuple[float, float] = (-15.0, 15.0),
                  horizontal_res_deg: float = 0.4, max_range: float = 30.0, min_range: float = 0.0,
                  range_noise_std: float = 0.01, seed: int | None = 0) -> np.ndarray:
    """One-shot :meth:`LidarSimulator.scan` (builds the ray-casting scene each call).

    For many scans of the same mesh construct one :class:`LidarSimulator` instead.

    Args:
        mesh_vertices: (V, 3) float, metres, map frame; mesh_triangles: (T, 3) int.
        T_map_lidar: (4, 4) lidar pose in the map frame.
        Remaining keywords: see :meth:`LidarSimulator.scan`.

    Returns:
        (N, 3) float64 points, metres, lidar frame.
    """
    return LidarSimulator(mesh_vertices, mesh_triangles).scan(
        T_map_lidar, n_beams=n_beams, vertical_fov=vertical_fov,
        horizontal_res_deg=horizontal_res_deg, max_range=max_range, min_range=min_range,
        range_noise_std=range_noise_std, seed=seed)
