"""Scan-to-map registration: the map target (prepared once), point-to-plane ICP, gate quantities.

:class:`MapTarget` holds what every scan is aligned to: the Gaussian means (opacity-filtered, one
per ``map_voxel_size`` voxel, the most opaque), their normals (the splat's own smallest axis, or
estimated from 12 neighbours for near-isotropic Gaussians) and one nearest-neighbour index over
them, built once. :meth:`MapTarget.align` runs point-to-plane ICP (a Gauss-Newton loop over that
index, or Open3D's ``registration_icp``), :meth:`MapTarget.evaluate` the gate's noise-independent
quantities, :meth:`MapTarget.covariance` the pose covariance. Used by
:class:`foci_ros.localization.MapLocalizer`. :meth:`MapTarget.planar_candidates` proposes the
relocalization hypotheses: a correlative search of the scan's wall points over a 2D distance
field of the map's vertical surfaces (every yaw, a disc of positions), built on first use;
:func:`verdict` decides between the converged ones (:class:`Hypothesis`).

``T_a_b`` is a (4, 4) transform taking frame ``b`` to ``a``; points are (N, 3) float64 metres.
Open3D is imported lazily (in :class:`MapTarget`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import LocalizationConfig
from .geometry import matrix_to_xyzyaw, rigid_inverse, so3_exp, wrap_angle

__all__ = ["MapTarget", "voxel_subsample", "Hypothesis", "pose_distance", "verdict"]


def _se3_exp(omega: np.ndarray, v: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(4, 4) rigid motion: rotation ``exp([omega]x)`` about ``centre`` followed by translation ``v``."""
    R = so3_exp(omega)
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = centre - R @ centre + v
    return out


def voxel_subsample(points: np.ndarray, voxel: float, priority: np.ndarray | None = None) -> np.ndarray:
    """Indices of one point per occupied voxel (a real point, not the voxel centroid).

    Unlike centroid averaging, this never creates points off the surface (at corners, or between
    the two faces of a thin wall).

    Args:
        points: (N, 3) float, metres.
        voxel: voxel edge, metres (> 0).
        priority: optional (N,) float; the point with the largest priority wins its voxel
            (default: the first point in input order).

    Returns:
        (M,) int64 sorted indices into ``points``.
    """
    pts = np.asarray(points)
    if len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    # Keys as three contiguous float32 / int32 rows while the extent allows: numpy's axis-0
    # reductions over an (N, 3) array are strided and slow (a 124k-point scan: 13 -> ~5 ms CPU).
    # A float32 key can move a point lying within ~1e-7 relative of a voxel face to the next voxel.
    kf = np.floor(np.ascontiguousarray(pts.T, dtype=np.float32) * np.float32(1.0 / voxel))   # (3, N)
    lo, hi = kf.min(axis=1), kf.max(axis=1)
    small = bool(np.all(np.maximum(np.abs(lo), np.abs(hi)) < 2 ** 22)) and \
        float(np.prod(hi.astype(np.float64) - lo + 1)) < 2.0 ** 31
    order = None
    if priority is not None:
        order = np.argsort(-np.asarray(priority, dtype=np.float64), kind="stable")
    if small:
        k = (kf - lo[:, None]).astype(np.int32)
        d = (hi - lo + 1).astype(np.int32)
        if order is not None:
            k = k[:, order]
        lin = (k[0] * d[1] + k[1]) * d[2] + k[2]
        _, first = np.unique(lin, return_index=True)
    else:  # huge extents: int64 keys, then row-unique where even those could overflow
        keys = np.floor(np.asarray(pts, dtype=np.float64) / voxel).astype(np.int64)
        keys -= keys.min(axis=0)
        dims = keys.max(axis=0) + 1
        if order is not None:
            keys = keys[order]
        if float(dims[0]) * float(dims[1]) * float(dims[2]) < 2.0 ** 62:
            lin = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
            _, first = np.unique(lin, return_index=True)
        else:
            _, first = np.unique(keys, axis=0, return_index=True)
    idx = first if order is None else order[first]
    return np.sort(idx).astype(np.int64)


