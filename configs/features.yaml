# LeGO-LOAM front-end (range image -> ground -> segmentation -> edge / planar features) for the
# 64-beam HDL-64E. Every LeGO-LOAM constant carries its upstream value and file
# (RobustFieldAutonomyLab/LeGO-LOAM, LeGO-LOAM/include/utility.h, src/imageProjection.cpp,
# src/featureAssociation.cpp). Keys marked "64-beam" are our settings: upstream ships VLP-16, HDL-32E,
# VLS-128 and Ouster tables only. Sensor geometry (laser table, 2000 columns, 1.73 m mount) comes from
# configs/sensor.yaml.

ground:
  # 64-beam: the lowest 50 of 64 rows may be ground (rows 14..63, elevation <= -2.6 deg, i.e. ground
  # closer than ~38 m at a 1.73 m mount). utility.h: groundScanInd = 7 of 16 (VLP-16), 20 of 32
  # (HDL-32E). Rows above see ground only at grazing angles, where a 2 cm range noise is a large slope.
  ground_rows: 50
  sensor_mount_angle_deg: 0.0   # utility.h: sensorMountAngle = 0.0
  max_slope_deg: 10.0           # imageProjection.cpp groundRemoval: |angle - sensorMountAngle| <= 10 deg
  # 64-beam: the HDL-64E's lower-block rows are 0.5 deg apart, so neighbouring rings on the ground are
  # only ~8 cm apart at 4 m; with 2 cm range noise the row-to-row slope scatters by ~8 deg, close to the
  # 10 deg tolerance. Comparing row i with row i+2 doubles the baseline. LeGO-LOAM: 1 (adjacent rows).
  row_stride: 2
  # ours (not in LeGO-LOAM): a point passing the slope test must also lie within this distance of a
  # plane fitted to the passing points, so that a flat car roof or bonnet is not called ground.
  plane_tolerance_m: 0.3
  keep_every_n_columns: 5       # imageProjection.cpp cloudSegmentation: ground kept when j % 5 == 0

segment:
  theta_deg: 60.0               # utility.h: segmentTheta = 60.0/180.0*M_PI
  min_points: 30                # imageProjection.cpp labelComponents: allPushedIndSize >= 30
  valid_points: 5               # utility.h: segmentValidPointNum = 5
  valid_rows: 3                 # utility.h: segmentValidLineNum = 3
  min_range_m: 1.0              # utility.h: sensorMinimumRange = 1.0 (sensor.yaml's 2.5 m applies too)

curvature:
  half_window: 5                # featureAssociation.cpp calculateSmoothness: i-5 .. i+5
  occlusion_depth_m: 0.3        # featureAssociation.cpp markOccludedPoints: depth1 - depth2 > 0.3
  occlusion_max_column_gap: 10  # featureAssociation.cpp markOccludedPoints: columnDiff < 10
  parallel_ratio: 0.02          # featureAssociation.cpp markOccludedPoints: diff > 0.02 * range
  suppress_max_column_gap: 10   # featureAssociation.cpp extractFeatures: columnDiff > 10 -> break

selection:
  sub_regions: 6                # featureAssociation.cpp extractFeatures: for (j = 0; j < 6; j++)
  # utility.h: edgeThreshold = 0.1. 64-beam: 0.5. The curvature (sum of 10 range differences)^2 is not
  # normalised; with the HDL-64E's 2 cm range noise its noise floor is 110 sigma^2 = 0.044, so 0.1 (a
  # 1.5-sigma test) makes ~13 % of the points on a flat wall edge candidates, and over 2000 columns x 64
  # rings those fill the sharp quota of every corner-less sub-region and pin the motion along walls
  # (tests/test_odometry_registration.py, one long wall). 0.5 is a 3.4-sigma test; a 90-degree corner
  # seen at 45 deg from 8 m or more, and every depth jump of a pole or box silhouette, still pass.
  edge_threshold: 0.5
  surf_threshold: 0.1           # utility.h: surfThreshold = 0.1
  sharp_per_region: 2           # featureAssociation.cpp: largestPickedNum <= 2 -> cornerPointsSharp
  less_sharp_per_region: 20     # featureAssociation.cpp: largestPickedNum <= 20 -> cornerPointsLessSharp
  flat_per_region: 4            # featureAssociation.cpp: smallestPickedNum >= 4 -> break
  # LeGO-LOAM: true (surfPointsFlat only from ground points). 64-beam/ours: false, flat points also on
  # walls: our odometry solves all 6 DoF jointly instead of LeGO-LOAM's two-step (ground -> z, roll,
  # pitch; edges -> x, y, yaw), and walls constrain x/y.
  flat_ground_only: false
  less_flat_voxel_m: 0.2        # featureAssociation.cpp: downSizeFilter.setLeafSize(0.2, 0.2, 0.2)
