"""LeGO-LOAM edge and planar features of one sweep (``featureAssociation.cpp``), vectorised.

Pipeline: range image -> ground -> segmentation -> the "segmented cloud" (kept clusters, plus ground
every ``keep_every_n_columns``-th column) walked row by row -> curvature
``(sum_{k=-5..5, k!=0} r_{i+k} - 10 r_i)^2`` -> occluded and parallel-beam points rejected -> each
row split into ``sub_regions`` -> per sub-region the ``sharp_per_region`` / ``less_sharp_per_region``
highest-curvature non-ground points above ``edge_threshold`` are (sharp / less sharp) edges and the
``flat_per_region`` lowest below ``surf_threshold`` are flat; all remaining points below
``surf_threshold`` are less flat, voxelled at ``less_flat_voxel_m``.

LeGO-LOAM picks greedily in curvature order and suppresses the +-5 neighbours of every pick. We keep
the points that are the extremum of their +-5 window among the candidates (a pick the greedy loop
would always make) and rank those per sub-region: the same picks as the greedy loop except a point
whose larger neighbour was itself suppressed, without a Python loop.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from slam_movable.config import Config, SensorConfig, default_config
from slam_movable.features.config import FeaturesConfig
from slam_movable.features.ground import fit_ground_plane, mark_ground
from slam_movable.features.layout import Layout, check_layout
from slam_movable.features.range_image import RangeImage, project
from slam_movable.features.range_segments import segment
from slam_movable.types import FeatureSet, Frame, finite_rows, unique_inverse

if TYPE_CHECKING:
    from slam_movable.odometry.config import CloudConfig


def voxel_centroids(xyz: np.ndarray, leaf_m: float) -> np.ndarray:
    """Centroid of the points (N, 3) in each ``leaf_m`` voxel (PCL VoxelGrid), float32 (M, 3).

    The same centroids as :func:`slam_movable.registration.icp.voxel_downsample` (small_gicp), but not
    the same result: float32, in voxel-index order, and no limit on the coordinates (small_gicp packs
    21 bits per axis). The feature odometry's local map and its k-d trees depend on this order and
    type, so it keeps this grid; registration targets keep small_gicp's."""
    if len(xyz) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    # one coordinate at a time: reductions over axis 0 of an (N, 3) array are several times slower
    keys = [np.floor(xyz[:, d] / leaf_m).astype(np.int64) for d in range(3)]
    lo = [int(k.min()) for k in keys]
    dims = [int(k.max()) - m + 1 for k, m in zip(keys, lo, strict=True)]
    flat = ((keys[0] - lo[0]) * dims[1] + (keys[1] - lo[1])) * dims[2] + (keys[2] - lo[2])
    _, inv, counts = unique_inverse(flat)
    out = np.empty((len(counts), 3), dtype=np.float64)
    for d in range(3):
        out[:, d] = np.bincount(inv, weights=xyz[:, d], minlength=len(counts))
    return (out / counts[:, None]).astype(np.float32)


def _window_extremum(values: np.ndarray, cand: np.ndarray, row: np.ndarray, col: np.ndarray,
                     half: int, max_gap: int, largest: bool) -> np.ndarray:
    """Candidates whose value is the largest (smallest) among the candidates within +-``half``
    positions of the same row and within ``max_gap`` columns; ties go to the earlier point."""
    v = np.where(cand, values if largest else -values, -np.inf).astype(np.float32)
    keep = cand.copy()
    for k in range(1, half + 1):  # pairs (i, i + k) as slices: no fancy indexing
        near = (row[k:] == row[:-k]) & (np.abs(col[k:] - col[:-k]) <= max_gap)
        a, b = v[:-k], v[k:]
        keep[:-k] &= ~(near & (b > a))  # i loses to a larger i+k
        keep[k:] &= ~(near & (a >= b))  # i+k loses to a larger or equal i
    return keep


def _rank_in_region(values: np.ndarray, region: np.ndarray, descending: bool) -> np.ndarray:
    """Rank (0 = best) of each value inside its region."""
    order = np.lexsort((-values if descending else values, region))
    reg_sorted = region[order]
    first = np.searchsorted(reg_sorted, reg_sorted, side="left")
    rank = np.empty(len(values), dtype=np.int64)
    rank[order] = np.arange(len(values)) - first
    return rank


