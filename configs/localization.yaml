# Registration, initial pose and continuous re-localization (slam_movable/localization/config.py).
# Paper thresholds (init 0.4, reloc 0.3, 45 deg steps) live in paper.yaml: cfg.paper.localization.
icp:
  backend: small_gicp           # chosen by tools/bench_registration.py (faster than Open3D at equal error)
  method: gicp
  max_correspondence_m: 1.0
  max_iterations: 30
  downsample_m: 0.25
  threads: 1                    # 2 OpenMP threads on a shared 2-core machine run 30x slower (spin-wait)
initial:
  submap_radius_m: 70.0          # >= fitness.source_range_m + 10 m: matched scan points have map around
  coarse_max_correspondence_m: 5.0
  coarse_iterations: 30
  coarse_downsample_m: 1.0
  max_gps_age_s: 1.0
  every_n_keyframes: 5          # the 8-rotation sweep costs ~16 ICPs: try it every 5th frame until it succeeds
reloc:
  submap_radius_m: 70.0          # >= fitness.source_range_m + 10 m: matched scan points have map around
  submap_rebuild_m: 5.0
  every_n_keyframes: 1
  lost_after: 3
  reinit_every: 10
  # While lost, a re-localization at the prediction still passes the graph's gate: only the recovery
  # and the re-initialisation (ambiguity-checked) enter ungated. Ungated, an unseen world (seed 4101,
  # seq 06 in GT-Map 03) had its track pulled 4.4 m along an aisle in 3 s by every fourth match
  # (fitness 0.03-0.09, each rejected by the gate three times, then taken ungated), and held there.
  gate_while_lost: true
  refine_above: 0.1             # good matches score 0.02-0.06 here; a wrong heading 0.15-0.3 (still < 0.3)
  refine_yaw_deg: [-6.0, -4.0, -2.0, 2.0, 4.0, 6.0]
fitness:
  # LeGO-LOAM calls getFitnessScore() with PCL's default max_range (all points). A submap does not
  # cover every scan point, so points with no map point within 2 m are left out. At 1 m a scan of a
  # wrong place still scores < 0.3 (tests/test_localization_relocalize.py: 0.07), at 2 m 0.45; at 3 m
  # unfiltered scans never pass the initial 0.4 on the simulated lot (day-to-day parked cars), at 2 m
  # they do (MAE 0.21 m vs 0.09 m filtered, seq 03 in the map of seq 01; docs/backend.md).
  max_range_m: 2.0
  min_overlap: 0.3
  source_range_m: 60.0
  # Scan points a map match needs (after the 0.25 m downsampling): scans of the lot hold 1100-2700, a
  # correct match in its open corner 594; the open start of seq 05 in the world of seed 2020 held 57-197,
  # and GICP "fitted" them (0.01-0.34 m^2 at 100 % overlap) while the track slid 80 m off.
  min_points: 300
hypotheses:                     # initial pose and re-initialisation (ours; the paper's 0.4 stays necessary)
  seed_rings_m: [0.0, 7.0]      # ICP seeds: the fix and 6 points 7 m around it (GPS sigma 3.5 m; coarse pass 5 m)
  seeds_per_ring: 6
  max_fine: 6
  distinct_m: 3.0               # farther apart than this (m) or ...
  distinct_deg: 15.0            # ... this (deg): distinct hypotheses (a parking row is 2.5 m)
  gps_gate: 9.21                # chi2(2 dof), p = 0.99, on the mean residual of the GPS window
  gps_window: 5                 # GPS at 1 Hz: the last 5 fixes ...
  gps_window_s: 10.0            # ... of the last 10 s (transported by odometry)
  fitness_ratio: 1.5            # a distinct rival must fit 1.5x worse ...
  tie_ratio: 1.25               # ... or fit at most 1.25x better and be >= 6 chi2 less consistent with GPS
  gps_margin: 6.0               # (likelihood ratio e^3 = 20 under the fix covariance)
  # Rank by the truncated cost over ALL scan points (a point without a map point within
  # fitness.max_range_m costs max_range_m^2), not by PCL's fitness over the inliers: whole-length seq 05
  # in GT-Map 03, 50 m from the map's keyframes, the aisle 6 m north fitted 0.049 at 69 % overlap and the
  # true pose 0.129 at 99 % (costs 1.27 vs 0.17). The ratios above apply to fitness or to cost.
  rank_with_outliers: true
  # The best must also be clear of distinct hypotheses fitting ABOVE the paper's threshold: a pose at
  # 0.395 is not clear of one at 0.41 (unfiltered seq 07 in GT-Map 03, frame 100: accepted 2.4 m off).
  rivals_above_threshold: true
  accumulate_scans: 5
  # A start without GPS (no recent fix, or localize --no-gps) has no GPS consistency to check: its
  # fitness must carry that weight. Whole-length seq 07 in GT-Map 03 (no fix for 9 s) accepted a Scan
  # Context candidate 24 m off at fitness 0.335 < 0.4; right initial poses fit at 0.02-0.15.
  no_gps_fitness_max: 0.2
  no_gps_accumulate: true        # and match the last accumulate_scans keyframes' scans merged
integrity:                      # while localized (ours)
  gps_window: 5                 # mean residual of the last 5 fixes ...
  gps_gate: 9.21                # ... beyond chi2(2 dof), p = 0.99 under the fix covariance: re-initialise
  match_residual_m: 1.0
placerec:                       # Scan Context (Kim & Kim, IROS 2018) when no GPS fix is recent (ours)
  use: true
  rings: 20                     # Scan Context's 20 x 60 grid
  sectors: 60                   # 6 deg heading steps
  max_range_m: 60.0             # = fitness.source_range_m
  ring_candidates: 10           # ring-key first pass (Scan Context: 10)
  candidates: 4                 # re-ranked candidates verified by ICP and the ambiguity check
  max_distance: 0.5
  # Global correlative scan matching (Olson, ICRA 2009) beside Scan Context: the scan's bird's-eye
  # occupancy correlated with the whole map's at every heading step (one FFT product each). It needs no
  # keyframe viewpoint: whole-length seq 07 starts 10 m beside GT-Map 03's nearest keyframe, where every
  # Scan Context candidate lay 22-47 m away (docs/backend.md).
  correlative:
    use: true
    cell_m: 1.0
    rotation_step_deg: 5.0        # the coarse ICP (5 m correspondences) closes the last 2.5 deg
    blur_cells: 1.0
    band_m: [0.4, 3.0]            # over the ground under the sensor: poles, walls, kerbs' tops, trees
    candidates: 6
    min_score: 0.2
    min_cells: 30
    suppress_m: 3.0
dead_reckoning:                 # the pose before the initial map match (paper: "until then from GPS")
  min_span_m: 5.0               # fit odometry to the GPS track (yaw + x/y) once the fixes span 5 m
source: map_points
map_voxel_m: 0.2
overlap_m: 10.0                 # n_reloc target counts frames within 10 m of a map keyframe
