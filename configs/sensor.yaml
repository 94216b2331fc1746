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

# Other sensors' tables (beam count; elevations top to bottom as two linear blocks; columns per turn at
# 10 Hz). `sensor: {model: VLP-16}` in a user config makes one of them the range image's geometry
# (ground_rows: LeGO-LOAM's groundScanInd for that sensor, include/utility.h). Scans that fit no range
# image (no rings and elevations off the table, or thinned) go to the GICP odometry instead
# (configs/odometry.yaml cloud). Data sheets: Velodyne VLP-16 (+-15 deg, 2 deg apart), HDL-32E
# (+10.67 .. -30.67 deg, 1.33 deg apart), Ouster OS1-64 / OS1-128 gen 1 (33.2 / 45 deg, uniform).
model: null
ground_rows: null
models:
  HDL-64E-S3: {n_lasers: 64, upper_block_deg: [2.0, -8.33], lower_block_deg: [-8.87, -24.9], columns: 2000}
  VLP-16: {n_lasers: 16, upper_block_deg: [15.0, 1.0], lower_block_deg: [-1.0, -15.0], columns: 1800,
           ground_rows: 7}
  HDL-32E: {n_lasers: 32, upper_block_deg: [10.67, -9.33], lower_block_deg: [-10.67, -30.67], columns: 1800,
            ground_rows: 20}
  OS1-64: {n_lasers: 64, upper_block_deg: [16.6, 0.264], lower_block_deg: [-0.264, -16.6], columns: 1024,
           ground_rows: 32}
  OS1-128: {n_lasers: 128, upper_block_deg: [22.5, 0.177], lower_block_deg: [-0.177, -22.5], columns: 1024,
            ground_rows: 64}

# A scan without a ring field (a KITTI-family .bin) stores its points laser by laser, each laser in
# azimuth order: the azimuth turns once per laser, and the turn a point lies in is its ring
# (slam_movable/io/rings.py, docs/real-data.md). Measured on the real KITTI odometry 00, SemanticKITTI
# and KITTI object scans of ../shared/real: 64 turns on every full scan, 46-47 on camera crops (the
# lowest lasers see nothing inside the camera's view); VoD, Argoverse 2 and shuffled scans are refused.
rings_from_order:
  enabled: true
  min_share: 0.5        # accept from 32 turns of a 64-laser unit (the missing rows stay empty)
  jitter_deg: 10.0      # a step back of less than this is jitter, a larger one a jump over an empty sector
  jump_deg: 0.15        # elevation step between consecutive points that may mark a ring boundary
  far_m: 5.0            # a ring's elevation is the median over its points beyond this horizontal range
  spin: clockwise       # the HDL-64E's head turns clockwise seen from above: a point's time grows as its
                        # azimuth (atan2(y, x), counter-clockwise) falls from the cut
# Plausibility of the input, checked where it is read (docs/formats.md "Bad input and output paths").
# A point farther than this from the sensor is no measurement (a coordinate of 1e18, a scan shifted by
# 1e6 m): dropped where the scan is read, with one warning naming the scan and the count; a scan left
# empty is skipped as any empty scan. 8x the HDL-64E's 120 m; raise it for a longer-range sensor.
max_point_range_m: 1000.0
gps:
  altitude_m: [-1000.0, 10000.0]  # a fix outside this altitude (m, WGS84) is refused where it is read
  # localize / extend-map refuse to start when every GPS fix lies farther than this (x/y) from the
  # map's keyframes: GPS that far off (a degree of latitude is 111 km) is in another frame or place
  max_map_distance_m: 1000.0
# null: as the reader knows its data set; true: never deskew these scans; false: deskew them with the
# per-point times (recovered from the azimuth when the scans store none)
motion_compensated: null
