"""The FOCI collision measures: the overlap integral of robot and environment Gaussians (the
paper's) and its peak-normalised, opacity-weighted variant.

For spline points ``x_k = (p_k, psi_k)``, robot Gaussians ``j`` (base-frame mean ``b_j`` and
covariance ``C_j``) and environment Gaussians ``i``::

    cost = sum_k sum_j sum_i N(mu_j(x_k); mu_i, Sigma_i + Sigma_j(psi_k))
    mu_j(x)        = p + R(psi) b_j
    Sigma_j(psi)   = R(psi) C_j R(psi)^T            (covariances rotate with yaw too)
    N(d; 0, S)     = (2 pi)^(-3/2) det(S)^(-1/2) exp(-d^T S^-1 d / 2)

``measure = "peak"`` replaces each term by ``w_i c_j exp(-d^T S^-1 d / 2)`` with ``w_i = 1`` (every
kept Gaussian is a wall, as the clearance check judges it) or, for ``peak_opacity``, the
environment Gaussian's opacity ``w_i = o_i`` (what rendering sees), and the robot Gaussian's own
peak density
``c_j = (2 pi)^(-3/2) det(C_j)^(-1/2)`` (a yaw-invariant constant): for a small environment
Gaussian it equals ``o_i`` times the integral term, but it does not fade as ``det(Sigma_i)`` grows,
so a large flat Gaussian that the clearance check calls a wall costs as much as a small one.
Its gradient is the integral's without the ``-tr(S^-1 dS)/2`` term (no determinant).

The gradient with respect to every spline point (x, y, z, psi) is analytic:
``dN/dp = -N S^-1 d`` and
``dN/dpsi = N (-tr(S^-1 dS)/2 - (S^-1 d).dmu + (S^-1 d)^T dS (S^-1 d)/2)`` with
``dmu = R'(psi) b_j`` and ``dS = R' C_j R^T + R C_j R'^T``.

Culling (``tolerance`` > 0): a pair is skipped when a bound proves
``exp(-q/2) < tolerance`` for its Mahalanobis square ``q``. By Cauchy-Schwarz, for every unit
vector e, ``q >= (e.d)^2 / (e^T S e)``; with ``e`` the coordinate axes and
``e^T S e <= Sigma_i,aa + max_j,psi (R C_j R^T)_aa`` this gives an axis-aligned box around each
environment Gaussian outside of which it cannot contribute more than ``tolerance`` times its
peak. Gaussians are registered in every cell of a uniform grid that their box overlaps, so a
query reads one contiguous cell list; large Gaussians simply cover more cells and are never lost.

Both measures are relative to the same peak ``exp(-q/2) = 1``, so one cull grid serves both.

Footprint clearing: :meth:`OverlapField.set_cleared` marks Gaussians (those overlapping the robot
at its start pose) that do not count for the first ``n_near`` spline points.

Layout: :func:`overlap_reference` (plain numpy, the test oracle), :class:`CullGrid` (the
spatial structure, numpy, built once per scene and robot), the Warp kernels, and
:class:`OverlapField` (device arrays + launches; what the optimiser calls).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .robot import RobotModel

NORM_3D = (2.0 * math.pi) ** -1.5
#: collision measures (``collision.measure``) and their kernel codes
MEASURES = {"integral": 0, "peak": 1, "peak_opacity": 1}


# ----------------------------------------------------------------------------- numpy reference
def overlap_reference(points: np.ndarray, robot: RobotModel, means: np.ndarray,
                      covariances: np.ndarray, *, measure: str = "integral",
                      opacities: np.ndarray | None = None, cleared: np.ndarray | None = None,
                      n_near: int = 0) -> tuple[float, np.ndarray]:
    """Brute-force collision cost and per-point value, plain numpy, float64 (the test oracle).

    Args:
        points: (K, 4) spline points [x, y, z, yaw], metres / rad, map frame.
        robot: robot Gaussians in the base frame.
        means: (N, 3) environment means, metres, map frame.
        covariances: (N, 3, 3) environment covariances, m^2.
        measure: ``integral``, ``peak`` or ``peak_opacity`` (see the module doc).
        opacities: (N,) in [0, 1], the weights of ``peak_opacity`` (None = all 1).
        cleared: (N,) bool: Gaussians left out for the first ``n_near`` points (None = none).
        n_near: number of leading points that ignore the cleared Gaussians.
    Returns:
        (total cost, per-point cost (K,)).
    """
    if measure not in MEASURES:
        raise ValueError(f"unknown collision measure '{measure}' (one of {list(MEASURES)})")
    points = np.asarray(points, dtype=np.float64)
    means = np.asarray(means, dtype=np.float64)
    covariances = np.asarray(covariances, dtype=np.float64)
    opac = np.ones(len(means)) if opacities is None else np.asarray(opacities, dtype=np.float64)
    rmeans, rcovs = robot.world_gaussians(points)  # (K, M, 3), (K, M, 3, 3)
    per_point = np.zeros(len(points))
    for k in range(len(points)):
        use = np.ones(len(means), dtype=bool)
        if cleared is not None and k < n_near:
            use = ~np.asarray(cleared, dtype=bool)
        for j in range(robot.n_gaussians):
            s = covariances[use] + rcovs[k, j]  # (N, 3, 3)
            d = rmeans[k, j] - means[use]  # (N, 3)
            q = np.einsum("na,na->n", d, np.linalg.solve(s, d[..., None])[..., 0])
            if measure == "integral":
                w = NORM_3D / np.sqrt(np.linalg.det(s))
            else:
                o = opac[use] if measure == "peak_opacity" else 1.0
                w = o * NORM_3D / math.sqrt(np.linalg.det(robot.covariances[j]))
            per_point[k] += np.sum(w * np.exp(-0.5 * q))
    return float(per_point.sum()), per_point


# ----------------------------------------------------------------------------- culling grid
@dataclass
class CullGrid:
    """Uniform grid of cells, each listing the environment Gaussians whose cut box overlaps it.

    Attributes:
        origin: (3,) float64, metres, map frame: corner of cell (0, 0, 0).
        cell_size: float, metres.
        dims: (3,) int: cells along x, y, z.
        cell_start: (C + 1,) int32: items of cell c are ``items[cell_start[c]:cell_start[c+1]]``.
        items: (E,) int32 indices into the environment Gaussians.
        half_extent: (N, 3) float64 metres: the per-axis cut box of each Gaussian.
        radius2: (N,) float64 m^2: the isotropic cut radius squared.
    """
    origin: np.ndarray
    cell_size: float
    dims: np.ndarray
    cell_start: np.ndarray
    items: np.ndarray
    half_extent: np.ndarray
    radius2: np.ndarray

    @property
    def max_cell_items(self) -> int:
        """Length of the longest cell list."""
        return int(np.max(np.diff(self.cell_start))) if len(self.cell_start) > 1 else 0

    @classmethod
    def brute_force(cls, n: int) -> "CullGrid":
        """A single cell holding every Gaussian and no cut: the exact full sum."""
        big = np.full((n, 3), 1e30)
        return cls(np.full(3, -1e30), 1e31, np.array([1, 1, 1]), np.array([0, n], dtype=np.int32),
                   np.arange(n, dtype=np.int32), big, np.full(n, 1e60))

    @classmethod
    def build(cls, means: np.ndarray, covariances: np.ndarray, robot: RobotModel, tolerance: float,
              *, cell_size: float | None = None, max_items: int = 40_000_000) -> "CullGrid":
        """Build the grid for a scene and robot (once per scene; the cut depends on the robot).

        Args:
            means: (N, 3) metres, map frame.
            covariances: (N, 3, 3) m^2.
            robot: robot model; its largest horizontal variance (over yaw) and its vertical
                variances enter the cut boxes.
            tolerance: relative cut, 0 < tolerance < 1.
            cell_size: metres; default: the median cut-box half extent (clamped so that the
                total number of registrations stays below ``max_items``).
        """
        if not 0.0 < tolerance < 1.0:
            raise ValueError("tolerance must be in (0, 1) for a culled grid")
        means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
        covariances = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
        n = len(means)
        if n == 0:  # nothing above the terrain (e.g. a flat capture): one empty cell, zero cost
            return cls(np.zeros(3), 1.0, np.array([1, 1, 1]), np.zeros(2, dtype=np.int32),
                       np.zeros(0, dtype=np.int32), np.zeros((0, 3)), np.zeros(0))
        two_log = 2.0 * math.log(1.0 / tolerance)
        rc = robot.covariances
        robot_xy = float(np.max(np.linalg.eigvalsh(rc[:, :2, :2])))  # max over yaw of (R C R^T)_xx
        robot_z = float(np.max(rc[:, 2, 2]))
        robot_max = float(np.max(np.linalg.eigvalsh(rc)))
        diag = np.stack([covariances[:, 0, 0], covariances[:, 1, 1], covariances[:, 2, 2]], axis=1)
        half = np.sqrt(two_log * (diag + np.array([robot_xy, robot_xy, robot_z])))
        radius2 = two_log * (np.linalg.eigvalsh(covariances)[:, -1] + robot_max)
        lo = means - half
        hi = means + half
        origin = lo.min(axis=0) - 1e-6
        extent = hi.max(axis=0) - origin + 1e-6
        h = float(cell_size) if cell_size else float(np.median(half[:, :2]))
        while True:
            dims = np.maximum(np.ceil(extent / h).astype(np.int64), 1)
            c_lo = np.clip(np.floor((lo - origin) / h).astype(np.int64), 0, dims - 1)
            c_hi = np.clip(np.floor((hi - origin) / h).astype(np.int64), 0, dims - 1)
            span = c_hi - c_lo + 1
            total = int(np.prod(span, axis=1).sum())
            if total <= max_items and np.prod(dims) <= max_items:
                break
            h *= 1.25
        counts = np.prod(span, axis=1)
        owner = np.repeat(np.arange(n, dtype=np.int64), counts)
        # enumerate the cells of each box: local offsets within the box's span
        local = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
        sy, sz = span[owner, 1], span[owner, 2]
        ix = c_lo[owner, 0] + local // (sy * sz)
        iy = c_lo[owner, 1] + (local // sz) % sy
        iz = c_lo[owner, 2] + local % sz
        cell = (ix * dims[1] + iy) * dims[2] + iz
        order = np.argsort(cell, kind="stable")
        items = owner[order].astype(np.int32)
        ncell = int(np.prod(dims))
        cell_start = np.zeros(ncell + 1, dtype=np.int64)
        np.add.at(cell_start, cell[order] + 1, 1)
        cell_start = np.cumsum(cell_start).astype(np.int32)
        return cls(origin, h, dims.astype(np.int64), cell_start, items, half, radius2)


# ----------------------------------------------------------------------------- warp kernels
_KERNELS: dict | None = None
#: What Warp's native start-up printed and :func:`import_warp` held back (the CUDA-driver line
#: on a machine without an NVIDIA driver), for diagnostics such as ``foci gpu-check``.
WARP_INIT_NOTES: list[str] = []
#: Lines of Warp's native start-up that say only that there is no GPU (expected on a CPU host).
_NO_DRIVER_LINES = ("Could not find or load the NVIDIA CUDA driver",)


def import_warp():
    """Import and initialise Warp once, without its start-up chatter; returns the module.

    Warp >= 1.10 dropped ``config.quiet`` for ``config.log_level``, so both are set. Its native
    library prints "Could not find or load the NVIDIA CUDA driver" to file descriptor 2 during
    ``wp.init()`` on every machine without an NVIDIA driver; that line says nothing on a CPU host,
    so stderr is captured while Warp initialises, that line is kept in :data:`WARP_INIT_NOTES`
    and anything else Warp printed is passed on to stderr unchanged.
    """
    import os
    import sys
    import tempfile

    import warp as wp

    wp.config.quiet = True
    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_WARNING
    import importlib
    for name in ("warp._src.context", "warp.context"):  # where the runtime lives, by version
        try:
            if getattr(importlib.import_module(name), "runtime", None) is not None:
                return wp  # already initialised (another module got there first)
            break
        except ImportError:
            continue
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        wp.init()
        return wp
    with tempfile.TemporaryFile(mode="w+b") as cap:
        try:
            os.dup2(cap.fileno(), 2)
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        cap.seek(0)
        text = cap.read().decode("utf-8", errors="replace")
    passed = []
    for line in text.splitlines():
        if any(k in line for k in _NO_DRIVER_LINES):
            WARP_INIT_NOTES.append(line.strip())
        elif line.strip():
            passed.append(line)
    if passed:
        print("\n".join(passed), file=sys.stderr)
    return wp


def _kernels() -> dict:
    """Define the Warp kernels on first use (keeps ``import foci_ros`` free of Warp start-up)."""
    global _KERNELS
    if _KERNELS is not None:
        return _KERNELS
    wp = import_warp()

    @wp.func
    def yaw_mat(c: wp.float64, s: wp.float64):
        z = wp.float64(0.0)
        return wp.mat33d(c, -s, z, s, c, z, z, z, wp.float64(1.0))

    @wp.func
    def yaw_mat_deriv(c: wp.float64, s: wp.float64):
        z = wp.float64(0.0)
        return wp.mat33d(-s, -c, z, c, -s, z, z, z, z)

    @wp.func
    def cell_of(p: wp.vec3d, origin: wp.vec3d, inv_h: wp.float64, dims: wp.vec3i):
        """Flat cell index of point p, or -1 outside the grid."""
        fx = (p[0] - origin[0]) * inv_h
        fy = (p[1] - origin[1]) * inv_h
        fz = (p[2] - origin[2]) * inv_h
        if fx < wp.float64(0.0) or fy < wp.float64(0.0) or fz < wp.float64(0.0):
            return -1
        ix = int(fx)
        iy = int(fy)
        iz = int(fz)
        if ix >= dims[0] or iy >= dims[1] or iz >= dims[2]:
            return -1
        return (ix * dims[1] + iy) * dims[2] + iz

    @wp.kernel
    def overlap_value_grad(points: wp.array2d(dtype=wp.float64),
                           robot_means: wp.array(dtype=wp.vec3d),
                           robot_covs: wp.array(dtype=wp.mat33d),
                           env_means: wp.array(dtype=wp.vec3d),
                           env_covs: wp.array(dtype=wp.mat33d),
                           half_extent: wp.array(dtype=wp.vec3d),
                           radius2: wp.array(dtype=wp.float64),
                           cell_start: wp.array(dtype=wp.int32),
                           items: wp.array(dtype=wp.int32),
                           origin: wp.vec3d, inv_h: wp.float64, dims: wp.vec3i,
                           n_robot: int, n_chunks: int, chunk: int, with_grad: int,
                           measure: int, env_weight: wp.array(dtype=wp.float64),
                           robot_norm: wp.array(dtype=wp.float64),
                           cleared: wp.array(dtype=wp.int32), n_near: int,
                           out_value: wp.array(dtype=wp.float64),
                           out_grad: wp.array2d(dtype=wp.float64)):
        """One thread per (spline point k, robot Gaussian j, chunk of the cell list).

        measure 0: integral term N(d; 0, S); 1: env_weight[i] robot_norm[j] exp(-q/2).
        Gaussians with cleared[i] != 0 are skipped for the points k < n_near."""
        tid = wp.tid()
        c_idx = tid % n_chunks
        j = (tid // n_chunks) % n_robot
        k = tid // (n_chunks * n_robot)
        c = wp.cos(points[k, 3])
        s = wp.sin(points[k, 3])
        rot = yaw_mat(c, s)
        drot = yaw_mat_deriv(c, s)
        b = robot_means[j]
        cj = robot_covs[j]
        mu = wp.vec3d(points[k, 0], points[k, 1], points[k, 2]) + rot * b
        sig_r = rot * cj * wp.transpose(rot)
        dmu = drot * b
        dsig = drot * cj * wp.transpose(rot) + rot * cj * wp.transpose(drot)
        cell = cell_of(mu, origin, inv_h, dims)
        if cell < 0:
            return
        begin = cell_start[cell] + c_idx * chunk
        end = wp.min(cell_start[cell + 1], begin + chunk)
        val = wp.float64(0.0)
        gp = wp.vec3d()
        gpsi = wp.float64(0.0)
        half = wp.float64(0.5)
        near = k < n_near
        cj_norm = robot_norm[j]
        for t in range(begin, end):
            i = items[t]
            if near and cleared[i] != 0:
                continue
            d = mu - env_means[i]
            he = half_extent[i]
            if wp.abs(d[0]) > he[0] or wp.abs(d[1]) > he[1] or wp.abs(d[2]) > he[2]:
                continue
            if wp.dot(d, d) > radius2[i]:
                continue
            sm = env_covs[i] + sig_r
            a = wp.inverse(sm)
            ad = a * d
            e = wp.exp(-half * wp.dot(d, ad))
            if measure == 0:
                f = wp.float64(NORM_3D) / wp.sqrt(wp.determinant(sm)) * e
            else:
                f = env_weight[i] * cj_norm * e
            val += f
            if with_grad != 0:
                gp -= f * ad
                gq = -wp.dot(ad, dmu) + half * wp.dot(ad, dsig * ad)
                if measure == 0:
                    gq -= half * wp.ddot(a, dsig)
                gpsi += f * gq
        if val != wp.float64(0.0):
            wp.atomic_add(out_value, k, val)
            if with_grad != 0:
                wp.atomic_add(out_grad, k, 0, gp[0])
                wp.atomic_add(out_grad, k, 1, gp[1])
                wp.atomic_add(out_grad, k, 2, gp[2])
                wp.atomic_add(out_grad, k, 3, gpsi)

    _KERNELS = {"overlap_value_grad": overlap_value_grad, "wp": wp}
    return _KERNELS


def resolve_device(device: str) -> str:
    """Map ``auto`` / ``cuda`` / ``cpu`` to a Warp device name; ``auto`` prefers a GPU."""
    wp = _kernels()["wp"]
    if device == "auto":
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if device.startswith("cuda") and not wp.is_cuda_available():
        why = f" ({WARP_INIT_NOTES[0]})" if WARP_INIT_NOTES else ""
        raise RuntimeError(f"collision.device is 'cuda' but Warp finds no CUDA device{why}")
    if device == "cuda":
        return "cuda:0"
    return device


def cuda_device_names() -> list[str]:
    """Names of Warp's CUDA devices (empty without a driver or GPU)."""
    wp = _kernels()["wp"]
    if not wp.is_cuda_available():
        return []
    return [str(wp.get_device(f"cuda:{i}").name) for i in range(wp.get_cuda_device_count())]


