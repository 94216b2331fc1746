"""Noise models of the back-end's factors, from ``configs/graph.yaml``: one place for the live iSAM2
graph (:class:`slam_movable.graph.backend.GraphBackend`) and the stored map's factors
(:mod:`slam_movable.graph.map_factors`). Sigmas and covariances are in gtsam's Pose3 tangent order
(rx, ry, rz, tx, ty, tz); GPS covariances are ENU m^2."""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from slam_movable.graph.config import GraphConfig


def robust(kind: str, k: float, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
    """``base`` under a Huber or Cauchy kernel of width ``k`` (whitened units); ``"none"``: ``base``."""
    if kind == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), base)
    if kind == "cauchy":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(k), base)
    return base


def is_psd(cov: np.ndarray) -> bool:
    """A finite, positive-definite 6x6 covariance (Cholesky of its symmetric part succeeds)."""
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
        return False
    try:
        np.linalg.cholesky(0.5 * (cov + cov.T))
    except np.linalg.LinAlgError:
        return False
    return True


def odometry_noise(cfg: GraphConfig, cov: np.ndarray) -> tuple[gtsam.noiseModel.Base, np.ndarray]:
    """(noise model, covariance used) of an odometry between-factor: the odometry's 6x6 covariance
    symmetrised plus the ``odometry.min_sigmas`` floor; ``odometry.fallback_sigmas`` when it is not
    finite and positive-definite."""
    floor = np.square(np.asarray(cfg.odometry.min_sigmas))
    cov = np.asarray(cov, dtype=np.float64)
    if is_psd(cov):
        cov = 0.5 * (cov + cov.T) + np.diag(floor)
    else:
        cov = np.diag(np.square(cfg.odometry.fallback_sigmas))
    return gtsam.noiseModel.Gaussian.Covariance(cov), cov


def fallback_odometry_noise(cfg: GraphConfig) -> gtsam.noiseModel.Base:
    """Odometry between stored keyframes that have no stored odometry factor."""
    return gtsam.noiseModel.Diagonal.Sigmas(np.asarray(cfg.odometry.fallback_sigmas))


def gps_noise(cfg: GraphConfig, cov: np.ndarray) -> gtsam.noiseModel.Base:
    """Robust (``gps.robust``) noise of a GPS factor; the vertical sigma raised to
    ``gps.min_vertical_sigma_m`` (consumer GPS altitude is poor)."""
    g = cfg.gps
    cov = np.asarray(cov, dtype=np.float64).reshape(3, 3).copy()
    cov[2, 2] = max(cov[2, 2], g.min_vertical_sigma_m ** 2)
    return robust(g.robust, g.robust_k, gtsam.noiseModel.Gaussian.Covariance(cov))


def match_sigmas(cfg: GraphConfig, fitness: float) -> np.ndarray:
    """Sigmas (6,) of a map match of PCL fitness ``fitness`` (m^2): scale * sqrt(fitness), clipped."""
    m = cfg.map_match
    s = np.sqrt(max(float(fitness), 0.0))
    rot = np.clip(m.rot_sigma_per_sqrt_fitness * s, m.min_rot_sigma_rad, m.max_rot_sigma_rad)
    tr = np.clip(m.trans_sigma_per_sqrt_fitness * s, m.min_trans_sigma_m, m.max_trans_sigma_m)
    return np.array([rot, rot, rot, tr, tr, tr])


def match_noise(cfg: GraphConfig, sigmas: np.ndarray, use_robust: bool = True) -> gtsam.noiseModel.Base:
    """Noise of a map-match factor of ``sigmas`` (6,): under ``map_match.robust`` unless ``use_robust``
    is False."""
    m = cfg.map_match
    return robust(m.robust if use_robust else "none", m.robust_k, gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def prior_noise(sigmas: np.ndarray | Sequence[float]) -> gtsam.noiseModel.Base:
    """A diagonal prior of ``sigmas`` (6,)."""
    return gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=np.float64))
