# Movable-object filter: OUR choices (the paper's constants live in paper.yaml, read as cfg.paper.*).

# Projections. "paper" = the paper's camera-FoV front view (64 x 448) and the 60 x 50 m BEV in front
# of the car (600 x 500 at 0.1 m). "full" = the whole scan: a map needs all of it cleaned.
fv_mode: full                # full: 64 x 2000 (360 deg at the sensor's 0.18 deg step)
bev_mode: full
# Full-mode BEV: [-40, 40]^2 m at 0.2 m = 400 x 400 cells. Chosen with `tools/bench_segmentation.py grid`
# (docs/segmentation.md): 95.5 % of movable points lie inside (32 m: 93 %, 48 m: 97 %); a perfect BEV net
# at 0.2 m cells reaches 3D IoU 0.950 on them (0.1 m: 0.967, 0.25 m: 0.946); net 8 ms vs 37 ms at 0.1 m.
full_bev_range_m: 40.0
full_bev_cell_m: 0.2
# BEV inference extent (the net is fully convolutional): 32 m costs 0.002 validation IoU against 40 m
# (0.928 vs 0.930, the sweep under candidate_score) for 64 % of the cells; points beyond: FV score alone.
bev_inference_range_m: 32.0
bev_z_scale_m: 2.0           # heights stored as (z + sensor mount height) / 2.0: ground ~0, car roof ~0.8
fv_range_scale_m: 50.0       # FV range channel = range / 50 m
# FV column = floor((half FoV - azimuth) / step + offset). 0.5: the columns are centred on the sensor's
# firing azimuths. With 0 (the shipped nets' grid, kept in their checkpoints) every simulated return
# sits on a column edge, so about half of them fall one column over: a quarter of the pixels of every
# simulated row are empty and 24 % of the returns collide, where a real KITTI row is 95 % full
# (docs/segmentation.md, "The front view's empty columns"). Nets trained from now on record 0.5.
fv_column_offset: 0.5
# No rings (a shuffled or thinned scan; laser-ordered .bin scans get theirs from the point order,
# configs/sensor.yaml rings_from_order): rows from the elevation. Points outside the table's span are left
# out of the front view (reported once per run); more than this share of them = another sensor's scan, an
# error (1.0: never). A real SemanticKITTI scan has up to 6 % outside; an HDL-32E's +10 .. -30 deg, 35 %.
ring_fallback_max_outside: 0.25
# No rings: the rows come from the elevation seen from the height (m, searched in this range per scan) that
# makes the scan's elevations sharpest. KITTI's HDL-64E .bin frames: 0.20 m (their lasers' elevations
# seen from the origin rise by 0.8 deg at 9 m; from 0.2 m up they sit within 0.15 deg of the table);
# the simulator's scans: 0. [h, h] uses h. docs/segmentation.md, "Rows from the elevation".
ringless_emitter_height_m: [-0.1, 0.4]
# The reflectivity channels (paper Sec. III-A: FV range + reflectivity; BEV mean reflectivity). false = the
# channel is held at 0 in training and at inference: a net that reads geometry only. Stored in each
# checkpoint (one without it reads true), so a net always sees its channels as it was trained; these two
# keys decide for nets trained from now on. docs/segmentation.md, "Geometry only".
fv_reflectivity: true
bev_reflectivity: true

# Nets: small widths for the CPU. After 2000 iterations the first pair (FV 16/24/32, BEV 8/12/16/24/32)
# reached validation fused IoU 0.84, these 0.88, at about 2x the inference cost; after the second phase
# these reach 0.928. Shipped filter: 30-37 ms per crowded scan on 2 cores with native bf16; float32 on
# the AVX2-only 2-core machine: 105-160 ms of CPU per scan, the nets ~75-80 of it (docs/segmentation.md).
fv_channels: [24, 32, 48]
# the front view's two skip joins (full, half resolution): 3 = a 3x3 convolution, 1 = 1x1 (ours)
fv_fuse_kernels: [3, 3]
# Third phase of the front view (ours; tools/train_shipped.py --stage fv_lite): phase 2's net pruned to
# these widths and skip-join kernels (segmentation/prune.py) and fine-tuned for fv_prune_iterations
# (0: no third phase, phase 2's net ships).
fv_prune_channels: [16, 24, 32]
fv_prune_fuse_kernels: [1, 3]
fv_prune_iterations: 0
bev_channels: [12, 16, 24, 32, 48]

