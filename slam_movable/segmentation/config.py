"""``configs/segmentation.yaml``: our own choices for the movable filter (the paper's constants are
read from ``cfg.paper.front_view`` / ``birds_eye_view`` / ``training`` / ``fusion``)."""

from __future__ import annotations

from typing import Literal

from slam_movable.config import Strict
from slam_movable.segmentation.augment import AugmentConfig


class RealFinetuneConfig(Strict):
    """``train --real``: fine-tuning the geometry-only pair on real labelled scans (finetune.py)."""

    iterations: int  # per net
    real_share: float  # share of every batch drawn from the real scans
    sim_stride: int  # simulator frames mixed in: every k-th sweep of each training world's sequence ...
    sim_per_sequence: int  # ... at most this many per sequence
    paste_probability: float  # copy-paste of the real scans' labelled objects (augment.paste_objects)


class SegmentationConfig(Strict):
    # --- projections
    fv_mode: Literal["full", "paper"]
    bev_mode: Literal["full", "paper"]
    full_bev_range_m: float  # full mode BEV: square [-R, R] x [-R, R] around the sensor, metres
    full_bev_cell_m: float  # full mode BEV cell size, metres
    bev_inference_range_m: float  # full mode BEV extent at inference ([-R, R]^2; 0 = as trained)
    bev_z_scale_m: float  # heights stored as (z + cfg.sensor.mount_height_m) / scale
    fv_range_scale_m: float  # front-view range channel = range / scale
    fv_column_offset: float  # front-view column = floor(azimuth position + offset): 0.5 centres columns
    ring_fallback_max_outside: float  # max share of points outside the laser table when rings are absent
    ringless_emitter_height_m: tuple[float, float]  # no rings: heights searched for the rays' origin
    fv_reflectivity: bool  # the front view's reflectivity channel is fed (False: held at 0); in checkpoints
    bev_reflectivity: bool  # the BEV's mean-reflectivity channel is fed (False: held at 0); in checkpoints
    # --- nets
    fv_channels: tuple[int, int, int]  # widths of the three FV encoder levels
    fv_fuse_kernels: tuple[int, int]  # FV skip-join kernels (full, half resolution)
    # the front view's third phase: phase 2's net pruned to these and fine-tuned (0 iterations: none)
    fv_prune_channels: tuple[int, int, int]
    fv_prune_fuse_kernels: tuple[int, int]
    fv_prune_iterations: int
    bev_channels: tuple[int, int, int, int, int]  # widths of the five BEV levels
    # --- loss / training
    class_weight: Literal["measured", "paper"]
    class_weight_cap_fv: float
    class_weight_cap_bev: float
    small_object_weight: float  # loss weight of small movable objects' pixels (1 = as any movable)
    fv_iterations: int
    bev_iterations: int
    fv_finetune_iterations: int  # second phase (warm restart from phase 1), 0 = none
    bev_finetune_iterations: int
    finetune_learning_rate: float  # the second phase's starting learning rate
    fv_crop_width: int  # training crops along the FV width (the net is fully convolutional)
    bev_crop: int  # square training crop of the BEV grid, cells
    val_fraction: float
    train_seeds: tuple[int, ...]  # simulator worlds the shipped weights are trained on (never cfg.sim.seed)
    train_stride: int  # every k-th sweep of each sequence ...
    train_per_sequence: int  # ... at most this many per sequence, spread along the route
    checkpoint_every: int
    augment: AugmentConfig  # point-level training augmentation (segmentation/augment.py)
    real_finetune: RealFinetuneConfig  # train --real (segmentation/finetune.py)
    seed: int
    device: Literal["auto", "cpu", "cuda"]
    num_threads: int  # torch threads for training and inference
    prefetch_frames: int  # the map / localization loops read and filter this many frames ahead (0: inline)
    parallel_views: bool  # inference: the two views' branches run concurrently, one torch thread each
    #: the same inside the loops that read ahead (``prefetch_frames`` > 0), whose threads and match
    #: worker already share the cores with the filter
    loop_parallel_views: bool
    inference_dtype: Literal["auto", "float32", "bfloat16"]  # the nets' precision at inference
    inference_backend: Literal["torch", "onnxruntime", "openvino"]  # falls back to torch (logged)
    inference_int8: tuple[Literal["fv", "bev"], ...]  # views whose exported net runs in int8 (quantize.py)
    int8_calibration_seed: int  # simulator world the int8 activation ranges are calibrated on
    int8_calibration_frames: int  # scans of its sequence 01 used for the calibration
    # --- fusion
    candidate_score: float  # a point joins clustering when its fused score w_bev p_bev + w_fv p_fv >= this
    cluster_tolerance_m: float  # Euclidean clustering distance, metres
    # --- scans without reflectivity
    no_reflectivity_share: float  # a scan with at least this share of 0-reflectivity returns has none
    geometry_fv_weights: str | None  # the geometry-only pair's files (None: no such pair)
    geometry_bev_weights: str | None
    geometry_candidate_score: float  # candidate_score of the geometry-only pair
    geometry_card: str
    # the first pair's reflectivity domain (lo, hi) of a scan's median reflectivity; outside it, a scan
    # goes to the geometry-only pair (None: no such check)
    reflectivity_domain: tuple[float, float] | None
    # --- weights: the folder (None: the package's) and the shipped files' names
    weights_dir: str | None = None
    fv_weights: str
    bev_weights: str
    card: str
