"""Can the range image hold this scan? The test that sends a cloud to the LeGO-LOAM features or to the
GICP odometry (``configs/odometry.yaml cloud``).

A scan is *organised* for ``cfg.sensor`` when

* its points carry ring indices inside the laser table (``Frame.rings``) that use at least
  ``min_on_table`` of its rows (a VLP-16's rings 0..15 are valid rows of a 64-row image), or, without
  rings, at least
  ``min_on_table`` of the (sampled) points lie within a quarter of the local beam spacing of a laser
  elevation of the table (an HDL-64E scan of the simulator: 1.00; a real KITTI scan against our
  two-block table: 0.44-0.50; uniform elevations: 0.5), and
* its range-image rows are continuous: at least ``min_row_continuity`` of the filled pixels have a
  filled left or right neighbour (an organised 64-beam scan: 0.98-0.99; the same scan thinned to a
  0.15 m voxel: 0.59; a real KITTI scan thinned alike: 0.64-0.76).

Measured with ``runs/issue-11/layout_probe.py`` style checks on 2026-12-16 (docs/frontend.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_movable.config import SensorConfig


@dataclass(frozen=True)
class Layout:
    organised: bool
    reason: str  # why not (empty when organised)
    on_table: float  # share of sampled points on a laser elevation (1.0 with rings)
    row_continuity: float


def on_table_fraction(xyz: np.ndarray, elevations_deg: np.ndarray, sample: int = 4000) -> float:
    """Share of (up to ``sample``, evenly strided) points whose elevation lies within a quarter of the
    local beam spacing of a laser of the table (points outside the table's span count as off)."""
    if len(xyz) == 0:
        return 0.0
    p = xyz[:: max(1, len(xyz) // sample)]
    el = np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    el = el[np.isfinite(el)]
    if len(el) == 0:
        return 0.0
    asc = np.asarray(elevations_deg, dtype=np.float64)[::-1]
    k = np.clip(np.searchsorted(asc, el), 1, len(asc) - 1)
    lo, hi = asc[k - 1], asc[k]
    d = np.minimum(np.abs(el - lo), np.abs(hi - el))
    span = np.maximum(hi - lo, 1e-6)
    inside = (el >= asc[0] - 0.5 * (asc[1] - asc[0])) & (el <= asc[-1] + 0.5 * (asc[-1] - asc[-2]))
    return float(np.mean(inside & (d < 0.25 * span)))


def row_continuity(valid: np.ndarray) -> float:
    """Share of the filled pixels of a (rows, cols) range image with a filled left or right neighbour
    (the azimuth wraps)."""
    n = int(valid.sum())
    if n == 0:
        return 0.0
    both = np.zeros_like(valid)
    both[:, 1:] = valid[:, :-1]
    both[:, 0] = valid[:, -1]
    both[:, :-1] |= valid[:, 1:]
    both[:, -1] |= valid[:, 0]
    return float((both & valid).sum() / n)


def check_layout(xyz: np.ndarray, rings: np.ndarray | None, valid: np.ndarray, sensor: SensorConfig,
                 min_on_table: float, min_row_continuity: float) -> Layout:
    """Whether the range image ``valid`` (the projection of ``xyz``) holds the scan; see the module."""
    cont = row_continuity(valid)
    if rings is not None:
        r = np.asarray(rings)
        ok = (r >= 0) & (r < sensor.n_lasers)
        on = float(np.mean(ok)) if len(r) else 0.0
        # a 16-beam unit's rings 0..15 are valid row numbers of a 64-row image, but fill a quarter of it
        used = int(np.count_nonzero(np.bincount(r[ok], minlength=sensor.n_lasers))) if ok.any() else 0
        if used < min_on_table * sensor.n_lasers:
            return Layout(False, f"rings use {used} of the {sensor.n_lasers} rows of {sensor.name}", on, cont)
    else:
        # (on the deskewed scan: near points moved by a fast motion leave their laser's elevation)
        on = on_table_fraction(xyz, sensor.elevations_deg)
    if on < min_on_table:
        what = "rings outside the laser table" if rings is not None else "no rings, elevations off the table"
        return Layout(False, f"{what} of {sensor.name} ({on:.0%} of the points on it)", on, cont)
    if cont < min_row_continuity:
        return Layout(False, f"range-image rows not continuous ({cont:.0%} of the pixels have a "
                             f"neighbour; thinned or sparse cloud)", on, cont)
    return Layout(True, "", on, cont)
