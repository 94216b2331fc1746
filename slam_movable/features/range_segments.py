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
from scipy.sparse import csr_matrix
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
    999999). Labels are numbered as the components of the whole-image graph (every other pixel a
    component of its own), in the order of their first pixel; the graph itself holds only the
    candidates, and the pair tests run on the candidates' ranges only."""
    rows_n, cols_n = range_img.shape
    labels = np.full((rows_n, cols_n), -1, dtype=np.int32)
    kept = np.zeros((rows_n, cols_n), dtype=bool)
    pix = np.flatnonzero(candidates)  # row-major
    nc = len(pix)
    if nc == 0:
        return labels, kept
    tan_t = float(np.tan(np.radians(cfg.theta_deg)))
    r = range_img.reshape(-1)[pix].astype(np.float32)
    cid = np.full(rows_n * cols_n, -1, dtype=np.int32)  # candidate number of each pixel
    cid[pix] = np.arange(nc, dtype=np.int32)
    row = pix // cols_n
    col = pix - row * cols_n

    # horizontal pairs (j, j+1), wrapping the azimuth
    ah = np.radians(azimuth_step_deg)
    right = cid[np.where(col == cols_n - 1, pix + 1 - cols_n, pix + 1)]
    h = np.flatnonzero(right >= 0)
    h_ok = np.zeros(nc, dtype=bool)
    h_ok[h] = _beta_ok(r[h], r[right[h]], np.sin(ah), np.cos(ah), tan_t)
    # vertical pairs (i, i+1) with the real elevation step of each pair of rows
    av = np.radians(np.abs(np.diff(elevations_deg)))
    down = np.full(nc, -1, dtype=np.int32)
    up_rows = np.flatnonzero(row < rows_n - 1)
    down[up_rows] = cid[pix[up_rows] + cols_n]
    v = np.flatnonzero(down >= 0)
    v_ok = np.zeros(nc, dtype=bool)
    rv = row[v]
    v_ok[v] = _beta_ok(r[v], r[down[v]], np.sin(av)[rv], np.cos(av)[rv], tan_t)

    # CSR of the one-way pair graph over the candidates: each has a right and a down neighbour or not
    nbr = np.stack([np.where(h_ok, right, -1), np.where(v_ok, down, -1)], axis=1)
    has = nbr >= 0
    indptr = np.zeros(nc + 1, dtype=np.int32)
    np.cumsum(has[:, 0].astype(np.int32) + has[:, 1], out=indptr[1:])
    indices = nbr[has]
    graph = csr_matrix((np.ones(len(indices), dtype=np.int8), indices, indptr), shape=(nc, nc))
    # weak components of the one-way graph = components of the undirected one, without the transpose
    # that directed=False builds; scipy numbers them in the order of their first candidate
    ncomp, lab = connected_components(graph, directed=True, connection="weak")
    lab = lab.astype(np.int32)
    seen = np.maximum.accumulate(lab)
    first = np.flatnonzero(np.concatenate([[True], seen[1:] > seen[:-1]]))  # (ncomp,) in label order
    # the whole-image numbering counts the non-candidate pixels before that first candidate too
    offset = (pix[first] - first).astype(np.int32)
    labels.reshape(-1)[pix] = lab + offset[lab]

    size = np.bincount(lab, minlength=ncomp)
    keep_label = size >= cfg.min_points
    # the row span only matters for clusters between valid_points and min_points points; rows grow
    # along the candidates, so a cluster's first candidate is on its top row
    mid = (size >= cfg.valid_points) & ~keep_label
    if mid.any():
        sel = np.flatnonzero(mid[lab])
        bottom = np.full(ncomp, -1, dtype=np.int64)
        np.maximum.at(bottom, lab[sel], row[sel])
        keep_label |= mid & (bottom - row[first] + 1 >= cfg.valid_rows)
    kept.reshape(-1)[pix] = keep_label[lab]
    return labels, kept
