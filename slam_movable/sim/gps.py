"""GPS error models: DGPS ground truth (centimetre noise) and a consumer car GPS (white noise plus a
slowly drifting bias, dropouts and outages), in ENU metres about the world origin."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass
class GpsTrack:
    """Consumer fixes: ``stamps`` (N,) s, true and measured ENU positions (N, 3), the drifting bias
    (N, 3), the reported ENU covariance (3, 3) and which fixes were delivered (N,) bool."""

    stamps: np.ndarray
    truth: np.ndarray
    measured: np.ndarray
    bias: np.ndarray
    covariance: np.ndarray
    delivered: np.ndarray


def consumer_gps(truth_fn, duration_s: float, gcfg, rng: np.random.Generator) -> GpsTrack:
    """Fixes at ``gcfg.rate_hz`` from ``gcfg.offset_s`` until ``duration_s``; ``truth_fn(t)`` gives
    the true (N, 3) ENU antenna positions. Error = white (sigma_m, sigma_up_m) + a first-order
    Gauss-Markov bias with std ``bias_sigma_m`` (horizontal, half of it vertical) and correlation time
    ``bias_tau_s``; fixes go missing at random (``dropout``) and in outages."""
    period = 1.0 / gcfg.rate_hz
    stamps = np.arange(gcfg.offset_s, duration_s, period)
    n = len(stamps)
    truth = truth_fn(stamps) if n else np.zeros((0, 3))
    phi = np.exp(-period / gcfg.bias_tau_s)
    sig = np.array([gcfg.bias_sigma_m, gcfg.bias_sigma_m, 0.5 * gcfg.bias_sigma_m])
    bias = np.zeros((n, 3))
    if n:
        bias[0] = rng.normal(0, sig)
        steps = rng.normal(0, 1, (n, 3)) * sig * np.sqrt(1 - phi**2)
        for k in range(1, n):
            bias[k] = phi * bias[k - 1] + steps[k]
    white = rng.normal(0, 1, (n, 3)) * np.array([gcfg.sigma_m, gcfg.sigma_m, gcfg.sigma_up_m])
    delivered = rng.random(n) >= gcfg.dropout
    k = 0
    while k < n:
        if rng.random() < gcfg.outage_probability:
            length = int(np.ceil(rng.uniform(*gcfg.outage_s) / period))
            delivered[k : k + length] = False
            k += length
        k += 1
    cov = np.diag([gcfg.reported_sigma_m**2, gcfg.reported_sigma_m**2, gcfg.reported_sigma_up_m**2])
    return GpsTrack(stamps, truth, truth + bias + white, bias, cov, delivered)


def dgps_poses(poses: np.ndarray, dcfg, rng: np.random.Generator) -> np.ndarray:
    """DGPS measurements of the (N, 4, 4) true poses: position noise ``position_sigma_m`` per axis,
    rotation noise ``rotation_sigma_deg`` per axis (right-multiplied)."""
    out = poses.copy()
    n = len(poses)
    if n == 0:
        return out
    out[:, :3, 3] += rng.normal(0, dcfg.position_sigma_m, (n, 3))
    rv = rng.normal(0, np.radians(dcfg.rotation_sigma_deg), (n, 3))
    out[:, :3, :3] = poses[:, :3, :3] @ Rotation.from_rotvec(rv).as_matrix()
    return out
