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
    refine_above: float  # fitness (m^2) above which the match is retried from other headings
    refine_yaw_deg: tuple[float, ...]  # heading offsets (deg) of those retries, about the sensor


class FitnessParams(Strict):
    #: PCL getFitnessScore(max_range): mean squared NN distance (m^2) over pairs closer than this (m)
    max_range_m: float
    #: a match needs at least this fraction of source points within max_range_m of the map
    min_overlap: float
    source_range_m: float  # only source points within this range (m) of the sensor are matched


class LocalizationConfig(Strict):
    icp: IcpParams
    initial: InitialPoseParams
    reloc: RelocParams
    fitness: FitnessParams
    source: Literal["map_points", "edges"]  # which features of the current scan are matched
    map_voxel_m: float  # voxel size (m) of the submap target
    #: evaluation: a frame "overlaps the map" when a map keyframe lies within this x/y distance (m)
    overlap_m: float
