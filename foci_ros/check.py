"""Independent clearance check of a trajectory: the robot's body box against the splat.

This never uses the optimiser's overlap cost. Every environment Gaussian i (opacity >=
``min_opacity``) is the ellipsoid ``{x : (x - mu_i)^T Sigma_i^-1 (x - mu_i) <= k^2}`` with
``k = sigma_extent``. For a pose, the body box has its centre at ``base + R(yaw) box_offset``, its
axes rotated by yaw and half extents ``box_size / 2``. With ``p`` the point of the box nearest to
``mu_i``, ``d = |mu_i - p|`` and ``u = (p - mu_i) / d``, the plane through ``p`` normal to ``u``
separates the box from ``mu_i``; the ellipsoid reaches ``k sqrt(u^T Sigma_i u)`` towards it, so

    clearance_i = d - k sqrt(u^T Sigma_i u)

is a sound lower bound on the gap between box and ellipsoid (positive => disjoint). A mean inside
the box gives ``clearance_i = -(depth to the nearest face) - k sigma_min,i`` (negative).

That bound can be far below the true gap for large flat Gaussians (the plane normal to ``u`` is
not the plate's). Pairs it does not clear are re-judged exactly (:func:`exact_sign_clearance`):
the box point ``x*`` of least Mahalanobis square ``q*`` (a 3-variable box QP, solved over its 27
active sets) gives the separating plane normal to ``Sigma^-1 (x* - mu)`` with gap
``sqrt(q*) (sqrt(q*) - k) / |Sigma^-1 (x* - mu)|``, positive exactly when the k-sigma ellipsoid
misses the box; the larger of the two bounds is the clearance.

Needle- and disc-shaped Gaussians (smallest / largest std dev below :data:`DEGENERATE_RATIO`,
common in real 3DGS: sigma 3e-8 m beside 0.08 m) make ``Sigma^-1`` too ill-conditioned for that QP
in float64, so they are judged through their factor ``L`` (``Sigma = L L^T``, from the scales and
rotations in float64) instead: :func:`box_ellipsoid_distance` minimises the distance from the box to
the point ``mu + k L z`` over ``|z| <= 1`` (for each of the 26 sets of box faces the point lies
beyond, a trust-region problem solved exactly through the SVD of ``k L`` on those axes) and turns
each minimiser into a separating direction ``u``, whose support-function gap
``u.(mu - c) - |k L^T u| - sum_a h_a |u_a|`` is a sound lower bound for any ``u`` and equals the
distance at the optimum: exact for disjoint pairs, <= 0 for touching ones.

Candidates: every Gaussian with a clearance below ``search_margin`` lies within
``r_box + k sigma_max,i + search_margin`` of the box centre (``r_box`` the box's 3D
circumradius). The Gaussians are split into buckets by their largest std dev; each bucket is
searched with a KD-tree (radius from the bucket's largest sigma) or, when it holds only a few
Gaussians, brute force, so large Gaussians are never lost. Per-sample clearances are exact where
they are below ``search_margin``; above it they are some value > ``search_margin`` (or +inf).

Footprint clearing (:meth:`ClearanceChecker.footprint`, ``check(..., ignore=...)``): Gaussians
that overlap the box at the start pose may be ignored while the robot leaves them: on the
leading run of poses whose box centre is within ``ignore_distance`` of the start's and whose
clearance to that Gaussian is not smaller (deeper) than at the start (minus 1 mm). From the
first pose that breaks the run on, the Gaussian is judged as every other one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product

import numpy as np
from scipy.spatial import cKDTree

from .robot import RobotModel

__all__ = ["ClearanceReport", "ClearanceChecker", "densify", "box_clearance", "exact_sign_clearance",
           "mahalanobis_to_box", "box_ellipsoid_distance", "support_gap", "DEGENERATE_RATIO"]

#: Gaussians whose smallest / largest std dev is below this are judged through their factor L
#: (:func:`box_ellipsoid_distance`), not through Sigma^-1 (condition number ratio^-2).
DEGENERATE_RATIO: float = 1e-3


@dataclass
class ClearanceReport:
    """Result of :meth:`ClearanceChecker.check`.

    Attributes:
        collision_free: ``min_clearance_m > min_clearance`` of the checker.
        min_clearance_m: smallest clearance over all samples, metres (+inf if nothing is near).
        worst_sample: index of the sample with that clearance (-1 if nothing is near).
        worst_pose: (4,) [x, y, z, yaw] of that sample, metres / rad, map frame (NaN if none).
        worst_gaussian: index of the offending Gaussian in the scene passed to the checker
            (-1 if none).
        clearances: (S,) float64 per-sample minimum clearance, metres; exact where below the
            checker's search margin, +inf where no Gaussian is near.
        n_samples: S.
        n_ignored: Gaussians ignored on some leading poses (footprint clearing).
    """

    collision_free: bool
    min_clearance_m: float
    worst_sample: int
    worst_pose: np.ndarray
    worst_gaussian: int
    clearances: np.ndarray
    n_samples: int
    n_ignored: int = 0

    def to_dict(self) -> dict:
        """Plain summary (for JSON reports)."""
        return {"collision_free": bool(self.collision_free),
                "min_clearance_m": float(self.min_clearance_m),
                "worst_sample": int(self.worst_sample),
                "worst_pose": [float(v) for v in self.worst_pose],
                "worst_gaussian": int(self.worst_gaussian), "n_samples": int(self.n_samples),
                "n_ignored": int(self.n_ignored)}


def _sym6(cov: np.ndarray) -> np.ndarray:
    """(K, 3, 3) -> (K, 6) [xx, yy, zz, xy, xz, yz] float64."""
    return np.stack([cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2],
                     0.5 * (cov[:, 0, 1] + cov[:, 1, 0]), 0.5 * (cov[:, 0, 2] + cov[:, 2, 0]),
                     0.5 * (cov[:, 1, 2] + cov[:, 2, 1])], axis=1)


def box_clearance(mu: np.ndarray, cov6: np.ndarray, sigma_min: np.ndarray, centre: np.ndarray,
                  yaw: np.ndarray, half: np.ndarray, sigma_extent: float) -> np.ndarray:
    """Separating-plane clearance of Gaussian/box pairs (vectorised over pairs).

    Args:
        mu: (K, 3) float64 Gaussian means, metres, map frame.
        cov6: (K, 6) float64 covariances [xx, yy, zz, xy, xz, yz], m^2, map frame.
        sigma_min: (K,) float64 smallest std dev of each Gaussian, metres.
        centre: (K, 3) float64 box centres, metres, map frame.
        yaw: (K,) float64 box yaw, radians.
        half: (3,) float64 box half extents, metres.
        sigma_extent: k, the ellipsoid's size in std devs.
    Returns:
        (K,) float64 clearance, metres (negative = possible contact).
    """
    c, s = np.cos(yaw), np.sin(yaw)
    rel = mu - centre
    lx = c * rel[:, 0] + s * rel[:, 1]       # R^T (mu - centre)
    ly = -s * rel[:, 0] + c * rel[:, 1]
    lz = rel[:, 2]
    dx = np.clip(lx, -half[0], half[0]) - lx   # p - mu in the box frame
    dy = np.clip(ly, -half[1], half[1]) - ly
    dz = np.clip(lz, -half[2], half[2]) - lz
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    outside = d > 1e-12
    inv = np.where(outside, 1.0 / np.where(outside, d, 1.0), 0.0)
    ux, uy, uz = dx * inv, dy * inv, dz * inv
    wx = c * ux - s * uy                      # u rotated back to the map frame
    wy = s * ux + c * uy
    var = (cov6[:, 0] * wx * wx + cov6[:, 1] * wy * wy + cov6[:, 2] * uz * uz
           + 2.0 * (cov6[:, 3] * wx * wy + cov6[:, 4] * wx * uz + cov6[:, 5] * wy * uz))
    out = d - sigma_extent * np.sqrt(np.maximum(var, 0.0))
    depth = np.minimum(np.minimum(half[0] - np.abs(lx), half[1] - np.abs(ly)), half[2] - np.abs(lz))
    inside = -np.maximum(depth, 0.0) - sigma_extent * sigma_min
    return np.where(outside, out, inside)


def mahalanobis_to_box(mu: np.ndarray, cov6: np.ndarray, centre: np.ndarray, yaw: np.ndarray,
                       half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact minimum over the box of the Mahalanobis square ``(x - mu)^T Sigma^-1 (x - mu)``.

    A convex QP in 3 variables with bounds: every one of the 27 active sets (each coordinate at
    its lower bound, upper bound or free) is solved in closed form; the smallest objective over
    the feasible candidates is the optimum (the optimum is one of them).

    Args:
        mu, cov6, centre, yaw, half: as in :func:`box_clearance` (K pairs).
    Returns:
        (q* (K,) float64, v (K, 3) float64 = x* - mu in the box frame, metres).
    """
    c, s = np.cos(yaw), np.sin(yaw)
    rel = mu - centre
    m = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1)
    cov = np.empty((len(mu), 3, 3))
    for (a, b), col in zip(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)), range(6)):
        cov[:, a, b] = cov[:, b, a] = cov6[:, col]
    rot = np.zeros((len(mu), 3, 3))                # box frame -> map frame
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    cov_b = np.einsum("kba,kbc,kcd->kad", rot, cov, rot) + np.eye(3) * 1e-12
    A = np.linalg.inv(cov_b)
    best_q = np.full(len(mu), np.inf)
    best_y = np.zeros((len(mu), 3))
    for pattern in product((-1, 0, 1), repeat=3):
        fixed = [a for a in range(3) if pattern[a] != 0]
        free = [a for a in range(3) if pattern[a] == 0]
        y = np.empty((len(mu), 3))
        for a in fixed:
            y[:, a] = pattern[a] * half[a]
        if free:
            rhs = -np.einsum("kuf,kf->ku", A[:, free][:, :, fixed], y[:, fixed] - m[:, fixed]) \
                if fixed else np.zeros((len(mu), len(free)))
            y[:, free] = m[:, free] + np.linalg.solve(A[:, free][:, :, free], rhs[..., None])[..., 0]
            ok = np.all(np.abs(y[:, free]) <= half[free] * (1 + 1e-12), axis=1)
        else:
            ok = np.ones(len(mu), dtype=bool)
        d = y - m
        q = np.einsum("ka,kab,kb->k", d, A, d)
        better = ok & (q < best_q)
        best_q[better] = q[better]
        best_y[better] = y[better]
    return best_q, best_y - m


