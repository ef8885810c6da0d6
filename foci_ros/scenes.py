"""Built-in synthetic Gaussian-splat scenes (deterministic from a seed).

Every solid surface (floor, walls, pillars, clutter boxes) is covered by
*flat* Gaussians the way a trained 3D Gaussian Splat covers it: the surface
is sampled on a jittered grid of spacing ``s`` (tuned per scene to hit a
target Gaussian count); each Gaussian has tangent standard deviations
``U(0.25, 0.35) * s``, a normal standard deviation ``U(0.003, 0.005)`` m
along the surface normal (its smallest axis), a random in-plane rotation and
opacity ``U(0.6, 1.0)``. About 1% extra low-opacity (``U(0.02, 0.09)``)
"floater" Gaussians hang in the air (a planner removes them with
``min_opacity = 0.1``).

Each surface Gaussian's 2-sigma ellipsoid lies inside the solid it
belongs to: centres are kept at least 2 tangent sigmas (along the edge
normal) inside every edge of their face and are sunk ``2 * sigma_n`` below
the surface. So the true surfaces (the triangle mesh) bound the 2-sigma
envelope of the splat, and clearances measured on the mesh hold for the
Gaussians too.

Frame: map frame, metres, z up, floor top at ``z = 0``, walls 2.0 m high.
Poses are ``(x, y, z, yaw)`` with ``z = PLANNING_HEIGHT`` (ANYmal base
height; body box 1.0 m long x 0.5 m wide).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from .ply import save_ply
from .splat import GaussianScene, flat_surface_rotation

__all__ = [
    "BuiltinScene",
    "NAMES",
    "PLANNING_HEIGHT",
    "TARGET_COUNTS",
    "WALL_HEIGHT",
    "WALL_THICKNESS",
    "DOOR_WIDTH",
    "build",
    "extra_queries",
    "write",
]

NAMES: tuple[str, ...] = ("corridor", "pillars", "hall")
#: ANYmal base height above the floor (z = 0), metres.
PLANNING_HEIGHT: float = 0.55
#: Target Gaussian counts per scene (surface Gaussians + ~1% floaters).
TARGET_COUNTS: dict[str, int] = {"corridor": 24_000, "pillars": 49_000, "hall": 243_000}
WALL_HEIGHT: float = 2.0
WALL_THICKNESS: float = 0.2
#: Width of the corridor's doorway (free band between the jambs), metres.
DOOR_WIDTH: float = 0.8

_TANGENT_SIGMA = (0.25, 0.35)  # times the grid spacing
_NORMAL_SIGMA = (0.003, 0.005)  # metres
_OPACITY = (0.6, 1.0)
_FLOATER_FRACTION = 0.01
_FLOATER_OPACITY = (0.02, 0.09)
_FLOATER_SIGMA = (0.02, 0.08)
_EDGE_EPS = 2e-4  # metres of extra margin inside every edge / below every surface
_CYL_SEGMENTS = 24


@dataclass(eq=False)
class BuiltinScene:
    """A synthetic scene with its planning query and ground-truth surfaces.

    Attributes:
        scene: the Gaussians (map frame, metres).
        start: ``(4,)`` float64 ``x, y, z, yaw`` (metres, rad), map frame.
        goal: ``(4,)`` float64, same convention.
        mesh_vertices: ``(V, 3)`` float64, metres: the true surfaces as a
            triangle mesh (for simulated LiDAR); triangles wind
            counter-clockwise seen from outside the solid.
        mesh_triangles: ``(T, 3)`` int32 vertex indices.
        description: human-readable summary.
    """

    scene: GaussianScene
    start: np.ndarray
    goal: np.ndarray
    mesh_vertices: np.ndarray
    mesh_triangles: np.ndarray
    description: str


# ---------------------------------------------------------------------------
# Surface primitives
# ---------------------------------------------------------------------------


@dataclass
class _Samples:
    """Flat-Gaussian samples of one primitive (all float64)."""

    centres: np.ndarray  # (k, 3)
    normals: np.ndarray  # (k, 3) outward unit normals
    tangents: np.ndarray  # (k, 3) in-plane reference direction u
    angles: np.ndarray  # (k,) in-plane rotation of the Gaussian's x axis from u
    sigmas: np.ndarray  # (k, 3) tangent1, tangent2, normal


def _draw_sigmas(rng: np.random.Generator, k: int, s: float) -> tuple[np.ndarray, ...]:
    s1 = rng.uniform(*_TANGENT_SIGMA, size=k) * s
    s2 = rng.uniform(*_TANGENT_SIGMA, size=k) * s
    sn = rng.uniform(*_NORMAL_SIGMA, size=k)
    th = rng.uniform(0.0, math.pi, size=k)
    return s1, s2, sn, th


def _extents(s1: np.ndarray, s2: np.ndarray, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2-sigma half extents of an in-plane ellipse along the plane's u and v axes."""
    c, si = np.cos(th), np.sin(th)
    hu = 2.0 * np.sqrt((s1 * c) ** 2 + (s2 * si) ** 2)
    hv = 2.0 * np.sqrt((s1 * si) ** 2 + (s2 * c) ** 2)
    return hu, hv