class MapTarget:
    """The map every scan is aligned to, prepared once.

    Args:
        scene: anything with ``means`` (N, 3) metres map frame, ``opacities`` (N,) and
            ``normals()`` -> (N, 3) (e.g. :class:`foci_ros.splat.GaussianScene`); ``scales``
            (N, 3), when present, tells flat Gaussians (real normals) from near-isotropic ones.
        config: the localization parameters (``min_opacity``, ``map_voxel_size``, ``icp_method``,
            ``max_correspondence``, ``max_iterations``, ``icp_convergence``, ``gate_distance``,
            ``voxel_size`` are used).

    Attributes:
        points: (M, 3) float64 target points, map frame, metres.
        normals: (M, 3) float64 unit normals.
        n_points: M.
        n_estimated_normals: how many normals were estimated from neighbours.

    Raises:
        ValueError: fewer than 10 usable Gaussians.
    """

    def __init__(self, scene: Any, config: LocalizationConfig) -> None:
        import open3d as o3d  # lazy

        self.config = config
        self._o3d = o3d
        self._reg = o3d.pipelines.registration
        means = np.asarray(scene.means, dtype=np.float64)
        opac = np.asarray(scene.opacities, dtype=np.float64).reshape(-1)
        normals = np.asarray(scene.normals(), dtype=np.float64)
        keep = (opac >= config.min_opacity) & np.all(np.isfinite(means), axis=1)
        if hasattr(scene, "scales"):
            sc = np.sort(np.asarray(scene.scales, dtype=np.float64), axis=1)
            flat = sc[:, 0] < 0.7 * sc[:, 1]        # a clear smallest axis -> a real normal
        else:
            flat = np.ones(len(means), dtype=bool)
        flat &= np.all(np.isfinite(normals), axis=1) & (np.linalg.norm(normals, axis=1) > 0.5)
        means, normals, opac, flat = means[keep], normals[keep], opac[keep], flat[keep]
        if config.map_voxel_size > 0:
            sel = voxel_subsample(means, config.map_voxel_size, priority=opac)
            means, normals, flat = means[sel], normals[sel], flat[sel]
        if len(means) < 10:
            raise ValueError(f"map has only {len(means)} Gaussians with opacity >= "
                             f"{config.min_opacity}; cannot localize")
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(means))
        target.normals = o3d.utility.Vector3dVector(np.where(flat[:, None], normals, 0.0))
        if not flat.all():
            # Few neighbours (12): larger neighbourhoods straddle both faces of thin walls and tilt
            # the normals there (measured: 30 neighbours -> 6 cm pose bias in the corridor).
            est = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(means))
            est.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(12))
            n_est = np.asarray(est.normals)
            normals = np.where(flat[:, None], normals, n_est)
            target.normals = o3d.utility.Vector3dVector(normals)
        self._target = target
        self.points = np.asarray(target.points).copy()
        self.normals = np.asarray(target.normals).copy()
        # One nearest-neighbour index over the map, built once: the Gauss-Newton ICP and the gate
        # (for both ICP methods) query it.
        # float32: a third faster than float64 queries; distances are used to ~1e-6 m only.
        self._nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(self.points.astype(np.float32)))
        self._nns.knn_index()
        self._last_query: tuple | None = None
        self.n_points = len(means)
        self.n_estimated_normals = int((~flat).sum())
        self._field: tuple | None = None     # the 2D wall distance field (planar_candidates)

    # ---------------------------------------------------------------- relocalization hypotheses
    #: resolution (m) and clip (m) of the 2D distance field; scoring width (m); scan points scored
    #: and their largest range (m): nearby walls carry the pose, and the field is padded by it
    FIELD_RESOLUTION, FIELD_CLIP, SCORE_SIGMA, SCORE_POINTS, SCORE_RANGE = 0.1, 1.0, 0.15, 200, 12.0
    #: candidates scoring below this fraction of the best are not returned
    KEEP_SCORE_RATIO = 0.6

    def _wall_field(self, pad: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(score field (W, H) float32: ``exp(-(d / SCORE_SIGMA)^2)`` with ``d`` the xy distance to
        the nearest vertical-surface point; its lower corner (2,) metres; resolution metres),
        covering the map's walls and ``pad`` metres around them; built once (again for a
        larger pad)."""
        if self._field is None or self._field[3] < pad:
            from scipy import ndimage
            walls = self.points[np.abs(self.normals[:, 2]) < 0.6]
            if len(walls) < 100:  # no clear walls (e.g. a point map): every point
                walls = self.points
            res = self.FIELD_RESOLUTION
            lo = walls[:, :2].min(axis=0) - pad
            hi = walls[:, :2].max(axis=0) + pad
            shape = np.ceil((hi - lo) / res).astype(int) + 1
            occ = np.zeros(shape, dtype=bool)
            ij = np.floor((walls[:, :2] - lo) / res).astype(int)
            occ[ij[:, 0], ij[:, 1]] = True
            dist = np.minimum(ndimage.distance_transform_edt(~occ) * res, self.FIELD_CLIP)
            self._field = (np.exp(-(dist / self.SCORE_SIGMA) ** 2).astype(np.float32), lo, res, pad)
        return self._field[:3]

    def planar_candidates(self, points_base: np.ndarray, T_seed: np.ndarray, radius: float, k: int,
                          distinct_translation: float, distinct_rotation_deg: float,
                          xy_step: float = 0.3, yaw_step_deg: float = 10.0) -> list[np.ndarray]:
        """Up to ``k`` distinct poses where the scan's walls fit the map's, near ``T_seed``.

        A correlative search: the scan's points above its floor (levelled with the seed's roll
        and pitch, at most SCORE_POINTS of them) are scored at every yaw (``yaw_step_deg``) and
        every position on an ``xy_step`` grid within ``radius`` metres of the seed, by the mean
        of ``exp(-(d / SCORE_SIGMA)^2)`` with ``d`` the distance to the map's nearest vertical
        surface (a field looked up per point); the best scoring poses, pairwise more than
        ``distinct_translation`` metres or ``distinct_rotation_deg`` apart and scoring at least
        KEEP_SCORE_RATIO of the best, are returned best first (z, roll and pitch the seed's).

        Args:
            points_base: (N, 3) float64, metres, base frame.
            T_seed: (4, 4) ``T_map_base`` the search is centred on.
        Returns:
            list of (4, 4) ``T_map_base`` initial poses for ICP.
        """
        T_seed = np.asarray(T_seed, dtype=np.float64)
        yaw0 = float(np.arctan2(T_seed[1, 0], T_seed[0, 0]))
        c0, s0 = np.cos(-yaw0), np.sin(-yaw0)
        R_tilt = np.array([[c0, -s0, 0.0], [s0, c0, 0.0], [0.0, 0.0, 1.0]]) @ T_seed[:3, :3]
        level = np.asarray(points_base, dtype=np.float64) @ R_tilt.T
        if len(level) < 10 or radius <= 0 or k <= 0:
            return []
        floor = float(np.quantile(level[:, 2], 0.05))
        pts = level[(level[:, 2] > floor + 0.25)
                    & (np.einsum("ij,ij->i", level[:, :2], level[:, :2]) < self.SCORE_RANGE ** 2), :2]
        if len(pts) < 10:
            return []
        # a seed beyond the padded field (far off the map) is searched from its nearest edge
        field, lo, res = self._wall_field(radius + self.SCORE_RANGE + 1.0)
        hi = lo + (np.array(field.shape) - 1) * res
        T_seed = T_seed.copy()
        T_seed[:2, 3] = np.clip(T_seed[:2, 3], lo + radius + self.SCORE_RANGE, hi - radius - self.SCORE_RANGE)
        pts = pts[np.linspace(0, len(pts) - 1, min(len(pts), self.SCORE_POINTS)).astype(int)]
        # positions on whole field cells (xy_step rounded to cells), so a pose's lookups are the
        # points' cell offsets added to its cell
        step = max(1, int(round(xy_step / res)))
        n = int(radius / (step * res))
        g = np.arange(-n, n + 1) * step
        gi, gj = np.meshgrid(g, g, indexing="ij")
        inside = (gi ** 2 + gj ** 2) * res * res <= radius * radius
        base = np.floor((T_seed[:2, 3] - lo) / res).astype(np.int64)
        cells = np.c_[gi[inside], gj[inside]] + base                   # (P, 2)
        H = field.shape[1]
        flat_field = field.ravel()
        yaws = np.radians(np.arange(0.0, 360.0, yaw_step_deg))
        scores = np.empty((len(yaws), len(cells)), dtype=np.float32)
        centre = (T_seed[:2, 3] - lo) / res - base                     # the seed within its cell
        for i, th in enumerate(yaws):
            c, s = np.cos(th), np.sin(th)
            off = np.floor(pts @ np.array([[c, s], [-s, c]]) / res + centre).astype(np.int64)   # (M, 2)
            flat_off = off[:, 0] * H + off[:, 1]                        # in the field: padded
            scores[i] = flat_field[(cells[:, 0] * H + cells[:, 1])[:, None] + flat_off[None, :]].mean(axis=1)
        order = np.argsort(scores, axis=None)[::-1]
        pos = (cells - base) * res + T_seed[:2, 3]
        picked: list[tuple[np.ndarray, float]] = []
        floor_score = self.KEEP_SCORE_RATIO * float(scores.flat[order[0]])
        for flat in order[:20000]:
            if scores.flat[flat] < floor_score:  # the rest fit much worse than the best: no ICP
                break
            i, j = np.unravel_index(flat, scores.shape)
            xy, th = pos[j], float(yaws[i])
            if all(np.linalg.norm(xy - q) > distinct_translation
                   or abs(float(wrap_angle(th - t))) > np.radians(distinct_rotation_deg) for q, t in picked):
                picked.append((xy, th))
                if len(picked) == k:
                    break
        out = []
        for xy, th in picked:
            c, s = np.cos(th), np.sin(th)
            T = np.eye(4)
            T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_tilt
            T[:2, 3] = xy
            T[2, 3] = T_seed[2, 3]
            out.append(T)
        return out

    def align(self, points_base: np.ndarray, T_init: np.ndarray,
              max_correspondence: float | None = None,
              max_iterations: int | None = None,
              stats: bool = True) -> tuple[np.ndarray, float, float, np.ndarray]:
        """Point-to-plane ICP of base-frame points to the map target.

        Args:
            points_base: (N, 3) float64, metres, base frame (already subsampled).
            T_init: (4, 4) initial ``T_map_base``.
            max_correspondence, max_iterations: default to the config values.
            stats: compute fitness / RMSE / correspondences at the final pose (one more
                nearest-neighbour query); False returns ``(T, nan, nan, empty)`` (the gate
                computes its own, :meth:`evaluate`).

        Returns:
            ``(T_map_base (4, 4), fitness, inlier_rmse, correspondences (K, 2) int)`` where fitness
            is the inlier fraction (nearest map point within ``max_correspondence``), inlier_rmse
            the RMS point-to-point distance of the inliers (metres, both as Open3D defines them)
            and correspondences pairs ``[source index, target index]`` at the final pose.
        """
        c = self.config
        d_max = float(c.max_correspondence if max_correspondence is None else max_correspondence)
        iters = int(c.max_iterations if max_iterations is None else max_iterations)
        if len(points_base) == 0:
            return np.asarray(T_init, dtype=np.float64).copy(), 0.0, float("inf"), np.zeros((0, 2), np.int64)
        if c.icp_method == "open3d":
            o3d, reg = self._o3d, self._reg
            source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_base))
            crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iters)
            res = reg.registration_icp(source, self._target, d_max, np.asarray(T_init, dtype=np.float64),
                                       reg.TransformationEstimationPointToPlane(), crit)
            return (np.asarray(res.transformation, dtype=np.float64).copy(), float(res.fitness),
                    float(res.inlier_rmse), np.asarray(res.correspondence_set, dtype=np.int64))
        return self._align_gauss_newton(points_base, np.asarray(T_init, dtype=np.float64), d_max, iters, stats)

    def _nearest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest target point of each query: (index (K,), squared distance (K,))."""
        o3c = self._o3d.core
        idx, d2 = self._nns.knn_search(o3c.Tensor(np.ascontiguousarray(q, dtype=np.float32)), 1)
        return idx.numpy().reshape(-1).astype(np.int64), d2.numpy().reshape(-1).astype(np.float64)

    def _align_gauss_newton(self, src: np.ndarray, T: np.ndarray, d_max: float, iters: int,
                            stats: bool = True) -> tuple[np.ndarray, float, float, np.ndarray]:
        """Point-to-plane Gauss-Newton ICP over the prebuilt Open3D NNS index.

        Same objective, correspondence rule (nearest map point within ``d_max``) and result
        definitions as ``registration_icp`` with ``TransformationEstimationPointToPlane``, but the
        nearest-neighbour index over the map is built once in ``__init__`` instead of on every call.
        """
        T = T.copy()
        tgt, nrm = self.points, self.normals
        d2_max = d_max * d_max
        self._last_query = None
        for _ in range(iters):
            p = src @ T[:3, :3].T + T[:3, 3]
            idx, d2 = self._nearest(p)
            ok = d2 <= d2_max
            if np.count_nonzero(ok) < 6:
                break
            pi, qi, ni = p[ok], tgt[idx[ok]], nrm[idx[ok]]
            ctr = T[:3, 3]
            r = np.einsum("ij,ij->i", pi - qi, ni)
            J = np.hstack([np.cross(pi - ctr, ni), ni])      # d r / d(omega, v) about ctr
            H = J.T @ J
            g = J.T @ r
            try:
                xi = -np.linalg.solve(H + 1e-9 * np.trace(H) * np.eye(6), g)
            except np.linalg.LinAlgError:
                break
            T_query = T
            dT = _se3_exp(xi[:3], xi[3:], ctr)
            T = dT @ T
            eps = self.config.icp_convergence
            if np.linalg.norm(xi[:3]) < eps and np.linalg.norm(xi[3:]) < eps:
                # converged: the step is below eps metres and eps radians; this last query (before
                # the step) can stand for the final pose in evaluate(reuse_last_query=True)
                self._last_query = (src, T_query, p, idx, d2)
                break
        if not stats:
            return T, float("nan"), float("nan"), np.zeros((0, 2), np.int64)
        p = src @ T[:3, :3].T + T[:3, 3]
        idx, d2 = self._nearest(p)
        ok = d2 <= d2_max
        k = int(np.count_nonzero(ok))
        fitness = k / len(src)
        rmse = float(np.sqrt(d2[ok].mean())) if k else float("inf")
        corr = np.column_stack([np.nonzero(ok)[0], idx[ok]]).astype(np.int64)
        return T, fitness, rmse, corr

    def evaluate(self, points_base: np.ndarray, T: np.ndarray,
                 reuse_last_query: bool = False) -> dict[str, Any]:
        """The gate's quantities for base-frame points at pose ``T`` (one nearest-neighbour query).

        Args:
            points_base: (N, 3) float64, metres, base frame.
            T: (4, 4) ``T_map_base``.
            reuse_last_query: when the last Gauss-Newton :meth:`align` of these same points
                converged, use its last nearest-neighbour query instead of a new one: it was made
                at the pose before the final step, which is below ``icp_convergence`` (1 mm /
                1 mrad), so the quantities are those of a pose within that of ``T`` (saves one of
                the ~6 queries of a tracked scan).

        Returns:
            dict with ``gate_distance`` (metres, ``gate_distance * voxel_size``), ``fitness``
            (fraction of points whose nearest map point is within it), ``inlier_rmse`` (metres,
            point-to-point RMS of those), ``rmse_ratio`` (``inlier_rmse / gate_distance``),
            ``conditioning`` (smallest / largest eigenvalue of the point-to-plane Gauss-Newton
            Hessian ``J^T J`` of the inliers, rows ``[(p - t) x n / L, n]`` with ``L`` the RMS
            lever arm, so rotation and translation are both unitless; ~0 when a direction is
            unconstrained, e.g. a scan of one wall) and ``correspondences`` ((K, 2) int64
            ``[source index, target index]``).
        """
        c = self.config
        d_gate = float(c.gate_distance * c.voxel_size)
        out: dict[str, Any] = {"gate_distance": d_gate, "fitness": 0.0, "inlier_rmse": float("inf"),
                               "rmse_ratio": float("inf"), "conditioning": 0.0,
                               "correspondences": np.zeros((0, 2), np.int64)}
        if len(points_base) == 0:
            return out
        last = getattr(self, "_last_query", None)
        if reuse_last_query and last is not None and last[0] is points_base:
            _, T, p, idx, d2 = last
        else:
            p = points_base @ T[:3, :3].T + T[:3, 3]
            idx, d2 = self._nearest(p)
        ok = d2 <= d_gate * d_gate
        k = int(np.count_nonzero(ok))
        out["fitness"] = k / len(points_base)
        out["correspondences"] = np.column_stack([np.nonzero(ok)[0], idx[ok]]).astype(np.int64)
        if k == 0:
            return out
        out["inlier_rmse"] = float(np.sqrt(d2[ok].mean()))
        out["rmse_ratio"] = out["inlier_rmse"] / d_gate
        if k >= 6:
            pi, ni = p[ok], self.normals[idx[ok]]
            arm = pi - T[:3, 3]
            L = max(float(np.sqrt((arm * arm).sum(axis=1).mean())), 1e-6)
            J = np.hstack([np.cross(arm, ni) / L, ni])
            w = np.linalg.eigvalsh(J.T @ J)
            out["conditioning"] = float(max(w[0], 0.0) / w[-1]) if w[-1] > 0 else 0.0
        return out

    def covariance(self, src_pts: np.ndarray, corr: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Point-to-plane pose covariance (6, 6): sigma^2 (J^T J)^-1, J rows = [n, (p - c) x n]."""
        if len(corr) < 6:
            return np.eye(6) * 1e3
        p = src_pts[corr[:, 0]] @ T[:3, :3].T + T[:3, 3]
        q = self.points[corr[:, 1]]
        n = self.normals[corr[:, 1]]
        res = np.einsum("ij,ij->i", p - q, n)
        J = np.hstack([n, np.cross(p - T[:3, 3], n)])
        H = J.T @ J
        dof = max(len(res) - 6, 1)
        sigma2 = max(float(res @ res) / dof, 1e-6)
        try:
            cov = sigma2 * np.linalg.inv(H + 1e-9 * np.eye(6))
        except np.linalg.LinAlgError:
            return np.eye(6) * 1e3
        cov = 0.5 * (cov + cov.T)
        return np.minimum(cov, 1e3) if np.all(np.isfinite(cov)) else np.eye(6) * 1e3


# ----------------------------------------------------------------------------- hypotheses
def pose_distance(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(translation metres, rotation degrees) between two (4, 4) poses."""
    dev = rigid_inverse(A) @ B
    ang = math.degrees(math.acos(float(np.clip((np.trace(dev[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return float(np.linalg.norm(dev[:3, 3])), ang


@dataclass
class Hypothesis:
    """One converged relocalization hypothesis.

    Attributes:
        T: (4, 4) ``T_map_base``.
        ev: :meth:`MapTarget.evaluate`'s quantities there.
        problems: the quality gate's reasons (empty: valid).
        plausible: near the seed (the caller's prior).
        from_seed_m, from_seed_deg: distance to the seed.
    """
    T: np.ndarray
    ev: dict
    problems: list
    plausible: bool
    from_seed_m: float
    from_seed_deg: float

    @property
    def score(self) -> float:
        """fitness - rmse_ratio (the localizer's ranking of alignments; ~0.9 for a right one)."""
        r = self.ev["rmse_ratio"]
        return float(self.ev["fitness"] - (r if math.isfinite(r) else 1.0))

    def where(self) -> str:
        x, y, _, yaw = matrix_to_xyzyaw(self.T)
        return (f"[{x:.2f}, {y:.2f}, yaw {math.degrees(yaw):.0f} deg] (score {self.score:.3f}, "
                f"{self.from_seed_m:.1f} m from the seed)")

    def describe(self) -> dict[str, Any]:
        """JSON-ready: ``pose`` [x, y, yaw], ``score``, ``fitness``, ``rmse_ratio``, ``valid``,
        ``plausible``, ``from_seed_m``, ``from_seed_deg``."""
        x, y, _, yaw = matrix_to_xyzyaw(self.T)
        return {"pose": [round(float(x), 3), round(float(y), 3), round(float(yaw), 3)],
                "score": round(self.score, 4), "fitness": round(float(self.ev["fitness"]), 4),
                "rmse_ratio": round(float(self.ev["rmse_ratio"]), 4), "valid": not self.problems,
                "plausible": bool(self.plausible), "from_seed_m": round(float(self.from_seed_m), 3),
                "from_seed_deg": round(float(self.from_seed_deg), 1)}


def verdict(hyps: list[Hypothesis], min_margin: float,
            trust: str) -> tuple[Hypothesis, bool, list[str], float]:
    """Which hypothesis, if any, is the pose: ``(chosen, accepted, problems, margin)``.

    ``hyps`` are distinct, best score first. The best plausible valid one is accepted unless
    another valid one scores within ``min_margin`` of it (plausible: a twin) or ``min_margin``
    more (implausible: the seed is inconsistent with the scan); then it is *ambiguous*. Without
    a plausible valid one, the best plausible (else any) one is rejected with its problems
    (``trust`` names the prior for an implausible one). ``margin``: the chosen one's score minus
    the next distinct one's (its own score without another).
    """
    cands = [h for h in hyps if h.plausible and not h.problems]
    if not cands:
        near = [h for h in hyps if h.plausible] or hyps
        h = max(near, key=lambda x: (not x.problems, x.score))
        problems = list(h.problems)
        if not h.plausible:
            problems.append(f"disagrees with the seed (pose uncertain) by {h.from_seed_m:.2f} m / "
                            f"{h.from_seed_deg:.1f} deg (> {trust})")
        better = [o for o in hyps if o is not h and not o.problems and o.score >= h.score + min_margin]
        if better:
            problems.append(f"ambiguous: the scan fits better at {better[0].where()} than near the seed")
        return h, False, problems, float("nan")
    best = cands[0]
    others = [h for h in hyps if h is not best]
    margin = best.score - (others[0].score if others else 0.0)
    rivals = [h for h in others if not h.problems and (
        (h.plausible and h.score > best.score - min_margin) or (not h.plausible and h.score >= best.score + min_margin))]
    if not rivals:
        return best, True, [], margin
    r = rivals[0]
    if r.plausible:
        why = (f"ambiguous: {best.where()} and {r.where()} fit alike (score margin {best.score - r.score:.3f} "
               f"< localization.min_margin {min_margin})")
    else:
        why = (f"ambiguous: the scan fits better at {r.where()} than near the seed at {best.where()} (score by "
               f"{r.score - best.score:.3f} >= localization.min_margin {min_margin}): the seed is inconsistent "
               f"with the scan")
    return best, False, [why], margin
