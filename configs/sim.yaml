# Parking-lot simulator (slam_movable/sim, docs/simulator.md). Sensor constants: configs/sensor.yaml.
# Lengths m, speeds m/s, times s, angles deg.
seed: 2019                 # benchmark seed; training worlds use other seeds
profile: default           # default (the benchmark's simulator) | kitti (calibrated to real KITTI, opt-in)
frames: null               # cap on frames per sequence (null: the counts below)
origin:                    # geodetic origin of the ENU world frame, near Kronach (paper Sec. IV-A)
  lat0: 50.2412
  lon0: 11.3275
  alt0: 305.0
world:
  size_m: [120.0, 90.0]
  ground_margin_m: 110.0
  ground_cell_m: 0.5
  label_cell_m: 0.1
  roughness_m: 0.008
  relief_m: 0.04
  slope_max: 0.008
  drain_depth_m: 0.04
  slot_m: [2.5, 5.0]
  aisle_m: 6.5
  lane_m: 7.0
  island_m: 2.5
  sidewalk_m: 4.0
  kerb_m: 0.13
  modules: [3, 3]
  middle_aisle_m: 15.0
  building_height_m: [6.0, 9.0]
  pole_spacing_m: 18.0
  tree_spacing_m: 9.0
  fence_post_m: 2.5
  outside_houses: 6
days:                      # paper Sec. IV-A: early morning nearly empty, slightly crowded, very crowded
  - {day: 1, date: "2019-03-12", occupancy: 0.10, churn: 0.0, moving_cars: 1, pedestrians: 2,
     standing_people: 1, cyclists: 0, bicycles: 1, bins: 4, trolleys: 3, signs: 2, foliage_scale: 0.97}
  - {day: 2, date: "2019-03-14", occupancy: 0.40, churn: 0.10, moving_cars: 2, pedestrians: 6,
     standing_people: 3, cyclists: 1, bicycles: 3, bins: 6, trolleys: 8, signs: 3, foliage_scale: 1.0}
  - {day: 3, date: "2019-03-16", occupancy: 0.85, churn: 0.15, moving_cars: 3, pedestrians: 10,
     standing_people: 5, cyclists: 2, bicycles: 5, bins: 5, trolleys: 14, signs: 4, foliage_scale: 1.04}
sequences:                 # paper Sec. IV-A: seq 1 day 1, 2-3 day 2, 4-7 day 3; 10 Hz
  - {name: "01", day: 1, frames: 450, hour: 7.2, region: west, start: inside}
  - {name: "02", day: 2, frames: 350, hour: 10.5, region: all, start: inside}
  - {name: "03", day: 2, frames: 500, hour: 11.0, region: west, start: inside}
  - {name: "04", day: 3, frames: 400, hour: 9.5, region: all, start: inside}
  - {name: "05", day: 3, frames: 600, hour: 11.5, region: all, start: outside}
  - {name: "06", day: 3, frames: 550, hour: 14.0, region: all, start: outside}
  - {name: "07", day: 3, frames: 350, hour: 17.0, region: all, start: inside}
route:
  speed_mps: [2.0, 7.0]
  turn_radius_m: 4.5
  lateral_accel: 1.8
  accel: 1.2
  decel: 1.8
  stop_probability: 0.3
  stop_s: [1.0, 3.0]
  keep_right_m: 1.0
  outside_margin_m: 20.0
  mover_speed_mps: [2.5, 5.5]
  walk_speed_mps: [0.9, 1.5]
  cycle_speed_mps: [3.0, 5.0]
  mover_clearance_m: 5.0
lidar:
  dropout: 0.015
  far_dropout: 0.35
  reflectivity_noise: 0.03
  incidence_floor: 0.35
  box_margin_m: 0.05
street:                    # a real street's clutter and people, training worlds only (docs/simulator.md); off for the benchmark
  enabled: false
  barrier_probability: 0.75          # per island block / kerb strip: a hedge, low wall or fence
  hedge_share: 0.5                   # the rest: walls (60 %) and fences
  barrier_height_m: [0.6, 2.0]       # KITTI streets: hedges, garden walls, fences behind parked cars
  hedge_thickness_m: [0.5, 1.2]
  segment_m: [2.0, 9.0]
  gap_m: [0.0, 2.5]
  objects_per_block: [5, 12]         # utility cabinets, posts, planters, benches, bicycle stands on the islands
  cabinet_width_m: [0.4, 0.9]
  cabinet_height_m: [0.8, 1.6]
  post_height_m: [0.6, 2.4]
  people_factor: 3.0                 # KITTI's pedestrian walks 9 m ahead; the lot has 2-10 walkers a sequence
  stride_deg: [12.0, 28.0]           # KITTI Pedestrian boxes are 0.5-1.2 m long: a walking stride
  standing_stride_deg: [0.0, 8.0]
  arm_swing_deg: [5.0, 30.0]
  bag_probability: 0.3
  shrub_share: 0.35                  # real KITTI streets: shrubs and bushes beside the kerb, 0.4-1.6 m
  shrub_size_m: [0.4, 1.6]
  bench_share: 0.15                  # of the other island objects: KITTI streets' benches, 0.4-0.9 m tall, ...
  stand_share: 0.12                  # ... rows of empty bicycle stands (thin hoops, like a parked bike's frame) ...
  small_tree_share: 0.15             # ... and small trees whose sparse crown starts at 0.8-1.6 m
  foliage_depth_m: 0.15              # returns from leaves spread over decimetres, not a hard surface
kitti:                     # profile "kitti" only (opt-in); matched to ../shared/real/kitti-object-dev, docs/simulator.md
  ground_reflectivity: [2.13, 0.073]   # sim ground q25/q75 0.055/0.116 -> real 0.19/0.32 (median 0.27)
  static_reflectivity: [1.1, 0.02]     # sim other static q25/median 0.17/0.26 -> real 0.18/0.30
  movable_reflectivity: [0.9, 0.0]     # real movable nonzero returns a little darker than simulated
  zero_share_near: 0.05                # real static zero returns: 8 % < 10 m, 5 % 10-20 m, ...
  zero_share_range_m: 60.0             # ... 21 % 20-40 m, 70 % 40-80 m (sim: 1 % at every range)
  zero_share_exponent: 3.0
  zero_share_max: 0.9
  movable_zero_share: [0.1, 0.8]       # per object; real movable points: 45 % zero returns
  person_zero_share: [0.0, 0.1]        # ... but people and cyclists: the real pedestrian of 000000 has 3 %
gps:                       # serial-production car GPS (paper Sec. III-B: coarse start only)
  rate_hz: 1.0
  offset_s: 0.04
  sigma_m: 2.5
  sigma_up_m: 4.0
  bias_sigma_m: 2.5
  bias_tau_s: 120.0
  dropout: 0.03
  outage_probability: 0.01
  outage_s: [3.0, 10.0]
  reported_sigma_m: 3.5
  reported_sigma_up_m: 6.0
dgps:
  position_sigma_m: 0.02
  rotation_sigma_deg: 0.01
bench:
  frames: 200
