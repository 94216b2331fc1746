"""Settings of the LeGO-LOAM front-end (``configs/features.yaml``).

Each key mirrors a LeGO-LOAM constant (``include/utility.h``, ``src/imageProjection.cpp``,
``src/featureAssociation.cpp``); the yaml names the original value and file, and says which keys are
our 64-beam settings. Sensor geometry (laser table, columns, mount height) is read from
``cfg.sensor``, never from here.
"""

from __future__ import annotations

from slam_movable.config import Strict


class GroundConfig(Strict):
    ground_rows: int  # how many of the lowest rows may hold ground (LeGO-LOAM groundScanInd)
    sensor_mount_angle_deg: float  # LeGO-LOAM sensorMountAngle
    max_slope_deg: float  # |slope - mount angle| within this -> ground (imageProjection.cpp: 10 deg)
    row_stride: int  # compare row i with row i + stride (LeGO-LOAM: 1)
    plane_tolerance_m: float  # ours: ground points must lie this close to the fitted ground plane
    keep_every_n_columns: int  # ground kept every n-th column for feature extraction (LeGO-LOAM: 5)


class SegmentConfig(Strict):
    theta_deg: float  # segmentTheta
    min_points: int  # a cluster of at least this many points is kept (imageProjection.cpp: 30)
    valid_points: int  # segmentValidPointNum
    valid_rows: int  # segmentValidLineNum
    min_range_m: float  # returns closer than this are ignored (LeGO-LOAM sensorMinimumRange)


class CurvatureConfig(Strict):
    half_window: int  # +-5 neighbours (featureAssociation.cpp calculateSmoothness)
    occlusion_depth_m: float  # markOccludedPoints: depth jump 0.3 m
    occlusion_max_column_gap: int  # markOccludedPoints: columnDiff < 10
    parallel_ratio: float  # markOccludedPoints: 0.02 * range
    suppress_max_column_gap: int  # extractFeatures: stop suppressing across a column gap > 10


class SelectionConfig(Strict):
    sub_regions: int  # each ring split into 6 (extractFeatures)
    edge_threshold: float  # edgeThreshold
    surf_threshold: float  # surfThreshold
    sharp_per_region: int  # 2
    less_sharp_per_region: int  # 20
    flat_per_region: int  # 4
    flat_ground_only: bool  # LeGO-LOAM picks "flat" only among ground points
    less_flat_voxel_m: float  # downSizeFilter leaf size 0.2 m


class FeaturesConfig(Strict):
    ground: GroundConfig
    segment: SegmentConfig
    curvature: CurvatureConfig
    selection: SelectionConfig
