"""LiDAR localization in a Gaussian splat: KISS-ICP odometry + point-to-plane ICP to the means.

Frames (REP 105 style):

* ``map``  -- the splat's frame (metres).
* ``odom`` -- KISS-ICP's world frame: the pose of the lidar at the first scan KISS-ICP saw. It
  drifts slowly with respect to ``map``; :attr:`MapLocalizer.map_to_odom` is the correction
  ``T_map_odom`` that a ROS node publishes as the ``map -> odom`` transform.
* ``base`` -- the robot base; ``lidar`` -- the sensor. ``T_base_lidar`` is the fixed extrinsic
  (:attr:`LocalizationConfig.lidar_to_base`).

``T_a_b`` is a (4, 4) homogeneous transform taking coordinates in frame ``b`` to frame ``a``
(``p_a = T_a_b @ p_b``), i.e. the pose of ``b`` in ``a``.

One :meth:`MapLocalizer.update`:

1. range-filters the scan in the lidar frame and maps it to the base frame with the extrinsic;
2. KISS-ICP odometry (``kiss_icp.kiss_icp.KissICP``, fed the lidar-frame scan) gives
   ``T_odom_base``; the prediction is ``T_map_base = T_map_odom @ T_odom_base`` (without
   odometry: the last pose advanced by the last accepted inter-scan motion);
3. the scan, subsampled to one real point per ``voxel_size`` voxel, is aligned to the map target
   (opacity-filtered Gaussian means, one per ``map_voxel_size`` voxel, with the splat's own
   normals) by point-to-plane ICP seeded by the prediction. While the pose is uncertain (first
   scan after :meth:`~MapLocalizer.set_pose`, or after ``relocalize_after`` rejections in a row)
   coarse stages with larger correspondence distances run first, and after repeated rejections
   the last accepted pose is tried as a second seed;
4. a gate accepts the alignment -- then ``T_map_odom`` is re-anchored -- or rejects it with the
   reason: ``T_map_odom`` is kept and the returned pose is the prediction. Its quantities do not
   depend on the sensor's noise level (an absolute RMSE bound tuned on 1 cm simulated noise
   rejected every real Velodyne scan): inliers are scan points whose nearest map point lies within
   the gate distance ``gate_distance * voxel_size``; fitness = inlier fraction >= ``min_fitness``;
   inlier RMSE / gate distance <= ``max_rmse`` (real KITTI scans: fitness 0.92, ratio 0.32-0.34;
   wrong places 0.18-0.41 and 0.51-0.53); conditioning of the normalised point-to-plane Hessian
   >= ``min_conditioning`` (KITTI 0.13; a single wall ~0); and agreement with the prediction
   (``max_prediction_*``) while tracking, with the seed (``max_seed_*``) while uncertain.

While the pose is uncertain, ``search_radius > 0`` turns step 3 into relocalization with
hypotheses (:meth:`MapLocalizer._relocalize`): ICP also starts from the best distinct poses of a
correlative search of the scan's walls within ``search_radius`` of the seed (every yaw), and the
distinct converged poses are ranked by score = fitness - rmse_ratio. The best one *plausible*
under the seed (within ``seed_sigmas`` of an initialpose's covariance, else within
``max_seed_*``) is accepted only when it beats every other plausible one by ``min_margin`` and
no implausible one scores ``min_margin`` more; otherwise the scan is rejected as *ambiguous*
(a symmetric twin, or a seed the scan contradicts), and every hypothesis is reported
(:attr:`LocalizationResult.hypotheses`, ``margin``). A seed with a huge covariance (a fallback
start) makes every hypothesis plausible.

The prediction's odometry is the robot's own (``update(odom_pose=T_odom_base)``, REP 105 ``odom``;
``map_to_odom`` is then the correction between the map pose and it), else KISS-ICP's, else a
constant-velocity model.

Design notes (measured on the built-in scenes, see ``foci_ros/tools/bench_localization.py``):

* ``registration_icp`` builds a KD-tree over the whole target on every call (Open3D offers no
  way to pass a prebuilt one): 37 ms of a 42 ms call on the hall map (181k target points). The
  default ``icp_method="gauss_newton"`` therefore runs the same point-to-plane objective as a
  Gauss-Newton loop over an ``open3d.core.nns.NearestNeighborSearch`` index built once in
  ``__init__``; ``icp_method="open3d"`` keeps ``registration_icp`` (the results agree to < 5 mm).
* Map and scan are subsampled by keeping a real point per voxel (the most opaque Gaussian for
  the map), never the voxel centroid, which can lie off every surface where a voxel straddles
  both faces of a wall or a corner. The map voxel defaults to 0.1 m, not the scan's 0.25 m: with
  a 0.25 m map the pose error on the built-in scenes was 1-16 cm, and since Open3D's inlier RMSE
  is point-to-point, even a perfect alignment scores 0.10-0.15 m there, above the 0.08 m gate.
  At 0.1 m: 7-8 mm error, RMSE ~0.05 m.
* KISS-ICP quirks: ``KissICP.register_frame(frame, timestamps)`` calls ``timestamps.ravel()`` (None
  crashes: pass an empty array); ``KISSConfig()`` leaves ``mapping.voxel_size = None`` (only
  ``kiss_icp.config.load_config`` fills it in) and is a pydantic-settings model that also reads
  ``KISS_ICP_*`` environment variables, so the config is built field by field here. Its adaptive
  threshold starts at 2 m and, with a 30 m ``max_range``, a 2 deg prediction error counts as a
  1 m model error, so its correspondence distance stays metres wide for many scans. On these
  synthetic scenes (flat floor + 2 m walls, rings of a 32-beam lidar) its point-to-point ICP
  under-estimates translation by 20-40 % per scan (KISS-ICP alone drifts 0.85 m over a 3.8 m
  drive); the map ICP corrects that on every accepted scan. Fed foreign scans, its
  constant-velocity model can run away (tens of degrees); hence the second seed and the
  odometry restart on relocalization.

Open3D and kiss-icp are imported lazily inside the functions/classes that need them, so this
module imports with numpy alone.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .config import LocalizationConfig
from .registration import Hypothesis, MapTarget, pose_distance, verdict, voxel_subsample
from .geometry import matrix_to_xyzyaw, rigid_inverse, wrap_angle, xyzyaw_to_matrix

__all__ = [
    "LocalizationConfig",
    "LocalizationResult",
    "MapLocalizer",
    "localize_once",
    "voxel_subsample",
]


@dataclass
class LocalizationResult:
    """Outcome of one scan.

    Attributes:
        accepted: the map alignment passed the gate.
        pose: (4, 4) float64 ``T_map_base``: the ICP estimate if accepted, else the prediction
            (odometry, or constant velocity) from the last good ``T_map_odom``.
        pose_xyzyaw: (4,) float64 ``[x, y, z, yaw]`` of ``pose`` (metres, radians).
        fitness: inlier fraction of the ICP source points: nearest map point within the gate
            distance ``gate_distance * voxel_size``, in [0, 1].
        inlier_rmse: RMS point-to-point distance of those inliers, metres.
        reason: ``"ok"`` or why the scan was rejected.
        covariance: (6, 6) float64 pose covariance, order (x, y, z, rot_x, rot_y, rot_z), map-aligned
            axes about the base origin (ROS ``PoseWithCovariance`` convention), from the
            point-to-plane Gauss-Newton Hessian scaled by the residual variance; m^2 / rad^2.
            Large (1e3 on the diagonal) when no alignment was computed.
        time_s: wall-clock duration of ``update``, seconds.
        n_points: points of the scan used for the map ICP (after filtering and subsampling).
        stamp: the stamp passed to ``update`` (seconds) or None.
        odom_pose: (4, 4) ``T_odom_base`` of the odometry used (the robot's, or KISS-ICP's; None
            without odometry).
        conditioning: smallest / largest eigenvalue of the normalised point-to-plane Hessian at
            the final pose (see :meth:`MapLocalizer.evaluate`); NaN when not computed.
    """

    accepted: bool
    pose: np.ndarray
    pose_xyzyaw: np.ndarray
    fitness: float
    inlier_rmse: float
    reason: str
    covariance: np.ndarray
    time_s: float
    n_points: int = 0
    stamp: float | None = None
    odom_pose: np.ndarray | None = None
    conditioning: float = float("nan")
    #: relocalization only (the pose was uncertain and hypotheses were searched): every distinct
    #: hypothesis, best score first, as dicts ``pose`` ([x, y, yaw] metres / rad, map frame),
    #: ``score`` (fitness - rmse_ratio), ``fitness``, ``rmse_ratio``, ``valid`` (passes the
    #: quality gate), ``plausible`` (near the seed), ``from_seed_m``, ``from_seed_deg``; the
    #: score margin of the best plausible valid one over the next distinct one (NaN without a
    #: search); ``ambiguous``: rejected because another hypothesis fits as well (plausible) or
    #: better (implausible)
    hypotheses: list = dataclasses.field(default_factory=list)
    margin: float = float("nan")
    ambiguous: bool = False

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (arrays as nested lists; non-finite numbers as None)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, float) and not math.isfinite(v):
                v = None
            out[f.name] = v
        return out


def _as_pose(pose: np.ndarray | Sequence[float]) -> np.ndarray:
    """(4, 4) or (4,) xyzyaw -> validated (4, 4) rigid transform (rotation re-orthonormalised)."""
    a = np.asarray(pose, dtype=np.float64)
    if a.shape == (4,):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"pose must be finite, got {a}")
        return xyzyaw_to_matrix(a)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise ValueError(f"pose must be a finite (4, 4) matrix or (4,) [x, y, z, yaw], got shape {a.shape}")
    if not np.allclose(a[3], [0, 0, 0, 1]) or not np.allclose(a[:3, :3] @ a[:3, :3].T, np.eye(3), atol=1e-4):
        raise ValueError("pose is not a rigid transform")
    u, _, vt = np.linalg.svd(a[:3, :3])
    out = a.copy()
    out[:3, :3] = u @ vt
    return out


# ----------------------------------------------------------------------------- localizer
class MapLocalizer:
    """Localizes LiDAR scans against a Gaussian splat.

    Args:
        scene: the map; anything with ``means`` (N, 3) metres map frame, ``opacities`` (N,) and
            ``normals()`` -> (N, 3) (e.g. :class:`foci_ros.splat.GaussianScene`).
        config: parameters (validated).

    The map target is prepared once here: Gaussians with opacity >= ``min_opacity``, one per
    ``map_voxel_size`` voxel (the most opaque), with the splat's own normals (smallest axis of
    each Gaussian). Near-isotropic Gaussians, whose smallest axis is not a meaningful normal (e.g.
    a point-only PLY), get normals estimated from their neighbours instead.

    Raises:
        ValueError: bad config, or fewer than 10 usable Gaussians.
    """

    def __init__(self, scene: Any, config: LocalizationConfig | None = None) -> None:
        self.config = config if config is not None else LocalizationConfig()
        self.config.validate()
        self._T_base_lidar = self.config.T_base_lidar()
        self._T_lidar_base = rigid_inverse(self._T_base_lidar)

        self._map = MapTarget(scene, self.config)     # points, normals, NN index: built once
        self.n_map_points = self._map.n_points
        self.n_estimated_normals = self._map.n_estimated_normals

        self._kiss: Any = None
        self.reset()

    # ---------------------------------------------------------------- KISS-ICP
    def _make_kiss(self) -> Any:
        """A fresh ``KissICP`` pipeline configured from ``self.config``."""
        from kiss_icp.config import KISSConfig
        from kiss_icp.config.config import (AdaptiveThresholdConfig, DataConfig, MappingConfig,
                                            RegistrationConfig)
        from kiss_icp.kiss_icp import KissICP

        c = self.config
        # Build the pydantic models explicitly: KISSConfig() leaves mapping.voxel_size = None (only
        # kiss_icp.config.load_config fills it in) and would otherwise read KISS_ICP_* env vars.
        kcfg = KISSConfig(
            data=DataConfig(max_range=float(c.max_range), min_range=float(c.min_range),
                            deskew=bool(c.deskew)),
            mapping=MappingConfig(voxel_size=float(c.odom_voxel_size or c.voxel_size), max_points_per_voxel=20),
            registration=RegistrationConfig(max_num_iterations=500,
                                            convergence_criterion=float(c.odom_convergence),
                                            max_num_threads=0),
            adaptive_threshold=AdaptiveThresholdConfig(),
        )
        return KissICP(kcfg)

    # ---------------------------------------------------------------- public API
    @property
    def map_to_odom(self) -> np.ndarray:
        """(4, 4) ``T_map_odom`` (copy): the correction a ROS node publishes as map -> odom."""
        return self._T_map_odom.copy()

    @property
    def odom_to_base(self) -> np.ndarray:
        """(4, 4) ``T_odom_base`` (copy): KISS-ICP's pose after the last scan (composed with the
        extrinsic); without odometry (odom == map) the last accepted or seeded pose."""
        return self._T_odom_base.copy()

    @property
    def last_good(self) -> LocalizationResult | None:
        """The last accepted result, or None."""
        return self._last_good

    @property
    def target_points(self) -> np.ndarray:
        """(M, 3) float64 map target points (map frame, metres), e.g. for visualisation."""
        return self._map.points.copy()

    def set_pose(self, pose: np.ndarray | Sequence[float], odom_pose: np.ndarray | None = None,
                 covariance: np.ndarray | None = None) -> None:
        """Seed the localizer (e.g. from RViz ``initialpose``).

        Args:
            pose: (4, 4) ``T_map_base`` or (4,) ``[x, y, z, yaw]`` (metres, radians), map frame.
            odom_pose: optional (4, 4) ``T_odom_base`` of the robot's own odometry at the time
                ``pose`` refers to: ``T_map_odom = pose @ inv(odom_pose)`` and the next scans are
                expected with ``update(odom_pose=...)``.
            covariance: optional (6, 6) pose covariance of the seed (ROS order x, y, z, roll,
                pitch, yaw; m^2, rad^2), e.g. the initialpose's: relocalization hypotheses within
                ``seed_sigmas`` standard deviations (x, y, yaw) of the seed are plausible. None:
                the seed is trusted within ``max_seed_translation / _rotation``. A huge one says
                the seed carries no information (every hypothesis within ``search_radius``
                competes, e.g. a fallback start).

        Without ``odom_pose``: with KISS-ICP odometry, ``T_map_odom`` is set so that the current
        odometry pose maps to ``pose`` (odometry itself keeps running); without odometry the pose
        is taken as the last pose and the constant-velocity model is reset.
        """
        T = _as_pose(pose)
        self._seed_pose = T
        self._seed_cov = None
        if covariance is not None:
            cov = np.asarray(covariance, dtype=np.float64).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
            if np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > 1e-12):
                self._seed_cov = 0.5 * (cov + cov.T)
        if odom_pose is not None:
            ext = _as_pose(odom_pose)
            self._odom_source = "external"
            self._T_odom_base = ext
            self._T_map_odom = T @ rigid_inverse(ext)
        elif self._odom_source == "external" or (self._odom_source != "none" and self._kiss is not None):
            self._T_map_odom = T @ rigid_inverse(self._T_odom_base)
        else:
            self._T_odom_base = T
        self._velocity = np.eye(4)
        self._velocity_valid = False
        self._uncertain = True

    def reset(self) -> None:
        """Back to the state after construction: fresh KISS-ICP, identity pose and correction,
        no last good result."""
        self._kiss = self._make_kiss() if self.config.use_odometry else None
        self._T_map_odom = np.eye(4)
        # KISS-ICP's odom frame is the lidar pose of the first scan, so before any scan the base
        # sits at T_odom_base = T_lidar_base. Without odometry odom == map and this is the pose.
        self._T_odom_base = self._T_lidar_base.copy() if self._kiss is not None else np.eye(4)
        self._velocity = np.eye(4)
        self._velocity_valid = False
        self._uncertain = True           # run the coarse ICP stages on the next scan
        self._n_rejected = 0             # consecutive rejections
        self._last_good: LocalizationResult | None = None
        self._odom_source: str | None = None   # "external", "kiss_icp", "none"; None before a scan
        self._seed_pose: np.ndarray | None = None
        self._seed_cov: np.ndarray | None = None   # (3, 3) x, y, yaw of the seed, or None
        self.last_evaluation: dict[str, Any] = {}
        self.n_odometry_resets = 0

    def predict(self) -> np.ndarray:
        """(4, 4) predicted ``T_map_base`` for the next scan before it arrives.

        With odometry: ``T_map_odom @ T_odom_base`` at the last scan. Without: the last pose
        advanced by the last accepted inter-scan motion (constant velocity).
        """
        if self._odom_source == "external" or (self._odom_source != "none" and self._kiss is not None):
            return self._T_map_odom @ self._T_odom_base
        return self._T_odom_base @ self._velocity

    def update(self, points_lidar: np.ndarray, stamp: float | None = None,
               timestamps: np.ndarray | None = None,
               odom_pose: np.ndarray | None = None) -> LocalizationResult:
        """Localize one scan.

        Args:
            points_lidar: (N, 3) float, metres, lidar frame (extra columns are ignored;
                non-finite rows are dropped).
            stamp: scan time, seconds (recorded in the result; KISS-ICP needs none).
            timestamps: optional (N,) per-point times within the sweep (as KISS-ICP's deskewing
                takes them, e.g. normalised to [0, 1]); used only when ``config.deskew``.
            odom_pose: optional (4, 4) ``T_odom_base`` of the robot's own odometry (REP 105
                ``odom`` frame) at the scan's time. When given, it is the prediction's odometry and
                KISS-ICP is not run: ``map_to_odom`` is then the correction between the map pose
                and the robot's odometry. Switching between the robot's odometry and KISS-ICP
                (or none) re-anchors the correction at the last pose and re-runs the coarse stages.

        Returns:
            The :class:`LocalizationResult`. On acceptance ``map_to_odom`` is re-anchored so that
            odometry reproduces the ICP pose; on rejection it is unchanged.
        """
        t0 = time.perf_counter()
        c = self.config
        pts = np.asarray(points_lidar, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points_lidar must be (N, 3), got shape {pts.shape}")
        ext = None
        if odom_pose is not None:
            ext = _as_pose(odom_pose)
        source = "external" if ext is not None else ("kiss_icp" if self._kiss is not None else "none")
        if source != self._odom_source:
            self._switch_odometry(source, ext)
        pts = pts[:, :3]
        r2 = np.einsum("ij,ij->i", pts, pts)
        ok = np.isfinite(r2) & (r2 >= c.min_range ** 2) & (r2 <= c.max_range ** 2)
        ts = None
        if timestamps is not None:
            ts = np.asarray(timestamps, dtype=np.float64).reshape(-1)
            if ts.shape[0] != pts.shape[0]:
                raise ValueError(f"timestamps must be ({pts.shape[0]},), got {ts.shape}")
            ts = ts[ok]
        pts = pts[ok]

        if len(pts) < c.min_points:
            pred = self._T_map_odom @ ext if ext is not None else self.predict()
            return self._rejected(pred, f"too few points ({len(pts)} < {c.min_points}) in "
                                        f"[{c.min_range}, {c.max_range}] m", t0, stamp, len(pts))

        # 2) odometry -> prediction
        if ext is not None:
            self._T_odom_base = ext
            pred = self._T_map_odom @ ext
        elif self._kiss is not None:
            frame = np.ascontiguousarray(pts)
            deskew = ts is not None and c.deskew
            deskewed, _ = self._kiss.register_frame(frame, ts if deskew else np.zeros(0))
            if deskew:   # KISS-ICP returns the motion-compensated frame: align that to the map
                pts = np.asarray(deskewed, dtype=np.float64).reshape(-1, 3)
            self._T_odom_base = np.asarray(self._kiss.last_pose, dtype=np.float64) @ self._T_lidar_base
            pred = self._T_map_odom @ self._T_odom_base
        else:
            pred = self.predict()

        # 3) scan -> base frame, voxel subsample (capped), ICP to the map
        # (subsampled in the lidar frame: only the kept points are transformed)
        sel = voxel_subsample(pts, c.voxel_size)
        if len(sel) > c.max_icp_points:   # a fixed random subset: same scan -> same points
            sel = np.sort(np.random.default_rng(0).choice(sel, c.max_icp_points, replace=False))
        src_pts = pts[sel] @ self._T_base_lidar[:3, :3].T + self._T_base_lidar[:3, 3]
        relocalizing = self._n_rejected >= c.relocalize_after
        seeds = [pred]
        if relocalizing and self._last_good is not None:
            # Odometry fed with bad scans can run away (KISS-ICP's constant-velocity model keeps
            # integrating a bogus motion): also try the last accepted pose.
            seeds.append(self._last_good.pose)
        uncertain = self._uncertain or relocalizing
        if uncertain and c.search_radius > 0:
            return self._relocalize(src_pts, seeds, pred, pts, t0, stamp, ext, relocalizing)
        best: tuple | None = None
        for seed in seeds:
            T = seed
            if self._uncertain or relocalizing:
                for d in c.coarse_correspondences:
                    if d > c.max_correspondence:
                        T = self.align(src_pts, T, max_correspondence=float(d), stats=False)[0]
            T = self.align(src_pts, T, stats=False)[0]
            ev = self._map.evaluate(src_pts, T, reuse_last_query=True)
            problems = self._gate(ev, seed, T, uncertain)
            cand = (not problems, ev["fitness"] - ev["rmse_ratio"], T, ev, problems)
            if best is None or cand[:2] > best[:2]:
                best = cand
            if not problems:
                break
        assert best is not None
        _, _, T, ev, problems = best
        fitness, rmse, corr = ev["fitness"], ev["inlier_rmse"], ev["correspondences"]
        self.last_evaluation = {k: v for k, v in ev.items() if k != "correspondences"}

        # 4) gate
        if problems:
            return self._rejected(pred, "; ".join(problems), t0, stamp, len(src_pts),
                                  fitness=fitness, rmse=rmse, conditioning=ev["conditioning"])
        return self._accept(T, ev, src_pts, pred, pts, t0, stamp, ext, relocalizing)

    def _accept(self, T: np.ndarray, ev: dict[str, Any], src_pts: np.ndarray, pred: np.ndarray,
                pts: np.ndarray, t0: float, stamp: float | None, ext: np.ndarray | None,
                relocalizing: bool, hypotheses: list | None = None,
                margin: float = float("nan")) -> LocalizationResult:
        """Accept pose ``T`` (gate passed): re-anchor ``map_to_odom`` (restarting KISS-ICP when
        relocalizing put the pose far from its prediction) and return the result."""
        c = self.config
        fitness, rmse, corr = ev["fitness"], ev["inlier_rmse"], ev["correspondences"]
        T = _as_pose(T)
        cov = self._map.covariance(src_pts, corr, T)
        self._uncertain = False
        self._n_rejected = 0
        if self._odom_source in ("kiss_icp", "external"):
            dt, ang = pose_distance(pred, T)
            if self._kiss is not None and ext is None and relocalizing and (
                    dt > c.odom_reset_translation or ang > c.odom_reset_rotation):
                # The odometry was far off: its local map is polluted; restart it from this scan.
                self._kiss = self._make_kiss()
                self._kiss.register_frame(np.ascontiguousarray(pts), np.zeros(0))
                self._T_odom_base = np.asarray(self._kiss.last_pose, dtype=np.float64) @ self._T_lidar_base
                self.n_odometry_resets += 1
            self._T_map_odom = T @ rigid_inverse(self._T_odom_base)
        else:
            # The first accepted scan after set_pose also absorbs the seed's error: not a motion.
            self._velocity = rigid_inverse(self._T_odom_base) @ T if self._velocity_valid else np.eye(4)
            self._velocity_valid = True
            self._T_odom_base = T
        out = LocalizationResult(True, T, matrix_to_xyzyaw(T), fitness, rmse, "ok", cov,
                                 time.perf_counter() - t0, len(src_pts), stamp, self._odom_or_none(),
                                 conditioning=ev["conditioning"], hypotheses=hypotheses or [], margin=margin)
        self._last_good = out
        self._seed_cov = None
        return out

    # ---------------------------------------------------------------- relocalization
    def _relocalize(self, src_pts: np.ndarray, refs: list[np.ndarray], pred: np.ndarray, pts: np.ndarray,
                    t0: float, stamp: float | None, ext: np.ndarray | None,
                    relocalizing: bool) -> LocalizationResult:
        """The uncertain pose's hypotheses and their verdict.

        ICP (coarse stages, then fine) from each reference seed (``refs``: the prediction, the
        last accepted pose while relocalizing) and from the best distinct poses of the
        correlative search within ``search_radius`` of the first (:meth:`MapTarget.planar_candidates`);
        the converged poses are merged into distinct hypotheses (``distinct_translation /
        _rotation``). The best *plausible* (near a seed, see :meth:`_plausible`) hypothesis that
        passes the quality gate is accepted only if no other valid hypothesis fits as well
        (plausible: score within ``min_margin``) or clearly better (implausible: by ``min_margin``
        or more, the seed is then inconsistent with the scan); else the scan is rejected as
        ambiguous, with the hypotheses reported (:func:`foci_ros.registration.verdict`).
        """
        c = self.config
        starts = list(refs) + self._map.planar_candidates(
            src_pts, refs[0], c.search_radius, c.hypotheses, c.distinct_translation, c.distinct_rotation)
        hyps: list[Hypothesis] = []
        coarse = [float(d) for d in c.coarse_correspondences if d > c.max_correspondence]
        for n, T in enumerate(starts):
            # the seeds get every coarse stage; a search result lies within a grid step of its
            # optimum and gets the last one
            for d in (coarse if n < len(refs) else coarse[-1:]):
                T = self.align(src_pts, T, max_correspondence=d, stats=False)[0]
            T = self.align(src_pts, T, stats=False)[0]
            ev = self._map.evaluate(src_pts, T, reuse_last_query=True)
            h = Hypothesis(T, ev, self._quality(ev), *self._plausible(T, refs))
            same = next((i for i, o in enumerate(hyps) if self._same(o.T, T)), None)
            if same is None:
                hyps.append(h)
            elif (h.plausible, h.score) > (hyps[same].plausible, hyps[same].score):
                hyps[same] = h
        hyps.sort(key=lambda h: -h.score)
        report = [h.describe() for h in hyps]
        h, accepted, problems, margin = verdict(hyps, c.min_margin, self._trust_text())
        self.last_evaluation = {k: v for k, v in h.ev.items() if k != "correspondences"}
        if accepted:
            return self._accept(h.T, h.ev, src_pts, pred, pts, t0, stamp, ext, relocalizing,
                                hypotheses=report, margin=margin)
        return self._rejected(pred, "; ".join(problems), t0, stamp, len(src_pts), fitness=h.ev["fitness"],
                              rmse=h.ev["inlier_rmse"], conditioning=h.ev["conditioning"], hypotheses=report,
                              margin=margin, ambiguous=any(p.startswith("ambiguous") for p in problems))

    def _same(self, A: np.ndarray, B: np.ndarray) -> bool:
        """Whether two poses are one hypothesis (within ``distinct_translation / _rotation``)."""
        dt, da = pose_distance(A, B)
        return dt <= self.config.distinct_translation and da <= self.config.distinct_rotation

    def _plausible(self, T: np.ndarray, refs: list[np.ndarray]) -> tuple[bool, float, float]:
        """``(plausible, metres, degrees from the first seed)``: within ``seed_sigmas`` of the
        seed's covariance (x, y, yaw) when it came with one, else within ``max_seed_translation /
        _rotation`` of any reference seed."""
        c = self.config
        dt, da = pose_distance(refs[0], T)
        if self._seed_cov is not None:
            d = matrix_to_xyzyaw(T)[[0, 1, 3]] - matrix_to_xyzyaw(refs[0])[[0, 1, 3]]
            d[2] = float(wrap_angle(d[2]))
            m2 = float(d @ np.linalg.solve(self._seed_cov, d))
            return m2 <= c.seed_sigmas ** 2, dt, da
        ok = any(t <= c.max_seed_translation and a <= c.max_seed_rotation
                 for t, a in (pose_distance(r, T) for r in refs))
        return ok, dt, da

    def _trust_text(self) -> str:
        c = self.config
        if self._seed_cov is not None:
            return f"{c.seed_sigmas} sigma of the seed's covariance"
        return f"{c.max_seed_translation} m / {c.max_seed_rotation} deg"

    def _switch_odometry(self, source: str, ext: np.ndarray | None) -> None:
        """Change the odometry the prediction uses ("external", "kiss_icp", "none"): re-anchor
        ``T_map_odom`` at the current best pose and treat the pose as uncertain."""
        if self._odom_source is None:       # first scan: keep what set_pose / reset prepared
            self._odom_source = source
            if source == "external":
                # seeded: the odometry pose now is the seed; never seeded: odom starts as map
                self._T_map_odom = self._seed_pose @ rigid_inverse(ext) if self._seed_pose is not None else np.eye(4)
                self._T_odom_base = ext
            return
        current = self._last_good.pose if self._last_good is not None else self.predict()
        self._odom_source = source
        if source == "external":
            self._T_map_odom = current @ rigid_inverse(ext)
            self._T_odom_base = ext
        elif source == "kiss_icp":
            self._kiss = self._make_kiss()
            self._T_odom_base = self._T_lidar_base.copy()
            self._T_map_odom = current @ rigid_inverse(self._T_odom_base)
        else:
            self._T_map_odom = np.eye(4)
            self._T_odom_base = current
            self._velocity = np.eye(4)
            self._velocity_valid = False
        self._uncertain = True

    def align(self, points_base: np.ndarray, T_init: np.ndarray, max_correspondence: float | None = None,
              max_iterations: int | None = None,
              stats: bool = True) -> tuple[np.ndarray, float, float, np.ndarray]:
        """Point-to-plane ICP of base-frame points to the map (:meth:`MapTarget.align`)."""
        return self._map.align(points_base, T_init, max_correspondence, max_iterations, stats)

    def evaluate(self, points_base: np.ndarray, T: np.ndarray) -> dict[str, Any]:
        """The gate's quantities at pose ``T`` (:meth:`MapTarget.evaluate`)."""
        return self._map.evaluate(points_base, T)

    # ---------------------------------------------------------------- internals
    def _gate(self, ev: dict[str, Any], seed: np.ndarray, T: np.ndarray, uncertain: bool) -> list[str]:
        """Reasons the gate rejects an alignment (empty: accepted).

        ``ev`` is :meth:`evaluate`'s dict; ``seed`` the (4, 4) pose the ICP started from (the
        prediction while tracking), which ``T`` must agree with: within
        ``max_prediction_translation / _rotation`` while tracking, ``max_seed_translation /
        _rotation`` while ``uncertain``.
        """
        c = self.config
        problems = self._quality(ev)
        dt, ang = pose_distance(seed, T)
        if uncertain:
            lim_t, lim_r, what = c.max_seed_translation, c.max_seed_rotation, "seed (pose uncertain)"
        else:
            lim_t, lim_r, what = c.max_prediction_translation, c.max_prediction_rotation, "prediction"
        if dt > lim_t or ang > lim_r:
            problems.append(f"disagrees with the {what} by {dt:.2f} m / {ang:.1f} deg "
                            f"(> {lim_t} m / {lim_r} deg)")
        return problems

    def _quality(self, ev: dict[str, Any]) -> list[str]:
        """The gate's quality reasons (correspondences, fitness, RMSE, conditioning); empty: good."""
        c = self.config
        problems = []
        d = ev["gate_distance"]
        n_corr = len(ev["correspondences"])
        if n_corr < 6:
            problems.append(f"only {n_corr} correspondences within {d:.2f} m")
        if ev["fitness"] < c.min_fitness:
            problems.append(f"fitness {ev['fitness']:.3f} < min_fitness {c.min_fitness} "
                            f"(inliers within {d:.2f} m)")
        if not ev["rmse_ratio"] <= c.max_rmse:
            problems.append(f"inlier_rmse {ev['inlier_rmse']:.3f} m = {ev['rmse_ratio']:.2f} x the gate "
                            f"distance {d:.2f} m > max_rmse {c.max_rmse}")
        if n_corr >= 6 and not ev["conditioning"] >= c.min_conditioning:
            problems.append(f"degenerate: Hessian conditioning {ev['conditioning']:.2e} < min_conditioning "
                            f"{c.min_conditioning} (the scan does not constrain every direction)")
        return problems

    def _odom_or_none(self) -> np.ndarray | None:
        return self._T_odom_base.copy() if self._odom_source in ("kiss_icp", "external") else None

    def _rejected(self, pred: np.ndarray, reason: str, t0: float, stamp: float | None, n: int,
                  fitness: float = 0.0, rmse: float = float("inf"),
                  conditioning: float = float("nan"), hypotheses: list | None = None,
                  margin: float = float("nan"), ambiguous: bool = False) -> LocalizationResult:
        """A rejected result; the state (T_map_odom, last pose, velocity) is left unchanged."""
        self._n_rejected += 1
        return LocalizationResult(False, pred.copy(), matrix_to_xyzyaw(pred), fitness, rmse, reason,
                                  np.eye(6) * 1e3, time.perf_counter() - t0, n, stamp,
                                  self._odom_or_none(), conditioning=conditioning,
                                  hypotheses=hypotheses or [], margin=margin, ambiguous=ambiguous)

def localize_once(scene: Any, points: np.ndarray, init_xyzyaw: Sequence[float] | np.ndarray,
                  config: LocalizationConfig | None = None) -> LocalizationResult:
    """Localize a single scan from an initial guess (global ICP refinement, no odometry).

    Args:
        scene: the map (see :class:`MapLocalizer`).
        points: (N, 3) float, metres, lidar frame.
        init_xyzyaw: (4,) initial ``T_map_base`` as ``[x, y, z, yaw]`` (metres, radians).
        config: parameters (``use_odometry`` is ignored: one scan has no motion).

    Returns:
        The :class:`LocalizationResult`.
    """
    cfg = dataclasses.replace(config if config is not None else LocalizationConfig(), use_odometry=False)
    loc = MapLocalizer(scene, cfg)
    loc.set_pose(init_xyzyaw)
    return loc.update(points)
