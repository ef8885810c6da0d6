"""Every tunable parameter of foci_ros, with its default, description and valid range.

This module is where the defaults are declared. ``config/planner.yaml`` (a ROS 2 parameter file)
and ``docs/parameters.md`` are generated from it (tests check both are current), the ``foci`` CLI
reads the same file, and the ROS node declares one ROS parameter per field below with a
descriptor built from the same metadata.

Parameter names are ``group.field`` (e.g. ``limits.max_velocity``), which is how ROS 2 names
nested YAML keys.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A parameter value is missing, of the wrong type or outside its range."""


def param(default: Any, description: str, *, lo: float | None = None, hi: float | None = None,
          choices: tuple[str, ...] | None = None, read_only: bool = False, length: int | None = None):
    """Declare a dataclass field with its ROS-style descriptor metadata."""
    meta = {"description": description, "lo": lo, "hi": hi, "choices": choices,
            "read_only": read_only, "length": length}
    if isinstance(default, list):
        return field(default_factory=lambda d=tuple(default): list(d), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class SceneConfig:
    """How the splat is loaded and filtered."""
    splat_path: str = param("corridor", "Splat PLY path, or a built-in scene name (corridor, pillars, hall).")
    seed: int = param(0, "Seed of a built-in scene.", lo=0, hi=2**31 - 1)
    min_opacity: float = param(0.1, "Drop Gaussians with opacity below this (floaters).", lo=0.0, hi=1.0)
    max_scale: float = param(3.0, "Drop Gaussians whose largest std dev exceeds this, metres.", lo=1e-3, hi=1e4)
    scale: float = param(1.0, "Uniform scale applied to the PLY (non-metric captures).", lo=1e-6, hi=1e6)
    transform: list = param([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                            "Row-major 4x4 similarity transform PLY frame -> map frame.", length=16)
    crop_min: list = param([-1e4, -1e4, -1e4], "Crop box minimum corner in the map frame, metres.", length=3)
    crop_max: list = param([1e4, 1e4, 1e4], "Crop box maximum corner in the map frame, metres.", length=3)
    default_sigma: float = param(0.05, "Std dev for point-only PLYs (x y z only), metres.", lo=1e-4, hi=10.0)
    max_gaussians: int = param(5_000_000, "Refuse PLYs with more vertices than this (read from the header).",
                               lo=1, hi=100_000_000)
    knn: int = param(12, "Point-only maps (PLY x y z, PCD, .bin, .npy): each point's covariance from its k "
                     "nearest neighbours (flat along surfaces); 0 = isotropic default_sigma.", lo=0, hi=200)
    min_sigma: float = param(0.01, "Point-only maps with knn > 0: floor on every std dev, metres (map frame).",
                             lo=1e-4, hi=10.0)
    point_layout: str = param("auto", "Record layout of a .bin point map: auto = detected from the file size "
                              "and the attribute columns' ranges (refused when unclear); kitti = float32 x, y, "
                              "z, intensity; nuscenes = x, y, z, intensity, ring; scannet = x, y, z, r, g, b "
                              "(ScanNet, SUN RGB-D); xyz = x, y, z.",
                              choices=("auto", "kitti", "nuscenes", "scannet", "xyz"))
    terrain: bool = param(True, "Legged robots: Gaussians of the walkable surface (mean at or below the ground, "
                          "flat, normal near up; however large) are terrain, no obstacle for the cost, the A* "
                          "grid or the check (foci_ros/terrain.py).")
    terrain_max_tilt: float = param(45.0, "Terrain: a ground Gaussian's normal (its smallest axis) is within this "
                                    "many degrees of up.", lo=0.0, hi=90.0)
    terrain_flatness: float = param(0.3, "Terrain: a ground Gaussian is flat, its smallest sigma at most this "
                                    "times its middle one.", lo=0.0, hi=1.0)
    terrain_tolerance: float = param(0.05, "Terrain: a ground Gaussian's mean lies at most this far above the "
                                     "surface (a height map of the flat, up-facing opaque Gaussians within "
                                     "collision.step_height of z = 0), metres.", lo=0.0, hi=10.0)
    terrain_cell: float = param(1.0, "Terrain: edge of the height map's columns, metres.", lo=0.05, hi=100.0)


@dataclass
class RobotConfig:
    """The robot model and how it moves."""
    model_file: str = param("", "Robot model YAML (Gaussians + box); empty = built-in ANYmal.")
    legged: bool = param(True, "Legged robot: fixed planning height and 2D A*; false = flying robot, 3D.")
    planning_height: float = param(0.55, "Base height above the map's z = 0 for legged robots, metres.",
                                   lo=-1e3, hi=1e3)


@dataclass
class TrajectoryConfig:
    """Spline discretisation."""
    control_points: int = param(0, "Number of control points H; 0 = from the path length.", lo=0, hi=200)
    control_point_spacing: float = param(0.6, "Path length per spline segment when control_points = 0, metres.",
                                         lo=0.05, hi=100.0)
    samples: int = param(0, "Collision samples K along the spline; 0 = from sample_spacing.", lo=0, hi=5000)
    sample_spacing: float = param(0.2, "Path length per collision sample when samples = 0, metres.",
                                  lo=0.01, hi=10.0)
    min_samples: int = param(40, "Lower bound on K when samples = 0.", lo=2, hi=5000)
    speed_ratio: float = param(0.7, "Duration = guess length / (speed_ratio * max_velocity).", lo=0.05, hi=1.0)
    replan_shift_segments: int = param(4, "Replans drop the passed control points this many at a time (the "
                                       "start may lie in the first this-many segments): a new NLP shape, "
                                       "i.e. a solver build, every this many segments.", lo=1, hi=50)


@dataclass
class LimitsConfig:
    """Dynamic limits, enforced on MINVO hull vertices of every segment."""
    max_velocity: float = param(1.0, "Maximum horizontal speed, m/s.", lo=1e-3, hi=100.0)
    max_acceleration: float = param(1.0, "Maximum horizontal acceleration, m/s^2.", lo=1e-3, hi=100.0)
    max_yaw_rate: float = param(1.0, "Maximum |yaw rate|, rad/s.", lo=1e-3, hi=100.0)
    max_yaw_acceleration: float = param(2.0, "Maximum |yaw acceleration|, rad/s^2.", lo=1e-3, hi=1000.0)


@dataclass
class WeightsConfig:
    """Objective weights: collision * overlap + jerk * sum |jerk|^2 + goal * |x_K - goal|^2."""
    collision: float = param(40.0, "Weight of the collision overlap integral.", lo=0.0, hi=1e9)
    jerk: float = param(0.1, "Weight of the squared jerk.", lo=0.0, hi=1e9)
    goal: float = param(40.0, "Weight of the squared distance of the end point to the goal.", lo=0.0, hi=1e9)


@dataclass
class GoalConfig:
    """How exactly the goal must be reached."""
    position_tolerance: float = param(0.02, "Hard bound on the end point's distance to the goal, metres.",
                                      lo=1e-4, hi=100.0)
    yaw_tolerance: float = param(0.05, "Hard bound on the end yaw's difference to the goal yaw, rad.",
                                 lo=1e-4, hi=math.pi)
    search_radius: float = param(0.5, "An occupied goal is replaced by the nearest free pose (same yaw) "
                                 "within this distance, metres (Nav2 planners' tolerance); 0 = "
                                 "GOAL_OCCUPIED at once.", lo=0.0, hi=100.0)


@dataclass
class CollisionConfig:
    """The overlap-integral evaluation."""
    device: str = param("auto", "Warp device for the collision kernels.", choices=("auto", "cpu", "cuda"),
                        read_only=True)
    tolerance: float = param(1e-8, "Cull pairs whose exp(-d^2/2 lambda_max) is below this (relative cut).",
                             lo=0.0, hi=0.1)
    step_height: float = param(0.2, "Legged robots: Gaussians entirely below this height above z = 0 "
                               "(z + 3 sigma_z) are terrain for the legs, left out of the overlap cost "
                               "(the clearance check still sees them); negative = keep all.", lo=-1e3, hi=1e3)
    robot_padding: float = param(-1.0, "The cost's robot Gaussians are grown so that their 2-sigma surfaces lie "
                                 "this much farther out, metres (the optimiser keeps this margin before the "
                                 "check asks for it); negative = check.min_clearance.", lo=-1.0, hi=5.0)
    merge_size: float = param(0.1, "The cost (peak measures) merges the Gaussians smaller than this (largest "
                              "sigma) in each cube of this edge into one, moment-matched: dense captures need far "
                              "fewer pairs per evaluation (foci_ros/merge.py); metres, 0 = off. The check judges "
                              "every Gaussian.",
                              lo=0.0, hi=10.0)
    merge_counts: bool = param(False, "A merged Gaussian counts as its members (true) or once (false: the cost "
                               "sees occupied cubes, however densely a capture covers a surface, so a thin rail "
                               "weighs like the wall beside it).")
    freeze_yaw: bool = param(False, "Keep yaw constant at the start yaw (fixed-orientation ablation).")
    measure: str = param("peak", "Collision measure per robot/environment Gaussian pair: 'integral' = "
                         "the paper's overlap integral N(d; 0, Sigma_i + Sigma_j); 'peak' = "
                         "exp(-d^T (Sigma_i + Sigma_j)^-1 d / 2) / ((2 pi)^1.5 sqrt(det Sigma_j)), which "
                         "does not fade with the environment Gaussian's size (every kept Gaussian a wall, "
                         "as the clearance check sees it); 'peak_opacity' = the same times the opacity "
                         "(what rendering sees).", choices=("integral", "peak", "peak_opacity"))


@dataclass
class GuessConfig:
    """Voxel A* initial guess."""
    voxel_size: float = param(0.2, "Occupancy voxel edge, metres.", lo=0.02, hi=10.0)
    inflation: float = param(0.1, "Extra inflation beyond the robot's half width, metres.", lo=0.0, hi=10.0)
    max_cells: int = param(20_000_000, "Refuse grids with more cells than this.", lo=1000, hi=1_000_000_000)
    occupancy: str = param("extent", "A* occupancy: 'extent' = every cell whose centre column (body-height "
                           "slab) a Gaussian's check.sigma_extent ellipsoid reaches; 'means' = only cells "
                           "holding a mean.", choices=("extent", "means"))
    unmapped: str = param("blocked", "Legged robots: cells of the A* grid and the passage search with no mapped "
                          "ground under them (no Gaussian within 0.2 m of z = 0 within ground_radius, the test "
                          "of foci inspect's free poses) are 'blocked' (a scan's surroundings are unknown, not "
                          "free: paths stay over the mapped floor) or 'free'.", choices=("blocked", "free"))
    ground_radius: float = param(0.5, "How far from a ground Gaussian the ground counts as mapped, metres.",
                                 lo=0.01, hi=100.0)
    passage: bool = param(True, "Legged robots: when the A* finds no path (it inflates by half the body width "
                          "plus inflation, on voxel_size cells, and so closes passages the body passes turned "
                          "along them), search where the body box itself fits, over (x, y, yaw) on a "
                          "passage_voxel grid, before answering NO_VALID_PATH (which then names the narrowest "
                          "place of the widest route and its free half-width); after failed attempts through a "
                          "passage (the first on a passage guess, all but the last on an A* guess), the "
                          "search's guess that turns in place where the passage needs it.")
    passage_voxel: float = param(0.05, "Cell of the passage search's body-height grid, metres (a 0.7 m passage "
                                 "leaves the 0.5 m wide body 0.1 m each side).", lo=0.01, hi=1.0)
    passage_yaws: int = param(32, "Yaws of the passage search over a full turn.", lo=8, hi=256)
    passage_margin: float = param(2.0, "The passage search looks this far around the box of start and goal, "
                                  "metres.", lo=0.0, hi=100.0)
    passage_max_nodes: int = param(4_000_000, "Cap on the passage search's cells x yaws; a larger window is "
                                   "searched on coarser cells (x 1.5 at a time).", lo=10_000, hi=1_000_000_000)


@dataclass
class IpoptConfig:
    """IPOPT options (MUMPS: HSL solvers are not available)."""
    max_iter: int = param(150, "Maximum IPOPT iterations.", lo=1, hi=100000)
    tol: float = param(1e-3, "IPOPT tol.", lo=1e-12, hi=1e3)
    acceptable_tol: float = param(1e3, "IPOPT acceptable_tol.", lo=1e-12, hi=1e9)
    acceptable_iter: int = param(3, "IPOPT acceptable_iter.", lo=0, hi=1000)
    constr_viol_tol: float = param(1e-3, "IPOPT constr_viol_tol.", lo=1e-12, hi=1e3)
    acceptable_constr_viol_tol: float = param(1e-3, "IPOPT acceptable_constr_viol_tol.", lo=1e-12, hi=1e3)
    acceptable_obj_change_tol: float = param(1e-3, "IPOPT acceptable_obj_change_tol: stop once the objective "
                                             "stagnates (relative change) while feasible.", lo=0.0, hi=1e3)
    linear_solver: str = param("mumps", "IPOPT linear solver.", choices=("mumps",))
    hessian_approximation: str = param("limited-memory", "IPOPT hessian_approximation: 'limited-memory' "
                                       "(L-BFGS) or 'exact' (exact for the jerk, goal and constraint "
                                       "terms, per-point Gauss-Newton blocks for the overlap).",
                                       choices=("limited-memory", "exact"))
    mu_strategy: str = param("adaptive", "IPOPT mu_strategy.", choices=("monotone", "adaptive"))
    mu_oracle: str = param("loqo", "IPOPT mu_oracle for the adaptive strategy (loqo: cheaper and fewer "
                           "iterations here than quality-function).",
                           choices=("loqo", "probing", "quality-function"))
    limited_memory_max_history: int = param(5, "IPOPT L-BFGS history length (shorter: a few more iterations, "
                                            "each cheaper; docs/benchmarks.md has the measurement).", lo=1, hi=500)
    print_level: int = param(0, "IPOPT print_level.", lo=0, hi=12)
    nlp_scaling_method: str = param("gradient-based", "IPOPT nlp_scaling_method (equilibration-based needs "
                                    "HSL's MC19, not available here).", choices=("gradient-based", "none"))
    expression_graph: str = param("sx", "CasADi symbols of everything but the overlap callback: 'sx' "
                                  "(one SX function, less overhead per iteration) or 'mx'.",
                                  choices=("sx", "mx"))
    warm_start_push: float = param(1e-6, "Warm starts (replanning): IPOPT warm_start_*bound_push/frac, "
                                   "how far the given point and multipliers are pushed off the bounds.",
                                   lo=1e-12, hi=0.5)
    warm_start_mu_init: float = param(1e-3, "Warm starts: IPOPT mu_init (initial barrier parameter).",
                                      lo=1e-12, hi=1e3)
    warm_start_acceptable_iter: int = param(1, "Warm starts: IPOPT acceptable_iter (consecutive acceptable "
                                            "iterates before it stops).", lo=0, hi=1000)


@dataclass
class CheckConfig:
    """Independent clearance check of every published path."""
    sigma_extent: float = param(2.0, "Environment Gaussians are ellipsoids of this many sigmas.", lo=0.5, hi=5.0)
    min_opacity: float = param(0.3, "Gaussians fainter than this (or than scene.min_opacity) are no obstacles: "
                               "not in the check, the A* grid or the collision cost (the faint floaters of "
                               "real captures; docs/evaluation.md says why 0.3).", lo=0.0, hi=1.0)
    min_clearance: float = param(0.05, "Required clearance between the box and the ellipsoids, metres: the "
                                 "margin a robot tracking its path needs (the cost keeps it too, see "
                                 "collision.robot_padding; docs/evaluation.md has what it costs).",
                                 lo=-1.0, hi=10.0)
    narrow_min_clearance: float = param(0.0, "A full plan whose every attempt missed min_clearance but whose best "
                                        "trajectory keeps at least this much (and passes every other check) is "
                                        "published, its answer saying the margin did not fit (a doorway or a "
                                        "gap between furniture the body passes with less); metres, at most "
                                        "min_clearance (= min_clearance: no such plans).", lo=-1.0, hi=10.0)
    sample_spacing: float = param(0.05, "Check the box every this many metres (and 3 degrees) along the path.",
                                  lo=0.005, hi=1.0)
    footprint_distance: float = param(1.0, "Footprint clearing: Gaussians fainter than footprint_max_opacity "
                                      "that overlap the box at the start pose are ignored (cost, check, "
                                      "A*) while the robot leaves them: on the leading poses within this "
                                      "distance of the start that are not deeper in them; metres, 0 = off.",
                                      lo=0.0, hi=10.0)
    footprint_max_opacity: float = param(0.5, "Only Gaussians with opacity below this are cleared from the "
                                         "start footprint (an opaque one is a wall: START_OCCUPIED).",
                                         lo=0.0, hi=1.01)

    def validate(self) -> None:
        """Check every field and the cross-field rules; raises ConfigError naming the field."""
        _validate_group("check", self)
        if self.narrow_min_clearance > self.min_clearance:
            raise ConfigError(f"check.narrow_min_clearance ({self.narrow_min_clearance}) must be at most "
                              f"check.min_clearance ({self.min_clearance})")


@dataclass
class PlanningConfig:
    """Retry policy and budgets."""
    time_budget: float = param(5.0, "Wall-clock budget for one goal, seconds; bounds every IPOPT solve too "
                               "(its stop callback and max_wall_time).", lo=0.1, hi=3600.0)
    max_attempts: int = param(4, "Optimisation attempts per goal: after a trajectory the check finds too close, the "
                              "next attempt weighs the Gaussians it named more (planning.weight_escalation), "
                              "then re-routes the guess around them; after any other failure, more control points "
                              "and a heavier collision weight.", lo=1, hi=20)
    weight_escalation: float = param(5.0, "Collision weight factor between attempts.", lo=1.0, hi=1000.0)
    replan_rate: float = param(0.0, "Receding-horizon replanning while a goal is active, Hz; 0 = off (plan "
                               "once per goal).", lo=0.0, hi=100.0)
    replan_time_budget: float = param(0.5, "Wall-clock budget of one replan's IPOPT solve, seconds (a replan "
                                      "over budget is not published; the current trajectory stays).",
                                      lo=0.01, hi=60.0)
    replan_max_iter: int = param(5, "IPOPT iterations of one warm-started replan (real-time iterations: "
                                 "the iterate is judged by the independent check like any other).",
                                 lo=1, hi=10000)
    replan_horizon: float = param(4.0, "Replans re-optimise the control points of the next this many "
                                  "seconds; later ones stay exactly as they were (0 = the whole remaining "
                                  "trajectory).", lo=0.0, hi=3600.0)
    replan_max_drift: float = param(0.25, "Replans start from the executing trajectory's state at the switch "
                                    "time while the measured pose is within this distance of it; farther, "
                                    "a full plan from the measured pose replaces it, metres.", lo=0.0, hi=100.0)
    cpu_threads: int = param(1, "Threads of each BLAS / OpenMP pool in the planner's process (CasADi's, "
                             "numpy's and SciPy's OpenBLAS; OpenMP of the calling thread), set when the "
                             "optimiser is made and when a solver is built: the planner's matrices are "
                             "small, and a product split over a wide pool costs more in waking and "
                             "spinning workers than it saves (the hall's guess fit); 0 = the libraries' "
                             "own sizes (one per core, or OPENBLAS_NUM_THREADS / OMP_NUM_THREADS).",
                             lo=0, hi=1024)
    replan_continuity_tolerance: float = param(0.01, "A replan is published only if its position at the "
                                               "switch time is within this of the executing trajectory's "
                                               "(metres; velocity: 10x this in m/s, yaw: this in rad).",
                                               lo=1e-6, hi=1.0)


_IDENTITY16 = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]


@dataclass
class LocalizationConfig:
    """LiDAR localization in the splat (KISS-ICP odometry + point-to-plane ICP to the Gaussian means).

    The one localization config: the node declares these as ``localization.*`` parameters and
    :class:`foci_ros.localization.MapLocalizer` takes it as it is.
    """
    enabled: bool = param(True, "Localize from LiDAR scans on 'points'.")
    voxel_size: float = param(0.25, "Scan voxel subsampling for map ICP, and KISS-ICP's voxel size, metres.",
                              lo=0.01, hi=10.0)
    min_range: float = param(0.5, "Drop scan points closer than this to the lidar (robot body), metres.",
                             lo=0.0, hi=100.0)
    max_range: float = param(30.0, "Drop scan points farther than this from the lidar, metres.", lo=0.1, hi=1000.0)
    max_correspondence: float = param(0.5, "ICP correspondence distance (also defines inliers), metres.",
                                      lo=0.01, hi=10.0)
    max_iterations: int = param(30, "Maximum ICP iterations (per stage).", lo=1, hi=1000)
    icp_convergence: float = param(1e-3, "Gauss-Newton map ICP stops once a step is below this, in metres "
                                   "and radians (the linear tail then leaves < 1 mm).", lo=1e-8, hi=0.1)
    gate_distance: float = param(2.0, "Gate correspondence distance as a multiple of voxel_size: a scan point "
                                 "is an inlier when its nearest map point is within gate_distance * "
                                 "voxel_size (independent of the sensor's noise level).", lo=0.5, hi=20.0)
    min_fitness: float = param(0.5, "Gate: inlier fraction of the scan (at the gate distance) must be >= this.",
                               lo=0.0, hi=1.0)
    max_rmse: float = param(0.42, "Gate: inlier RMSE divided by the gate distance must be <= this (unitless; "
                            "docs/benchmarks.md has the values of right and wrong alignments).", lo=0.0, hi=1.0)
    min_conditioning: float = param(0.005, "Gate: smallest / largest eigenvalue of the point-to-plane ICP "
                                    "Hessian (rotation columns scaled by the RMS lever arm) must be >= this; "
                                    "below it the scan does not constrain every direction (docs/benchmarks.md "
                                    "has measured values).",
                                    lo=0.0, hi=1.0)
    max_prediction_translation: float = param(1.0, "Gate while tracking: reject an alignment farther than "
                                              "this from the odometry / constant-velocity prediction, "
                                              "metres.", lo=0.0, hi=1e3)
    max_prediction_rotation: float = param(15.0, "Same, for the rotation, degrees.", lo=0.0, hi=180.0)
    max_seed_translation: float = param(3.0, "Gate while the pose is uncertain (after a pose reset, or "
                                        "relocalizing): no alignment farther than this from its seed is "
                                        "accepted, metres (a seed without a covariance: the region where "
                                        "hypotheses are plausible, see min_margin).", lo=0.0, hi=1e4)
    max_seed_rotation: float = param(45.0, "Same, for the rotation, degrees.", lo=0.0, hi=180.0)
    search_radius: float = param(5.0, "While the pose is uncertain, relocalization hypotheses are also "
                                 "searched this far from the seed, at every yaw (a correlative search of "
                                 "the scan's walls, then ICP from the best distinct ones), metres; 0 = "
                                 "the seed and the last accepted pose only.", lo=0.0, hi=1e3)
    hypotheses: int = param(4, "Distinct search results refined by ICP per uncertain scan.", lo=1, hi=64)
    min_margin: float = param(0.1, "An uncertain pose is accepted only when its score (fitness - rmse_ratio) "
                              "beats every other distinct plausible hypothesis's by this much (see "
                              "seed_sigmas) and no implausible one scores this much more; else the scan "
                              "is 'ambiguous' and rejected.", lo=0.0, hi=2.0)
    distinct_translation: float = param(0.5, "Hypotheses farther apart than this are distinct, metres.",
                                        lo=0.01, hi=100.0)
    distinct_rotation: float = param(20.0, "Or farther apart than this, degrees.", lo=0.1, hi=180.0)
    seed_sigmas: float = param(3.0, "A hypothesis is plausible when within this many standard deviations "
                               "(x, y, yaw) of a seed given with a covariance (initialpose); a seed "
                               "without one is trusted within max_seed_translation / _rotation.",
                               lo=0.1, hi=100.0)
    max_icp_points: int = param(5000, "Map ICP uses at most this many of the voxel-subsampled scan points "
                                "(a fixed random subset); bounds the time per scan.", lo=100, hi=10**7)
    odom_voxel_size: float = param(0.0, "KISS-ICP's voxel size, metres; 0 = voxel_size. Outdoor LiDAR (KITTI): "
                                   "1.0 (kiss-icp's own default for 100 m range).", lo=0.0, hi=10.0)
    use_odometry: bool = param(True, "KISS-ICP odometry between scans (else constant-velocity prediction).")
    lidar_to_base: list = param(_IDENTITY16, "Row-major 4x4 extrinsic T_base_lidar (LiDAR pose in the base "
                                "frame).", length=16)
    min_opacity: float = param(0.1, "Map target: ignore Gaussians with opacity below this.", lo=0.0, hi=1.0)
    map_voxel_size: float = param(0.1, "Map target voxel subsampling (one Gaussian kept per voxel), metres; "
                                  "0 keeps every Gaussian.", lo=0.0, hi=5.0)
    icp_method: str = param("gauss_newton", "Map ICP: 'gauss_newton' (point-to-plane Gauss-Newton over an "
                            "index built once) or 'open3d' (registration_icp, which rebuilds a KD-tree over "
                            "the whole map on every call).", choices=("gauss_newton", "open3d"))
    coarse_correspondences: list = param([2.0, 1.0], "Correspondence distances (metres, decreasing) of coarse "
                                         "ICP stages run while the pose is uncertain (first scan after a pose "
                                         "reset, after relocalize_after rejections). Empty: never.")
    relocalize_after: int = param(3, "Consecutive rejected scans after which the coarse stages run, from the "
                                  "odometry prediction and from the last accepted pose.", lo=1, hi=10**6)
    min_points: int = param(100, "Reject scans with fewer points than this after filtering.", lo=3, hi=10**7)
    odom_convergence: float = param(1e-3, "KISS-ICP registration convergence criterion (norm of the last ICP "
                                    "step); kiss-icp's 1e-4 doubles its time for no gain once the map ICP "
                                    "refines every scan.", lo=1e-8, hi=1.0)
    odom_reset_translation: float = param(0.5, "Restart KISS-ICP when, while relocalizing, the accepted pose is "
                                          "farther than this from its prediction, metres.", lo=0.0, hi=1e3)
    odom_reset_rotation: float = param(10.0, "Same, for the rotation between prediction and accepted pose, "
                                       "degrees.", lo=0.0, hi=180.0)
    deskew: bool = param(False, "KISS-ICP motion compensation; needs per-point timestamps.")
    max_age: float = param(5.0, "A localization estimate (map->odom correction, or the pose without "
                           "odometry) expires this many seconds after its scan; plans then need a new "
                           "scan or initialpose.", lo=0.01, hi=1e6)
    lidar_frame: str = param("lidar", "Frame of the LiDAR (lidar_to_base is its pose in the base frame). "
                             "Scans in another frame are transformed by TF where tf2_ros imports, "
                             "else rejected.")

    def validate(self) -> None:
        """Check every field and the cross-field rules; raises ConfigError naming the field."""
        _validate_group("localization", self)
        if any(v <= 0 for v in self.coarse_correspondences):
            raise ConfigError(f"localization.coarse_correspondences: expected positive distances, "
                              f"got {self.coarse_correspondences!r}")
        if self.min_range >= self.max_range:
            raise ConfigError(f"localization.min_range ({self.min_range}) must be < max_range ({self.max_range})")
        T = self.T_base_lidar()
        R = T[:3, :3]
        if not (np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.allclose(T[3], [0, 0, 0, 1])
                and np.linalg.det(R) > 0):
            raise ConfigError("localization.lidar_to_base is not a rigid transform (rotation + translation)")

    def T_base_lidar(self) -> np.ndarray:
        """The extrinsic as a (4, 4) float64 array (lidar -> base)."""
        return np.asarray(self.lidar_to_base, dtype=np.float64).reshape(4, 4).copy()


@dataclass
class LiveConfig:
    """Live obstacle layer: scan points the static map does not explain, kept as voxel Gaussians.

    The one live-layer config: the node declares these as ``live.*`` parameters and
    :class:`foci_ros.live.LiveLayer` takes it as it is. Measured with
    ``python -m foci_ros.tools.bench_live`` (simulated 29k-point scans, this 2-core CPU).
    """
    enabled: bool = param(True, "Build the live obstacle layer from every accepted LiDAR scan (static "
                          "scene: ~2.5 ms of one core per scan, measured).")
    voxel_size: float = param(0.1, "Edge of the layer's voxels (one Gaussian per obstacle voxel), metres "
                              "(0.15: the robot kept 17 cm from a box instead of 13 cm).", lo=0.02, hi=2.0)
    min_hits: int = param(3, "A voxel becomes an obstacle once its evidence (scan points in it, summed over "
                          "scans, minus the beams that passed through it) reaches this.", lo=1, hi=10000)
    max_hits: int = param(10, "Evidence cap: an obstacle voxel is cleared after this many beams passed "
                          "through it in scans that did not hit it (>= min_hits).", lo=1, hi=100000)
    decay_time: float = param(5.0, "Voxels not hit for this long are dropped (out of view, occluded: the "
                              "blind zone next to the robot is remembered this long), seconds.",
                              lo=0.05, hi=1e5)
    static_distance: float = param(0.1, "Points within this distance of a kept static Gaussian's "
                                   "check.sigma_extent ellipsoid are explained by the map (no evidence), "
                                   "metres, resolved to ~static_distance (measured: 0.1 leaves no false "
                                   "obstacle with 3 cm / 0.3 deg pose error; 0.05 makes 3-7 % of the "
                                   "points false; 0.15 hides a box's lowest 0.1 m).", lo=0.0, hi=5.0)
    ground_height: float = param(0.2, "Points lower than this above the ground are terrain for the legs "
                                 "(no evidence); the ground under a point is the lower of the map's z = 0 "
                                 "and the lowest kept static Gaussian in its ground_cell column, metres.",
                                 lo=0.0, hi=100.0)
    ground_cell: float = param(0.5, "Column size of the ground height map taken from the static map, "
                               "metres.", lo=0.05, hi=100.0)
    max_height: float = param(2.0, "Points higher than this above the ground are ignored (ceilings the splat "
                              "misses), metres (> ground_height).", lo=0.01, hi=1000.0)
    min_range: float = param(0.5, "Points closer than this to the sensor are ignored (the robot's own body), "
                             "metres.", lo=0.0, hi=100.0)
    self_margin: float = param(0.1, "Points inside the robot's footprint (its body box grown by this in x and "
                               "y, from the ground to this above the box top) at the scan's base pose are the "
                               "robot's own legs and body, not obstacles, metres.", lo=0.0, hi=10.0)
    max_range: float = param(10.0, "Points farther than this from the sensor add no evidence (their beams "
                             "still clear the voxels they pass), metres.", lo=0.1, hi=1000.0)
    shape: str = param("cell", "Gaussian of an obstacle voxel: 'cell' = isotropic at the voxel centre, its "
                       "check.sigma_extent sphere circumscribing the voxel (never changes while the voxel "
                       "is an obstacle); 'points' = mean and covariance of the voxel's points, every std "
                       "dev at least min_sigma, refreshed as they move (measured: both keep the robot "
                       "clear of a box face, cell 3.3 cm at the closest, points 1.8 cm).",
                       choices=("cell", "points"))
    min_sigma: float = param(0.03, "shape = points: floor on every std dev of a voxel's Gaussian, metres.",
                             lo=1e-3, hi=10.0)
    max_cells: int = param(100_000, "Most voxels the layer holds (evidence and obstacles); new voxels beyond "
                           "it are ignored, nearest to the sensor kept first.", lo=1, hi=100_000_000)
    max_unexplained_fraction: float = param(0.5, "A scan whose points in range are more than this fraction "
                                            "unexplained is not inserted (a localization error, not "
                                            "obstacles); 1 = never refuse.", lo=0.0, hi=1.0)
    remove_static: bool = param(False, "Report static Gaussians removed (an opened door, a floater) once "
                                "beams passed through their 1-sigma core in remove_scans consecutive scans "
                                "without a return near them; restored when returns land near them again.")
    remove_scans: int = param(5, "remove_static: consecutive seen-through scans that remove a static "
                              "Gaussian.", lo=1, hi=10000)
    shadow_depth: float = param(0.3, "Obstacles have depth: the voxels up to this far behind every obstacle "
                                "voxel, seen from the sensor, count as obstacles too (a scan sees near faces "
                                "only; plans clipped the unseen back corners of boxes by 5-18 cm), metres; "
                                "0 = off.", lo=0.0, hi=5.0)
    prepare: bool = param(True, "Build the static map's explained grid in a background thread at map load "
                          "(else the first scans that reach a tile build it: 0.15-0.4 s on the first scan).")
    stop_margin: float = param(1.0, "A goal whose executing trajectory meets a live obstacle, with no "
                               "collision-free way found, is stopped along its path once the collision is "
                               "less than the braking time + this ahead (farther: it keeps going and "
                               "retries); also the margin of braking at once while a full plan runs, "
                               "seconds.", lo=0.0, hi=60.0)
    brake_first: float = param(10.0, "A reaction brakes at once (the stop along the executing path is "
                               "published first, then a full plan runs from the braking state and resumes "
                               "the goal) when the collision is less than the braking time + stop_margin + "
                               "this ahead; farther, a warm replan is tried first and the robot keeps going "
                               "while a full plan runs; 0 = only when too near to plan first, seconds "
                               "(measured, bench --live, 8 + 2 walks per scene: 10 s took the reaction p95 "
                               "from 0.90 / 1.26 / 2.51 s to 0.17 / 0.15 / 0.75 s on corridor / pillars / "
                               "hall, the walks 1 / 7 / 18 % longer).",
                               lo=0.0, hi=600.0)
    full_plan_budget: float = param(1.0, "Wall-clock budget of the full plans a followed goal makes while "
                                    "it moves (reactions, the way back, and the plan from a braking state), "
                                    "seconds: a plan that comes later than the robot can wait for is no "
                                    "reaction; it also bounds how far ahead their switch time is put. At "
                                    "rest (a blocked goal's retries), planning.time_budget applies.",
                                    lo=0.05, hi=600.0)
    full_replan_period: float = param(1.0, "Least seconds between full plans from the current state: "
                                      "retries of a blocked goal, and the way back after live obstacles "
                                      "went away.", lo=0.05, hi=600.0)
    shorter_margin: float = param(0.1, "The way back: a full plan replaces the executing trajectory when it "
                                  "arrives at least this fraction of the remaining time earlier.",
                                  lo=0.0, hi=0.9)
    blocked_timeout: float = param(30.0, "A goal stopped by live obstacles retries every full_replan_period "
                                   "and is abandoned (NO_VALID_PATH, at rest) after this many seconds "
                                   "without a way; 0 = at the first failed retry.", lo=0.0, hi=1e6)
    map_same_frame: bool = param(True, "A new map at run time (a scene.* change) is in the same map frame as "
                                 "the previous one (a re-prepared or updated capture of the same site): the "
                                 "robot state is kept and the new map's localizer is seeded with it; false "
                                 "= the state is dropped until localization or an initialpose gives one.")

    def validate(self) -> None:
        """Check every field and the cross-field rules; raises ConfigError naming the field."""
        _validate_group("live", self)
        if self.max_hits < self.min_hits:
            raise ConfigError(f"live.max_hits ({self.max_hits}) must be >= min_hits ({self.min_hits})")
        if self.min_range >= self.max_range:
            raise ConfigError(f"live.min_range ({self.min_range}) must be < max_range ({self.max_range})")
        if self.max_height <= self.ground_height:
            raise ConfigError(f"live.max_height ({self.max_height}) must be > ground_height "
                              f"({self.ground_height})")


@dataclass
class NodeParams:
    """ROS-facing settings of the planner node (frames and start pose)."""
    global_frame: str = param("map", "Frame of goals, paths and the splat.", read_only=True)
    base_frame: str = param("base", "Robot base frame (ANYmal stacks call it 'base').", read_only=True)
    start_pose: list = param([0.0, 0.0, 0.55, 0.0], "Start [x, y, z, yaw] with start_source = fixed (and "
                             "the localizer's first seed without any other pose).", length=4)
    use_scene_start: bool = param(False, "For a built-in scene, plan from its default start (and seed the "
                                  "localizer there) when there is no robot state (the demo turns this on); "
                                  "off, such goals are answered TF_ERROR with the reason.")
    publish_markers: bool = param(True, "Publish plan_markers (robot Gaussians along the path, A* guess).")
    marker_every_s: float = param(0.5, "Robot Gaussians drawn every this many seconds.", lo=0.01, hi=100.0)
    autostart: bool = param(True, "Configure and activate the lifecycle node at start-up (no lifecycle manager "
                            "needed); false waits for configure/activate transitions.", read_only=True)
    planner_id: str = param("GridBased", "planner_id accepted by compute_path_to_pose besides an empty one "
                            "(Nav2's default behaviour trees ask for 'GridBased'); others get INVALID_PLANNER.")
    map_cloud_max_points: int = param(200_000, "Gaussian means published on map_cloud (evenly decimated); "
                                      "0 = none.", lo=0, hi=100_000_000)
    odom_frame: str = param("odom", "The robot's odometry frame (REP 105): 'odom' messages are in it and "
                            "map->odom is published to it.", read_only=True)
    start_source: str = param("auto", "Start of a plan: 'auto' = map->base from odometry + localization "
                              "(or initialpose), else localization alone, else the built-in scene's start "
                              "(use_scene_start), else the goal fails saying why; 'odometry' = as auto, "
                              "odometry without a correction taken as map-frame; 'fixed' = start_pose.",
                              choices=("auto", "odometry", "fixed"))
    odom_timeout: float = param(1.0, "Odometry whose newest message is older than this is not used, "
                                "seconds.", lo=0.001, hi=1e4)
    start_lead_time: float = param(-1.0, "Seconds from reading the robot's state to publishing the plan, "
                                   "over which the start is extrapolated with the odometry twist; < 0 = "
                                   "the median of the last 5 planning times (0.5 s before the first).",
                                   lo=-1.0, hi=60.0)


@dataclass
class FociConfig:
    """All core parameters, grouped."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    weights: WeightsConfig = field(default_factory=WeightsConfig)
    goal: GoalConfig = field(default_factory=GoalConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    guess: GuessConfig = field(default_factory=GuessConfig)
    ipopt: IpoptConfig = field(default_factory=IpoptConfig)
    check: CheckConfig = field(default_factory=CheckConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    node: NodeParams = field(default_factory=NodeParams)

    # ------------------------------------------------------------------ flat views
    def flat(self) -> dict[str, Any]:
        """``{"group.field": value}`` for every parameter."""
        return {f"{g.name}.{f.name}": getattr(getattr(self, g.name), f.name)
                for g in dataclasses.fields(self) for f in dataclasses.fields(getattr(self, g.name))}

    def set(self, name: str, value: Any) -> None:
        """Validate and set one parameter by its flat name; raises ConfigError with the reason."""
        spec = parameter_specs().get(name)
        if spec is None:
            raise ConfigError(f"unknown parameter '{name}'")
        setattr(getattr(self, name.split(".")[0]), name.split(".")[1], validate(spec, value))

    def updated(self, values: dict[str, Any]) -> "FociConfig":
        """A validated copy with ``values`` (flat names) applied; self is unchanged on error."""
        new = dataclasses.replace(self, **{g.name: dataclasses.replace(getattr(self, g.name))
                                           for g in dataclasses.fields(self)})
        for k, v in values.items():
            new.set(k, v)
        for g in dataclasses.fields(new):  # cross-field rules of a group
            check = getattr(getattr(new, g.name), "validate", None)
            if check is not None:
                check()
        return new


@dataclass(frozen=True)
class ParamSpec:
    """One parameter's name, default and descriptor."""
    name: str
    default: Any
    type: type
    description: str
    lo: float | None
    hi: float | None
    choices: tuple[str, ...] | None
    read_only: bool
    length: int | None


def parameter_specs() -> dict[str, ParamSpec]:
    """Specs of every core parameter, keyed by flat name, in declaration order."""
    specs: dict[str, ParamSpec] = {}
    default = FociConfig()
    for g in dataclasses.fields(FociConfig):
        group = getattr(default, g.name)
        for f in dataclasses.fields(group):
            value = getattr(group, f.name)
            m = f.metadata
            specs[f"{g.name}.{f.name}"] = ParamSpec(
                f"{g.name}.{f.name}", value, type(value), m["description"], m["lo"], m["hi"],
                m["choices"], m["read_only"], m["length"])
    return specs


def validate(spec: ParamSpec, value: Any) -> Any:
    """Coerce ``value`` to the spec's type and check its range; raises ConfigError."""
    name = spec.name
    if spec.type is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true/false, got {value!r}")
        return value
    if spec.type is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
    elif spec.type is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{name}: must be finite, got {value}")
    elif spec.type is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
        if spec.choices and value not in spec.choices and not (
                "cuda" in spec.choices and value.startswith("cuda:") and value[5:].isdigit()):
            raise ConfigError(f"{name}: must be one of {list(spec.choices)}, got '{value}'")
        return value
    elif spec.type is list:
        try:
            value = [float(v) for v in value]
        except (TypeError, ValueError):
            raise ConfigError(f"{name}: expected a list of numbers, got {value!r}") from None
        if spec.length is not None and len(value) != spec.length:
            raise ConfigError(f"{name}: expected {spec.length} numbers, got {len(value)}")
        if not all(math.isfinite(v) for v in value):
            raise ConfigError(f"{name}: values must be finite")
        return value
    if spec.lo is not None and value < spec.lo:
        raise ConfigError(f"{name}: {value} is below the minimum {spec.lo}")
    if spec.hi is not None and value > spec.hi:
        raise ConfigError(f"{name}: {value} is above the maximum {spec.hi}")
    return value


def _validate_group(group: str, obj: Any) -> None:
    """Validate (and coerce in place) every field of one group dataclass by its spec."""
    specs = parameter_specs()
    for f in dataclasses.fields(obj):
        setattr(obj, f.name, validate(specs[f"{group}.{f.name}"], getattr(obj, f.name)))


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def default_config_path() -> Path:
    """``config/planner.yaml`` of the source tree, or of the installed share directory."""
    src = Path(__file__).resolve().parent.parent / "config" / "planner.yaml"
    if src.exists():
        return src
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("foci_ros")) / "config" / "planner.yaml"
    except Exception:  # noqa: BLE001 - ament index absent outside ROS installs
        return src


