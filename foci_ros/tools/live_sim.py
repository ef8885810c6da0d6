"""A simulated live world: a built-in scene plus obstacles the splat does not hold.

Obstacles are vertical prisms standing on the floor (``base_z``): boxes (a yawed rectangle
footprint, e.g. 0.4 x 0.6 x 1.2 m) and cylinders (a person: radius 0.25 m, 1.7 m tall). Each is
present for ``t_on <= t < t_off`` and moves with a constant horizontal velocity (a person crossing
a path at 1 m/s); times are seconds, positions metres, map frame.

* :class:`LiveLidar` is the scene's :class:`~foci_ros.tools.lidar_sim.LidarSimulator` with the
  obstacles present at the scan time added by exact ray/box and ray/cylinder intersections: they
  return points and occlude the scene behind them. ``scan`` also labels every point with the
  obstacle it hit (-1: the static scene).
* The true world for judging trajectories: :func:`obstacle_clearance` is the exact signed
  clearance between the robot's body box and the obstacles (both vertical prisms: the z gap and
  the 2D footprint distance or penetration); :func:`true_checker` is a
  :class:`~foci_ros.check.ClearanceChecker` over the static scene plus the obstacles as
  surface-tiling Gaussians (:func:`obstacle_gaussians`, whose 2-sigma envelope covers every face
  and bulges at most ~1 cm past it), i.e. the project's independent check against
  "scene + true obstacles".

Open3D is needed only by :class:`LiveLidar` (through the mesh ray caster).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..robot import RobotModel
from ..splat import GaussianScene, flat_surface_rotation
from .lidar_sim import LidarSimulator

__all__ = ["Obstacle", "box", "person", "LiveLidar", "obstacle_clearance", "obstacle_gaussians",
           "true_checker", "with_obstacles", "point_on_path", "LIDAR_HEIGHT"]

#: LiDAR mount above the base (as the localization benchmark), metres
LIDAR_HEIGHT = 0.2


@dataclass(frozen=True)
class Obstacle:
    """One obstacle (see the module doc).

    Attributes:
        kind: "box" or "cylinder".
        xy: (x, y) footprint centre at time ``t_ref``, metres, map frame.
        size: box: (length along its yawed x, width, height); cylinder: (radius, radius, height).
        yaw: box yaw, radians.
        velocity: (vx, vy) m/s.
        t_on, t_off: present for t_on <= t < t_off, seconds.
        base_z: bottom, map z, metres.
        t_ref: time at which the centre is ``xy`` (default: t_on, or 0 if t_on is -inf).
    """

    kind: str
    xy: tuple[float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0
    velocity: tuple[float, float] = (0.0, 0.0)
    t_on: float = -math.inf
    t_off: float = math.inf
    base_z: float = 0.0
    t_ref: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("box", "cylinder"):
            raise ValueError(f"obstacle kind must be 'box' or 'cylinder', got {self.kind!r}")
        if min(self.size) <= 0:
            raise ValueError(f"obstacle size must be positive, got {self.size}")

    @property
    def radius(self) -> float:
        """Cylinder radius, metres."""
        return float(self.size[0])

    @property
    def height(self) -> float:
        return float(self.size[2])

    def present(self, t: float) -> bool:
        """Whether it exists at time t (seconds)."""
        return self.t_on <= t < self.t_off

    def centre_xy(self, t: float) -> np.ndarray:
        """(2,) footprint centre at time t, metres, map frame."""
        t0 = self.t_ref if self.t_ref is not None else (self.t_on if math.isfinite(self.t_on) else 0.0)
        return np.asarray(self.xy, dtype=np.float64) + np.asarray(self.velocity, dtype=np.float64) * (t - t0)

    # -- ray casting
    def ray_distance(self, origin: np.ndarray, dirs: np.ndarray, t: float) -> np.ndarray:
        """Distance along unit rays from ``origin`` (3,) to this obstacle at time t: (R,) float64,
        inf where a ray misses (0 where the origin is inside)."""
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        c = self.centre_xy(t)
        z0, z1 = self.base_z, self.base_z + self.height
        if self.kind == "box":
            cy, sy = math.cos(self.yaw), math.sin(self.yaw)
            rel = o[:2] - c
            ol = np.array([cy * rel[0] + sy * rel[1], -sy * rel[0] + cy * rel[1], o[2] - 0.5 * (z0 + z1)])
            dl = np.stack([cy * d[:, 0] + sy * d[:, 1], -sy * d[:, 0] + cy * d[:, 1], d[:, 2]], axis=1)
            half = np.array([0.5 * self.size[0], 0.5 * self.size[1], 0.5 * self.height])
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / np.where(dl == 0.0, 1e-300, dl)
                t1 = (-half - ol) * inv
                t2 = (half - ol) * inv
            tmin = np.minimum(t1, t2).max(axis=1)
            tmax = np.maximum(t1, t2).min(axis=1)
            hit = (tmax >= tmin) & (tmax > 0.0)
            return np.where(hit, np.maximum(tmin, 0.0), np.inf)
        r = self.radius
        out = np.full(len(d), np.inf)
        rel = o[:2] - c
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2.0 * (d[:, 0] * rel[0] + d[:, 1] * rel[1])
        cc = rel @ rel - r * r
        if cc <= 0 and z0 <= o[2] <= z1:
            return np.zeros(len(d))
        disc = b * b - 4.0 * a * cc
        ok = (a > 1e-15) & (disc >= 0)
        sq = np.sqrt(np.where(ok, disc, 0.0))
        ts = np.where(ok, (-b - sq) / np.where(ok, 2.0 * a, 1.0), np.inf)
        zs = o[2] + ts * d[:, 2]
        side = ok & (ts > 0) & (zs >= z0) & (zs <= z1)
        out = np.where(side, ts, out)
        for zc in (z0, z1):
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (zc - o[2]) / d[:, 2]
            xy = rel[None, :] + tc[:, None] * d[:, :2]
            cap = np.isfinite(tc) & (tc > 0) & (np.einsum("ij,ij->i", xy, xy) <= r * r)
            out = np.where(cap & (tc < out), tc, out)
        return out

    # -- the true geometry
    def surface_points(self, t: float, spacing: float = 0.02) -> np.ndarray:
        """Points on every face at about ``spacing`` (the visible and the hidden ones), (K, 3)."""
        means, _, _ = self._tiles(t, spacing)
        return means

    def _tiles(self, t: float, s: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Face tiles: (centres (K, 3), outward normals (K, 3), tile size) at time t."""
        c = self.centre_xy(t)
        z0, h = self.base_z, self.height
        cen, nor = [], []

        def grid(n_u: int, n_v: int) -> tuple[np.ndarray, np.ndarray]:
            uu, vv = np.meshgrid((np.arange(n_u) + 0.5) / n_u, (np.arange(n_v) + 0.5) / n_v, indexing="ij")
            return uu.ravel(), vv.ravel()

        if self.kind == "box":
            cy, sy = math.cos(self.yaw), math.sin(self.yaw)
            ex, ey = np.array([cy, sy, 0.0]), np.array([-sy, cy, 0.0])
            ez = np.array([0.0, 0.0, 1.0])
            L, W = self.size[0], self.size[1]
            ctr = np.array([c[0], c[1], z0 + 0.5 * h])
            faces = [(ex, ey, ez, L, W, h), (-ex, ey, ez, L, W, h), (ey, ex, ez, W, L, h),
                     (-ey, ex, ez, W, L, h), (ez, ex, ey, h, L, W), (-ez, ex, ey, h, L, W)]
            for n, a, b, dn, la, lb in faces:
                na, nb = max(1, round(la / s)), max(1, round(lb / s))
                uu, vv = grid(na, nb)
                p = ctr + 0.5 * dn * n + ((uu - 0.5) * la)[:, None] * a + ((vv - 0.5) * lb)[:, None] * b
                cen.append(p)
                nor.append(np.broadcast_to(n, p.shape))
        else:
            r = self.radius
            na, nz = max(3, round(2 * math.pi * r / s)), max(1, round(h / s))
            uu, vv = grid(na, nz)
            ang = 2 * math.pi * uu
            n = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
            cen.append(np.column_stack([c[0] + r * n[:, 0], c[1] + r * n[:, 1], z0 + vv * h]))
            nor.append(n)
            # caps: a square grid clipped to the disc
            m = max(1, round(2 * r / s))
            uu, vv = grid(m, m)
            x, y = (uu - 0.5) * 2 * r, (vv - 0.5) * 2 * r
            inside = x ** 2 + y ** 2 <= r ** 2
            for zc, nz_ in ((z0 + h, 1.0), (z0, -1.0)):
                p = np.column_stack([c[0] + x[inside], c[1] + y[inside], np.full(int(inside.sum()), zc)])
                cen.append(p)
                nor.append(np.broadcast_to([0.0, 0.0, nz_], p.shape))
        return np.vstack(cen), np.vstack(nor), s

    def clearance(self, poses: np.ndarray, robot: RobotModel, t: float) -> np.ndarray:
        """Exact signed clearance between the robot's body box at ``poses`` (S, 4) [x, y, z, yaw]
        and this obstacle at time t: (S,) float64 metres, negative = penetration depth (the
        smaller of the footprint and the height overlap); +inf when absent."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
        if not self.present(t):
            return np.full(len(poses), np.inf)
        cy, sy = np.cos(poses[:, 3]), np.sin(poses[:, 3])
        off = np.asarray(robot.box_offset, dtype=np.float64)
        half = 0.5 * np.asarray(robot.box_size, dtype=np.float64)
        rc = poses[:, :3] + np.column_stack([cy * off[0] - sy * off[1], sy * off[0] + cy * off[1],
                                             np.full(len(poses), off[2])])
        # height: gap (> 0) or overlap (< 0)
        oz = self.base_z + 0.5 * self.height
        gz = np.abs(rc[:, 2] - oz) - (half[2] + 0.5 * self.height)
        c = self.centre_xy(t)
        if self.kind == "cylinder":
            rel = c[None, :] - rc[:, :2]
            lx = cy * rel[:, 0] + sy * rel[:, 1]
            ly = -sy * rel[:, 0] + cy * rel[:, 1]
            qx, qy = np.abs(lx) - half[0], np.abs(ly) - half[1]
            outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
            dxy = np.where((qx > 0) | (qy > 0), outside, np.maximum(qx, qy)) - self.radius
        else:
            dxy = _rect_rect(rc[:, :2], poses[:, 3], half[:2], c, self.yaw,
                             0.5 * np.array(self.size[:2], dtype=np.float64))
        # apart in both: the corner distance; else the larger (a separation, or the smaller depth)
        return np.where((dxy > 0) & (gz > 0), np.hypot(dxy, gz), np.maximum(dxy, gz))


def _rect_corners(c: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(S, 4, 2) corners of yawed rectangles with centres (S, 2)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    sgn = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64) * half
    x = c[:, None, 0] + cy[:, None] * sgn[None, :, 0] - sy[:, None] * sgn[None, :, 1]
    y = c[:, None, 1] + sy[:, None] * sgn[None, :, 0] + cy[:, None] * sgn[None, :, 1]
    return np.stack([x, y], axis=-1)


def _point_rect(p: np.ndarray, c: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Distance from points (S, K, 2) to yawed rectangles (S,) (0 inside): (S, K)."""
    cy, sy = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    rel = p - c[:, None, :]
    lx = cy * rel[..., 0] + sy * rel[..., 1]
    ly = -sy * rel[..., 0] + cy * rel[..., 1]
    return np.hypot(np.maximum(np.abs(lx) - half[0], 0), np.maximum(np.abs(ly) - half[1], 0))


