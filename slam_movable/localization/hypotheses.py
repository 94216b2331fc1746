"""Pose hypotheses for the initial pose and every re-initialisation, scored by ICP fitness AND by their
consistency with GPS, and the ambiguity check that accepts one only when it is clearly better than the
best DISTINCT rival (``configs/localization.yaml: hypotheses``; docs/backend.md).

A parking lot without its cars is self-similar aisle after aisle: the paper's fitness threshold (0.4)
is necessary, never sufficient. Poses are T_world_sensor (map ENU frame, metres).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from slam_movable.localization.config import HypothesisParams


@dataclass
class Hypothesis:
    """One candidate pose: ICP result ``T`` with its PCL ``fitness`` (m^2) and ``overlap``; ``gps_chi2``
    = squared Mahalanobis distance of its track to the recent GPS fixes (NaN without fixes); ``source``
    = how it was seeded (``gps`` sweep, ``placerec`` candidate, ``prediction``); ``outlier_m2`` = what
    a scan point without a map point in range costs in :attr:`cost` (0: rank by fitness alone)."""

    T: np.ndarray
    fitness: float
    overlap: float
    source: str
    rotation_deg: float = 0.0
    gps_chi2: float = float("nan")
    time_ms: float = 0.0
    outlier_m2: float = 0.0

    @property
    def cost(self) -> float:
        """The truncated squared error over ALL scan points: inliers at their mean (the fitness), the
        rest at ``outlier_m2``. PCL's fitness averages the inliers only, so a pose that explains less
        of the scan can fit better: the wrong aisle seen from 50 m (0.05 m^2 at 69 % overlap) beat the
        true pose (0.13 m^2 at 99 %) in whole-length seq 05 / GT-Map 03 (docs/backend.md)."""
        if self.outlier_m2 <= 0 or not np.isfinite(self.fitness):
            return self.fitness
        return float(self.overlap * self.fitness + (1.0 - self.overlap) * self.outlier_m2)

    @property
    def yaw_deg(self) -> float:
        return float(np.degrees(np.arctan2(self.T[1, 0], self.T[0, 0])))


@dataclass
class Verdict:
    """What the ambiguity check decided: ``accepted`` (``best`` then holds the pose), else ``reason``:
    ``no_hypothesis``, ``fitness`` (none below the threshold), ``gps`` (none consistent with GPS) or
    ``ambiguous`` (``rival`` = the distinct hypothesis that is not clearly worse)."""

    accepted: bool
    reason: str
    best: Hypothesis | None = None
    rival: Hypothesis | None = None

    @property
    def margin(self) -> float:
        """Cost ratio rival / best (inf without a rival; the fitness ratio when ranked by fitness)."""
        if self.best is None or self.rival is None or not self.best.cost > 0:
            return float("inf")
        return float(self.rival.cost / self.best.cost)


def yaw_difference_deg(a: np.ndarray, b: np.ndarray) -> float:
    d = np.arctan2(a[1, 0], a[0, 0]) - np.arctan2(b[1, 0], b[0, 0])
    return float(abs(np.degrees(np.arctan2(np.sin(d), np.cos(d)))))


def distinct(a: np.ndarray, b: np.ndarray, p: HypothesisParams) -> bool:
    """True when the poses are farther apart than ``distinct_m`` (x/y) or ``distinct_deg`` (yaw)."""
    return bool(np.hypot(*(a[:2, 3] - b[:2, 3])) > p.distinct_m or yaw_difference_deg(a, b) > p.distinct_deg)


class GpsWindow:
    """The recent GPS fixes with the odometry pose at each: (stamp, ENU xyz, 3x3 cov, T_odo)."""

    def __init__(self, size: int, max_age_s: float):
        self.max_age_s = max_age_s
        self.fixes: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=max(size, 1))

    def add(self, stamp: float, enu: np.ndarray, cov: np.ndarray, T_odo: np.ndarray) -> None:
        if np.all(np.isfinite(enu)) and np.all(np.isfinite(cov)):
            self.fixes.append((float(stamp), np.asarray(enu, float).copy(), np.asarray(cov, float).copy(),
                               np.asarray(T_odo, float).copy()))

    def clear(self) -> None:
        self.fixes.clear()

    def recent(self, stamp: float) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
        return [f for f in self.fixes if stamp - f[0] <= self.max_age_s]

    def chi2(self, T: np.ndarray, T_odo: np.ndarray, stamp: float) -> float:
        """Squared Mahalanobis distance (x/y) of the hypothesis ``T`` (pose at odometry pose ``T_odo``)
        to the recent fixes: the mean residual, each fix compared with the hypothesis moved back by
        odometry to that fix, under the mean fix covariance. The mean cancels white noise, not the
        slowly drifting bias of a car GPS, so the covariance is not divided by the count. NaN
        without a recent fix."""
        fixes = self.recent(stamp)
        if not fixes:
            return float("nan")
        T_w_odo = np.asarray(T, float) @ np.linalg.inv(T_odo)
        r = np.array([f[1][:2] - (T_w_odo @ f[3])[:2, 3] for f in fixes])
        C = np.mean([f[2][:2, :2] for f in fixes], axis=0)
        return mahalanobis2(r.mean(axis=0), C)


def mahalanobis2(r: np.ndarray, C: np.ndarray) -> float:
    try:
        return float(r @ np.linalg.solve(C, r))
    except np.linalg.LinAlgError:
        return float("inf")


def _usable(h: Hypothesis, threshold: float, min_overlap: float) -> bool:
    return bool(np.isfinite(h.fitness) and h.fitness < threshold and h.overlap >= min_overlap)


def _gps_ok(h: Hypothesis, p: HypothesisParams) -> bool:
    return bool(np.isnan(h.gps_chi2) or h.gps_chi2 <= p.gps_gate)  # NaN: no recent fix to compare with


def clearly_better(a: Hypothesis, b: Hypothesis, p: HypothesisParams) -> bool:
    """``a`` is clearly better than ``b``: ``b`` costs no less (:attr:`Hypothesis.cost`) and fits
    ``fitness_ratio`` times worse or costs ``fitness_ratio`` times more; or ``b`` fits and costs at most
    ``tie_ratio`` times better and is ``gps_margin`` (chi2) less consistent with GPS. By fitness alone
    (``outlier_m2`` = 0) the first rule is the rival fitting ``fitness_ratio`` times worse."""
    if b.cost >= a.cost and (b.fitness >= p.fitness_ratio * a.fitness or b.cost >= p.fitness_ratio * a.cost):
        return True
    if np.isnan(a.gps_chi2) or np.isnan(b.gps_chi2):
        return False
    return bool(b.fitness * p.tie_ratio >= a.fitness and b.cost * p.tie_ratio >= a.cost
                and b.gps_chi2 >= a.gps_chi2 + p.gps_margin)


def decide(hyps: list[Hypothesis], threshold: float, min_overlap: float, p: HypothesisParams) -> Verdict:
    """The ambiguity check. Candidates: hypotheses below the paper's ``threshold`` (and ``min_overlap``)
    and inside the GPS gate. One is accepted when it is clearly better (:func:`clearly_better`) than
    every candidate DISTINCT from it, and with ``p.rivals_above_threshold`` also than every distinct
    hypothesis with the overlap inside the GPS gate that fits above the threshold (a pose at 0.39 is
    not clear of a distinct one at 0.41); otherwise the lowest-cost candidate and the rival that spoils
    it are returned, not accepted."""
    if not hyps:
        return Verdict(False, "no_hypothesis")
    fit = [h for h in hyps if _usable(h, threshold, min_overlap)]
    if not fit:
        return Verdict(False, "fitness", min(hyps, key=lambda h: h.fitness))
    cands = [h for h in fit if _gps_ok(h, p)]
    if not cands:
        return Verdict(False, "gps", min(fit, key=lambda h: h.fitness))
    cands.sort(key=lambda h: h.cost)
    pool = cands
    if p.rivals_above_threshold:
        pool = [h for h in hyps if np.isfinite(h.fitness) and h.overlap >= min_overlap and _gps_ok(h, p)]
    for a in cands:
        rivals = [b for b in pool if b is not a and distinct(a.T, b.T, p)]
        if all(clearly_better(a, b, p) for b in rivals):
            rival = min(rivals, key=lambda b: b.cost) if rivals else None
            return Verdict(True, "accepted", a, rival)
    best = cands[0]
    rival = min((b for b in pool if b is not best and distinct(best.T, b.T, p)), key=lambda b: b.cost)
    return Verdict(False, "ambiguous", best, rival)


def unique(hyps: list[Hypothesis], p: HypothesisParams, k: int | None = None) -> list[Hypothesis]:
    """The lowest-cost hypothesis of each group of non-distinct ones, best first (at most ``k``)."""
    out: list[Hypothesis] = []
    for h in sorted(hyps, key=lambda h: h.cost):
        if all(distinct(h.T, o.T, p) for o in out):
            out.append(h)
            if k is not None and len(out) >= k:
                break
    return out
