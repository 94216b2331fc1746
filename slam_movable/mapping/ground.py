"""The map's ground as a height grid, and the height of a scan over it.

Map matching uses edges and non-ground surfaces only (the paper drops the ground features from the
map), so it barely sees z: started 2 m too high outside the map's keyframes, a run stays 1-2 m off in
z for a hundred frames while x/y is right to a few centimetres. The ground still tells the height,
as LeGO-LOAM's two-step optimisation takes z (and roll, pitch) from the ground: in each ``cell_m`` x/y
cell, the keyframes' filtered scans (``static`` clouds, cut to their ground band) give the map's ground
there, and the median difference between it and the scan's ground points (placed by a pose) is that
pose's height error. It reaches as far as the scan sees ground, so it works from outside the keyframes.

A cell's ground is the ``quantile`` (configs/graph.yaml: the median) of the z of the points of the
keyframes that saw it from nearest (within ``nearest_m`` of the nearest one), not the lowest point of
every keyframe: the lowest of thousands of noisy returns lies several centimetres under the ground (it
put every pose ~6 cm low on real KITTI scans), and a keyframe's small pitch error lifts or lowers the
ground it sees far away by distance x angle: over 15 m of a real street the lowest of all keyframes
drifted 0.29 m under the ground each frame's own scan shows (docs/real-data.md). Without the keyframes'
positions (``origins``), every point counts as seen from nearest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class GroundBand:
    """Where a keyframe's scan may hold ground (sensor frame): within ``range_m`` (x/y) and within
    ``band_m + slope * range`` of the mount height below the sensor. Farther away and higher up a scan
    sees only what stands above the ground (walls over the cars, canopies): the lowest of those is not
    the ground."""

    mount_height_m: float
    range_m: float
    band_m: float
    slope: float


def ground_candidates(local: np.ndarray, band: GroundBand | None) -> np.ndarray:
    """The points of ``local`` (N, 3, a keyframe's sensor frame) inside ``band`` (all without one)."""
    xyz = np.asarray(local, dtype=np.float64).reshape(-1, 3)
    if band is None:
        return xyz
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    keep = (r <= band.range_m) & (np.abs(xyz[:, 2] + band.mount_height_m) <= band.band_m + band.slope * r)
    return xyz[keep]


@dataclass
class HeightOffset:
    """``dz`` (m) to add to a pose's z so its scan's ground lies on the map's ground; ``n`` scan ground
    points over a mapped cell; ``spread`` = median absolute deviation (m) of their residuals."""

    dz: float
    n: int
    spread: float


class GroundGrid:
    """Ground z per ``cell_m`` x/y cell of world-frame points (the map's filtered scans): the
    ``quantile`` of the z of the points seen from within ``nearest_m`` of the cell's nearest viewpoint
    (``origins``: (N, 2) x/y of the keyframe each point came from; see the module)."""

    def __init__(self, xyz_world: np.ndarray, cell_m: float, origins: np.ndarray | None = None,
                 quantile: float = 0.0, nearest_m: float = np.inf):
        self.cell_m = float(cell_m)
        xyz = np.asarray(xyz_world, dtype=np.float64).reshape(-1, 3)
        finite = np.all(np.isfinite(xyz), axis=1)
        xyz = xyz[finite]
        self._plane: np.ndarray | None = None
        self._tree: cKDTree | None = None
        if len(xyz) == 0:
            self.keys = np.zeros(0, np.int64)
            self.z = np.zeros(0)
            self._origin = np.zeros(2, np.int64)
            self._ny = 1
            return
        ij = np.floor(xyz[:, :2] / self.cell_m).astype(np.int64)
        self._origin = ij.min(axis=0) - 1
        self._ny = int(ij[:, 1].max() - self._origin[1] + 2)
        keys = self._key(ij)
        if np.isfinite(nearest_m) and origins is not None:
            dist = np.hypot(*(xyz[:, :2] - np.asarray(origins, dtype=np.float64).reshape(-1, 2)[finite]).T)
            order = np.lexsort((dist, keys))  # by cell, then distance: the first of each cell is the nearest
            k_sorted = keys[order]
            first = np.r_[True, k_sorted[1:] != k_sorted[:-1]]
            nearest = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
            keep = np.empty(len(order), dtype=bool)
            keep[order] = dist[order] <= dist[order][nearest] + nearest_m
            keys, xyz = keys[keep], xyz[keep]
        order = np.lexsort((xyz[:, 2], keys))  # by cell, then z
        keys, z = keys[order], xyz[order, 2]
        first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        count = np.diff(np.r_[first, len(keys)])
        pick = first + np.floor(quantile * (count - 1)).astype(np.int64)
        self.keys, self.z = keys[first], z[pick]

    def __len__(self) -> int:
        return len(self.keys)

    def _key(self, ij: np.ndarray) -> np.ndarray:
        return (ij[:, 0] - self._origin[0]) * self._ny + (ij[:, 1] - self._origin[1])

    def heights(self, xy: np.ndarray) -> np.ndarray:
        """Ground z (m) of the cells holding the points ``xy`` (N, 2); NaN over unmapped cells."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out = np.full(len(xy), np.nan)
        if len(self.keys) == 0 or len(xy) == 0:
            return out
        ij = np.floor(xy / self.cell_m).astype(np.int64)
        inside = ((ij[:, 0] > self._origin[0]) & (ij[:, 1] > self._origin[1])
                  & (ij[:, 1] < self._origin[1] + self._ny - 1))
        k = self._key(ij[inside])
        pos = np.clip(np.searchsorted(self.keys, k), 0, len(self.keys) - 1)
        hit = self.keys[pos] == k
        idx = np.flatnonzero(inside)
        out[idx[hit]] = self.z[pos[hit]]
        return out

    def offset(self, ground_world: np.ndarray, min_points: int) -> HeightOffset | None:
        """Height error of a scan whose ground points are ``ground_world`` (M, 3, world frame, placed by
        the pose under test): median (map ground - scan ground) over the points above a mapped cell.
        None with fewer than ``min_points`` of them."""
        g = np.asarray(ground_world, dtype=np.float64).reshape(-1, 3)
        g = g[np.all(np.isfinite(g), axis=1)]
        h = self.heights(g[:, :2])
        ok = np.isfinite(h)
        if int(ok.sum()) < max(int(min_points), 1):
            return None
        r = h[ok] - g[ok, 2]
        dz = float(np.median(r))
        return HeightOffset(dz, int(ok.sum()), float(np.median(np.abs(r - dz))))

    def centres(self) -> np.ndarray:
        """(K, 2) x/y of the mapped cells' centres."""
        i = self.keys // self._ny + self._origin[0]
        j = self.keys % self._ny + self._origin[1]
        return (np.c_[i, j].astype(np.float64) + 0.5) * self.cell_m

    def plane(self) -> np.ndarray | None:
        """(a, b, c) of the ground plane z = a x + b y + c fitted to the mapped cells (least squares, then
        again without the cells more than 3 median absolute deviations off it: kerbs, ramps); None with
        fewer than 3 cells (fitted once, on first use)."""
        if self._plane is None and len(self.keys) >= 3:
            xy = self.centres()
            A = np.c_[xy, np.ones(len(xy))]
            coef = np.linalg.lstsq(A, self.z, rcond=None)[0]
            r = self.z - A @ coef
            keep = np.abs(r - np.median(r)) <= 3.0 * max(float(np.median(np.abs(r - np.median(r)))), 1e-3)
            if keep.sum() >= 3:
                coef = np.linalg.lstsq(A[keep], self.z[keep], rcond=None)[0]
            self._plane = coef
        return self._plane

    def distance(self, xy: np.ndarray) -> float:
        """x/y distance (m) from ``xy`` to the nearest mapped cell's centre (inf without cells)."""
        if len(self.keys) == 0:
            return float("inf")
        if self._tree is None:
            self._tree = cKDTree(self.centres())
        return float(self._tree.query(np.asarray(xy, dtype=np.float64).reshape(2))[0])

    def plane_offset(self, ground_world: np.ndarray, min_points: int) -> HeightOffset | None:
        """As :meth:`offset`, against the map's ground plane (:meth:`plane`) extended beyond the mapped
        cells: for a scan whose ground the map never saw. None without a plane or with fewer than
        ``min_points`` ground points."""
        coef = self.plane()
        g = np.asarray(ground_world, dtype=np.float64).reshape(-1, 3)
        g = g[np.all(np.isfinite(g), axis=1)]
        if coef is None or len(g) < max(int(min_points), 1):
            return None
        r = g[:, 0] * coef[0] + g[:, 1] * coef[1] + coef[2] - g[:, 2]
        dz = float(np.median(r))
        return HeightOffset(dz, len(g), float(np.median(np.abs(r - dz))))