class FeatureExtractor:
    """``FeatureExtractor(cfg)(frame) -> FeatureSet``: LeGO-LOAM features in the sensor frame."""

    def __init__(self, cfg: Config | None = None):
        cfg = cfg or default_config()
        self.cfg: FeaturesConfig = cfg.features
        self.sensor: SensorConfig = cfg.sensor
        self.cloud: CloudConfig = cfg.odometry.cloud
        # 64-beam: each row's elevation step from the laser table
        self.elevations = np.asarray(self.sensor.elevations_deg, dtype=np.float64)

    # ------------------------------------------------------------------ stages
    def range_image(self, frame: Frame) -> RangeImage:
        return project(frame.xyz, frame.rings, self.sensor, self.cfg.segment.min_range_m)

    def ground(self, img: RangeImage) -> np.ndarray:
        g = self.cfg.ground
        if self.sensor.ground_rows is not None:  # a sensor.models table names its own
            g = g.model_copy(update={"ground_rows": self.sensor.ground_rows})
        return mark_ground(img, g, self.sensor.mount_height_m)

    def segments(self, img: RangeImage, ground: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return segment(img.range, img.valid & ~ground, self.elevations, self.sensor.azimuth_step_deg,
                       self.cfg.segment)

    # ------------------------------------------------------------------ the whole front-end
    def __call__(self, frame: Frame) -> FeatureSet:
        img = self.range_image(frame)
        layout = self.layout(frame, img)
        if not layout.organised:
            return self.cloud_features(frame, layout.reason)
        ground = self.ground(img)
        _, kept = self.segments(img, ground)
        features = self.features_from(img, ground, kept, frame.stamp)
        features.cloud = frame.xyz
        return features

    def layout(self, frame: Frame, img: RangeImage) -> Layout:
        """Whether the range image holds the scan (``configs/odometry.yaml cloud``)."""
        c = self.cloud
        if c.mode == "features":
            return Layout(True, "", 1.0, 1.0)
        if c.mode == "gicp":
            return Layout(False, "cloud.mode is gicp", 0.0, 0.0)
        return check_layout(frame.xyz, frame.rings, img.valid, self.sensor, c.min_on_table,
                            c.min_row_continuity)

    def cloud_features(self, frame: Frame, reason: str) -> FeatureSet:
        """The FeatureSet of a scan no range image holds: no edges, the scan voxelled as surfaces
        (ground = within the plane tolerance of a plane fitted below the sensor), the scan as ``cloud``."""
        xyz = frame.xyz[finite_rows(frame.xyz)]
        surfaces = voxel_centroids(xyz, self.cloud.features_voxel_m)
        ground = np.zeros(len(surfaces), dtype=bool)
        if len(surfaces) >= 10:
            tol = self.cfg.ground.plane_tolerance_m
            a, b, c = fit_ground_plane(surfaces, self.sensor.mount_height_m, tol)
            ground = np.abs(surfaces[:, 2] - (a * surfaces[:, 0] + b * surfaces[:, 1] + c)) < tol
        empty = np.zeros((0, 3), dtype=np.float32)
        return FeatureSet(empty, surfaces, ground, empty, empty, frame.stamp, cloud=frame.xyz,
                          organised=False, layout=reason)

    def features_from(self, img: RangeImage, ground: np.ndarray, kept: np.ndarray, stamp: float
                      ) -> FeatureSet:
        """Curvature and feature selection over the segmented cloud (rows, cols masks)."""
        cfg = self.cfg
        rows_n, cols_n = img.shape
        col_ok = (np.arange(cols_n) % cfg.ground.keep_every_n_columns) == 0
        seg = kept | (ground & col_ok[None, :])
        pix = np.flatnonzero(seg)  # row-major: walks each row in column order
        n = len(pix)
        if n == 0:
            empty = np.zeros((0, 3), dtype=np.float32)
            return FeatureSet(empty, empty, np.zeros(0, dtype=bool), empty, empty, stamp)
        row = (pix // cols_n).astype(np.int32)
        col = (pix % cols_n).astype(np.int32)
        r = img.range.reshape(-1)[pix].astype(np.float64)
        xyz = np.take(img.xyz.reshape(-1, 3), pix, axis=0)  # np.take: several times faster than [pix]
        is_ground = ground.reshape(-1)[pix]

        # position of each point inside its row
        counts = np.bincount(row, minlength=rows_n)
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        pos = np.arange(n) - start[row]
        cnt = counts[row]
        h = cfg.curvature.half_window
        valid = (pos >= h) & (pos < cnt - h)

        # curvature: (sum of the 2h neighbours - 2h r_i)^2 (calculateSmoothness)
        cs = np.concatenate([[0.0], np.cumsum(r)])
        lo = np.clip(np.arange(n) - h, 0, n)
        hi = np.clip(np.arange(n) + h + 1, 0, n)
        diff = cs[hi] - cs[lo] - (2 * h + 1) * r
        curv = np.where(valid, diff * diff, np.nan)

        # occluded and parallel-beam points (markOccludedPoints)
        cc = cfg.curvature
        picked = np.zeros(n, dtype=bool)
        same = (row[1:] == row[:-1]) & (np.abs(col[1:] - col[:-1]) < cc.occlusion_max_column_gap)
        d1, d2 = r[:-1], r[1:]
        occ_a = np.flatnonzero(same & (d1 - d2 > cc.occlusion_depth_m))  # i is in front of i+1's ...
        occ_b = np.flatnonzero(same & (d2 - d1 > cc.occlusion_depth_m))
        for k in range(h + 1):
            picked[np.clip(occ_a - k, 0, n - 1)] = True  # i-5 .. i
            picked[np.clip(occ_b + 1 + k, 0, n - 1)] = True  # i+1 .. i+6
        dl = np.abs(r[1:-1] - r[:-2])
        dr = np.abs(r[2:] - r[1:-1])
        par = (dl > cc.parallel_ratio * r[1:-1]) & (dr > cc.parallel_ratio * r[1:-1])
        picked[1:-1] |= par

        # sub-regions of each row (extractFeatures: sp/ep split of [start+5, end-5])
        sel = cfg.selection
        span = np.maximum(cnt - 2 * h - 1, 1)
        region = row.astype(np.int64) * sel.sub_regions + np.minimum(
            ((pos - h) * sel.sub_regions) // span, sel.sub_regions - 1)

        usable = valid & ~picked
        with np.errstate(invalid="ignore"):
            edge_c = usable & (curv > sel.edge_threshold) & ~is_ground
            flat_c = usable & (curv < sel.surf_threshold)
        if sel.flat_ground_only:
            flat_c &= is_ground
        gap = cc.suppress_max_column_gap
        edge_pick = np.flatnonzero(_window_extremum(curv, edge_c, row, col, h, gap, largest=True))
        flat_pick = np.flatnonzero(_window_extremum(curv, flat_c, row, col, h, gap, largest=False))

        e_rank = _rank_in_region(curv[edge_pick], region[edge_pick], descending=True)
        sharp = edge_pick[e_rank < sel.sharp_per_region]
        less_sharp = edge_pick[e_rank < sel.less_sharp_per_region]
        f_rank = _rank_in_region(curv[flat_pick], region[flat_pick], descending=False)
        flat = flat_pick[f_rank < sel.flat_per_region]

        with np.errstate(invalid="ignore"):
            less_flat = valid & (curv < sel.surf_threshold)
        less_flat[less_sharp] = False
        lf_g = voxel_centroids(xyz[less_flat & is_ground], sel.less_flat_voxel_m)
        lf_ng = voxel_centroids(xyz[less_flat & ~is_ground], sel.less_flat_voxel_m)
        surfaces = np.vstack([lf_ng, lf_g]).astype(np.float32)
        ground_mask = np.zeros(len(surfaces), dtype=bool)
        ground_mask[len(lf_ng):] = True
        return FeatureSet(edges=xyz[less_sharp].astype(np.float32), surfaces=surfaces, ground=ground_mask,
                          sharp=xyz[sharp].astype(np.float32), flat=xyz[flat].astype(np.float32),
                          stamp=stamp)