def _fit(half: float, h: np.ndarray) -> np.ndarray:
    """Shrink factor so that a half extent ``h`` (+ margin) fits in ``half``."""
    room = max(half - 2 * _EDGE_EPS, 1e-6)
    return np.minimum(1.0, room / np.maximum(h, 1e-12))


@dataclass
class _Rect:
    """Planar rectangle ``origin + a*u_hat*[0,1] + b*v_hat*[0,1]`` with outward normal."""

    origin: np.ndarray  # (3,)
    u: np.ndarray  # (3,) edge vector, length a
    v: np.ndarray  # (3,) edge vector, length b, perpendicular to u
    normal: np.ndarray  # (3,) outward unit normal, perpendicular to u and v

    def _grid(self, s: float) -> tuple[int, int, float, float]:
        a, b = float(np.linalg.norm(self.u)), float(np.linalg.norm(self.v))
        return max(1, round(a / s)), max(1, round(b / s)), a, b

    def count(self, s: float) -> int:
        nu, nv, _, _ = self._grid(s)
        return nu * nv

    def area(self) -> float:
        return float(np.linalg.norm(self.u) * np.linalg.norm(self.v))

    def sample(self, s: float, rng: np.random.Generator) -> _Samples:
        nu, nv, a, b = self._grid(s)
        k = nu * nv
        iu, iv = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
        du, dv = a / nu, b / nv
        pu = (iu.ravel() + 0.5 + rng.uniform(-0.25, 0.25, k)) * du
        pv = (iv.ravel() + 0.5 + rng.uniform(-0.25, 0.25, k)) * dv
        s1, s2, sn, th = _draw_sigmas(rng, k, s)
        hu, hv = _extents(s1, s2, th)
        f = np.minimum(_fit(a / 2, hu), _fit(b / 2, hv))
        s1, s2, hu, hv = s1 * f, s2 * f, hu * f, hv * f
        pu = np.clip(pu, hu + _EDGE_EPS, a - hu - _EDGE_EPS)
        pv = np.clip(pv, hv + _EDGE_EPS, b - hv - _EDGE_EPS)
        uh, vh = self.u / a, self.v / b
        n = np.asarray(self.normal, dtype=np.float64)
        depth = 2.0 * sn + _EDGE_EPS
        centres = (self.origin[None, :] + pu[:, None] * uh + pv[:, None] * vh
                   - depth[:, None] * n)
        # Local frame (u_hat, n x u_hat, n): the extents above were computed
        # along u_hat and v_hat = +-(n x u_hat), which is sign-independent.
        return _Samples(centres, np.tile(n, (k, 1)), np.tile(uh, (k, 1)), th,
                        np.stack([s1, s2, sn], axis=1))

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        o, u, v = self.origin, self.u, self.v
        verts = np.array([o, o + u, o + u + v, o + v], dtype=np.float64)
        if np.dot(np.cross(u, v), self.normal) >= 0:
            tris = np.array([[0, 1, 2], [0, 2, 3]])
        else:
            tris = np.array([[0, 2, 1], [0, 3, 2]])
        return verts, tris


