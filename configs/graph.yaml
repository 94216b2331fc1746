# iSAM2 back-end: odometry, GPS and map-match factors (slam_movable/graph/config.py:GraphConfig).
isam2:
  relinearize_threshold: 0.01   # gtsam default 0.1; LIO-SAM uses 0.1 -- lower: map matches move poses little
  relinearize_skip: 1           # LIO-SAM: relinearizeSkip = 1
  extra_updates: 2              # LIO-SAM runs isam->update() 5 more times after a loop closure; 2 is enough here
odometry:
  min_sigmas: [0.002, 0.002, 0.002, 0.01, 0.01, 0.01]
  fallback_sigmas: [0.01, 0.01, 0.01, 0.1, 0.1, 0.1]
gps:
  use: true
  skip_below_pose_var_m2: 0.25  # LIO-SAM gpsCovThreshold = 2.0 (m^2) on a 0.1 m-level pose; ours gates at 0.5 m sigma
  min_spacing_m: 5.0            # LIO-SAM: one GPS factor every 5 m of travel
  mahalanobis_gate: 16.27       # chi2(3 dof), p = 0.999
  robust: huber
  robust_k: 1.345               # Huber's 95 %-efficiency constant
  min_vertical_sigma_m: 3.0
map_match:
  rot_sigma_per_sqrt_fitness: 0.05
  trans_sigma_per_sqrt_fitness: 0.5
  min_rot_sigma_rad: 0.005
  min_trans_sigma_m: 0.03
  max_rot_sigma_rad: 0.1
  max_trans_sigma_m: 1.0
  robust: cauchy
  robust_k: 2.0
  mahalanobis_gate: 22.46       # chi2(6 dof), p = 0.999
  max_jump_m: 1.25              # half a parking slot (2.5 m)
  max_jump_rad: 0.15
prior:
  map_sigmas: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-3, 1.0e-3, 1.0e-3]
  gps_anchor_rot_sigmas: [0.05, 0.05, 3.2]
  first_sigmas: [1.0e-3, 1.0e-3, 1.0e-3, 1.0e-2, 1.0e-2, 1.0e-2]
height:                         # map-height prior (ours): z of nearby map keyframes (mount height on the same road)
  use: true
  sigma_m: 0.05
  sigma_per_m: 0.01              # z of map keyframes 5-15 m away is 6-7 cm off on the benchmark lot
  max_distance_m: 15.0
  neighbours: 3
