"""PCL's fitness score, the number both paper thresholds (0.4 initial pose, 0.3 re-localization) refer to.

``pcl::Registration::getFitnessScore(max_range)``: transform every source point, find its nearest
target point, and average the *squared* distances (m^2) of the pairs that count. PCL compares the
squared distance with ``max_range`` directly; we compare the distance (m) with ``max_range_m``, i.e.
pairs closer than the max correspondence distance count, as ARCHITECTURE.md fixes it. With no pair
inside the range PCL returns ``DBL_MAX``; so do we (``inf``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import small_gicp

from slam_movable.types import transform_points


@dataclass(frozen=True)
class Fitness:
    """PCL fitness (m^2) and the fraction of source points that had a target point within range."""

    score: float
    overlap: float
    inliers: int


def fitness_score(source: np.ndarray, target_tree: small_gicp.KdTree, T: np.ndarray,
                  max_range_m: float, threads: int = 1) -> Fitness:
    """Fitness of ``source`` (N, 3, sensor/source frame) moved by ``T`` (T_target_source) against the
    target whose k-d tree is ``target_tree`` (built on the target points, target frame)."""
    if len(source) == 0:
        return Fitness(float("inf"), 0.0, 0)
    moved = transform_points(np.asarray(T, dtype=np.float64), np.asarray(source, dtype=np.float64)[:, :3])
    _, sq = target_tree.batch_nearest_neighbor_search(moved, num_threads=threads)
    sq = np.asarray(sq, dtype=np.float64).reshape(-1)
    keep = np.isfinite(sq) & (sq <= max_range_m * max_range_m)
    n = int(keep.sum())
    if n == 0:
        return Fitness(float("inf"), 0.0, 0)
    return Fitness(float(sq[keep].mean()), n / len(source), n)


def fitness_score_points(source: np.ndarray, target: np.ndarray, T: np.ndarray,
                         max_range_m: float) -> Fitness:
    """Same as :func:`fitness_score` for a target given as points (N, 3); builds the tree."""
    target = np.asarray(target, dtype=np.float64)[:, :3]
    if len(target) == 0:
        return Fitness(float("inf"), 0.0, 0)
    return fitness_score(source, small_gicp.KdTree(target), T, max_range_m)
