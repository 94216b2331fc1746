"""Odometry drift metrics (KITTI relative errors, ATE), shared by ``slam-movable odometry`` and
``tools/bench_odometry.py`` / ``tools/bench_pipeline.py``.

* RTE / RRE: KITTI's relative translation error (% of the segment length) and rotation error (deg/m),
  averaged over every frame as a segment start and the KITTI lengths 100..800 m that fit the path
  (a shorter path: eight lengths from 10 % to 80 % of it).
* ATE: RMSE (m) of the positions after the best rigid alignment (Umeyama, no scale).
"""

from __future__ import annotations

import numpy as np

from slam_movable.registration.align import apply, finite_pairs, kabsch
from slam_movable.types import invert, rotation_angle

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


def path_distances(gt: np.ndarray) -> np.ndarray:
    """Cumulative path length (m) at each pose of (N, 4, 4) ``gt``."""
    if len(gt) == 0:
        return np.zeros(0)
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def segment_lengths(gt: np.ndarray) -> list[float]:
    """KITTI's lengths shorter than the path, else eight fractions of it."""
    dist = path_distances(gt)
    total = float(dist[-1]) if len(dist) else 0.0
    lengths = [ln for ln in KITTI_LENGTHS if ln < total]
    if lengths:
        return lengths
    return [total * f for f in np.linspace(0.1, 0.8, 8)] if total > 0 else []


def kitti_errors(est: np.ndarray, gt: np.ndarray, lengths: list[float]) -> tuple[float, float]:
    """Mean translation error (%) and rotation error (deg/m) over all segments (every first frame)."""
    dist = path_distances(gt)
    t_err, r_err = [], []
    for length in lengths:
        last = np.searchsorted(dist, dist + length)  # first j with dist[j] >= dist[i] + length
        for i in np.flatnonzero(last < len(gt)):
            j = last[i]
            e = invert(invert(gt[i]) @ gt[j]) @ (invert(est[i]) @ est[j])
            t_err.append(np.linalg.norm(e[:3, 3]) / length)
            r_err.append(rotation_angle(e) / length)
    if not t_err:
        return float("nan"), float("nan")
    return 100.0 * float(np.mean(t_err)), float(np.degrees(np.mean(r_err)))


def ate(est: np.ndarray, gt: np.ndarray) -> float:
    """RMSE (m) of the positions after the best rigid alignment (Umeyama, no scale;
    :func:`slam_movable.registration.align.kabsch`), over the poses finite in both."""
    a, b, _ = finite_pairs(est[:, :3, 3], gt[:, :3, 3])
    if len(a) == 0:
        return float("nan")
    aligned = apply(kabsch(a, b), a)
    return float(np.sqrt(np.mean(np.sum((aligned - b) ** 2, axis=1))))


def drift_metrics(est: np.ndarray, gt: np.ndarray) -> dict:
    """RTE %, RRE deg/m, ATE m and the segment lengths of the (N, 4, 4) estimate against ground
    truth; both are first expressed in their first pose's frame."""
    est = invert(est[0])[None] @ est
    gt = invert(gt[0])[None] @ gt
    lengths = segment_lengths(gt)
    rte, rre = kitti_errors(est, gt, lengths)
    return {"rte_percent": rte, "rre_deg_per_m": rre, "ate_m": ate(est, gt),
            "path_length_m": float(path_distances(gt)[-1]),
            "segment_lengths_m": [round(x, 3) for x in lengths]}