# Loss / training.
class_weight: measured       # omega = inverse class ratio on the training set (paper: 25 FV, 1000 BEV)
class_weight_cap_fv: 25.0    # ... capped at the paper's values
class_weight_cap_bev: 1000.0
# ours: the movable pixels of small objects (spanning < augment.small_object_extent_m in x and y: people,
# cyclists) weigh this many times a car's in the loss (point caches only; 1: the shipped weights' recipe).
# A pedestrian fills a few dozen front-view pixels against a car's hundreds.
small_object_weight: 1.0
# CPU budget: 2 cores shared with the whole team (0.4-2 iterations/s per net under that load), about
# 40 min per net with both nets training at once; the paper ran 400,000 iterations on a GPU. The lr
# halving schedule is the paper's scaled to this budget (halve after 37.5 %, then every 12.5 %).
fv_iterations: 2000
bev_iterations: 2000
# Second phase: a warm restart from the phase-1 weights (fresh Adam, the same halving schedule scaled to
# this budget, starting at finetune_learning_rate). Phase 1's validation IoU was still rising at 2000.
fv_finetune_iterations: 10000
bev_finetune_iterations: 10000
finetune_learning_rate: 5.0e-4
fv_crop_width: 256           # random 64 x 256 crops (46 deg) for training; inference runs on the full width
bev_crop: 160                # random 160 x 160 crops (32 m) for training; inference runs on the full grid
val_fraction: 0.1            # validation = the last 10 % of each training sequence's frames
train_seeds: [101, 102, 103, 104]  # training worlds (the benchmark world is cfg.sim.seed = 2019)
train_stride: 5              # every 5th sweep (0.5 s) ...
train_per_sequence: 40       # ... at most 40 per sequence: 4 worlds x 7 sequences x 40 = 1120 frames
checkpoint_every: 250
# Point-level augmentation of training scans cached as points (segmentation/augment.py, pointdata.py;
# an image cache is not augmented). [low, high] ranges are drawn uniformly per scan. Purpose: nets that
# cannot take the simulator's shortcuts (its reflectivity, its exact laser rows, its few car models).
augment:
  enabled: true
  resize_probability: 0.5          # per movable object ...
  resize_scale: [0.85, 1.2]        # ... scaled about its bottom centre (KITTI car lengths 3.2-5.3 m)
  sensor_height_m: [-0.15, 0.15]   # sensor mount height offset
  pitch_deg: [-2.0, 2.0]
  roll_deg: [-2.0, 2.0]
  range_noise_m: [0.0, 0.03]       # extra 1-sigma range noise on top of the simulator's 2 cm
  drop_points: [0.0, 0.3]          # share of returns dropped at random
  drop_beams_probability: 0.3      # then 1..drop_beams_max whole lasers dropped
  drop_beams_max: 8
  fov_crop_probability: 0.5        # KITTI object scans: the front camera's frustum only
  fov_half_deg: [38.0, 50.0]       # the real crop: +-41 deg
  fov_center_deg: [-180.0, 180.0]
  fov_min_elevation_deg: [-17.0, -13.0]  # the real crop: elevation >= about -15 deg (camera's lower edge)
  reflectivity_zero_probability: 0.35    # a whole scan without reflectivity
  reflectivity_scale: [0.5, 1.5]
  reflectivity_offset: [-0.1, 0.1]
  reflectivity_noise: [0.0, 0.1]   # 1-sigma
  reflectivity_zero_share: [0.0, 0.2]    # returns with reflectivity 0 (real KITTI frames: 6-15 %)
  # Movable points only, on top: simulated cars are brighter than the rest (median 0.12 vs 0.10), real
  # KITTI cars darker (0.14 vs 0.29, 45 % zero returns; docs/simulator.md, kitti-object-dev).
  reflectivity_movable_factor: [0.3, 1.5]
  reflectivity_movable_zero_share: [0.0, 0.5]
  # In this share of the scans, first the simulator profile kitti's reflectivity model (configs/sim.yaml
  # kitti: bright ground, zero returns with range and per vehicle), applied to the cached scan; ground =
  # static points more than kitti_ground_below_m under the sensor.
  reflectivity_kitti_probability: 0.5
  kitti_ground_below_m: 1.43
  # In each scan, patches of static_patch_m x static_patch_m of the static points above the ground, each
  # with this probability, get the movable points' treatment above (their own factor and zero share from
  # the same ranges; in the kitti mapping their own zero share): "darker, with holes" must not mean
  # movable (0: the shipped weights' recipe; docs/sim-to-real.md, "Eighth to tenth candidates").
  static_patch_probability: 0.0
  static_patch_m: 2.0
  # Small objects' (people, cyclists) zero-return share, in place of the vehicles' ranges above and in the
  # kitti mapping: a real pedestrian's cloth returns nearly every beam (kitti-object-dev 000000: 3 % zero
  # returns, its car 45 %). null: the vehicles' ranges for every movable object (the shipped recipe).
  small_object_zero_share: null
  ringless_probability: 0.5        # rows from elevation, as for a KITTI .bin without rings
  # ... after moving each laser by its own angle, N(0, sigma) with sigma from the first range, and its own
  # height off the origin, N(0, sigma) from the second: the KITTI object frames' lasers sit up to 0.16
  # deg off the nominal table, and 18 % of their returns share a pixel (docs/segmentation.md, "Rows
  # from the elevation"). [0, 0]: the shipped weights' recipe.
  ringless_elevation_jitter_deg: [0.0, 0.0]
  ringless_vertical_offset_m: [0.0, 0.0]
  # Training crops around a point of a small movable object (spanning < small_object_extent_m in x and
  # y: people, cyclists) in this share of the crops, else around any point (0: the shipped weights'
  # recipe). A 256-column front-view crop holds a given pedestrian in 13 % of random crops.
  small_object_anchor_probability: 0.0
  small_object_extent_m: 1.5
  # Copy-paste of labelled movable objects cut from the real training scans (of >= paste_min_points
  # points) into other real and simulated training scans: with this probability per scan, 1 ..
  # paste_max_objects objects, each turned about z to a free azimuth, hiding what lies behind it
  # (augment.paste_objects). Only where the training set holds real scans (train --real,
  # tools/train_real.py); 0: the shipped weights' recipe.
  paste_probability: 0.0
  paste_max_objects: 3
  paste_min_points: 50
