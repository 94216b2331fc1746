"""Settings of the feature odometry (``configs/odometry.yaml``); keyframes follow ``mapping.keyframe_*``."""

from __future__ import annotations

from slam_movable.config import Strict


class RegistrationConfig(Strict):
    max_iterations: int  # Gauss-Newton iterations per stage
    stop_rotation_deg: float  # converged when the update is below both
    stop_translation_m: float
    max_correspondence_m: float  # nearest-feature search radius
    max_jump_m: float  # a result this far from the constant-velocity prediction is rejected ...
    max_jump_rad: float  # ... or turned this much from it (the prediction is kept, unconstrained)
    max_source_surfaces: int  # planar source points used per stage (evenly strided subset)
    knn: int  # neighbours fitted to a line / plane
    line_max_ratio: float  # a line fit needs lambda2 / lambda3 below this (PCA, largest = lambda3)
    line_max_distance_m: float  # ... and its neighbours within this of the line
    plane_max_ratio: float  # a plane fit needs lambda1 / lambda2 below this
    plane_max_thickness_m: float  # ... and its neighbours within this of the plane
    kernel_m: float  # Geman-McClure robust kernel scale
    degeneracy_threshold: float  # eigenvalue of the mean information below this -> degenerate direction
    degenerate_sigma: float  # std (rad or m) reported along a degenerate direction
    min_sigma_rotation_rad: float  # floors of the reported per-axis std
    min_sigma_translation_m: float
    covariance_scale: float  # inflation of the Gauss-Newton covariance (correlated residuals)


class LocalMapConfig(Strict):
    frames: int  # how many recent map frames make the local map
    add_translation_m: float  # a frame joins the local map after this much motion ...
    add_rotation_rad: float  # ... or this much rotation since the last one that joined
    voxel_m: float  # voxel of the local map clouds
    max_range_m: float  # local map cropped around the current pose


class YawSearchConfig(Strict):
    enabled: bool
    range_deg: float  # yaw offsets tried around the prediction: +-range ...
    step_deg: float  # ... in these steps
    points: int  # non-ground source points scored
    truncate_m: float  # nearest-neighbour distances truncated here
    trigger_score_m2: float  # search only when the prediction scores worse than this
    accept_ratio: float  # an offset replaces the prediction when its score is below this x the prediction's


class RedeskewConfig(Strict):
    rotation_deg: float  # deskew the features again when the motion found differs from the assumed
    translation_m: float  # one by this much ...
    iterations: int  # ... at most this many times


class CloudConfig(Strict):
    mode: str  # auto: features on organised scans, GICP otherwise; features / gicp: always that one
    min_on_table: float  # no rings: share of points on a laser elevation for an organised scan
    min_row_continuity: float  # share of range-image pixels with a filled row neighbour
    min_edges: int  # a feature set with fewer edges ...
    min_surfaces: int  # ... or fewer planar points sends the run to GICP
    return_after_scans: int  # back to the features after this many scans in a row that allow them
    rescue_failed_frames: bool  # a frame the feature registration rejects is registered by GICP
    features_voxel_m: float  # GICP run: the FeatureSet's surfaces are the scan voxelled at this
    source_voxel_m: float  # scan downsampling before GICP
    map_voxel_m: float  # Gaussian voxel map cell
    map_horizon_frames: int  # voxels not seen for this many frames leave the map (LRU)
    map_clear_cycle: int
    neighbours: int  # nearest neighbours per point covariance
    min_range_m: float
    max_range_m: float
    initial_threshold_m: float  # adaptive threshold before any motion sample (KISS-ICP)
    min_motion_m: float  # model deviations below this are not sampled (KISS-ICP)
    threshold_sigmas: float  # max correspondence distance = this x sigma (KISS-ICP: 3)
    max_iterations: int
    min_inliers: int
    degeneracy_threshold: float  # eigenvalue of the scaled information below this -> degenerate
    degenerate_sigma: float
    covariance_scale: float
    threads: int


class OdometryConfig(Strict):
    cloud: CloudConfig
    yaw_search: YawSearchConfig
    redeskew: RedeskewConfig
    scan_to_scan: bool  # run the sharp/flat -> previous scan stage before the local map refinement
    deskew: bool  # use per-point times (constant velocity) when present
    registration: RegistrationConfig
    local_map: LocalMapConfig
    #: KD-tree query threads of the yaw search and the local-map matching (small_gicp; -1: all
    #: cores)
    workers: int
