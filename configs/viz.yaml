# Rerun recording of a run (slam_movable/viz/rerun_recorder.py; `--rerun FILE.rrd` / `--rerun-spawn`).
scan_stride: 4          # every n-th kept point of a scan is recorded (the removed points all are)
map_voxel_m: 0.4        # voxel size (m) of the map cloud recorded once at the start (0 = as loaded)
submap_voxel_m: 0.4     # voxel size (m) of the submap recorded each time the matcher's submap changes
gps_sigmas: 1.0         # GPS ellipsoid half-axes in standard deviations of the fix covariance
point_radius_m: 0.04    # drawn radius of scan / map points
