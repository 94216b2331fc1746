# Constants of the paper: Vaquero, Fischer, Moreno-Noguer, Sanfeliu, Milz,
# "Improving Map Re-localization with Deep 'Movable' Objects Segmentation on 3D LiDAR Point Clouds".
# Each value is the paper's, with the section it comes from. Code reads them from here only.

front_view:
  height: 64                  # Sec. III-A "Front View Projection": H = 64 lasers of the HDL-64
  width: 448                  # Sec. III-A: W = 448 pixels over the camera FoV
  azimuth_half_fov_deg: 40.5  # Sec. III-A: phi in [-40.5, 40.5] deg (KITTI camera FoV)
  azimuth_step_deg: 0.18      # Sec. III-A: manufacturer's azimuth step 0.18 deg
  channels: 2                 # Sec. III-A: range rho and reflectivity r
  first_kernel: [7, 15]       # Sec. III-A "Front view Architecture": initial 7x15 filter
  first_stride: [1, 2]        # Sec. III-A: stride ratio 1:2 in the first layer (64x448 -> 64x224)
  downsamplings: 2            # Sec. III-A: two more resolution decreases, recovered by the decoder
  n_losses: 3                 # Sec. III-A "Training the Networks": 3 partial losses for the front view
  class_weight: 25.0          # Sec. III-A: omega = 25 in the front view network

birds_eye_view:
  length_m: 60.0              # Sec. III-A "Bird's Eye View Projection": 60 x 50 m in front of the sensor
  width_m: 50.0               # Sec. III-A
  cell_m: 0.1                 # Sec. III-A: grid resolution 0.1 m
  height: 600                 # Sec. III-A: H' = 600
  width: 500                  # Sec. III-A: W' = 500
  channels: 6                 # Sec. III-A: binary occ., absolute occ., mean refl., mean/min/max height
  levels: 5                   # Sec. III-A, Fig. 2: five contractive and five expansive levels
  n_losses: 5                 # Sec. III-A "Training the Networks": 5 partial losses for the BEV
  class_weight: 1000.0        # Sec. III-A: omega = 1000 in the bird's eye view network

training:
  batch_size: 10              # Sec. III-A "Training the Networks": batch size 10
  iterations: 400000          # Sec. III-A: 400,000 iterations
  learning_rate: 1.0e-3       # Sec. III-A: start with 10^-3
  lr_halve_after: 150000      # Sec. III-A: halved every 50,000 iterations after the first 150,000
  lr_halve_every: 50000       # Sec. III-A
  adam_betas: [0.9, 0.999]    # Sec. III-A: Adam beta1 = 0.9, beta2 = 0.999
  flip_probability: 0.5       # Sec. III-A: horizontal (FV) / vertical (BEV) flips with 50 % chance
  loss_lambda: 1.0            # Sec. III-A: multi-resolution regularisers lambda = 1

fusion:
  cluster_min_points: 50      # Sec. III-A "Filtering Movable Objects": clusters of at least 50 points
  bev_weight: 0.2             # Sec. III-A: BEV samples weigh twice the front view ones (0.2 vs 0.1)
  fv_weight: 0.1              # Sec. III-A
  cluster_threshold: 0.13     # Sec. III-A: threshold 0.13 to approve clusters
  removal_radius_m: 0.10      # Sec. III-A: remove all points within 10 cm of a predicted one

localization:
  init_rotation_step_deg: 45.0   # Sec. III-B "Initial Pose Estimation": rotations in steps of 45 deg
  init_fitness_max: 0.4          # Sec. III-B: initial orientation accepted at fitness score < 0.4
  reloc_fitness_max: 0.3         # Sec. III-B "Continuous Re-Localization": threshold lowered to 0.3

mapping:
  drop_ground_features: true     # Sec. III-B "Ground Truth Map Building": ground-floor features removed

table1:
  # Sec. IV-B "Re-localization in Dynamic Environments", Table I: GT-Map 1 (from sequence 1) localizes
  # sequences 2..7, GT-Map 2 (from sequence 3) localizes 1 and 4..7
  pairs:
    "01": ["02", "03", "04", "05", "06", "07"]
    "03": ["01", "04", "05", "06", "07"]