def exact_sign_clearance(mu: np.ndarray, cov6: np.ndarray, sigma_min: np.ndarray, centre: np.ndarray,
                         yaw: np.ndarray, half: np.ndarray, sigma_extent: float,
                         factor: np.ndarray | None = None) -> np.ndarray:
    """:func:`box_clearance`, tightened: also the separating plane through the box point x* of
    least Mahalanobis distance q* (normal ``u = Sigma^-1 (x* - mu)``), whose gap
    ``sqrt(q*) (sqrt(q*) - k) / |u|`` is positive exactly when the ellipsoid misses the box.
    Needles and discs (smallest / largest std dev < :data:`DEGENERATE_RATIO`) take
    :func:`box_ellipsoid_distance` instead (``factor``: their (K, 3, 3) ``L``, default from
    ``cov6``). The larger of the lower bounds is returned (metres; positive <=> disjoint)."""
    out = box_clearance(mu, cov6, sigma_min, centre, yaw, half, sigma_extent)
    if len(mu) == 0:
        return out
    cov = np.empty((len(mu), 3, 3))
    for (a, b), col in zip(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)), range(6)):
        cov[:, a, b] = cov[:, b, a] = cov6[:, col]
    if factor is not None:
        sig = np.linalg.norm(factor, axis=1)                 # (K, 3) column norms: the std devs
        deg = sig.min(axis=1) < DEGENERATE_RATIO * sig.max(axis=1)
    else:  # sigma_max^2 >= the largest diagonal variance: no eigen-decomposition for most pairs
        deg = sigma_min < DEGENERATE_RATIO * np.sqrt(np.max(cov6[:, :3], axis=1))
    if deg.any():
        f = factor[deg] if factor is not None else factor_from_covariance(cov[deg])
        out[deg] = np.maximum(out[deg], box_ellipsoid_distance(mu[deg], f, centre[deg], yaw[deg],
                                                               half, sigma_extent))
    if deg.all():
        return out
    ok = ~deg
    out[ok] = np.maximum(out[ok], _mahalanobis_gap(mu[ok], cov6[ok], cov[ok], centre[ok], yaw[ok], half,
                                                   sigma_extent))
    return out


