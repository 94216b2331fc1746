# Feature odometry: scan-to-scan (sharp/flat against the previous scan's edges/surfaces) refined against
# a small local map, one joint robust Gauss-Newton over 6 DoF. LeGO-LOAM's counterparts are named with
# their value and file (RobustFieldAutonomyLab/LeGO-LOAM: src/featureAssociation.cpp,
# src/mapOptimization.cpp, include/utility.h).

scan_to_scan: true

# ours: odometry for any cloud (slam_movable/odometry/cloud.py, docs/frontend.md "Any cloud"). A scan
# the range image cannot hold (slam_movable/features/layout.py), or a feature set too small, switches
# the run to scan-to-local-map GICP (small_gicp) with KISS-ICP's adaptive correspondence threshold,
# until return_after_scans scans in a row allow the features again; each switch is logged. Organised
# 64-beam scans never reach it.
cloud:
  mode: auto                  # auto | features | gicp
  # no rings: an organised HDL-64E scan has 100 % of its points within 1/4 beam spacing of a laser of
  # the table; uniform elevations 50 %, a real KITTI scan against our two-block table 44-50 %
  min_on_table: 0.8
  # filled pixels with a filled left/right neighbour: organised 98-99 %, thinned to 0.15 m 59-76 %
  min_row_continuity: 0.85
  min_edges: 30               # the issue's thinned real KITTI pair gave 12 edges
  min_surfaces: 300
  # ours: a switch to GICP is a local event (issue 34). On GICP each scan takes the same test
  # (organised, >= min_edges, >= min_surfaces); after this many in a row the feature path is re-seeded
  # from the current pose (its previous scan and local map: these scans, registered by GICP) and takes
  # the run again. One passing scan amid degenerate ones does not (no flapping). >= 1; 3 = 0.3 s at 10 Hz.
  # Scans that are never organised (other sensors, thinned clouds, mode gicp) stay on GICP.
  return_after_scans: 3
  rescue_failed_frames: true  # a frame whose feature registration is rejected (jump, < 6 rows) gets GICP
  features_voxel_m: 0.4       # the surfaces a GICP run hands to mapping / matching
  # measured (tools/bench_odometry.py --thin 0.15 --no-kiss, bench seq 01, first 100 frames, RTE %):
  # map/source voxel 1.0/0.5 -> 2.42, 0.75/0.3 -> 1.26, 0.5/0.5 -> 1.21, 0.5/0.25 -> 1.12 (1.5x the CPU)
  source_voxel_m: 0.5
  map_voxel_m: 0.5            # small_gicp's VGICP odometry example: 1.0 m
  map_horizon_frames: 100     # small_gicp GaussianVoxelMap LRU defaults
  map_clear_cycle: 10
  neighbours: 10              # small_gicp preprocess_points default
  min_range_m: 1.0
  max_range_m: 100.0          # KISS-ICP default max_range
  initial_threshold_m: 2.0    # KISS-ICP adaptive_thresholding.initial_threshold
  min_motion_m: 0.1           # KISS-ICP adaptive_thresholding.min_motion_th
  threshold_sigmas: 3.0       # KISS-ICP: max correspondence distance 3 sigma
  max_iterations: 20          # small_gicp default
  min_inliers: 50
  # information per inlier (rotations as displacement at the scan's RMS range) below this: degenerate.
  # Measured at the 0.5 m map voxel (tests/test_odometry_cloud.py scenes): a flat plane's in-plane
  # directions ~100, undulating bare ground ~55, the ray-cast parking lot >= 700
  degeneracy_threshold: 300.0
  degenerate_sigma: 10.0
  covariance_scale: 10.0      # as registration.covariance_scale (correlated residuals)
  threads: 2

# ours: when the motion found differs from the one the deskew assumed (constant velocity) by more than
# this, the features are deskewed again with the difference (sweep time per azimuth, learnt from the
# first scan) and re-registered. Inactive on smooth drives (the yaw rate changes < 1 deg per frame).
redeskew:
  rotation_deg: 1.0
  translation_m: 0.1
  iterations: 2

