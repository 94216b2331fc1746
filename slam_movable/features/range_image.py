"""Projection of a sweep onto the HDL-64E range image (LeGO-LOAM ``imageProjection.cpp``).

Rows are lasers, row 0 the topmost beam (``Frame.rings`` when present, else the nearest elevation of
``cfg.sensor.elevations_deg``); columns are azimuth bins of ``cfg.sensor.azimuth_step_deg``. Column 0
looks backwards (-x) and the column index grows clockwise seen from above, the direction the HDL-64E
spins, so walking a row follows the firing order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_movable.config import SensorConfig
from slam_movable.types import row_norms


@dataclass
class RangeImage:
    """A (rows, cols) range image and where each point of the sweep went.

    ``range`` is metres (``inf`` where empty), ``index`` the point index into the input (-1 where
    empty), ``xyz`` float32 (rows, cols, 3) sensor-frame coordinates (zeros where empty).
    """

    range: np.ndarray
    index: np.ndarray
    xyz: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.index >= 0

    @property
    def shape(self) -> tuple[int, int]:
        return self.range.shape


def rows_from_elevation(xyz: np.ndarray, elevations_deg: np.ndarray) -> np.ndarray:
    """Row (0 = top) of the laser whose elevation is nearest each point's, for (N, 3) ``xyz``."""
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    asc = elevations_deg[::-1]  # ascending
    k = np.clip(np.searchsorted(asc, el), 1, len(asc) - 1)
    nearer_low = (el - asc[k - 1]) < (asc[k] - el)
    k = np.where(nearer_low, k - 1, k)
    return (len(asc) - 1 - k).astype(np.int32)


def columns_from_azimuth(xyz: np.ndarray, columns: int) -> np.ndarray:
    """Column of each point: 0 looking backwards, growing clockwise seen from above."""
    az = np.arctan2(xyz[:, 1], xyz[:, 0])  # (-pi, pi], counter-clockwise from +x
    col = ((np.pi - az) * (columns / (2.0 * np.pi))).astype(np.int32)
    out = (col < 0) | (col >= columns)  # only az = -pi rounded to 2 pi (or garbage from NaN)
    if out.any():  # np.mod on the few: the integer modulo of every point costs more than the test
        col[out] = np.mod(col[out], columns)
    return col


def project(xyz: np.ndarray, rings: np.ndarray | None, sensor: SensorConfig, min_range_m: float = 0.0
            ) -> RangeImage:
    """Range image of the (N, 3) sensor-frame points ``xyz``. Non-finite points, points closer than
    ``max(min_range_m, sensor.min_range_m)`` or beyond ``sensor.max_range_m`` and rings outside the
    table are left out; when two points share a pixel the later one wins (one return per pixel)."""
    rows_n, cols_n = sensor.n_lasers, sensor.columns
    xyz = np.asarray(xyz, dtype=np.float32)[:, :3]
    rng = row_norms(xyz)
    ok = np.isfinite(rng) & (rng >= max(min_range_m, sensor.min_range_m)) & (rng <= sensor.max_range_m)
    if rings is not None:
        row = np.asarray(rings).astype(np.int32)
        ok &= (row >= 0) & (row < rows_n)
    if ok.all():  # the usual organised scan: no gather
        idx = np.arange(len(xyz), dtype=np.int64)
        p = xyz
        if rings is None:
            row = rows_from_elevation(p, sensor.elevations_deg)
    else:
        idx = np.flatnonzero(ok)
        p = xyz[idx]
        row = row[idx] if rings is not None else rows_from_elevation(p, sensor.elevations_deg)
    col = columns_from_azimuth(p, cols_n)
    flat = row * cols_n + col
    range_img = np.full(rows_n * cols_n, np.inf, dtype=np.float32)
    index_img = np.full(rows_n * cols_n, -1, dtype=np.int32)
    xyz_img = np.zeros((rows_n * cols_n, 3), dtype=np.float32)
    range_img[flat] = rng if len(idx) == len(rng) else rng[idx]
    index_img[flat] = idx
    for d in range(3):  # one coordinate at a time: 2x faster than scattering rows of 3
        xyz_img[flat, d] = p[:, d]
    return RangeImage(range_img.reshape(rows_n, cols_n), index_img.reshape(rows_n, cols_n),
                      xyz_img.reshape(rows_n, cols_n, 3))