def _mahalanobis_gap(mu: np.ndarray, cov6: np.ndarray, cov: np.ndarray, centre: np.ndarray, yaw: np.ndarray,
                     half: np.ndarray, sigma_extent: float) -> np.ndarray:
    """The gap of the plane through the box point of least Mahalanobis distance (see
    :func:`exact_sign_clearance`); -inf where the ellipsoid reaches the box."""
    q, v = mahalanobis_to_box(mu, cov6, centre, yaw, half)
    c, s = np.cos(yaw), np.sin(yaw)
    vm = np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)  # map frame
    u = np.linalg.solve(cov + np.eye(3) * 1e-12, vm[..., None])[..., 0]
    un = np.linalg.norm(u, axis=1)
    sq = np.sqrt(np.maximum(q, 0.0))
    return np.where((q > sigma_extent ** 2) & (un > 0), sq * (sq - sigma_extent) / np.where(un > 0, un, 1.0),
                    -np.inf)


def _to_box_frame(mu: np.ndarray, factor: np.ndarray, centre: np.ndarray, yaw: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(d (K, 3) = R^T (mu - centre), G (K, 3, 3) = R^T L, R (K, 3, 3) box -> map) in the box frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.zeros((len(mu), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    d = np.einsum("kba,kb->ka", rot, mu - centre)
    g = np.einsum("kba,kbc->kac", rot, factor)
    return d, g, rot


def support_gap(u: np.ndarray, d: np.ndarray, g: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Gap between the box and the ellipsoid along unit directions ``u`` (box frame, box -> ellipsoid).

    ``min_{y in E} u.y - max_{x in B} u.x`` with the ellipsoid ``E = {d + g z : |z| <= 1}`` and the
    box ``B = [-half, half]``: a lower bound on their distance for every ``u`` (<= 0 when they meet).

    Args:
        u: (K, 3) unit vectors; d: (K, 3) ellipsoid centres; g: (K, 3, 3) ellipsoid factors
            (k times L); half: (3,) box half extents. Box frame, metres.
    Returns:
        (K,) metres.
    """
    return (np.einsum("ka,ka->k", u, d) - np.linalg.norm(np.einsum("kab,ka->kb", g, u), axis=1)
            - np.abs(u) @ half)


def _ball_least_squares(svd: tuple[np.ndarray, np.ndarray, np.ndarray], b: np.ndarray) -> np.ndarray:
    """``argmin |b + m z|`` over ``|z| <= 1``, exactly (trust-region problem), vectorised.

    Args:
        svd: ``np.linalg.svd(m, full_matrices=False)`` of the (K, r, 3) matrices ``m``.
        b: (K, r).
    Returns:
        (K, 3) minimisers (the least-norm one where the minimum is not unique).
    """
    u, sv, vt = svd                                                 # (K,r,r), (K,r), (K,r,3)
    c = np.einsum("kji,kj->ki", u, b)                               # U^T b
    tol = 1e-12 * np.maximum(sv.max(axis=1, keepdims=True), 1e-300)
    big = sv > tol
    inv = np.where(big, 1.0 / np.where(big, sv, 1.0), 0.0)
    w0 = -inv * c                                                   # V^T z of the free minimiser
    n0 = np.linalg.norm(w0, axis=1)
    out = np.einsum("kji,kj->ki", vt, w0)
    edge = n0 > 1.0
    if edge.any():
        # on the sphere: w_j = -a_j / (s_j + lam) with a = sigma c, s = sigma^2, and |w| = 1;
        # phi(lam) = 1/|w| - 1 is increasing and concave, so Newton from lam = 0 (phi < 0) climbs
        # monotonically to the root (More and Sorensen's secular equation)
        a = (sv * c)[edge]
        s2 = (sv * sv)[edge]
        lam = np.zeros(len(a))
        live = np.arange(len(a))
        for _ in range(60):
            den = s2[live] + lam[live, None]
            aa = a[live]
            nrm = np.sqrt(np.sum((aa / den) ** 2, axis=1))
            d3 = np.sum(aa * aa / den ** 3, axis=1)
            lam[live] = np.maximum(lam[live] - (1.0 / nrm - 1.0) * nrm ** 3 / np.maximum(d3, 1e-300), 0.0)
            live = live[np.abs(nrm - 1.0) > 1e-13]
            if len(live) == 0:
                break
        w = -a / (s2 + lam[:, None])
        w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1.0)  # |z| <= 1 exactly
        out[edge] = np.einsum("kji,kj->ki", vt[edge], w)
    return out


def box_ellipsoid_distance(mu: np.ndarray, factor: np.ndarray, centre: np.ndarray, yaw: np.ndarray,
                           half: np.ndarray, sigma_extent: float) -> np.ndarray:
    """Distance between the body box and the k-sigma ellipsoid ``{mu + k L z : |z| <= 1}``, exact
    for disjoint pairs (<= 0 where they touch), valid for singular ``L`` (needles, discs).

    The point of the ellipsoid nearest to the box lies beyond some set of the box's faces; for each
    of the 26 such sets the distance to those faces is a least-squares problem in ``z`` over the unit
    ball (:func:`_ball_least_squares`). Each minimiser gives a direction from the box to the
    ellipsoid; the largest :func:`support_gap` over them (each a sound lower bound) is returned, and
    the minimiser of the true face set makes it the distance.

    Args:
        mu: (K, 3) means, metres, map frame.
        factor: (K, 3, 3) ``L`` with ``Sigma = L L^T`` (e.g. ``R diag(sigma)``), map frame, metres.
        centre, yaw, half, sigma_extent: as in :func:`box_clearance`.
    Returns:
        (K,) float64 metres.
    """
    mu = np.asarray(mu, dtype=np.float64).reshape(-1, 3)
    if len(mu) == 0:
        return np.zeros(0)
    d, g, _ = _to_box_frame(mu, sigma_extent * np.asarray(factor, dtype=np.float64), centre, yaw)
    # pairs that certainly meet need no search: the mean, or the ellipsoid's farthest point towards
    # the box point nearest the mean, lies in the box (most re-judged pairs of a collision)
    p0 = np.clip(d, -half, half)
    t = np.einsum("kab,ka->kb", g, p0 - d)
    tn = np.linalg.norm(t, axis=1)
    y = d + np.einsum("kab,kb->ka", g, t / np.where(tn > 0, tn, 1.0)[:, None])
    meet = np.all(np.abs(d) <= half, axis=1) | np.all(np.abs(y) <= half, axis=1)
    best = np.full(len(mu), -np.inf)
    if meet.any():
        r0 = d[meet] - p0[meet]
        n0 = np.linalg.norm(r0, axis=1)
        inside = n0 <= 1e-12
        u0 = r0 / np.where(inside, 1.0, n0)[:, None]
        best[meet] = np.where(inside, -np.min(half - np.abs(d[meet]), axis=1),
                              np.minimum(support_gap(u0, d[meet], g[meet], half), 0.0))
        if meet.all():
            return best
        todo = np.flatnonzero(~meet)
        best[todo] = _search_distance(d[todo], g[todo], half)
        return best
    return _search_distance(d, g, half)


def _search_distance(d: np.ndarray, g: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The face-set search of :func:`box_ellipsoid_distance` (box frame: centres d, factors g)."""
    best = np.full(len(d), -np.inf)
    svds: dict[tuple[int, ...], tuple] = {}                          # one SVD per set of axes
    for pattern in product((-1, 0, 1), repeat=3):
        act = [a for a in range(3) if pattern[a] != 0]
        if not act:
            continue
        sgn = np.array([pattern[a] for a in act], dtype=np.float64)
        b = d[:, act] - sgn * half[act]
        key = tuple(act)
        if key not in svds:
            svds[key] = np.linalg.svd(g[:, act, :], full_matrices=False)
        z = _ball_least_squares(svds[key], b)
        p = d + np.einsum("kab,kb->ka", g, z)                     # the ellipsoid point, box frame
        for r in (p - np.clip(p, -half, half), _face_residual(p, act, sgn, half)):
            n = np.linalg.norm(r, axis=1)
            ok = n > 0
            if ok.any():
                u = r[ok] / n[ok, None]
                best[ok] = np.maximum(best[ok], support_gap(u, d[ok], g[ok], half))
    return np.where(np.isfinite(best), best, 0.0)


def _face_residual(p: np.ndarray, act: list[int], sgn: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(K, 3): the offset of ``p`` beyond the faces ``act`` (signs ``sgn``), zero on the other axes."""
    r = np.zeros_like(p)
    r[:, act] = p[:, act] - sgn * half[act]
    return r


def factor_from_covariance(cov: np.ndarray) -> np.ndarray:
    """(K, 3, 3) ``L = V sqrt(max(ev, 0))`` with ``L L^T`` the PSD part of the (K, 3, 3) covariances."""
    ev, vec = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))
    return vec * np.sqrt(np.maximum(ev, 0.0))[:, None, :]


class ClearanceChecker:
    """Clearance of the robot's body box along densely sampled poses; built once per scene.

    Args:
        scene: a GaussianScene-like object with ``means (N, 3)`` (metres, map frame),
            ``covariances (N, 3, 3)`` (m^2, map frame) and ``opacities (N,)``.
        robot: gives ``box_size`` and ``box_offset`` (base frame).
        sigma_extent: ellipsoid size in std devs.
        min_opacity: Gaussians below are ignored.
        min_clearance: a path is collision free if its min clearance exceeds this, metres.
        search_margin: clearances below this are exact, metres (raised to ``min_clearance +
            0.05`` if smaller, so the collision decision is always exact).
        max_pairs: candidate pairs evaluated per chunk (bounds memory).
        brute_force_max: buckets of at most this many Gaussians are checked against every pose.
    """

    def __init__(self, scene, robot: RobotModel, *, sigma_extent: float = 2.0,
                 min_opacity: float = 0.1, min_clearance: float = 0.0,
                 search_margin: float = 0.5, max_pairs: int = 2_000_000,
                 brute_force_max: int = 256) -> None:
        if sigma_extent <= 0:
            raise ValueError(f"sigma_extent must be positive, got {sigma_extent}")
        self.sigma_extent = float(sigma_extent)
        self.min_opacity = float(min_opacity)
        self.min_clearance = float(min_clearance)
        self.search_margin = max(float(search_margin), self.min_clearance + 0.05)
        self.max_pairs = int(max_pairs)
        self.box_half = 0.5 * np.asarray(robot.box_size, dtype=np.float64)
        self.box_offset = np.asarray(robot.box_offset, dtype=np.float64)
        self.box_radius = float(np.linalg.norm(self.box_half))

        means = np.asarray(scene.means, dtype=np.float64).reshape(-1, 3)
        opac = np.asarray(scene.opacities, dtype=np.float64).reshape(-1)
        keep = np.flatnonzero((opac >= self.min_opacity) & np.all(np.isfinite(means), axis=1))
        scales, rots = getattr(scene, "scales", None), getattr(scene, "rotations", None)
        if scales is not None and rots is not None and len(scales) == len(means):
            # float64 from the scales: a float32 covariance loses a needle's 3e-8 m axis entirely
            from .geometry import quat_to_rotmat
            sig = np.asarray(scales, dtype=np.float64)[keep]
            factor = quat_to_rotmat(np.asarray(rots, dtype=np.float64)[keep]) * sig[:, None, :] \
                if len(keep) else np.zeros((0, 3, 3))
        else:
            cov = np.asarray(scene.covariances, dtype=np.float64).reshape(-1, 3, 3)[keep]
            factor = factor_from_covariance(cov) if len(keep) else np.zeros((0, 3, 3))
            sig = np.linalg.norm(factor, axis=1)
        cov = np.einsum("kab,kcb->kac", factor, factor)
        self.index = keep                         # filtered -> scene index
        self.means = means[keep]
        self.cov6 = _sym6(cov) if len(cov) else np.zeros((0, 6))
        self.sigma_min = sig.min(axis=1) if len(sig) else np.zeros(0)
        self.sigma_max = sig.max(axis=1) if len(sig) else np.zeros(0)
        #: needles and discs: judged through their factor (float64, map frame), see the module doc
        deg = self.sigma_min < DEGENERATE_RATIO * self.sigma_max
        self._deg_slot = np.full(len(keep), -1, dtype=np.int64)
        self._deg_slot[deg] = np.arange(int(deg.sum()))
        self._deg_factor = factor[deg]
        self.buckets = self._make_buckets(int(brute_force_max))

    def _make_buckets(self, brute_force_max: int) -> list[tuple[np.ndarray, cKDTree | None, float]]:
        """(indices, tree or None for brute force, largest sigma) per sigma bucket."""
        n = len(self.means)
        if n == 0:
            return []
        smax = self.sigma_max
        cap = max(float(np.percentile(smax, 99.0)), 1e-6)
        edges = [0.0, cap]
        top = float(smax.max())
        while edges[-1] < top:
            edges.append(edges[-1] * 2.0)
        buckets = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = np.flatnonzero((smax > lo) & (smax <= hi)) if lo > 0 else np.flatnonzero(smax <= hi)
            if len(sel) == 0:
                continue
            tree = cKDTree(self.means[sel]) if len(sel) > brute_force_max else None
            buckets.append((sel, tree, float(smax[sel].max())))
        return buckets

    @property
    def n_gaussians(self) -> int:
        """Number of Gaussians that pass the opacity filter."""
        return len(self.means)

    def box_centres(self, poses: np.ndarray) -> np.ndarray:
        """(S, 3) box centres, metres, map frame, for poses (S, 4)."""
        c, s = np.cos(poses[:, 3]), np.sin(poses[:, 3])
        o = self.box_offset
        return poses[:, :3] + np.column_stack([c * o[0] - s * o[1], s * o[0] + c * o[1],
                                               np.full(len(poses), o[2])])

    def _pairs(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate (sample, gaussian) pairs over all buckets: flat int64 arrays."""
        si, gi = [], []
        n_s = len(centres)
        pose_tree = None
        for sel, tree, smax in self.buckets:
            r = self.box_radius + self.sigma_extent * smax + self.search_margin
            if tree is None:
                si.append(np.repeat(np.arange(n_s), len(sel)))
                gi.append(np.tile(sel, n_s))
                continue
            if pose_tree is None:
                pose_tree = cKDTree(centres)
            m = pose_tree.sparse_distance_matrix(tree, r, output_type="ndarray")
            si.append(m["i"].astype(np.int64))
            gi.append(sel[m["j"]])
        if not si:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(si), np.concatenate(gi)

    def _pose_clearance(self, poses: np.ndarray, sel: np.ndarray) -> np.ndarray:
        """(S, G) clearance of the box at every pose to the filtered Gaussians ``sel`` (G,)."""
        centres = self.box_centres(poses)
        s_ = np.repeat(np.arange(len(poses)), len(sel))
        g_ = np.tile(sel, len(poses))
        return self._clearance(g_, centres[s_], poses[s_, 3]).reshape(len(poses), len(sel))

    def _clearance(self, g_: np.ndarray, centres: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Clearance of pairs (filtered Gaussian g_, box at centre / yaw), metres: the fast
        separating-plane bound, tightened by :func:`exact_sign_clearance` where it is not above
        ``min_clearance`` (so the collision decision has the exact sign at k sigma)."""
        val = box_clearance(self.means[g_], self.cov6[g_], self.sigma_min[g_], centres, yaw,
                            self.box_half, self.sigma_extent)
        low = np.flatnonzero(val <= self.min_clearance)
        if len(low):
            gl = g_[low]
            slot = self._deg_slot[gl]
            deg = slot >= 0
            if deg.any():
                val[low[deg]] = np.maximum(val[low[deg]], box_ellipsoid_distance(
                    self.means[gl[deg]], self._deg_factor[slot[deg]], centres[low[deg]], yaw[low[deg]],
                    self.box_half, self.sigma_extent))
            rest = low[~deg]
            if len(rest):  # well-conditioned: the Mahalanobis plane (val holds the first bound)
                gr = g_[rest]
                cov = np.empty((len(gr), 3, 3))
                for (a, b), col in zip(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)), range(6)):
                    cov[:, a, b] = cov[:, b, a] = self.cov6[gr, col]
                val[rest] = np.maximum(val[rest], _mahalanobis_gap(self.means[gr], self.cov6[gr], cov, centres[rest],
                                                                   yaw[rest], self.box_half, self.sigma_extent))
        return val

    def footprint(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussians the box overlaps at one pose (clearance <= ``min_clearance``).

        Args:
            pose: (4,) [x, y, z, yaw] metres / rad, map frame.
        Returns:
            (indices (G,) int64 into the scene given to the constructor, clearances (G,) metres),
            deepest first.
        """
        pose = np.asarray(pose, dtype=np.float64).reshape(1, 4)
        si, gi = self._pairs(self.box_centres(pose))
        if len(gi) == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        val = self._pose_clearance(pose, gi)[0]
        hit = val <= self.min_clearance
        order = np.argsort(val[hit])
        return self.index[gi[hit][order]], val[hit][order]

    def _ignore_runs(self, poses: np.ndarray, ignore: np.ndarray, distance: float) -> np.ndarray:
        """(n_filtered,) int: per Gaussian, the number of leading poses on which it is ignored."""
        runs = np.zeros(len(self.means), dtype=np.int64)
        pos = np.searchsorted(self.index, ignore)
        pos = pos[(pos < len(self.index)) & (self.index[np.minimum(pos, len(self.index) - 1)] == ignore)]
        if len(pos) == 0 or len(poses) == 0:
            return runs
        clr = self._pose_clearance(poses, pos)                          # (S, G)
        centres = self.box_centres(poses)
        near = np.linalg.norm(centres[:, :2] - centres[0, :2], axis=1) <= distance
        ok = near[:, None] & (clr >= clr[0][None, :] - 1e-3)
        broken = ~ok
        first = np.where(broken.any(axis=0), np.argmax(broken, axis=0), len(poses))
        runs[pos] = first
        return runs

    def check(self, poses: np.ndarray, ignore: np.ndarray | None = None,
              ignore_distance: float = 0.0) -> ClearanceReport:
        """Clearance of the box at every pose.

        Args:
            poses: (S, 4) [x, y, z, yaw] metres / rad, map frame, already densely sampled (see
                :func:`densify`).
            ignore: scene indices of Gaussians to ignore near ``poses[0]`` (footprint clearing,
                see the module doc), or None.
            ignore_distance: metres: how far from the first box centre they may be ignored.
        Returns:
            The report; ``worst_gaussian`` indexes the scene given to the constructor.
        """
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
        if not np.all(np.isfinite(poses)):
            raise ValueError("poses contain non-finite values")
        n_s = len(poses)
        clear = np.full(n_s, np.inf)
        best_val, best_g, best_s = np.inf, -1, -1
        runs = None
        if ignore is not None and len(ignore) and ignore_distance > 0:
            runs = self._ignore_runs(poses, np.sort(np.asarray(ignore, dtype=np.int64)), ignore_distance)
        centres = self.box_centres(poses)
        # chunk the poses so that the pair arrays stay bounded
        brute = sum(len(sel) for sel, tree, _ in self.buckets if tree is None)
        step = max(1, min(256, self.max_pairs // (brute + 2000)))
        for a in range(0, n_s, step):
            b = min(n_s, a + step)
            si, gi = self._pairs(centres[a:b])
            if len(si) == 0:
                continue
            for p0 in range(0, len(si), self.max_pairs):
                s_, g_ = si[p0:p0 + self.max_pairs], gi[p0:p0 + self.max_pairs]
                val = self._clearance(g_, centres[a:b][s_], poses[a:b, 3][s_])
                if runs is not None:
                    val = np.where(s_ + a < runs[g_], np.inf, val)
                np.minimum.at(clear, s_ + a, val)
                k = int(np.argmin(val))
                if val[k] < best_val:
                    best_val, best_g, best_s = float(val[k]), int(g_[k]), int(s_[k]) + a
        if np.isfinite(best_val):
            worst = best_s
            worst_pose = poses[worst].copy()
            worst_g = int(self.index[best_g])
        else:
            worst, worst_pose, worst_g = -1, np.full(4, np.nan), -1
        min_c = float(clear.min()) if n_s else math.inf
        return ClearanceReport(collision_free=bool(min_c > self.min_clearance), min_clearance_m=min_c,
                               worst_sample=worst, worst_pose=worst_pose, worst_gaussian=worst_g,
                               clearances=clear, n_samples=n_s,
                               n_ignored=int(np.count_nonzero(runs)) if runs is not None else 0)


def densify(poses: np.ndarray, spacing_m: float, spacing_rad: float = math.radians(3)) -> np.ndarray:
    """Insert linearly interpolated poses so neighbours are at most spacing_m / spacing_rad apart.

    Args:
        poses: (S, 4) [x, y, z, yaw] metres / rad, map frame; yaw is interpolated as given
            (pass unwrapped yaw; no wrapping to [-pi, pi) is done).
        spacing_m: maximum 3D distance between consecutive poses, metres.
        spacing_rad: maximum |yaw difference| between consecutive poses, radians.
    Returns:
        (T, 4) float64, T >= S, containing every input pose (in order).
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    if spacing_m <= 0 or spacing_rad <= 0:
        raise ValueError("spacings must be positive")
    if len(poses) < 2:
        return poses.copy()
    diff = np.diff(poses, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(diff[:, :3], axis=1) / spacing_m - 1e-9),
                   np.ceil(np.abs(diff[:, 3]) / spacing_rad - 1e-9))
    n = np.maximum(n.astype(np.int64), 1)
    sid = np.repeat(np.arange(len(diff)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    out = poses[sid] + frac[:, None] * diff[sid]
    return np.vstack([out, poses[-1:]])
