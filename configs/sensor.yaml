# The LiDAR: Velodyne HDL-64E S3 as used in the paper (Sec. IV-A) and in KITTI.
name: HDL-64E-S3
n_lasers: 64
# Vertical angles, degrees, top to bottom (row 0 = highest beam). The S3 has an upper block of 32
# lasers from +2.0 to about -8.33 deg (about 1/3 deg apart) and a lower block of 32 from about -8.87
# to -24.9 deg (about 1/2 deg apart); per-unit calibrations differ by a few hundredths of a degree.
upper_block_deg: [2.0, -8.33]
lower_block_deg: [-8.87, -24.9]
azimuth_step_deg: 0.18        # 2000 columns per turn at 10 Hz
columns: 2000
rate_hz: 10.0
mount_height_m: 1.73          # KITTI's HDL-64E mount height above the ground
min_range_m: 2.5              # returns closer than this hit the ego vehicle and are dropped
max_range_m: 120.0
range_noise_m: 0.02           # 1-sigma range noise (HDL-64E S3 data sheet: < 2 cm)