# `slam-movable train --real DIR`: the geometry-only pair (the nets real scans go to) fine-tuned on a
# user's real labelled scans mixed with simulator frames of train_seeds (segmentation/finetune.py;
# docs/segmentation.md, "Fine-tune it on your own labelled scans"). The recipe of the cross-validation
# in docs/segmentation.md ("Real labelled scans in the training"): 1000 iterations per net from the
# shipped geometry pair, half of every batch real, 280 simulator frames.
real_finetune:
  iterations: 1000
  real_share: 0.5
  sim_stride: 5
  sim_per_sequence: 10
  paste_probability: 0.5   # per scan: 1 .. augment.paste_max_objects real objects pasted
seed: 7
device: auto                 # cuda when present, else cpu
# torch threads for training and for serial inference (parallel_views: false): 1. On the shared 2-core
# machine 2 threads made inference 3-6x SLOWER (OpenMP threads spin-waiting for each other when another
# job holds a core: whole filter 137 vs 566 ms at 21:17 UTC, load ~5). parallel_views uses 1 per view.
num_threads: 1
# Inference: the BEV branch (projection, net, read-back) runs in a worker thread beside the front-view
# branch, one torch thread each: on 2 cores the views cost about the slower branch, not the sum.
parallel_views: true
# The same inside the map-building, localization and map-extension loops when they read ahead
# (prefetch_frames > 0): there the filter's thread already runs beside the loop's main thread and its
# map-matching child, and a third busy thread slows the main thread more than it speeds the filter
# (features 27-28 -> 15-24 ms a frame). Localization loop, 150 frames of benchmark seq 03 in a map of
# seq 01, interleaved runs (tools/bench_pipeline.py, docs/segmentation.md "Latency"): fv.pt 16.9-17.1
# fps side by side, 17.3-17.6 one after the other; fv_lite.pt 17.3-17.9 and 18.7-18.8. The same points
# are removed either way.
loop_parallel_views: false
# The nets' precision at inference. auto = bfloat16 where the processor has it natively (AVX512-BF16 /
# AMX / CUDA), else float32. See docs/segmentation.md "Latency" for its speed and its IoU.
inference_dtype: auto
# Which runtime executes the nets: torch, onnxruntime or openvino (an ONNX graph exported from the .pt
# weights at load time, cached per weight-file hash; torch when the backend is missing or fails, logged).
# `tools/bench_backends.py` (docs/segmentation.md "Backends", float32, 2026-12-16, load ~18): whole
# filter openvino 576-1007 ms, torch 694-1413, onnxruntime 1003-1376; outputs within 1e-7 / 3e-6 of torch.
inference_backend: openvino
# int8: the exported nets (openvino / onnxruntime; torch ignores it) quantized statically to int8, weights
# per channel, activations calibrated on scans of the simulator (segmentation/quantize.py; the head stays
# float32). docs/segmentation.md "int8 nets" gives its speed and its IoU against float32: simulator fused
# IoU 0.913 as float32, real 0.244 against 0.251; the BEV net does not survive int8 on real scans
# (0.215 -> 0.189). On the 2026-12-19 machine (AVX512-BF16: inference_dtype auto = bfloat16) the whole
# filter took 28-36 ms with [fv] against 37-46 ms with bfloat16 nets (tools/bench_backends.py), and [fv]
# raised the loop's ratio to KISS-ICP to 1.04-1.26 (bfloat16 nets: 0.97-1.16, docs/frontend.md
# "Processes"), but Table I with it was worse on three pairs of the seed-2020 world, so it stays opt-in.
inference_int8: []            # views: [], [fv] or [fv, bev]
int8_calibration_seed: 101     # a training world (train_seeds), never the benchmark's
int8_calibration_frames: 8     # scans of its sequence 01, spread along the route
# The map-building and localization loops read and filter the next frame in a worker thread while the
# current one goes through features, odometry, matching and the graph (0 = one after the other).
prefetch_frames: 1