def _rect_rect(ca: np.ndarray, yawa: np.ndarray, ha: np.ndarray, cb: np.ndarray, yawb: float,
               hb: np.ndarray) -> np.ndarray:
    """Signed distance between yawed rectangles A_s (S of them) and one B: (S,), the separation
    when disjoint (vertex-edge distances, exact for convex polygons), minus the least SAT overlap
    when they intersect."""
    S = len(ca)
    cb_ = np.broadcast_to(np.asarray(cb, dtype=np.float64), (S, 2))
    yb = np.full(S, float(yawb))
    A, B = _rect_corners(ca, yawa, ha), _rect_corners(cb_, yb, hb)
    dist = np.minimum(_point_rect(A, cb_, yb, hb).min(axis=1), _point_rect(B, ca, yawa, ha).min(axis=1))
    # SAT: overlap of the projections on the 4 edge normals
    axes = np.stack([np.stack([np.cos(yawa), np.sin(yawa)], 1), np.stack([-np.sin(yawa), np.cos(yawa)], 1),
                     np.stack([np.cos(yb), np.sin(yb)], 1), np.stack([-np.sin(yb), np.cos(yb)], 1)], axis=1)
    pa = np.einsum("skd,sad->sak", A, axes)
    pb = np.einsum("skd,sad->sak", B, axes)
    overlap = np.minimum(pa.max(2), pb.max(2)) - np.maximum(pa.min(2), pb.min(2))   # (S, 4)
    depth = overlap.min(axis=1)
    return np.where(depth > 0, -depth, dist)


