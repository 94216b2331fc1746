# Movable-object filter: OUR choices (the paper's constants live in paper.yaml, read as cfg.paper.*).

# Projections. "paper" = the paper's camera-FoV front view (64 x 448) and the 60 x 50 m BEV in front
# of the car (600 x 500 at 0.1 m). "full" = the whole scan: a map needs all of it cleaned.
fv_mode: full                # full: 64 x 2000 (360 deg at the sensor's 0.18 deg step)
bev_mode: full
full_bev_range_m: 32.0       # full BEV covers [-32, 32]^2 m around the sensor (benchmark, docs/segmentation.md)
full_bev_cell_m: 0.2         # 320 x 320 cells: 4x fewer than 0.1 m for the same extent, fits the 50 ms budget
bev_z_scale_m: 2.0           # heights stored as (z + sensor mount height) / 2.0: ground ~0, car roof ~0.8
fv_range_scale_m: 50.0       # FV range channel = range / 50 m
ring_fallback_max_outside: 0.05  # no rings: rows from elevation; > 5 % of points off the table = foreign sensor

# Nets: small widths (speed budget 50 ms per frame on 2 CPU cores for both nets + fusion).
fv_channels: [16, 24, 32]
bev_channels: [8, 12, 16, 24, 32]

# Loss / training.
class_weight: measured       # omega = inverse class ratio on the training set (paper: 25 FV, 1000 BEV)
class_weight_cap_fv: 25.0    # ... capped at the paper's values
class_weight_cap_bev: 1000.0
fv_iterations: 3000          # CPU budget (2 shared cores, ~20 min per net); the paper ran 400,000 on a GPU
bev_iterations: 3000         # lr halving schedule is the paper's scaled to this budget
fv_crop_width: 512           # random 64 x 512 crops for training; inference runs on the full width
bev_crop: 192                # random 192 x 192 crops for training; inference runs on the full grid
val_fraction: 0.1
checkpoint_every: 250
seed: 7
device: auto                 # cuda when present, else cpu
num_threads: 2

# Fusion.
candidate_probability: 0.5   # a point joins clustering when either view gives it p(movable) >= 0.5
cluster_tolerance_m: 0.5     # Euclidean clustering: neighbours closer than 0.5 m join a cluster

# Shipped weights (slam_movable/segmentation/weights/).
fv_weights: fv.pt
bev_weights: bev.pt
card: card.json
