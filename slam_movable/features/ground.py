"""Ground marking on the range image (LeGO-LOAM ``imageProjection.cpp`` ``groundRemoval``).

A pixel of the lowest ``ground_rows`` rows is ground when the slope from it to the pixel
``row_stride`` rows below (same column) is within ``max_slope_deg`` of the mount angle; both ends
of a passing pair are marked. Ours on top of LeGO-LOAM: the marked points must also lie within
``plane_tolerance_m`` of a plane fitted to them, so that a flat car roof -- level, but 1.5 m above the
road -- is not ground.
"""

from __future__ import annotations

import numpy as np

from slam_movable.features.config import GroundConfig
from slam_movable.features.range_image import RangeImage


def fit_ground_plane(xyz: np.ndarray, mount_height_m: float, tolerance_m: float, iterations: int = 3
                     ) -> np.ndarray:
    """Least-squares plane ``z = a x + b y + c`` through candidate ground points (N, 3), refitted on
    the inliers within ``tolerance_m`` (twice that in the first pass, which starts from the level plane
    ``z = -mount_height_m``). Returns (a, b, c)."""
    coef = np.array([0.0, 0.0, -mount_height_m])
    pts = np.asarray(xyz, dtype=np.float64)
    A = np.column_stack([pts[:, 0], pts[:, 1], np.ones(len(pts))])
    for it in range(iterations):
        resid = pts[:, 2] - A @ coef
        w = (np.abs(resid) < (2.0 * tolerance_m if it == 0 else tolerance_m)).astype(np.float64)
        if w.sum() < 10:
            break
        Aw = A * w[:, None]
        AtA = Aw.T @ A
        Atz = Aw.T @ pts[:, 2]
        try:
            coef = np.linalg.solve(AtA, Atz)
        except np.linalg.LinAlgError:
            break
    return coef


def mark_ground(img: RangeImage, cfg: GroundConfig, mount_height_m: float) -> np.ndarray:
    """(rows, cols) bool: pixels on the ground."""
    rows_n, _ = img.shape
    first = max(rows_n - cfg.ground_rows, 0)  # topmost row that may be ground
    s = cfg.row_stride
    upper = img.xyz[first:rows_n - s]  # (r, cols, 3)
    lower = img.xyz[first + s:rows_n]
    both = img.valid[first:rows_n - s] & img.valid[first + s:rows_n]
    dx, dy, dz = (upper[..., k] - lower[..., k] for k in range(3))  # one coordinate at a time
    # |atan2(dz, dxy) - mount| <= max_slope, as a comparison of tangents (no arctan)
    lo_t = np.tan(np.radians(cfg.sensor_mount_angle_deg - cfg.max_slope_deg))
    hi_t = np.tan(np.radians(cfg.sensor_mount_angle_deg + cfg.max_slope_deg))
    dxy = np.sqrt(dx * dx + dy * dy)
    ok = both & (dz >= lo_t * dxy) & (dz <= hi_t * dxy) & (dxy > 0)
    ground = np.zeros(img.shape, dtype=bool)
    ground[first:rows_n - s] |= ok
    ground[first + s:rows_n] |= ok
    if not ground.any():
        return ground
    where = np.flatnonzero(ground)
    pts = np.take(img.xyz.reshape(-1, 3), where, axis=0)  # np.take: several times faster than [where]
    a, b, c = fit_ground_plane(pts[::4], mount_height_m, cfg.plane_tolerance_m)  # a quarter fits as well
    resid = pts[:, 2] - (a * pts[:, 0] + b * pts[:, 1] + c)
    ground.reshape(-1)[where[np.abs(resid) >= cfg.plane_tolerance_m]] = False
    return ground
