"""Range-image segments (LeGO-LOAM ``imageProjection.cpp`` ``labelComponents``).

LeGO-LOAM grows regions breadth-first from every unlabelled pixel: a 4-neighbour (left/right wrap
around the azimuth, up/down stop at the first/last row) joins the region when the angle

    beta = atan2(d2 sin(alpha), d1 - d2 cos(alpha)),  d1 = max(r_a, r_b), d2 = min(r_a, r_b)

exceeds ``segmentTheta`` (alpha: the angular step between the two beams). Region growing over a
symmetric pairwise criterion yields exactly the connected components of the graph whose edges are the
passing neighbour pairs, so we build that graph once (vectorised) and label it with
``scipy.sparse.csgraph.connected_components``. Clusters are kept with >= ``min_points`` points, or
>= ``valid_points`` points spanning >= ``valid_rows`` rows (a component's rows are contiguous, since
vertical edges join adjacent rows only, so its row span is max - min + 1).

64-beam: alpha between rows is the actual elevation step of the laser table (0.33 deg in the upper
block, 0.52 deg in the lower, 0.54 deg across the gap), where LeGO-LOAM uses one ``ang_res_y``.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from slam_movable.features.config import SegmentConfig


def _beta_ok(ra: np.ndarray, rb: np.ndarray, sin_a: np.ndarray | float, cos_a: np.ndarray | float,
             tan_theta: float) -> np.ndarray:
    """beta > theta for ranges ``ra``/``rb`` at angular step alpha, without the arctan:
    atan2(y, x) > theta  <=>  y > x tan(theta) when x > 0, always when x <= 0 (y > 0, theta < 90)."""
    d1 = np.maximum(ra, rb)
    d2 = np.minimum(ra, rb)
    y = d2 * sin_a
    x = d1 - d2 * cos_a
    return (x <= 0) | (y > x * tan_theta)


def segment(range_img: np.ndarray, candidates: np.ndarray, elevations_deg: np.ndarray,
            azimuth_step_deg: float, cfg: SegmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Label the ``candidates`` pixels (rows, cols bool: valid, non-ground) of ``range_img`` (metres).

    Returns ``labels`` (rows, cols) int32, -1 where not a candidate, and ``kept`` (rows, cols) bool:
    pixels of clusters that pass LeGO-LOAM's size test (the rest are LeGO-LOAM's outliers, label
    999999)."""
    rows_n, cols_n = range_img.shape
    tan_t = float(np.tan(np.radians(cfg.theta_deg)))
    r = np.where(candidates, range_img, np.nan).astype(np.float32)
    node = np.arange(rows_n * cols_n, dtype=np.int32).reshape(rows_n, cols_n)

    # horizontal pairs (j, j+1), wrapping the azimuth
    ah = np.radians(azimuth_step_deg)
    rr = np.roll(r, -1, axis=1)
    with np.errstate(invalid="ignore"):
        h_ok = candidates & np.roll(candidates, -1, axis=1) & _beta_ok(r, rr, np.sin(ah), np.cos(ah), tan_t)
    # vertical pairs (i, i+1) with the real elevation step of each pair of rows
    av = np.radians(np.abs(np.diff(elevations_deg)))[:, None]
    with np.errstate(invalid="ignore"):
        v_ok = candidates[:-1] & candidates[1:] & _beta_ok(r[:-1], r[1:], np.sin(av), np.cos(av), tan_t)

    src = np.concatenate([node[h_ok], node[:-1][v_ok]])
    dst = np.concatenate([np.roll(node, -1, axis=1)[h_ok], node[1:][v_ok]])
    n = rows_n * cols_n
    graph = coo_matrix((np.ones(len(src), dtype=np.int8), (src, dst)), shape=(n, n))
    # weak components of the one-way pair graph = components of the undirected one, without the
    # transpose that directed=False builds
    _, flat = connected_components(graph.tocsr(), directed=True, connection="weak")
    comp = flat.astype(np.int32).reshape(rows_n, cols_n)

    labels = np.where(candidates, comp, -1)
    lab = labels[candidates]
    size = np.bincount(lab, minlength=n)
    keep_label = size >= cfg.min_points
    # the row span only matters for clusters between valid_points and min_points points
    mid = (size >= cfg.valid_points) & ~keep_label
    if mid.any():
        rows = np.broadcast_to(np.arange(rows_n, dtype=np.int32)[:, None], (rows_n, cols_n))[candidates]
        sel = mid[lab]
        lab_m, rows_m = lab[sel], rows[sel]
        top = np.full(n, rows_n, dtype=np.int32)
        bottom = np.full(n, -1, dtype=np.int32)
        np.minimum.at(top, lab_m, rows_m)
        np.maximum.at(bottom, lab_m, rows_m)
        keep_label |= mid & (bottom - top + 1 >= cfg.valid_rows)
    kept = np.zeros((rows_n, cols_n), dtype=bool)
    kept[candidates] = keep_label[lab]
    return labels, kept