# ours (LeGO-LOAM has an IMU for this): a sudden turn (a first version of the simulated benchmark
# pivoted 15-35 deg between two sweeps at lane ends) leaves constant velocity metres off at 20 m. When
# the prediction fits the previous scan badly, yaw offsets around it are scored against that scan
# (1-NN of 400 points each) and a clearly better one replaces it.
yaw_search:
  enabled: true
  range_deg: 40.0
  step_deg: 4.0
  points: 400
  truncate_m: 1.0
  trigger_score_m2: 0.15      # measured at a good prediction (bench seq 05): median 0.055, max 0.136
  accept_ratio: 0.7

deskew: true                  # featureAssociation.cpp adjustDistortion (IMU there, constant velocity here)

registration:
  max_iterations: 10          # featureAssociation.cpp: 25 LM iterations per step (we converge in fewer)
  stop_rotation_deg: 0.05     # featureAssociation.cpp: deltaR < 0.1 deg ...
  stop_translation_m: 0.001   # ... and deltaT < 0.1 cm
  max_correspondence_m: 2.0   # utility.h: nearestFeatureSearchSqDist = 25 (5 m); tighter with a prediction
  max_jump_m: 1.5             # ours: a vehicle does not change its velocity by 15 m/s in 0.1 s
  max_jump_rad: 0.8           # ours: above the 40 deg yaw search
  max_source_surfaces: 3000   # ours: LeGO-LOAM uses every less-flat point (its C++ affords it)
  knn: 5                      # mapOptimization.cpp: 5 nearest map points per feature
  line_max_ratio: 0.33        # mapOptimization.cpp cornerOptimization: matD1[0] > 3 * matD1[1]
  # ours / 64-beam: LeGO-LOAM's curvature threshold lets the HDL-64E's 2 cm range noise pick "edges" on
  # flat walls; five such points scattered over a wall often pass the 1/3 test and then pin the motion
  # along the wall. A real edge's neighbours lie within a few cm of their line.
  line_max_distance_m: 0.1
  plane_max_ratio: 0.33       # ours: the 5 neighbours must spread in two directions
  plane_max_thickness_m: 0.2  # mapOptimization.cpp surfOptimization: |pa x + pb y + pc z + pd| > 0.2 -> reject
  kernel_m: 0.2               # ours (LeGO-LOAM: weight s = 1 - 0.9 |d|, kept when s > 0.1)
  # mapOptimization.cpp (and LOAM laserMapping): eigenvalues of J^T J below 100 mark degenerate
  # directions (featureAssociation.cpp uses 10); ours is J^T W J with robust weights <= 1. Measured: one
  # long wall + ground gives ~10 along the wall, an open parking lot >= 300 in every direction.
  degeneracy_threshold: 100.0
  # ours: along a degenerate direction the prediction (constant velocity) is kept, so the factor's sigma
  # there is the prediction's error: 0.2 m (or rad) per 0.1 s frame is 2 m/s of velocity error, more
  # than a car changes its speed in a frame. 10 m (LOAM: "unconstrained") left the newest pose free
  # along it while no map match held, and the consumer GPS pulled it 5-20 m off (seed 4103, GT-Map 03 /
  # seq 05: MAE after the initial pose 1.253 m with 10, 0.105 m with 0.2; docs/RESULTS.md)
  degenerate_sigma: 0.2
  min_sigma_rotation_rad: 0.0005
  min_sigma_translation_m: 0.005
  covariance_scale: 10.0

local_map:
  frames: 10                  # ours (LeGO-LOAM mapOptimization: surroundingKeyframeSearchNum = 50)
  add_translation_m: 0.5      # ours: the map grows by frames at least this far apart ...
  add_rotation_rad: 0.1       # ... or this much turned
  voxel_m: 0.3
  max_range_m: 80.0

# KD-tree query threads (small_gicp batch_knn_search) of the yaw search and the local-map matching;
# -1: all cores. 1: the shared 2-core machine runs the filter thread beside it.
workers: 1
# keyframes: mapping.keyframe_distance_m / keyframe_angle_rad (configs/mapping.yaml), one rule for
# every loop (slam_movable/odometry/keyframes.py)
