"""``configs/localization.yaml``: registration (ICP) settings, initial pose and re-localization.

The paper's thresholds (0.4 / 0.3 fitness, 45 deg steps) are ``cfg.paper.localization``, not here.
"""

from __future__ import annotations

from typing import Literal

from slam_movable.config import Strict


class IcpParams(Strict):
    backend: Literal["small_gicp", "open3d"]
    method: Literal["icp", "plane_icp", "gicp"]
    max_correspondence_m: float
    max_iterations: int
    downsample_m: float  # voxel size (m) of the source cloud before ICP (0 = none)
    threads: int


class InitialPoseParams(Strict):
    submap_radius_m: float  # map keyframes within this distance (x/y, m) of the GPS fix
    coarse_max_correspondence_m: float  # first ICP pass (GPS is metres off)
    coarse_iterations: int
    coarse_downsample_m: float  # voxel (m) of the source in the coarse pass
    #: a GPS fix older than this (s) is not used for the initial pose
    max_gps_age_s: float
    #: try the initial pose at most every N keyframes (the rotation sweep costs 8 ICPs)
    every_n_keyframes: int


class RelocParams(Strict):
    submap_radius_m: float  # map keyframes within this distance (x/y, m) of the predicted pose
    #: rebuild the cached submap when the predicted pose moved more than this (m) since it was built
    submap_rebuild_m: float
    every_n_keyframes: int  # 1 = at every keyframe (paper)
    #: lost = this many keyframes without an accepted match: try the wide coarse pass from the prediction
    lost_after: int
    #: ... and the full initial-pose sweep around the GPS fix every this many keyframes while lost
    reinit_every: int
    #: while lost, a match at the prediction must pass the graph's gate (the recovery and the
    #: re-initialisation, ambiguity-checked, still enter ungated); False: every match enters ungated
    gate_while_lost: bool
    refine_above: float  # fitness (m^2) above which the match is retried from other headings
    refine_yaw_deg: tuple[float, ...]  # heading offsets (deg) of those retries, about the sensor


class FitnessParams(Strict):
    #: PCL getFitnessScore(max_range): mean squared NN distance (m^2) over pairs closer than this (m)
    max_range_m: float
    #: a match needs at least this fraction of source points within max_range_m of the map
    min_overlap: float
    source_range_m: float  # only source points within this range (m) of the sensor are matched
    #: a match needs at least this many scan points (after the ICP's downsampling)
    min_points: int


class HypothesisParams(Strict):
    """Initial pose / re-initialisation hypotheses and the ambiguity check (docs/backend.md)."""

    #: ICP seeds around the GPS fix: rings of these radii (m; 0 = the fix itself) ...
    seed_rings_m: tuple[float, ...]
    #: ... with this many seeds on each ring of radius > 0
    seeds_per_ring: int
    #: the best coarse results (distinct poses) that get the fine ICP pass
    max_fine: int
    #: two hypotheses are DISTINCT when farther apart than this (m, x/y) or this (deg, yaw)
    distinct_m: float
    distinct_deg: float
    #: chi2 gate (2 dof) on the squared Mahalanobis distance of a hypothesis to the GPS fixes
    gps_gate: float
    #: GPS fixes used for the consistency: the last N, no older than gps_window_s (s)
    gps_window: int
    gps_window_s: float
    #: the best is CLEARLY better than a distinct rival when the rival's fitness is >= ratio x its own ...
    fitness_ratio: float
    #: ... or the rival's fitness is >= the best's / tie_ratio and its GPS chi2 >= the best's + gps_margin
    tie_ratio: float
    gps_margin: float
    #: rank hypotheses by the truncated cost over all scan points (points without a map point within
    #: fitness.max_range_m cost max_range_m^2), not by PCL's fitness over the inliers alone
    rank_with_outliers: bool
    #: the best must also be clear of distinct hypotheses that fit above the paper's threshold
    rivals_above_threshold: bool
    #: after an ambiguous attempt, match the last N keyframes' scans merged by odometry (1 = this scan)
    accumulate_scans: int
    #: an initial pose without a recent GPS fix must fit below this (m^2; no GPS consistency to check) ...
    no_gps_fitness_max: float
    #: ... and is matched with the last ``accumulate_scans`` keyframes' scans merged
    no_gps_accumulate: bool


class IntegrityParams(Strict):
    """Integrity monitoring while localized: GPS residuals against the estimate (docs/backend.md)."""

    #: the mean GPS residual of the last N fixes (x/y, vs the online estimate) ...
    gps_window: int
    #: ... beyond this chi2 (2 dof, under the fixes' covariance) for that many fixes: integrity lost
    gps_gate: float
    #: a map match correcting the prediction by more than this (m) counts as a large match residual
    match_residual_m: float


class CorrelativeParams(Strict):
    """Global correlative scan matching beside Scan Context (:mod:`slam_movable.localization.correlative`)."""

    use: bool
    cell_m: float  # occupancy cell (m)
    rotation_step_deg: float  # heading steps of the search
    blur_cells: float  # Gaussian blur of the map occupancy (cells; 0 = none)
    band_m: tuple[float, float]  # points this high over the ground under the sensor (m) make occupancy
    candidates: int  # best distinct peaks handed to the ICP and the ambiguity check
    min_score: float  # share of the scan's occupied cells on map occupancy below which no peak counts
    min_cells: int  # a scan with fewer occupied cells gives no candidate
    suppress_m: float  # peaks closer than this (m) to a better one are the same place


class PlaceRecParams(Strict):
    """Scan Context place recognition for a start without GPS (docs/backend.md)."""

    use: bool
    rings: int  # radial bins of the descriptor
    sectors: int  # azimuth bins (360 / sectors deg: the heading resolution)
    max_range_m: float  # descriptor radius (m)
    ring_candidates: int  # nearest ring keys of the first pass
    candidates: int  # best re-ranked candidates handed to the ICP and the ambiguity check
    max_distance: float  # Scan Context distance (1 - cosine similarity) above which no candidate
    correlative: CorrelativeParams


class DeadReckoningParams(Strict):
    """GPS dead reckoning before the initial pose
    (:class:`slam_movable.localization.relocalize.GpsDeadReckoning`)."""

    #: the odometry track is fitted to the GPS fixes (heading known) once they span this x/y extent (m)
    min_span_m: float


class LocalizationConfig(Strict):
    icp: IcpParams
    initial: InitialPoseParams
    reloc: RelocParams
    fitness: FitnessParams
    hypotheses: HypothesisParams
    integrity: IntegrityParams
    placerec: PlaceRecParams
    dead_reckoning: DeadReckoningParams
    source: Literal["map_points", "edges"]  # which features of the current scan are matched
    map_voxel_m: float  # voxel size (m) of the submap target
    #: evaluation: a frame "overlaps the map" when a map keyframe lies within this x/y distance (m)
    overlap_m: float