def read_parameter_file(path: str | Path) -> dict[str, Any]:
    """Flat ``{name: value}`` from a ROS 2 parameter YAML (``node: {ros__parameters: {...}}``).

    Keys of every node section are merged (``/**`` first), nested keys joined with dots.
    """
    import yaml  # lazily: the benchmark runs where only numpy, warp and casadi exist

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read parameter file {p}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping")
    flat: dict[str, Any] = {}
    for node in sorted(data, key=lambda n: n != "/**"):
        section = data[node]
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            flat.update(_flatten(section["ros__parameters"]))
    if not flat:
        raise ConfigError(f"{p}: no 'ros__parameters' section")
    return flat


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> FociConfig:
    """Defaults, then the core parameters found in ``path`` (ROS params YAML), then overrides.

    Parameters in the file that are not core parameters (the node's own, e.g. frames) are ignored
    here. Raises ConfigError naming the offending parameter.
    """
    cfg = FociConfig()
    values: dict[str, Any] = {}
    if path is not None:
        specs = parameter_specs()
        values.update({k: v for k, v in read_parameter_file(path).items() if k in specs})
    values.update(overrides or {})
    return cfg.updated(values)


def render_parameter_file(config: FociConfig | None = None, node_name: str = "/**") -> str:
    """The ROS 2 parameter YAML for ``config`` (default values), each key with its description."""
    import yaml

    cfg = config or FociConfig()
    specs = parameter_specs()
    lines = ["# foci_ros parameters (generated from foci_ros/config.py; `foci config` rewrites it).",
             "# ros2 run foci_ros planner --ros-args --params-file config/planner.yaml",
             "# The root key /** matches the node under any name and namespace (e.g. -r __ns:=/anymal).",
             f"{yaml.safe_dump(node_name).strip().removesuffix('...').strip()}:", "  ros__parameters:"]
    group = None
    for name, spec in specs.items():
        g, key = name.split(".")
        if g != group:
            lines.append(f"    {g}:")
            group = g
        value = getattr(getattr(cfg, g), key)
        rng = ""
        if spec.lo is not None or spec.hi is not None:
            rng = f" [{spec.lo}, {spec.hi}]"
        if spec.choices:
            rng = f" {{{', '.join(spec.choices)}}}"
        ro = " (read-only)" if spec.read_only else ""
        lines.append(f"      # {spec.description}{rng}{ro}")
        lines.append(f"      {key}: {yaml.safe_dump(value, default_flow_style=True).strip().removesuffix('...').strip()}")
    return "\n".join(lines) + "\n"


def render_markdown(config: FociConfig | None = None) -> str:
    """docs/parameters.md: every parameter (name, default, range, description), one table per group."""
    cfg = config or FociConfig()
    out = ["# Parameters", "",
           "Generated from `foci_ros/config.py` by `foci config --markdown docs/parameters.md` (a test "
           "checks it is current). The node declares each as a ROS parameter with this description and "
           "range; `config/planner.yaml` holds the same defaults.", ""]
    group = None
    for name, spec in parameter_specs().items():
        g = name.split(".")[0]
        if g != group:
            doc = (type(getattr(cfg, g)).__doc__ or "").strip().split("\n")[0]
            out += ["", f"## `{g}`", "", doc, "", "| parameter | default | range | description |",
                    "|---|---|---|---|"]
            group = g
        default = spec.default
        if isinstance(default, list) and spec.length == 16 and default == _IDENTITY16:
            default = "identity"
        rng = f"[{spec.lo:g}, {spec.hi:g}]" if spec.lo is not None else (
            " / ".join(spec.choices) if spec.choices else "")
        ro = " (read-only)" if spec.read_only else ""
        out.append(f"| `{name}` | `{default}` | {rng} | {spec.description}{ro} |")
    return "\n".join(out) + "\n"
