"""``configs/graph.yaml``: the iSAM2 back-end (noise models, GPS gating, robust kernels, gates)."""

from __future__ import annotations

from typing import Literal

from slam_movable.config import Strict


class Isam2Params(Strict):
    relinearize_threshold: float  # tangent-space norm above which a variable is relinearized
    relinearize_skip: int  # relinearize every N updates
    extra_updates: int  # additional isam.update() calls after a keyframe with a map match


class OdometryNoise(Strict):
    #: floor on the odometry's 1-sigma, (rad, rad, rad, m, m, m), added in quadrature to its covariance
    min_sigmas: tuple[float, float, float, float, float, float]
    #: used when the odometry reports a non-finite or non positive-definite covariance
    fallback_sigmas: tuple[float, float, float, float, float, float]
    #: the odometry link into a re-initialisation that says the track before it was wrong
    cut_sigmas: tuple[float, float, float, float, float, float]


class GpsParams(Strict):
    use: bool
    #: skip a fix while the current pose's x/y marginal variance (m^2) is below this (LIO-SAM gpsCovThreshold)
    skip_below_pose_var_m2: float
    #: skip a fix closer than this (m) to the last GPS factor (LIO-SAM adds one every 5 m)
    min_spacing_m: float
    #: reject a fix whose squared Mahalanobis distance to the prediction exceeds this (chi2, 3 dof)
    mahalanobis_gate: float
    robust: Literal["huber", "cauchy", "none"]
    robust_k: float  # kernel width in whitened units (sigmas)
    #: vertical sigma (m) used instead of the fix's when larger (consumer GPS altitude is poor)
    min_vertical_sigma_m: float


class MapMatchParams(Strict):
    #: 1-sigma of a map match, (rad, m) = scale * sqrt(fitness), clipped to [min, max]
    rot_sigma_per_sqrt_fitness: float
    trans_sigma_per_sqrt_fitness: float
    min_rot_sigma_rad: float
    min_trans_sigma_m: float
    max_rot_sigma_rad: float
    max_trans_sigma_m: float
    robust: Literal["huber", "cauchy", "none"]
    robust_k: float
    #: reject a match whose squared Mahalanobis distance to the prediction exceeds this (chi2, 6 dof)
    mahalanobis_gate: float
    #: a match whose translation differs from the prediction by more than this (m) is rejected, whatever
    #: the covariance says (a parking row is 2.5 m wide: a one-slot shift must never pass)
    max_jump_m: float
    max_jump_rad: float


class PriorParams(Strict):
    #: sigmas (rad, rad, rad, m, m, m) of the priors holding map-session keyframes when localizing
    map_sigmas: tuple[float, float, float, float, float, float]
    #: first pose of a session anchored by GPS only (roll, pitch, yaw): roll/pitch small, yaw from the
    #: fit of the odometry track to the GPS track; position from the fixes
    gps_anchor_rot_sigmas: tuple[float, float, float]
    #: first pose of a mapping session (or when DGPS gives it)
    first_sigmas: tuple[float, float, float, float, float, float]


class HeightParams(Strict):
    """Height prior from the map: the sensor rides at its mount height over the same ground, so near a
    map keyframe (x/y) its z is the map keyframes' z. Map matches on non-ground features barely see z."""

    use: bool
    ground_cell_m: float  # x/y cell (m) of the map's ground grid
    ground_range_m: float  # a keyframe's scan holds ground within this x/y range (m) ...
    ground_band_m: float  # ... and this close (m) to the mount height below the sensor ...
    ground_band_slope: float  # ... plus this grade times the range
    ground_quantile: float  # a cell's ground: this quantile of the z of ...
    ground_nearest_m: float  # ... the points seen from within this of the cell's nearest keyframe (m)
    ground_min_points: int  # scan ground points over mapped cells needed for a ground measurement
    ground_sigma_m: float  # 1-sigma (m) of the ground height prior ...
    ground_sigma_per_mad: float  # ... plus this times the residuals' median absolute deviation
    ground_max_mad_m: float  # no ground prior when the residuals spread more than this (m)
    #: beyond the mapped cells, the scan's ground against the map's ground plane: 1-sigma as the ground
    #: prior's plus this per metre (x/y) to the nearest mapped cell, up to plane_max_distance_m
    plane_sigma_per_m: float
    plane_max_distance_m: float
    sigma_m: float  # 1-sigma (m) at a map keyframe
    sigma_per_m: float  # ... plus this per metre of x/y distance to it
    max_distance_m: float  # no prior farther than this from every map keyframe
    neighbours: int  # inverse-distance mean over this many nearest map keyframes


class GraphConfig(Strict):
    isam2: Isam2Params
    odometry: OdometryNoise
    gps: GpsParams
    map_match: MapMatchParams
    prior: PriorParams
    height: HeightParams
