"""``configs/viz.yaml``: what a Rerun recording of a run holds and how it is drawn."""

from __future__ import annotations

from slam_movable.config import Strict


class VizConfig(Strict):
    scan_stride: int  # every n-th kept scan point is recorded
    map_voxel_m: float  # voxel (m) of the recorded map cloud (0 = as loaded)
    submap_voxel_m: float  # voxel (m) of the recorded submap
    gps_sigmas: float  # GPS ellipsoid half-axes in standard deviations
    point_radius_m: float  # drawn point radius (m)
