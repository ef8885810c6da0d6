# foci_ros parameters (generated from foci_ros/config.py; `foci config` rewrites it).
# ros2 run foci_ros planner --ros-args --params-file config/planner.yaml
# The root key /** matches the node under any name and namespace (e.g. -r __ns:=/anymal).
/**:
  ros__parameters:
    scene:
      # Splat PLY path, or a built-in scene name (corridor, pillars, hall).
      splat_path: corridor
      # Seed of a built-in scene. [0, 2147483647]
      seed: 0
      # Drop Gaussians with opacity below this (floaters). [0.0, 1.0]
      min_opacity: 0.1
      # Drop Gaussians whose largest std dev exceeds this, metres. [0.001, 10000.0]
      max_scale: 3.0
      # Uniform scale applied to the PLY (non-metric captures). [1e-06, 1000000.0]
      scale: 1.0
      # Row-major 4x4 similarity transform PLY frame -> map frame.
      transform: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
      # Crop box minimum corner in the map frame, metres.
      crop_min: [-10000.0, -10000.0, -10000.0]
      # Crop box maximum corner in the map frame, metres.
      crop_max: [10000.0, 10000.0, 10000.0]
      # Std dev for point-only PLYs (x y z only), metres. [0.0001, 10.0]
      default_sigma: 0.05
      # Refuse PLYs with more vertices than this (read from the header). [1, 100000000]
      max_gaussians: 5000000
      # Point-only maps (PLY x y z, PCD, .bin, .npy): each point's covariance from its k nearest neighbours (flat along surfaces); 0 = isotropic default_sigma. [0, 200]
      knn: 12
      # Point-only maps with knn > 0: floor on every std dev, metres (map frame). [0.0001, 10.0]
      min_sigma: 0.01
      # Record layout of a .bin point map: auto = detected from the file size and the attribute columns' ranges (refused when unclear); kitti = float32 x, y, z, intensity; nuscenes = x, y, z, intensity, ring; scannet = x, y, z, r, g, b (ScanNet, SUN RGB-D); xyz = x, y, z. {auto, kitti, nuscenes, scannet, xyz}
      point_layout: auto
      # Legged robots: Gaussians of the walkable surface (mean at or below the ground, flat, normal near up; however large) are terrain, no obstacle for the cost, the A* grid or the check (foci_ros/terrain.py).
      terrain: true
      # Terrain: a ground Gaussian's normal (its smallest axis) is within this many degrees of up. [0.0, 90.0]
      terrain_max_tilt: 45.0
      # Terrain: a ground Gaussian is flat, its smallest sigma at most this times its middle one. [0.0, 1.0]
      terrain_flatness: 0.3
      # Terrain: a ground Gaussian's mean lies at most this far above the surface (a height map of the flat, up-facing opaque Gaussians within collision.step_height of z = 0), metres. [0.0, 10.0]
      terrain_tolerance: 0.05
      # Terrain: edge of the height map's columns, metres. [0.05, 100.0]
      terrain_cell: 1.0
    robot:
      # Robot model YAML (Gaussians + box); empty = built-in ANYmal.
      model_file: ''
      # Legged robot: fixed planning height and 2D A*; false = flying robot, 3D.
      legged: true
      # Base height above the map's z = 0 for legged robots, metres. [-1000.0, 1000.0]
      planning_height: 0.55
    trajectory:
      # Number of control points H; 0 = from the path length. [0, 200]
      control_points: 0
      # Path length per spline segment when control_points = 0, metres. [0.05, 100.0]
      control_point_spacing: 0.6
      # Collision samples K along the spline; 0 = from sample_spacing. [0, 5000]
      samples: 0
      # Path length per collision sample when samples = 0, metres. [0.01, 10.0]
      sample_spacing: 0.2
      # Lower bound on K when samples = 0. [2, 5000]
      min_samples: 40
      # Duration = guess length / (speed_ratio * max_velocity). [0.05, 1.0]
      speed_ratio: 0.7
      # Replans drop the passed control points this many at a time (the start may lie in the first this-many segments): a new NLP shape, i.e. a solver build, every this many segments. [1, 50]
      replan_shift_segments: 4
    limits:
      # Maximum horizontal speed, m/s. [0.001, 100.0]
      max_velocity: 1.0
      # Maximum horizontal acceleration, m/s^2. [0.001, 100.0]
      max_acceleration: 1.0
      # Maximum |yaw rate|, rad/s. [0.001, 100.0]
      max_yaw_rate: 1.0
      # Maximum |yaw acceleration|, rad/s^2. [0.001, 1000.0]
      max_yaw_acceleration: 2.0
    weights:
      # Weight of the collision overlap integral. [0.0, 1000000000.0]
      collision: 40.0
      # Weight of the squared jerk. [0.0, 1000000000.0]
      jerk: 0.1
      # Weight of the squared distance of the end point to the goal. [0.0, 1000000000.0]
      goal: 40.0
    goal:
      # Hard bound on the end point's distance to the goal, metres. [0.0001, 100.0]
      position_tolerance: 0.02
      # Hard bound on the end yaw's difference to the goal yaw, rad. [0.0001, 3.141592653589793]
      yaw_tolerance: 0.05
      # An occupied goal is replaced by the nearest free pose (same yaw) within this distance, metres (Nav2 planners' tolerance); 0 = GOAL_OCCUPIED at once. [0.0, 100.0]
      search_radius: 0.5
    collision:
      # Warp device for the collision kernels. {auto, cpu, cuda} (read-only)
      device: auto
      # Cull pairs whose exp(-d^2/2 lambda_max) is below this (relative cut). [0.0, 0.1]
      tolerance: 1.0e-08
      # Legged robots: Gaussians entirely below this height above z = 0 (z + 3 sigma_z) are terrain for the legs, left out of the overlap cost (the clearance check still sees them); negative = keep all. [-1000.0, 1000.0]
      step_height: 0.2
      # The cost's robot Gaussians are grown so that their 2-sigma surfaces lie this much farther out, metres (the optimiser keeps this margin before the check asks for it); negative = check.min_clearance. [-1.0, 5.0]
      robot_padding: -1.0
      # The cost (peak measures) merges the Gaussians smaller than this (largest sigma) in each cube of this edge into one, moment-matched: dense captures need far fewer pairs per evaluation (foci_ros/merge.py); metres, 0 = off. The check judges every Gaussian. [0.0, 10.0]
      merge_size: 0.1
      # A merged Gaussian counts as its members (true) or once (false: the cost sees occupied cubes, however densely a capture covers a surface, so a thin rail weighs like the wall beside it).
      merge_counts: false
      # Keep yaw constant at the start yaw (fixed-orientation ablation).
      freeze_yaw: false
      # Collision measure per robot/environment Gaussian pair: 'integral' = the paper's overlap integral N(d; 0, Sigma_i + Sigma_j); 'peak' = exp(-d^T (Sigma_i + Sigma_j)^-1 d / 2) / ((2 pi)^1.5 sqrt(det Sigma_j)), which does not fade with the environment Gaussian's size (every kept Gaussian a wall, as the clearance check sees it); 'peak_opacity' = the same times the opacity (what rendering sees). {integral, peak, peak_opacity}
      measure: peak
    guess:
      # Occupancy voxel edge, metres. [0.02, 10.0]
      voxel_size: 0.2
      # Extra inflation beyond the robot's half width, metres. [0.0, 10.0]
      inflation: 0.1
      # Refuse grids with more cells than this. [1000, 1000000000]
      max_cells: 20000000
      # A* occupancy: 'extent' = every cell whose centre column (body-height slab) a Gaussian's check.sigma_extent ellipsoid reaches; 'means' = only cells holding a mean. {extent, means}
      occupancy: extent
      # Legged robots: cells of the A* grid and the passage search with no mapped ground under them (no Gaussian within 0.2 m of z = 0 within ground_radius, the test of foci inspect's free poses) are 'blocked' (a scan's surroundings are unknown, not free: paths stay over the mapped floor) or 'free'. {blocked, free}
      unmapped: blocked
      # How far from a ground Gaussian the ground counts as mapped, metres. [0.01, 100.0]
      ground_radius: 0.5
      # Legged robots: when the A* finds no path (it inflates by half the body width plus inflation, on voxel_size cells, and so closes passages the body passes turned along them), search where the body box itself fits, over (x, y, yaw) on a passage_voxel grid, before answering NO_VALID_PATH (which then names the narrowest place of the widest route and its free half-width); after failed attempts through a passage (the first on a passage guess, all but the last on an A* guess), the search's guess that turns in place where the passage needs it.
      passage: true
      # Cell of the passage search's body-height grid, metres (a 0.7 m passage leaves the 0.5 m wide body 0.1 m each side). [0.01, 1.0]
      passage_voxel: 0.05
      # Yaws of the passage search over a full turn. [8, 256]
      passage_yaws: 32
      # The passage search looks this far around the box of start and goal, metres. [0.0, 100.0]
      passage_margin: 2.0
      # Cap on the passage search's cells x yaws; a larger window is searched on coarser cells (x 1.5 at a time). [10000, 1000000000]
      passage_max_nodes: 4000000
    ipopt:
      # Maximum IPOPT iterations. [1, 100000]
      max_iter: 150
      # IPOPT tol. [1e-12, 1000.0]
      tol: 0.001
      # IPOPT acceptable_tol. [1e-12, 1000000000.0]
      acceptable_tol: 1000.0
      # IPOPT acceptable_iter. [0, 1000]
      acceptable_iter: 3
      # IPOPT constr_viol_tol. [1e-12, 1000.0]
      constr_viol_tol: 0.001
      # IPOPT acceptable_constr_viol_tol. [1e-12, 1000.0]
      acceptable_constr_viol_tol: 0.001
      # IPOPT acceptable_obj_change_tol: stop once the objective stagnates (relative change) while feasible. [0.0, 1000.0]
      acceptable_obj_change_tol: 0.001
      # IPOPT linear solver. {mumps}
      linear_solver: mumps
      # IPOPT hessian_approximation: 'limited-memory' (L-BFGS) or 'exact' (exact for the jerk, goal and constraint terms, per-point Gauss-Newton blocks for the overlap). {limited-memory, exact}
      hessian_approximation: limited-memory
      # IPOPT mu_strategy. {monotone, adaptive}
      mu_strategy: adaptive
      # IPOPT mu_oracle for the adaptive strategy (loqo: cheaper and fewer iterations here than quality-function). {loqo, probing, quality-function}
      mu_oracle: loqo
      # IPOPT L-BFGS history length (shorter: a few more iterations, each cheaper; docs/benchmarks.md has the measurement). [1, 500]
      limited_memory_max_history: 5
      # IPOPT print_level. [0, 12]
      print_level: 0
      # IPOPT nlp_scaling_method (equilibration-based needs HSL's MC19, not available here). {gradient-based, none}
      nlp_scaling_method: gradient-based
      # CasADi symbols of everything but the overlap callback: 'sx' (one SX function, less overhead per iteration) or 'mx'. {sx, mx}
      expression_graph: sx
      # Warm starts (replanning): IPOPT warm_start_*bound_push/frac, how far the given point and multipliers are pushed off the bounds. [1e-12, 0.5]
      warm_start_push: 1.0e-06
      # Warm starts: IPOPT mu_init (initial barrier parameter). [1e-12, 1000.0]
      warm_start_mu_init: 0.001
      # Warm starts: IPOPT acceptable_iter (consecutive acceptable iterates before it stops). [0, 1000]
      warm_start_acceptable_iter: 1
    check:
      # Environment Gaussians are ellipsoids of this many sigmas. [0.5, 5.0]
      sigma_extent: 2.0
      # Gaussians fainter than this (or than scene.min_opacity) are no obstacles: not in the check, the A* grid or the collision cost (the faint floaters of real captures; docs/evaluation.md says why 0.3). [0.0, 1.0]
      min_opacity: 0.3
      # Required clearance between the box and the ellipsoids, metres: the margin a robot tracking its path needs (the cost keeps it too, see collision.robot_padding; docs/evaluation.md has what it costs). [-1.0, 10.0]
      min_clearance: 0.05
      # A full plan whose every attempt missed min_clearance but whose best trajectory keeps at least this much (and passes every other check) is published, its answer saying the margin did not fit (a doorway or a gap between furniture the body passes with less); metres, at most min_clearance (= min_clearance: no such plans). [-1.0, 10.0]
      narrow_min_clearance: 0.0
      # Check the box every this many metres (and 3 degrees) along the path. [0.005, 1.0]
      sample_spacing: 0.05
      # Footprint clearing: Gaussians fainter than footprint_max_opacity that overlap the box at the start pose are ignored (cost, check, A*) while the robot leaves them: on the leading poses within this distance of the start that are not deeper in them; metres, 0 = off. [0.0, 10.0]
      footprint_distance: 1.0
      # Only Gaussians with opacity below this are cleared from the start footprint (an opaque one is a wall: START_OCCUPIED). [0.0, 1.01]
      footprint_max_opacity: 0.5
    planning:
      # Wall-clock budget for one goal, seconds; bounds every IPOPT solve too (its stop callback and max_wall_time). [0.1, 3600.0]
      time_budget: 5.0
      # Optimisation attempts per goal: after a trajectory the check finds too close, the next attempt weighs the Gaussians it named more (planning.weight_escalation), then re-routes the guess around them; after any other failure, more control points and a heavier collision weight. [1, 20]
      max_attempts: 4
      # Collision weight factor between attempts. [1.0, 1000.0]
      weight_escalation: 5.0
      # Receding-horizon replanning while a goal is active, Hz; 0 = off (plan once per goal). [0.0, 100.0]
      replan_rate: 0.0
      # Wall-clock budget of one replan's IPOPT solve, seconds (a replan over budget is not published; the current trajectory stays). [0.01, 60.0]
      replan_time_budget: 0.5
      # IPOPT iterations of one warm-started replan (real-time iterations: the iterate is judged by the independent check like any other). [1, 10000]
      replan_max_iter: 5
      # Replans re-optimise the control points of the next this many seconds; later ones stay exactly as they were (0 = the whole remaining trajectory). [0.0, 3600.0]
      replan_horizon: 4.0
      # Replans start from the executing trajectory's state at the switch time while the measured pose is within this distance of it; farther, a full plan from the measured pose replaces it, metres. [0.0, 100.0]
      replan_max_drift: 0.25
      # Threads of each BLAS / OpenMP pool in the planner's process (CasADi's, numpy's and SciPy's OpenBLAS; OpenMP of the calling thread), set when the optimiser is made and when a solver is built: the planner's matrices are small, and a product split over a wide pool costs more in waking and spinning workers than it saves (the hall's guess fit); 0 = the libraries' own sizes (one per core, or OPENBLAS_NUM_THREADS / OMP_NUM_THREADS). [0, 1024]
      cpu_threads: 1
      # A replan is published only if its position at the switch time is within this of the executing trajectory's (metres; velocity: 10x this in m/s, yaw: this in rad). [1e-06, 1.0]
      replan_continuity_tolerance: 0.01
    localization:
      # Localize from LiDAR scans on 'points'.
      enabled: true
      # Scan voxel subsampling for map ICP, and KISS-ICP's voxel size, metres. [0.01, 10.0]
      voxel_size: 0.25
      # Drop scan points closer than this to the lidar (robot body), metres. [0.0, 100.0]
      min_range: 0.5
      # Drop scan points farther than this from the lidar, metres. [0.1, 1000.0]
      max_range: 30.0
      # ICP correspondence distance (also defines inliers), metres. [0.01, 10.0]
      max_correspondence: 0.5
      # Maximum ICP iterations (per stage). [1, 1000]
      max_iterations: 30
      # Gauss-Newton map ICP stops once a step is below this, in metres and radians (the linear tail then leaves < 1 mm). [1e-08, 0.1]
      icp_convergence: 0.001
      # Gate correspondence distance as a multiple of voxel_size: a scan point is an inlier when its nearest map point is within gate_distance * voxel_size (independent of the sensor's noise level). [0.5, 20.0]
      gate_distance: 2.0
      # Gate: inlier fraction of the scan (at the gate distance) must be >= this. [0.0, 1.0]
      min_fitness: 0.5
      # Gate: inlier RMSE divided by the gate distance must be <= this (unitless; docs/benchmarks.md has the values of right and wrong alignments). [0.0, 1.0]
      max_rmse: 0.42
      # Gate: smallest / largest eigenvalue of the point-to-plane ICP Hessian (rotation columns scaled by the RMS lever arm) must be >= this; below it the scan does not constrain every direction (docs/benchmarks.md has measured values). [0.0, 1.0]
      min_conditioning: 0.005
      # Gate while tracking: reject an alignment farther than this from the odometry / constant-velocity prediction, metres. [0.0, 1000.0]
      max_prediction_translation: 1.0
      # Same, for the rotation, degrees. [0.0, 180.0]
      max_prediction_rotation: 15.0
      # Gate while the pose is uncertain (after a pose reset, or relocalizing): no alignment farther than this from its seed is accepted, metres (a seed without a covariance: the region where hypotheses are plausible, see min_margin). [0.0, 10000.0]
      max_seed_translation: 3.0
      # Same, for the rotation, degrees. [0.0, 180.0]
      max_seed_rotation: 45.0
      # While the pose is uncertain, relocalization hypotheses are also searched this far from the seed, at every yaw (a correlative search of the scan's walls, then ICP from the best distinct ones), metres; 0 = the seed and the last accepted pose only. [0.0, 1000.0]
      search_radius: 5.0
      # Distinct search results refined by ICP per uncertain scan. [1, 64]
      hypotheses: 4
      # An uncertain pose is accepted only when its score (fitness - rmse_ratio) beats every other distinct plausible hypothesis's by this much (see seed_sigmas) and no implausible one scores this much more; else the scan is 'ambiguous' and rejected. [0.0, 2.0]
      min_margin: 0.1
      # Hypotheses farther apart than this are distinct, metres. [0.01, 100.0]
      distinct_translation: 0.5
      # Or farther apart than this, degrees. [0.1, 180.0]
      distinct_rotation: 20.0
      # A hypothesis is plausible when within this many standard deviations (x, y, yaw) of a seed given with a covariance (initialpose); a seed without one is trusted within max_seed_translation / _rotation. [0.1, 100.0]
      seed_sigmas: 3.0
      # Map ICP uses at most this many of the voxel-subsampled scan points (a fixed random subset); bounds the time per scan. [100, 10000000]
      max_icp_points: 5000
      # KISS-ICP's voxel size, metres; 0 = voxel_size. Outdoor LiDAR (KITTI): 1.0 (kiss-icp's own default for 100 m range). [0.0, 10.0]
      odom_voxel_size: 0.0
      # KISS-ICP odometry between scans (else constant-velocity prediction).
      use_odometry: true
      # Row-major 4x4 extrinsic T_base_lidar (LiDAR pose in the base frame).
      lidar_to_base: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
      # Map target: ignore Gaussians with opacity below this. [0.0, 1.0]
      min_opacity: 0.1
      # Map target voxel subsampling (one Gaussian kept per voxel), metres; 0 keeps every Gaussian. [0.0, 5.0]
      map_voxel_size: 0.1
      # Map ICP: 'gauss_newton' (point-to-plane Gauss-Newton over an index built once) or 'open3d' (registration_icp, which rebuilds a KD-tree over the whole map on every call). {gauss_newton, open3d}
      icp_method: gauss_newton
      # Correspondence distances (metres, decreasing) of coarse ICP stages run while the pose is uncertain (first scan after a pose reset, after relocalize_after rejections). Empty: never.
      coarse_correspondences: [2.0, 1.0]
      # Consecutive rejected scans after which the coarse stages run, from the odometry prediction and from the last accepted pose. [1, 1000000]
      relocalize_after: 3
      # Reject scans with fewer points than this after filtering. [3, 10000000]
      min_points: 100
      # KISS-ICP registration convergence criterion (norm of the last ICP step); kiss-icp's 1e-4 doubles its time for no gain once the map ICP refines every scan. [1e-08, 1.0]
      odom_convergence: 0.001
      # Restart KISS-ICP when, while relocalizing, the accepted pose is farther than this from its prediction, metres. [0.0, 1000.0]
      odom_reset_translation: 0.5
      # Same, for the rotation between prediction and accepted pose, degrees. [0.0, 180.0]
      odom_reset_rotation: 10.0
      # KISS-ICP motion compensation; needs per-point timestamps.
      deskew: false
      # A localization estimate (map->odom correction, or the pose without odometry) expires this many seconds after its scan; plans then need a new scan or initialpose. [0.01, 1000000.0]
      max_age: 5.0
      # Frame of the LiDAR (lidar_to_base is its pose in the base frame). Scans in another frame are transformed by TF where tf2_ros imports, else rejected.
      lidar_frame: lidar
    live:
      # Build the live obstacle layer from every accepted LiDAR scan (static scene: ~2.5 ms of one core per scan, measured).
      enabled: true
      # Edge of the layer's voxels (one Gaussian per obstacle voxel), metres (0.15: the robot kept 17 cm from a box instead of 13 cm). [0.02, 2.0]
      voxel_size: 0.1
      # A voxel becomes an obstacle once its evidence (scan points in it, summed over scans, minus the beams that passed through it) reaches this. [1, 10000]
      min_hits: 3
      # Evidence cap: an obstacle voxel is cleared after this many beams passed through it in scans that did not hit it (>= min_hits). [1, 100000]
      max_hits: 10
      # Voxels not hit for this long are dropped (out of view, occluded: the blind zone next to the robot is remembered this long), seconds. [0.05, 100000.0]
      decay_time: 5.0
      # Points within this distance of a kept static Gaussian's check.sigma_extent ellipsoid are explained by the map (no evidence), metres, resolved to ~static_distance (measured: 0.1 leaves no false obstacle with 3 cm / 0.3 deg pose error; 0.05 makes 3-7 % of the points false; 0.15 hides a box's lowest 0.1 m). [0.0, 5.0]
      static_distance: 0.1
      # Points lower than this above the ground are terrain for the legs (no evidence); the ground under a point is the lower of the map's z = 0 and the lowest kept static Gaussian in its ground_cell column, metres. [0.0, 100.0]
      ground_height: 0.2
      # Column size of the ground height map taken from the static map, metres. [0.05, 100.0]
      ground_cell: 0.5
      # Points higher than this above the ground are ignored (ceilings the splat misses), metres (> ground_height). [0.01, 1000.0]
      max_height: 2.0
      # Points closer than this to the sensor are ignored (the robot's own body), metres. [0.0, 100.0]
      min_range: 0.5
      # Points inside the robot's footprint (its body box grown by this in x and y, from the ground to this above the box top) at the scan's base pose are the robot's own legs and body, not obstacles, metres. [0.0, 10.0]
      self_margin: 0.1
      # Points farther than this from the sensor add no evidence (their beams still clear the voxels they pass), metres. [0.1, 1000.0]
      max_range: 10.0
      # Gaussian of an obstacle voxel: 'cell' = isotropic at the voxel centre, its check.sigma_extent sphere circumscribing the voxel (never changes while the voxel is an obstacle); 'points' = mean and covariance of the voxel's points, every std dev at least min_sigma, refreshed as they move (measured: both keep the robot clear of a box face, cell 3.3 cm at the closest, points 1.8 cm). {cell, points}
      shape: cell
      # shape = points: floor on every std dev of a voxel's Gaussian, metres. [0.001, 10.0]
      min_sigma: 0.03
      # Most voxels the layer holds (evidence and obstacles); new voxels beyond it are ignored, nearest to the sensor kept first. [1, 100000000]
      max_cells: 100000
      # A scan whose points in range are more than this fraction unexplained is not inserted (a localization error, not obstacles); 1 = never refuse. [0.0, 1.0]
      max_unexplained_fraction: 0.5
      # Report static Gaussians removed (an opened door, a floater) once beams passed through their 1-sigma core in remove_scans consecutive scans without a return near them; restored when returns land near them again.
      remove_static: false
      # remove_static: consecutive seen-through scans that remove a static Gaussian. [1, 10000]
      remove_scans: 5
      # Obstacles have depth: the voxels up to this far behind every obstacle voxel, seen from the sensor, count as obstacles too (a scan sees near faces only; plans clipped the unseen back corners of boxes by 5-18 cm), metres; 0 = off. [0.0, 5.0]
      shadow_depth: 0.3
      # Build the static map's explained grid in a background thread at map load (else the first scans that reach a tile build it: 0.15-0.4 s on the first scan).
      prepare: true
      # A goal whose executing trajectory meets a live obstacle, with no collision-free way found, is stopped along its path once the collision is less than the braking time + this ahead (farther: it keeps going and retries); also the margin of braking at once while a full plan runs, seconds. [0.0, 60.0]
      stop_margin: 1.0
      # A reaction brakes at once (the stop along the executing path is published first, then a full plan runs from the braking state and resumes the goal) when the collision is less than the braking time + stop_margin + this ahead; farther, a warm replan is tried first and the robot keeps going while a full plan runs; 0 = only when too near to plan first, seconds (measured, bench --live, 8 + 2 walks per scene: 10 s took the reaction p95 from 0.90 / 1.26 / 2.51 s to 0.17 / 0.15 / 0.75 s on corridor / pillars / hall, the walks 1 / 7 / 18 % longer). [0.0, 600.0]
      brake_first: 10.0
      # Wall-clock budget of the full plans a followed goal makes while it moves (reactions, the way back, and the plan from a braking state), seconds: a plan that comes later than the robot can wait for is no reaction; it also bounds how far ahead their switch time is put. At rest (a blocked goal's retries), planning.time_budget applies. [0.05, 600.0]
      full_plan_budget: 1.0
      # Least seconds between full plans from the current state: retries of a blocked goal, and the way back after live obstacles went away. [0.05, 600.0]
      full_replan_period: 1.0
      # The way back: a full plan replaces the executing trajectory when it arrives at least this fraction of the remaining time earlier. [0.0, 0.9]
      shorter_margin: 0.1
      # A goal stopped by live obstacles retries every full_replan_period and is abandoned (NO_VALID_PATH, at rest) after this many seconds without a way; 0 = at the first failed retry. [0.0, 1000000.0]
      blocked_timeout: 30.0
      # A new map at run time (a scene.* change) is in the same map frame as the previous one (a re-prepared or updated capture of the same site): the robot state is kept and the new map's localizer is seeded with it; false = the state is dropped until localization or an initialpose gives one.
      map_same_frame: true
    node:
      # Frame of goals, paths and the splat. (read-only)
      global_frame: map
      # Robot base frame (ANYmal stacks call it 'base'). (read-only)
      base_frame: base
      # Start [x, y, z, yaw] with start_source = fixed (and the localizer's first seed without any other pose).
      start_pose: [0.0, 0.0, 0.55, 0.0]
      # For a built-in scene, plan from its default start (and seed the localizer there) when there is no robot state (the demo turns this on); off, such goals are answered TF_ERROR with the reason.
      use_scene_start: false
      # Publish plan_markers (robot Gaussians along the path, A* guess).
      publish_markers: true
      # Robot Gaussians drawn every this many seconds. [0.01, 100.0]
      marker_every_s: 0.5
      # Configure and activate the lifecycle node at start-up (no lifecycle manager needed); false waits for configure/activate transitions. (read-only)
      autostart: true
      # planner_id accepted by compute_path_to_pose besides an empty one (Nav2's default behaviour trees ask for 'GridBased'); others get INVALID_PLANNER.
      planner_id: GridBased
      # Gaussian means published on map_cloud (evenly decimated); 0 = none. [0, 100000000]
      map_cloud_max_points: 200000
      # The robot's odometry frame (REP 105): 'odom' messages are in it and map->odom is published to it. (read-only)
      odom_frame: odom
      # Start of a plan: 'auto' = map->base from odometry + localization (or initialpose), else localization alone, else the built-in scene's start (use_scene_start), else the goal fails saying why; 'odometry' = as auto, odometry without a correction taken as map-frame; 'fixed' = start_pose. {auto, odometry, fixed}
      start_source: auto
      # Odometry whose newest message is older than this is not used, seconds. [0.001, 10000.0]
      odom_timeout: 1.0
      # Seconds from reading the robot's state to publishing the plan, over which the start is extrapolated with the odometry twist; < 0 = the median of the last 5 planning times (0.5 s before the first). [-1.0, 60.0]
      start_lead_time: -1.0
