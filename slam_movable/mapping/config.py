"""``configs/mapping.yaml``: map building and the map store."""

from __future__ import annotations

from typing import Literal

from slam_movable.config import Strict


class MappingConfig(Strict):
    #: keyframe poses: "dgps" = the data's ground truth (paper's GT-Map), "graph" = our odometry + GPS
    #: graph, "auto" = dgps when every frame has one, else graph
    pose_source: Literal["auto", "dgps", "graph"]
    #: keep a voxel-downsampled copy of the filtered scan per keyframe (for map export / display)
    store_static: bool
    static_voxel_m: float  # voxel size (m) of that copy
    #: voxel size (m) applied to each keyframe's feature clouds before storing (0 = keep all)
    feature_voxel_m: float
    #: a map keyframe is taken every this many metres / radians of travel
    keyframe_distance_m: float
    keyframe_angle_rad: float
    zlib_level: int  # 1 (fast) .. 9 (small)