@dataclass
class _Pillar:
    """Vertical cylinder standing on the floor (side surface + top disk)."""

    cx: float
    cy: float
    r: float
    height: float = WALL_HEIGHT

    def _side_grid(self, s: float) -> tuple[int, int]:
        return max(6, round(2 * math.pi * self.r / s)), max(1, round(self.height / s))

    def _disk_cells(self, s: float) -> tuple[np.ndarray, float]:
        m = max(1, round(2 * self.r / s))
        d = 2 * self.r / m
        g = (np.arange(m) + 0.5) * d - self.r
        gx, gy = np.meshgrid(g, g, indexing="ij")
        inside = gx ** 2 + gy ** 2 <= self.r ** 2
        if not inside.any():  # tiny disk: one Gaussian at the centre
            return np.zeros((1, 2)), d
        return np.stack([gx[inside], gy[inside]], axis=1), d

    def count(self, s: float) -> int:
        nphi, nz = self._side_grid(s)
        return nphi * nz + len(self._disk_cells(s)[0])

    def area(self) -> float:
        return 2 * math.pi * self.r * self.height + math.pi * self.r ** 2

    def sample(self, s: float, rng: np.random.Generator) -> _Samples:
        # --- side: local axes u = +z (vertical), v = n x z (circumferential)
        nphi, nz = self._side_grid(s)
        k = nphi * nz
        ip, iz = np.meshgrid(np.arange(nphi), np.arange(nz), indexing="ij")
        phi = (ip.ravel() + 0.5 + rng.uniform(-0.25, 0.25, k)) * (2 * math.pi / nphi)
        dz = self.height / nz
        z = (iz.ravel() + 0.5 + rng.uniform(-0.25, 0.25, k)) * dz
        s1, s2, sn, th = _draw_sigmas(rng, k, s)
        hz, _ = _extents(s1, s2, th)
        f = _fit(self.height / 2, hz)
        # keep the tangent-plane sag (h^2 / 2r) small against the radius
        hmax = 2.0 * np.maximum(s1, s2) * f
        f = f * np.minimum(1.0, 0.5 * self.r / np.maximum(hmax, 1e-12))
        s1, s2, hz = s1 * f, s2 * f, hz * f
        hmax = 2.0 * np.maximum(s1, s2)
        z = np.clip(z, hz + _EDGE_EPS, self.height - hz - _EDGE_EPS)
        n = np.stack([np.cos(phi), np.sin(phi), np.zeros(k)], axis=1)
        # sink the centre so the flat 2-sigma ellipse stays inside the cylinder
        # (the box |normal| <= 2 sn, |tangent| <= hmax contains the ellipsoid;
        # its far corners sag hmax^2 / (r + sqrt(r^2 - hmax^2)) off the tangent plane)
        sag = hmax ** 2 / (self.r + np.sqrt(self.r ** 2 - hmax ** 2))
        inset = 2.0 * sn + _EDGE_EPS + sag
        rad = self.r - inset
        centres = np.stack([self.cx + rad * n[:, 0], self.cy + rad * n[:, 1], z], axis=1)
        side = _Samples(centres, n, np.tile([0.0, 0.0, 1.0], (k, 1)), th,
                        np.stack([s1, s2, sn], axis=1))
        # --- top disk
        cells, d = self._disk_cells(s)
        m = len(cells)
        xy = cells + rng.uniform(-0.25, 0.25, (m, 2)) * d
        t1, t2, tn, tth = _draw_sigmas(rng, m, s)
        hm = 2.0 * np.maximum(t1, t2)
        f = _fit(self.r, hm)
        t1, t2, hm = t1 * f, t2 * f, hm * f
        rho = np.linalg.norm(xy, axis=1)
        lim = np.maximum(self.r - hm - _EDGE_EPS, 0.0)
        scale = np.where(rho > lim, lim / np.maximum(rho, 1e-12), 1.0)
        xy = xy * scale[:, None]
        top_z = self.height - 2.0 * tn - _EDGE_EPS
        tc = np.stack([self.cx + xy[:, 0], self.cy + xy[:, 1], top_z], axis=1)
        top = _Samples(tc, np.tile([0.0, 0.0, 1.0], (m, 1)), np.tile([1.0, 0.0, 0.0], (m, 1)),
                       tth, np.stack([t1, t2, tn], axis=1))
        return _concat_samples([side, top])

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        m = _CYL_SEGMENTS
        a = np.arange(m) * (2 * math.pi / m)
        ring = np.stack([self.cx + self.r * np.cos(a), self.cy + self.r * np.sin(a)], axis=1)
        bottom = np.column_stack([ring, np.zeros(m)])
        top = np.column_stack([ring, np.full(m, self.height)])
        centre = np.array([[self.cx, self.cy, self.height]])
        verts = np.vstack([bottom, top, centre])
        i = np.arange(m)
        j = (i + 1) % m
        side = np.concatenate([np.stack([i, j, m + j], 1), np.stack([i, m + j, m + i], 1)])
        cap = np.stack([np.full(m, 2 * m), m + i, m + j], 1)
        return verts, np.vstack([side, cap])


