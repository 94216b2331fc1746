# iSAM2 back-end: odometry, GPS and map-match factors (slam_movable/graph/config.py:GraphConfig).
isam2:
  relinearize_threshold: 0.01   # gtsam default 0.1; LIO-SAM uses 0.1 -- lower: map matches move poses little
  relinearize_skip: 1           # LIO-SAM: relinearizeSkip = 1
  extra_updates: 2              # LIO-SAM runs isam->update() 5 more times after a loop closure; 2 is enough here
odometry:
  min_sigmas: [0.002, 0.002, 0.002, 0.01, 0.01, 0.01]
  fallback_sigmas: [0.01, 0.01, 0.01, 0.1, 0.1, 0.1]
  # a re-initialisation distinct from the prediction (localization.hypotheses.distinct_m / _deg) says
  # the track before it was wrong: the odometry link into it gets these sigmas (ours), so the wrong
  # past stops holding the new pose (whole-length seq 07 in GT-Map 03 stayed 5-8 m off for 45 frames)
  cut_sigmas: [3.14, 3.14, 3.14, 1000.0, 1000.0, 1000.0]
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
  # the first pose of a map built on our odometry + GPS (build-map, pose_source graph): roll, pitch,
  # yaw (rad). The graph starts once the GPS track spans localization.dead_reckoning.min_span_m, so
  # the heading is known from the track fit: yaw 0.1 rad, not free
  gps_anchor_rot_sigmas: [0.05, 0.05, 0.1]
  first_sigmas: [1.0e-3, 1.0e-3, 1.0e-3, 1.0e-2, 1.0e-2, 1.0e-2]
height:                         # map-height prior (ours): map matching without ground features barely sees z
  use: true
  # 1) the scan's ground points over the map's ground grid (lowest point per cell of the keyframes'
  #    filtered scans, mapping/ground.py): works wherever the scan sees mapped ground, also from
  #    outside the keyframes, where 2) alone left whole-length runs 1-2 m off in z for 150 frames
  ground_cell_m: 1.0
  # a keyframe's scan holds ground only near it and near the mount height below it (+- band + slope * r)
  ground_range_m: 40.0           # the HDL-64E's ground rows reach ~38 m (configs/features.yaml ground_rows)
  ground_band_m: 0.3
  ground_band_slope: 0.05        # a 5 % grade
  # a cell's ground: the median z of the ground-band points of the keyframes that saw it from nearest
  # (within 2 m of the nearest, about two keyframes): the lowest of all keyframes' returns lay 6 cm under
  # the ground and, on a real street, under each keyframe's pitch error x distance (0.29 m after 15 m of
  # KITTI 00; this rule: within 0.034 m at every frame; docs/real-data.md)
  ground_quantile: 0.5
  ground_nearest_m: 2.0
  ground_min_points: 50          # scan ground points over mapped cells for a measurement
  ground_sigma_m: 0.05           # 1-sigma of that height prior ...
  ground_sigma_per_mad: 1.0      # ... plus this times the median absolute deviation of the residuals
  ground_max_mad_m: 0.3          # residuals more spread than this (a ramp, a wrong cell): no prior
  # 1b) the scan's ground against the map's ground PLANE (fitted to the grid) where the scan sees no
  #    mapped cell: on an unseen world (seed 4101, seq 07 in GT-Map 03) a start outside the map took
  #    the nearby keyframes' z, 1.5 m off on the lot's grade, and kept it for 100 frames; the sigma
  #    grows with the distance to the nearest mapped cell (an undulation or a grade change unseen)
  plane_sigma_per_m: 0.01
  plane_max_distance_m: 150.0
  # 2) without a ground grid (a map stored without static clouds) or scan ground: z of the nearby map
  #    keyframes (mount height on the same road)
  sigma_m: 0.05
  sigma_per_m: 0.01              # z of map keyframes 5-15 m away is 6-7 cm off on the benchmark lot
  max_distance_m: 60.0           # the 0.8 % grade of the benchmark lot: 0.5 m at 60 m
  neighbours: 3