@dataclass
class EvalStats:
    """Counters of one OverlapField (for reports and benchmarks)."""
    evaluations: int = 0
    gradient_evaluations: int = 0
    time_s: float = 0.0


class OverlapField:
    """The environment and robot Gaussians on a Warp device, ready to evaluate the overlap cost.

    Build once per scene (and robot); call :meth:`evaluate` from the optimiser. One kernel launch
    per evaluation; output buffers are allocated once per number of points.
    """

    def __init__(self, means: np.ndarray, covariances: np.ndarray, robot: RobotModel, *,
                 tolerance: float = 1e-7, device: str = "auto", brute_force: bool = False,
                 cell_size: float | None = None, chunk: int | None = None,
                 measure: str = "integral", opacities: np.ndarray | None = None) -> None:
        """
        Args:
            means: (N, 3) environment means, metres, map frame.
            covariances: (N, 3, 3) environment covariances, m^2, map frame.
            robot: the robot model (base frame Gaussians).
            measure: ``integral`` (the paper's), ``peak`` or ``peak_opacity`` (see the module doc).
            opacities: (N,) in [0, 1], the weights of ``peak_opacity`` (None = all 1).
            tolerance: relative cut (see module doc); ignored when ``brute_force``.
            device: ``auto``, ``cpu``, ``cuda`` or a Warp device name.
            brute_force: evaluate every pair (the exact sum).
            cell_size: cull-grid cell edge, metres (default: automatic).
            chunk: cell-list entries per thread (default: whole list on CPU, 64 on CUDA).
        """
        if measure not in MEASURES:
            raise ValueError(f"unknown collision measure '{measure}' (one of {list(MEASURES)})")
        k = _kernels()
        wp = k["wp"]
        self.device = resolve_device(device)
        self.robot = robot
        self.measure = measure
        self.n_gaussians = len(means)
        t0 = time.perf_counter()
        if brute_force or tolerance <= 0.0:
            self.grid = CullGrid.brute_force(len(means))
        else:
            self.grid = CullGrid.build(means, covariances, robot, tolerance, cell_size=cell_size)
        self.build_time_s = time.perf_counter() - t0
        self.brute_force = brute_force or tolerance <= 0.0
        g = self.grid
        dev = self.device
        self._means = wp.array(np.asarray(means, dtype=np.float64), dtype=wp.vec3d, device=dev)
        self._covs = wp.array(np.asarray(covariances, dtype=np.float64), dtype=wp.mat33d, device=dev)
        self._half = wp.array(g.half_extent, dtype=wp.vec3d, device=dev)
        self._r2 = wp.array(g.radius2, dtype=wp.float64, device=dev)
        self._cell_start = wp.array(g.cell_start, dtype=wp.int32, device=dev)
        self._items = wp.array(g.items, dtype=wp.int32, device=dev)
        self._rmeans = wp.array(robot.means, dtype=wp.vec3d, device=dev)
        self._rcovs = wp.array(robot.covariances, dtype=wp.mat33d, device=dev)
        opac = np.ones(len(means)) if opacities is None else np.asarray(opacities, dtype=np.float64)
        if opac.shape != (len(means),):
            raise ValueError(f"{len(means)} means but opacities of shape {opac.shape}")
        if measure != "peak_opacity":
            opac = np.ones(len(means))
        self._weight = wp.array(opac, dtype=wp.float64, device=dev)
        rnorm = NORM_3D / np.sqrt(np.linalg.det(np.asarray(robot.covariances, dtype=np.float64)))
        self._rnorm = wp.array(rnorm, dtype=wp.float64, device=dev)
        self._cleared_host = np.zeros(len(means), dtype=np.int32)
        self._cleared = wp.array(self._cleared_host, dtype=wp.int32, device=dev)
        self.n_near = 0
        self._origin = wp.vec3d(*[float(v) for v in g.origin])
        self._inv_h = wp.float64(1.0 / g.cell_size)
        self._dims = wp.vec3i(*[int(min(v, 2**31 - 1)) for v in g.dims])
        longest = max(g.max_cell_items, 1)
        if chunk is None:
            chunk = longest if dev == "cpu" else 64
        self.chunk = int(max(1, min(chunk, longest)))
        self.n_chunks = int(math.ceil(longest / self.chunk))
        self._buffers: dict[int, tuple] = {}
        self.stats = EvalStats()

    def set_cleared(self, cleared: np.ndarray | None, n_near: int = 0) -> None:
        """Footprint clearing: leave the Gaussians ``cleared`` out of the first ``n_near`` points.

        Args:
            cleared: (N,) bool or int indices into this field's Gaussians; None clears nothing.
            n_near: leading spline points (of every later evaluation) that ignore them.
        """
        host = np.zeros(self.n_gaussians, dtype=np.int32)
        if cleared is not None:
            c = np.asarray(cleared)
            host[c.astype(bool) if c.dtype == bool else c.astype(np.int64)] = 1
        if not np.array_equal(host, self._cleared_host):
            self._cleared_host = host
            self._cleared.assign(host)
        self.n_near = int(n_near) if host.any() else 0

    def _inputs(self, d_pts, gradient: bool) -> list:
        return [d_pts, self._rmeans, self._rcovs, self._means, self._covs, self._half,
                self._r2, self._cell_start, self._items, self._origin, self._inv_h,
                self._dims, self.robot.n_gaussians, self.n_chunks, self.chunk, int(gradient),
                MEASURES[self.measure], self._weight, self._rnorm, self._cleared, self.n_near]

    def _outputs(self, n_points: int):
        wp = _kernels()["wp"]
        if n_points not in self._buffers:
            if len(self._buffers) >= 16:  # bounded: drop the oldest buffers
                self._buffers.pop(next(iter(self._buffers)))
            self._buffers[n_points] = (
                wp.zeros((n_points, 4), dtype=wp.float64, device=self.device),  # points
                wp.zeros(n_points, dtype=wp.float64, device=self.device),
                wp.zeros((n_points, 4), dtype=wp.float64, device=self.device))
        return self._buffers[n_points]

    def evaluate(self, points: np.ndarray, gradient: bool = True) -> tuple[float, np.ndarray | None]:
        """Overlap cost of the robot at ``points`` and its gradient.

        Args:
            points: (K, 4) [x, y, z, yaw], metres / rad, map frame.
            gradient: also return d cost / d points.
        Returns:
            (cost, (K, 4) gradient or None).
        """
        k = _kernels()
        wp = k["wp"]
        t0 = time.perf_counter()
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 4)
        if self.n_gaussians == 0:  # no obstacle Gaussians: the cost is exactly zero
            self.stats.evaluations += 1
            self.stats.gradient_evaluations += int(gradient)
            return 0.0, (np.zeros((len(pts), 4)) if gradient else None)
        d_pts, d_val, d_grad = self._outputs(len(pts))
        d_pts.assign(pts)
        d_val.zero_()
        if gradient:
            d_grad.zero_()
        wp.launch(k["overlap_value_grad"], dim=len(pts) * self.robot.n_gaussians * self.n_chunks,
                  inputs=self._inputs(d_pts, gradient), outputs=[d_val, d_grad], device=self.device)
        per_point = d_val.numpy()
        grad = d_grad.numpy().copy() if gradient else None
        self.stats.evaluations += 1
        self.stats.gradient_evaluations += int(gradient)
        self.stats.time_s += time.perf_counter() - t0
        return float(per_point.sum()), grad

    def launch_time(self, points: np.ndarray, n_calls: int = 20) -> float:
        """Minimum seconds of the bare kernel launch + device sync over ``n_calls`` calls (no
        host copies or zeroing): separates the kernel from its host glue in benchmarks.

        Args:
            points: (K, 4) [x, y, z, yaw], metres / rad, map frame.
        """
        k = _kernels()
        wp = k["wp"]
        d_pts, d_val, d_grad = self._outputs(len(points))
        d_pts.assign(np.ascontiguousarray(points, dtype=np.float64))
        inputs = self._inputs(d_pts, True)
        dim = len(points) * self.robot.n_gaussians * self.n_chunks
        times = []
        for i in range(n_calls + 1):
            t0 = time.perf_counter()
            wp.launch(k["overlap_value_grad"], dim=dim, inputs=inputs, outputs=[d_val, d_grad],
                      device=self.device)
            wp.synchronize_device(self.device)
            if i:
                times.append(time.perf_counter() - t0)
        return float(np.min(times))

    def per_point(self, points: np.ndarray) -> np.ndarray:
        """(K,) overlap cost of each point separately (for reports and plots)."""
        if self.n_gaussians == 0:
            return np.zeros(len(np.asarray(points).reshape(-1, 4)))
        self.evaluate(points, gradient=False)
        return self._outputs(len(points))[1].numpy().copy()