def box(xy, size=(0.4, 0.6, 1.2), yaw: float = 0.0, t_on: float = -math.inf,
        t_off: float = math.inf) -> Obstacle:
    """A static box (default 0.4 x 0.6 x 1.2 m) standing on the floor."""
    return Obstacle("box", (float(xy[0]), float(xy[1])), tuple(float(v) for v in size), float(yaw),
                    t_on=t_on, t_off=t_off)


def person(xy, velocity=(0.0, 0.0), t_on: float = -math.inf, t_off: float = math.inf,
           radius: float = 0.25, height: float = 1.7, t_ref: float | None = None) -> Obstacle:
    """A person-sized cylinder (r 0.25 m, 1.7 m) at ``xy`` at time ``t_ref``, moving at ``velocity``."""
    return Obstacle("cylinder", (float(xy[0]), float(xy[1])), (float(radius), float(radius), float(height)),
                    velocity=(float(velocity[0]), float(velocity[1])), t_on=t_on, t_off=t_off, t_ref=t_ref)


def obstacle_clearance(poses: np.ndarray, robot: RobotModel, obstacles, t: float) -> np.ndarray:
    """Least exact clearance of the robot box at poses (S, 4) over the obstacles present at time t:
    (S,) float64 metres (+inf without any)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    out = np.full(len(poses), np.inf)
    for ob in obstacles:
        out = np.minimum(out, ob.clearance(poses, robot, t))
    return out


def obstacle_gaussians(obstacles, t: float, spacing: float = 0.05) -> GaussianScene:
    """The obstacles present at time t as flat Gaussians tiling their faces (opacity 1).

    One Gaussian per face tile of edge ~``spacing``: centred on the face, tangent std dev
    ``tile / (2 sqrt 2)`` (its 2-sigma disc covers the tile's corners, so the union covers the
    face and reaches ~0.2 tile past its edges), normal std dev 5 mm.
    """
    means, scales, rots = [], [], []
    for ob in obstacles:
        if not ob.present(t):
            continue
        c, n, s = ob._tiles(t, spacing)
        st = s / (2.0 * math.sqrt(2.0))
        means.append(c)
        scales.append(np.tile([st, st, 0.005], (len(c), 1)))
        rots.append(flat_surface_rotation(n))
    if not means:
        return GaussianScene(np.zeros((0, 3)), np.zeros((0, 3)) + 1e-3, np.tile([1.0, 0, 0, 0], (0, 1)),
                             np.zeros(0), name="obstacles")
    m = np.vstack(means)
    return GaussianScene(m, np.vstack(scales), np.vstack(rots), np.ones(len(m)), name="obstacles")


def with_obstacles(scene: GaussianScene, obstacles, t: float, spacing: float = 0.05) -> GaussianScene:
    """The static scene plus :func:`obstacle_gaussians` at time t (one GaussianScene)."""
    g = obstacle_gaussians(obstacles, t, spacing)
    if len(g.means) == 0:
        return scene
    return GaussianScene(np.vstack([scene.means, g.means]), np.vstack([scene.scales, g.scales]),
                         np.vstack([scene.rotations, g.rotations]),
                         np.concatenate([scene.opacities, g.opacities]), name=f"{scene.name}+obstacles")


def true_checker(scene: GaussianScene, robot: RobotModel, obstacles, t: float, **checker_kwargs):
    """A :class:`~foci_ros.check.ClearanceChecker` of the true world at time t: the static scene
    plus the obstacles present (keywords go to the checker: sigma_extent, min_opacity, ...)."""
    from ..check import ClearanceChecker

    return ClearanceChecker(with_obstacles(scene, obstacles, t), robot, **checker_kwargs)


def point_on_path(path_xy: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """The point at arc length ``s`` (clipped) along a polyline (K, 2), and the unit heading there."""
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    seg = np.diff(p, axis=0)
    ln = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(ln)])
    s = float(np.clip(s, 0.0, cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    f = (s - cum[i]) / max(ln[i], 1e-12)
    return p[i] + f * seg[i], seg[i] / max(ln[i], 1e-12)


class LiveLidar(LidarSimulator):
    """The scene's ray-casting LiDAR plus the obstacles present at the scan time.

    Args:
        mesh_vertices, mesh_triangles: the static scene's mesh (see LidarSimulator).
        obstacles: the :class:`Obstacle` list (it may be replaced between scans: ``self.obstacles``).
    """

    def __init__(self, mesh_vertices: np.ndarray, mesh_triangles: np.ndarray, obstacles=()) -> None:
        super().__init__(mesh_vertices, mesh_triangles)
        self.obstacles = list(obstacles)
        self.time = 0.0
        self._labels = np.zeros(0, np.int64)

    def cast(self, T_map_lidar: np.ndarray, directions_lidar: np.ndarray) -> np.ndarray:
        """As LidarSimulator.cast, with the obstacles present at ``self.time`` (the nearest hit wins;
        the ray's label, -1 or the obstacle index, is kept for :meth:`scan`)."""
        t = super().cast(T_map_lidar, directions_lidar)
        labels = np.full(len(t), -1, np.int64)
        T = np.asarray(T_map_lidar, dtype=np.float64)
        d_map = directions_lidar @ T[:3, :3].T
        for k, ob in enumerate(self.obstacles):
            if not ob.present(self.time):
                continue
            tk = ob.ray_distance(T[:3, 3], d_map, self.time)
            closer = tk < t
            t = np.where(closer, tk, t)
            labels[closer] = k
        self._labels = labels
        return t

    def scan(self, T_map_lidar: np.ndarray, t: float = 0.0, *, return_labels: bool = False, **kwargs):
        """One sweep at time ``t`` (seconds); keywords as LidarSimulator.scan.

        Returns:
            (N, 3) float64 points, lidar frame; with ``return_labels`` also (N,) int64: the
            obstacle index each point hit, -1 for the static scene.
        """
        self.time = float(t)
        pts, rays = super().scan(T_map_lidar, return_rays=True, **kwargs)
        if return_labels:
            return pts, self._labels[rays]
        return pts

    def scan_map(self, pose: np.ndarray, t: float = 0.0, *, lidar_height: float = LIDAR_HEIGHT,
                 **kwargs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A sweep from a base pose (4,) [x, y, z, yaw] with the LiDAR ``lidar_height`` above it,
        in the map frame: (points (N, 3) float64, sensor origin (3,), labels (N,) int64)."""
        from ..localization import xyzyaw_to_matrix

        T = xyzyaw_to_matrix(np.asarray(pose, dtype=np.float64))
        T[:3, 3] += T[:3, :3] @ np.array([0.0, 0.0, lidar_height])
        pts, lab = self.scan(T, t, return_labels=True, **kwargs)
        return pts @ T[:3, :3].T + T[:3, 3], T[:3, 3].copy(), lab
