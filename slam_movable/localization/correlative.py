"""Global 2D correlative scan matching for a start without GPS (Olson, "Real-time correlative scan
matching", ICRA 2009): the scan's bird's-eye occupancy is correlated with the whole map's at every
heading step, each correlation one FFT product, and the best distinct (x, y, yaw) peaks become ICP
seeds for the ambiguity check (``configs/localization.yaml: placerec.correlative``; docs/backend.md).

Scan Context compares the scan with what each map keyframe saw from where it stood, so it needs the
vehicle near a keyframe's viewpoint: whole-length seq 07 starts 10 m beside GT-Map 03's nearest
keyframe, where every Scan Context candidate lay 22-47 m away. The correlation needs no viewpoint:
the map's occupancy is one image, searched everywhere. Poses are T_world_sensor (map frame, metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import fft, ndimage

from slam_movable.localization.config import CorrelativeParams
from slam_movable.types import make_pose, transform_points


@dataclass
class CorrelativeCandidate:
    """A peak of the correlation: ``T`` = T_world_sensor (z: the nearest map keyframe's), ``score`` =
    share of the scan's occupied cells that fall on the (blurred) map occupancy, 0-1."""

    T: np.ndarray
    score: float


def band_points(xyz: np.ndarray, p: CorrelativeParams, mount_height_m: float,
                max_range_m: float) -> np.ndarray:
    """x/y (M, 2) of the sensor-frame points in the height band ``p.band_m`` over the ground under the
    sensor (the ground at -``mount_height_m``) and within ``max_range_m``."""
    xyz = np.asarray(xyz, dtype=np.float64)[:, :3]
    h = xyz[:, 2] + mount_height_m
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    keep = np.isfinite(h) & (h >= p.band_m[0]) & (h <= p.band_m[1]) & (r <= max_range_m)
    return xyz[keep, :2]


class CorrelativeMatcher:
    """The map's occupancy at ``p.cell_m`` (blurred by ``p.blur_cells``), ready to be correlated with
    scans of radius ``max_range_m``. ``local_clouds`` / ``poses``: the map keyframes' clouds (sensor
    frame) and T_world_sensor, the same height band taken from each."""

    def __init__(self, local_clouds: list[np.ndarray], poses: np.ndarray, p: CorrelativeParams,
                 mount_height_m: float, max_range_m: float):
        self.p = p
        self.mount_height_m = mount_height_m
        self.max_range_m = max_range_m
        self.kf_xyz = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)[:, :3, 3]
        parts = []
        for cloud, T in zip(local_clouds, np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4), strict=True):
            b = band_points(cloud, p, mount_height_m, np.inf) if len(cloud) else np.zeros((0, 2))
            if len(b):
                parts.append(transform_points(T, np.column_stack([b, np.zeros(len(b))]))[:, :2])
        xy = np.vstack(parts) if parts else np.zeros((0, 2))
        self.n_scan = 2 * int(np.ceil(max_range_m / p.cell_m)) + 1  # scan image side (cells)
        margin = (self.n_scan // 2 + 1) * p.cell_m
        lo = (xy.min(axis=0) if len(xy) else np.zeros(2)) - margin
        hi = (xy.max(axis=0) if len(xy) else np.zeros(2)) + margin
        self.origin = lo  # world x/y of cell (0, 0)'s corner
        shape = np.ceil((hi - lo) / p.cell_m).astype(int) + 1  # (nx, ny)
        grid = np.zeros((shape[1], shape[0]), dtype=np.float32)
        if len(xy):
            ij = np.floor((xy - lo) / p.cell_m).astype(int)
            grid[ij[:, 1], ij[:, 0]] = 1.0
        if p.blur_cells > 0:  # a likelihood field: scan cells half a cell off still score
            grid = ndimage.gaussian_filter(grid, p.blur_cells)
            grid /= max(float(grid.max()), 1e-9)
        self.grid = grid
        self.fft_shape = tuple(fft.next_fast_len(s + self.n_scan) for s in grid.shape)
        self._F_map = fft.rfft2(grid, s=self.fft_shape, workers=1)

    def _scan_image(self, xy: np.ndarray, yaw: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        rot = xy @ np.array([[c, s], [-s, c]])  # rows: R(yaw) @ p
        half = self.n_scan // 2
        ij = np.floor(rot / self.p.cell_m + half + 0.5).astype(int)
        ok = (ij >= 0).all(axis=1) & (ij < self.n_scan).all(axis=1)
        img = np.zeros((self.n_scan, self.n_scan), dtype=np.float32)
        img[ij[ok, 1], ij[ok, 0]] = 1.0
        return img

    def query(self, xyz: np.ndarray) -> list[CorrelativeCandidate]:
        """The ``p.candidates`` best distinct poses for the scan ``xyz`` (sensor frame), best first;
        none below ``p.min_score`` or for a scan with fewer than ``p.min_cells`` occupied cells."""
        p = self.p
        xy = band_points(xyz, p, self.mount_height_m, self.max_range_m)
        if len(xy) == 0:
            return []
        half = self.n_scan // 2
        ny, nx = self.grid.shape
        per_rotation = 8 * p.candidates  # the best cells of each heading, thinned to distinct places below
        peaks: list[tuple[float, float, int, int]] = []  # (score, yaw, row, col)
        for yaw in np.radians(np.arange(0.0, 360.0, p.rotation_step_deg)):
            img = self._scan_image(xy, yaw)
            n = float(img.sum())
            if n < p.min_cells:
                return []
            corr = fft.irfft2(self._F_map * np.conj(fft.rfft2(img, s=self.fft_shape, workers=1)),
                              s=self.fft_shape, workers=1)[:ny, :nx].ravel()
            top = np.argpartition(corr, -per_rotation)[-per_rotation:]
            top = top[corr[top] >= p.min_score * n]
            peaks += [(float(corr[k]) / n, float(yaw), int(k // nx), int(k % nx)) for k in top]
        peaks.sort(key=lambda t: -t[0])
        out: list[CorrelativeCandidate] = []
        for score, yaw, r, c in peaks:
            # the scan image's cell (0, 0) on map cell (r, c) puts the sensor (the centre of scan cell
            # (half, half)) at the centre of map cell (r + half, c + half)
            xy_w = self.origin + (np.array([c, r]) + half + 0.5) * p.cell_m
            if any(np.hypot(*(xy_w - o.T[:2, 3])) <= p.suppress_m for o in out):
                continue
            z = self.kf_xyz[int(np.argmin(np.hypot(*(self.kf_xyz[:, :2] - xy_w).T))), 2]
            cy, sy = np.cos(yaw), np.sin(yaw)
            R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
            out.append(CorrelativeCandidate(make_pose(R, np.array([xy_w[0], xy_w[1], z])), score))
            if len(out) >= p.candidates:
                break
        return out


def matcher_for(prior_map, p: CorrelativeParams, mount_height_m: float, max_range_m: float
                ) -> CorrelativeMatcher:
    """The correlative matcher of ``prior_map``'s keyframe clouds."""
    poses = np.array([k.pose for k in prior_map.keyframes])
    return CorrelativeMatcher(prior_map.local_clouds, poses, p, mount_height_m, max_range_m)