def _box_faces(lo: Iterable[float], hi: Iterable[float],
               faces: str = "+x -x +y -y +z") -> list[_Rect]:
    """Rectangles of an axis-aligned box's faces (named ``+x -x +y -y +z -z``)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    d = hi - lo
    ex, ey, ez = np.eye(3)
    out: list[_Rect] = []
    for f in faces.split():
        sign, ax = f[0], "xyz".index(f[1])
        n = np.eye(3)[ax] * (1.0 if sign == "+" else -1.0)
        o = lo.copy()
        if sign == "+":
            o[ax] = hi[ax]
        if ax == 0:
            u, v = ey * d[1], ez * d[2]
        elif ax == 1:
            u, v = ex * d[0], ez * d[2]
        else:
            u, v = ex * d[0], ey * d[1]
        out.append(_Rect(o, u, v, n))
    return out


def _concat_samples(parts: list[_Samples]) -> _Samples:
    return _Samples(*(np.concatenate([getattr(p, f) for p in parts])
                      for f in ("centres", "normals", "tangents", "angles", "sigmas")))


# ---------------------------------------------------------------------------
# Scene assembly
# ---------------------------------------------------------------------------


@dataclass
class _Layout:
    """Geometry of a scene before sampling."""

    interior_lo: np.ndarray  # (2,) x, y of the room interior
    interior_hi: np.ndarray  # (2,)
    prims: list  # _Rect | _Pillar
    start: np.ndarray
    goal: np.ndarray
    description: str


def _room_walls(lo: np.ndarray, hi: np.ndarray, t: float = WALL_THICKNESS,
                h: float = WALL_HEIGHT) -> list[_Rect]:
    """Floor + four perimeter walls (both sides, top, exposed ends) around an interior."""
    (x0, y0), (x1, y1) = lo, hi
    rects = [_Rect(np.array([x0, y0, 0.0]), np.array([x1 - x0, 0, 0.0]),
                   np.array([0, y1 - y0, 0.0]), np.array([0, 0, 1.0]))]
    # long walls (along x) span the outer corners; short ones fit between them
    rects += _box_faces([x0 - t, y0 - t, 0], [x1 + t, y0, h], "+x -x +y -y +z")
    rects += _box_faces([x0 - t, y1, 0], [x1 + t, y1 + t, h], "+x -x +y -y +z")
    rects += _box_faces([x0 - t, y0, 0], [x0, y1, h], "+x -x +z")
    rects += _box_faces([x1, y0, 0], [x1 + t, y1, h], "+x -x +z")
    return rects


def _pose(x: float, y: float, yaw: float) -> np.ndarray:
    return np.array([x, y, PLANNING_HEIGHT, yaw], dtype=np.float64)


# Fixed extra queries (start, goal) as (x, y, yaw); the layouts keep them free.
_QUERIES: dict[str, list[tuple[tuple[float, float, float], tuple[float, float, float]]]] = {
    "corridor": [
        ((-2.5, -1.5, 0.0), (2.5, 1.5, math.pi)),
        ((-1.5, 1.5, math.pi / 2), (1.5, -1.5, -math.pi / 2)),
        ((-3.0, 0.0, 0.0), (3.0, 0.0, 0.0)),
    ],
    "pillars": [
        ((-8.5, -4.0, 0.0), (8.5, 4.0, 0.0)),
        ((-8.5, 4.0, 0.0), (8.5, -4.0, math.pi)),
        ((-2.25, -4.5, math.pi / 2), (2.25, 4.5, math.pi / 2)),
        ((8.5, 0.0, math.pi), (-8.5, 0.0, math.pi)),
        ((-6.5, 2.5, -math.pi / 2), (6.5, -2.5, math.pi / 2)),
        ((-2.25, 0.0, math.pi / 2), (6.75, 0.0, 0.0)),
    ],
    "hall": [
        ((-18.0, 10.5, 0.0), (18.0, -10.5, math.pi)),
        ((0.0, -10.5, math.pi / 2), (2.0, 10.5, math.pi / 2)),
        ((-18.0, 0.0, 0.0), (18.0, 0.0, 0.0)),
    ],
}
_MAIN: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "corridor": ((-1.5, 0.0, math.pi / 2), (1.5, 0.0, math.pi / 2)),
    "pillars": ((-8.5, 0.0, 0.0), (8.5, 0.0, 0.0)),
    "hall": ((-18.0, -10.5, 0.0), (18.0, 10.5, math.pi)),
}


def _reserved_xy(name: str) -> np.ndarray:
    pts = [p[:2] for p in _MAIN[name]]
    for a, b in _QUERIES[name]:
        pts += [a[:2], b[:2]]
    return np.array(pts, dtype=np.float64)


def _layout_corridor(rng: np.random.Generator) -> _Layout:
    lo, hi = np.array([-4.0, -2.5]), np.array([4.0, 2.5])
    t, h, w = WALL_THICKNESS, WALL_HEIGHT, DOOR_WIDTH
    prims: list = _room_walls(lo, hi)
    # cross wall at x in [-t/2, t/2] spanning the room, one doorway |y| < w/2
    prims += _box_faces([-t / 2, lo[1], 0], [t / 2, -w / 2, h], "+x -x +y +z")
    prims += _box_faces([-t / 2, w / 2, 0], [t / 2, hi[1], h], "+x -x -y +z")
    (sx, sy, syaw), (gx, gy, gyaw) = _MAIN["corridor"]
    desc = (f"corridor: 8 x 5 m room closed by {h:g} m walls, split at x = 0 by a "
            f"{t:g} m cross wall with one {w:g} m doorway (|y| < {w / 2:g}); start/goal "
            "1.5 m either side of the doorway with yaw parallel to the wall (must turn ~90 deg)")
    return _Layout(lo, hi, prims, _pose(sx, sy, syaw), _pose(gx, gy, gyaw), desc)


def _layout_pillars(rng: np.random.Generator) -> _Layout:
    lo, hi = np.array([-10.0, -6.0]), np.array([10.0, 6.0])
    prims: list = _room_walls(lo, hi)
    reserved = _reserved_xy("pillars")
    gap, wall_gap, pose_clear = 1.6, 1.2, 1.0
    pillars: list[tuple[float, float, float]] = []

    def ok(x: float, y: float, r: float) -> bool:
        if (x - r - lo[0] < wall_gap or hi[0] - x - r < wall_gap
                or y - r - lo[1] < wall_gap or hi[1] - y - r < wall_gap):
            return False
        if np.any(np.hypot(reserved[:, 0] - x, reserved[:, 1] - y) - r < pose_clear):
            return False
        return all(math.hypot(px - x, py - y) - pr - r >= gap for px, py, pr in pillars)

    # pillars on the start-goal line (y = 0) so the straight path is blocked
    for x0 in (-4.5, 0.0, 4.5):
        x = x0 + rng.uniform(-0.3, 0.3)
        y = rng.uniform(-0.1, 0.1)
        r = rng.uniform(0.25, 0.35)
        pillars.append((x, y, r))
    target = 26
    for _ in range(20_000):
        if len(pillars) >= target:
            break
        r = float(rng.uniform(0.2, 0.35))
        x = float(rng.uniform(lo[0] + r + wall_gap, hi[0] - r - wall_gap))
        y = float(rng.uniform(lo[1] + r + wall_gap, hi[1] - r - wall_gap))
        if ok(x, y, r):
            pillars.append((x, y, r))
    prims += [_Pillar(x, y, r) for x, y, r in pillars]
    (sx, sy, syaw), (gx, gy, gyaw) = _MAIN["pillars"]
    desc = (f"pillars: 20 x 12 m hall with {len(pillars)} cylindrical pillars (r 0.2-0.35 m, "
            f">= {gap:g} m between pillar surfaces, >= {wall_gap:g} m to the walls); the "
            "straight start-goal line is blocked by pillars")
    return _Layout(lo, hi, prims, _pose(sx, sy, syaw), _pose(gx, gy, gyaw), desc)


def _layout_hall(rng: np.random.Generator) -> _Layout:
    lo, hi = np.array([-20.0, -12.5]), np.array([20.0, 12.5])
    prims: list = _room_walls(lo, hi)
    reserved = _reserved_xy("hall")
    gap, pose_clear = 1.5, 1.7
    # obstacle footprints for spacing tests: ("c", x, y, r) or ("b", x0, y0, x1, y1)
    foot: list[tuple] = []

    def dist(a: tuple, b: tuple) -> float:
        def box(f: tuple) -> tuple[float, float, float, float, float]:
            if f[0] == "c":
                return f[1], f[2], f[1], f[2], f[3]
            return f[1], f[2], f[3], f[4], 0.0
        ax0, ay0, ax1, ay1, ar = box(a)
        bx0, by0, bx1, by1, br = box(b)
        dx = max(0.0, bx0 - ax1, ax0 - bx1)
        dy = max(0.0, by0 - ay1, ay0 - by1)
        return math.hypot(dx, dy) - ar - br

    def ok(f: tuple) -> bool:
        if f[0] == "c":
            x0, y0, x1, y1 = f[1] - f[3], f[2] - f[3], f[1] + f[3], f[2] + f[3]
        else:
            x0, y0, x1, y1 = f[1:]
        if min(x0 - lo[0], hi[0] - x1, y0 - lo[1], hi[1] - y1) < gap:
            return False
        for px, py in reserved:
            if dist(f, ("c", px, py, 0.0)) < pose_clear:
                return False
        return all(dist(f, g) >= gap for g in foot)

    # structural pillars on a regular grid
    for x in (-10.0, 0.0, 10.0):
        for y in (-4.0, 4.0):
            f = ("c", x, y, 0.35)
            if ok(f):
                foot.append(f)
                prims.append(_Pillar(x, y, 0.35))
    # a row of two long shelves (2 m tall)
    sx0 = -15.0 + rng.uniform(0.0, 2.0)
    for yc in (6.5, 9.0):
        f = ("b", sx0, yc - 0.4, sx0 + 9.0, yc + 0.4)
        if ok(f):
            foot.append(f)
            prims += _box_faces([f[1], f[2], 0.0], [f[3], f[4], WALL_HEIGHT])
    # machines: boxes of various sizes
    n_machines, target = 0, 18
    for _ in range(5000):
        if n_machines >= target:
            break
        lx, ly = rng.uniform(1.0, 4.0), rng.uniform(1.0, 3.0)
        if rng.uniform() < 0.5:
            lx, ly = ly, lx
        hgt = rng.uniform(0.6, 2.0)
        x = rng.uniform(lo[0] + gap + lx / 2, hi[0] - gap - lx / 2)
        y = rng.uniform(lo[1] + gap + ly / 2, hi[1] - gap - ly / 2)
        f = ("b", x - lx / 2, y - ly / 2, x + lx / 2, y + ly / 2)
        if ok(f):
            foot.append(f)
            prims += _box_faces([f[1], f[2], 0.0], [f[3], f[4], hgt])
            n_machines += 1
    (sx, sy, syaw), (gx, gy, gyaw) = _MAIN["hall"]
    desc = (f"hall: 40 x 25 m machine hall with 6 pillars, a row of 2 shelves and "
            f"{n_machines} machine boxes (>= {gap:g} m apart); start/goal in opposite corners")
    return _Layout(lo, hi, prims, _pose(sx, sy, syaw), _pose(gx, gy, gyaw), desc)


_LAYOUTS = {"corridor": _layout_corridor, "pillars": _layout_pillars, "hall": _layout_hall}


def _tune_spacing(prims: list, target_surface: int) -> float:
    """Grid spacing s (metres) whose surface Gaussian count is closest to the target."""
    area = sum(p.area() for p in prims)
    lo, hi = math.sqrt(area / target_surface) * 0.5, math.sqrt(area / target_surface) * 2.0
    best, best_err = hi, float("inf")
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        c = sum(p.count(mid) for p in prims)
        err = abs(c - target_surface)
        if err < best_err:
            best, best_err = mid, err
        if c > target_surface:
            lo = mid
        else:
            hi = mid
    return best


def _floaters(rng: np.random.Generator, k: int, lo: np.ndarray,
              hi: np.ndarray) -> tuple[np.ndarray, ...]:
    means = np.column_stack([rng.uniform(lo[0], hi[0], k), rng.uniform(lo[1], hi[1], k),
                             rng.uniform(0.1, WALL_HEIGHT + 0.2, k)])
    scales = rng.uniform(*_FLOATER_SIGMA, size=(k, 3))
    q = rng.normal(size=(k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    opac = rng.uniform(*_FLOATER_OPACITY, size=k)
    return means, scales, q, opac


def build(name: str, seed: int = 0) -> BuiltinScene:
    """Build a built-in scene.

    Args:
        name: one of :data:`NAMES` (``"corridor"``, ``"pillars"``, ``"hall"``).
        seed: RNG seed; the result is a deterministic function of (name, seed).

    Returns:
        BuiltinScene with the Gaussians, start/goal poses ``(4,)``
        (x, y, z = PLANNING_HEIGHT, yaw) and the ground-truth triangle mesh.

    Raises:
        ValueError: for an unknown name.
    """
    if name not in _LAYOUTS:
        raise ValueError(f"unknown scene {name!r}; choose one of {NAMES}")
    rng = np.random.default_rng(seed)
    lay = _LAYOUTS[name](rng)
    target = TARGET_COUNTS[name]
    s = _tune_spacing(lay.prims, round(target / (1.0 + _FLOATER_FRACTION)))
    smp = _concat_samples([p.sample(s, rng) for p in lay.prims])
    k = len(smp.centres)
    quats = flat_surface_rotation(smp.normals, smp.angles, smp.tangents)
    opac = rng.uniform(*_OPACITY, size=k)
    fm, fs, fq, fo = _floaters(rng, round(_FLOATER_FRACTION * k), lay.interior_lo,
                               lay.interior_hi)
    scene = GaussianScene(
        means=np.vstack([smp.centres, fm]),
        scales=np.vstack([smp.sigmas, fs]),
        rotations=np.vstack([quats, fq]),
        opacities=np.concatenate([opac, fo]),
        name=name,
    )
    verts, tris, off = [], [], 0
    for p in lay.prims:
        v, t = p.mesh()
        verts.append(v)
        tris.append(t + off)
        off += len(v)
    desc = f"{lay.description}; grid spacing {s:.4f} m, {len(scene)} Gaussians (seed {seed})"
    return BuiltinScene(
        scene=scene,
        start=lay.start.copy(),
        goal=lay.goal.copy(),
        mesh_vertices=np.vstack(verts).astype(np.float64),
        mesh_triangles=np.vstack(tris).astype(np.int32),
        description=desc,
    )


def extra_queries(name: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Additional fixed (start, goal) pairs for a scene, all in free space.

    The layouts keep these poses clear for every seed (pillars: >= 1.0 m from
    every pillar surface and >= 0.9 m from the walls; hall: >= 1.7 m from
    every obstacle).

    Args:
        name: one of :data:`NAMES`.

    Returns:
        List of ``(start (4,), goal (4,))`` float64 poses ``x, y, z, yaw``
        (metres, rad), map frame, ``z = PLANNING_HEIGHT``.
    """
    if name not in _QUERIES:
        raise ValueError(f"unknown scene {name!r}; choose one of {NAMES}")
    return [(_pose(*a), _pose(*b)) for a, b in _QUERIES[name]]


def write(name: str, path: str | os.PathLike[str], seed: int = 0) -> BuiltinScene:
    """Build a scene and save its Gaussians as an INRIA-layout PLY (binary LE).

    Args:
        name: one of :data:`NAMES`.
        path: output PLY file.
        seed: RNG seed.

    Returns:
        The BuiltinScene that was written.
    """
    b = build(name, seed)
    save_ply(b.scene, path)
    return b