# Fusion.
# A point joins clustering when its fused score 0.2 p_bev + 0.1 p_fv reaches this (max 0.3; 0.27 = both
# views at 0.9). Chosen on the training worlds' validation frames (`tools/bench_segmentation.py fusion
# --paper-rule`, shipped weights, 40 frames, tolerance 0.8, BEV 32 m): 0.22 -> IoU 0.913, 0.25 -> 0.925,
# 0.27 -> 0.928, 0.29 -> 0.912 (precision rises, recall falls); the paper's rule read literally (either
# view >= 0.5, cluster mean >= 0.13) -> 0.826. With 0.27 > 0.13 the cluster test is the 50-point minimum.
candidate_score: 0.27
# Euclidean clustering: candidates closer than 0.8 m join a cluster (same sweep: 0.5 m -> 0.923 vs 0.928;
# sparse roof lines seen at grazing angles lie > 0.5 m apart and fall below the 50-point minimum).
cluster_tolerance_m: 0.8

# The folder the learned filter loads its weights from (the file names below): null = the weights
# shipped in the package (slam_movable/segmentation/weights/); a folder written by `slam-movable train
# --real` (its fine-tuned geometry-only pair beside the first pair) or any folder of the same files.
# The loops' `--weights DIR` sets it.
weights_dir: null
# Shipped weights (slam_movable/segmentation/weights/). fv_lite.pt (opt-in, card.json "opt_in"): the same
# front view pruned to a third of the multiply-adds and fine-tuned (docs/segmentation.md, "Phase 3"):
# filter 21 ms instead of 33 ms a frame, the localization loop 5 % faster; `fv_weights: fv_lite.pt`.
fv_weights: fv.pt
bev_weights: bev.pt
card: card.json

# Scans without reflectivity: a bag or folder without an intensity field (the readers set 0 and warn,
# docs/formats.md), or a sensor that reports none. The pair above reads reflectivity, and on such scans
# it calls most static points movable (simulator with reflectivity 0: fused IoU 0.51, front-view false
# positives 93 %). A scan where at least this share of the finite returns read 0 goes to the pair
# below, trained with both reflectivity channels off (fv_reflectivity / bev_reflectivity false;
# docs/segmentation.md, "Geometry only"). Real KITTI scans hold 6-15 % zeros, the simulator's 1 %.
no_reflectivity_share: 0.98
geometry_fv_weights: fv_geometry.pt    # null (with the next): no second pair, every scan to the first
geometry_bev_weights: bev_geometry.pt
# The geometry pair's candidate score, chosen like candidate_score on its training worlds' validation
# frames (docs/segmentation.md, "Geometry only": 0.2 -> 0.845, 0.22 -> 0.881, 0.25 -> 0.880, 0.27 -> 0.830).
geometry_candidate_score: 0.22
geometry_card: card_geometry.json
# The first pair's reflectivity domain: a scan whose median reflectivity (returns > 0) lies outside
# [lo, hi] goes to the geometry-only pair as well (null: no such check). Measured, never chosen on the
# benchmark or the real frames (`tools/bench_segmentation.py domain`, docs/segmentation.md, "The
# reflectivity domain"): lo / hi = the first pair's training scans' lowest / highest median times the
# reflectivity scale it holds up to, i.e. where its fused IoU stays at or above the geometry pair's:
# training scans 0.083-0.144, scales 0.69-1.62 on world 777 sequence 02 (the benchmark's scans: 0.083-0.144;
# the real KITTI frames: 0.27-0.31, so they go to the geometry pair).
reflectivity_domain: [0.058, 0.233]
