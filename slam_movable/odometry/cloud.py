"""Odometry for any cloud: robust scan-to-local-map GICP (small_gicp), for scans no range image holds
(no rings and elevations off the sensor table, thinned or shuffled clouds, other sensors) and for
feature sets too small to register.

One step (:meth:`CloudOdometry.register`):

1. the scan is cropped to ``[min_range_m, max_range_m]``, voxel-downsampled at ``source_voxel_m`` and
   given per-point covariances from its ``neighbours`` nearest neighbours (small_gicp, C++);
2. it is aligned to the local map -- a :class:`small_gicp.GaussianVoxelMap` of ``map_voxel_m`` voxels
   (one Gaussian per voxel, built from the registered scans in the world frame; voxels not seen for
   ``map_horizon_frames`` frames are dropped) -- by voxelised GICP from the prediction, with the
   **adaptive correspondence threshold** of KISS-ICP (Vizzo et al., RA-L 2023, Sec. III-C): sigma is
   the RMS of the model deviations (the motion found vs. the constant-velocity prediction, its rotation
   counted as the displacement it causes at ``max_range_m``) of past frames that moved more than
   ``min_motion_m``; pairs farther apart than ``threshold_sigmas * sigma`` are rejected
   (``initial_threshold_m`` before any sample). This rejection is the robust part: a wrong prediction
   or a moving object makes pairs far apart, and they drop out;
3. the scan joins the map at the pose found.

The Gauss-Newton information ``H`` that small_gicp returns is over the right perturbation
``T Exp(xi)``, xi = (rx, ry, rz, tx, ty, tz) -- gtsam's Pose3 order, as the feature odometry's
covariance. small_gicp normalises the point covariances (their scale is lost), so the residual scale
is estimated from the final error: ``s = 2 E / max(3 n - 6, 1)`` over the ``n`` inliers, and the
covariance is ``covariance_scale * s * H^-1``; see :meth:`CloudOdometry.covariance` for the
degenerate directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import small_gicp

from slam_movable.odometry.config import CloudConfig
from slam_movable.types import rotation_angle


@dataclass
class CloudSolution:
    T: np.ndarray  # T_world_sensor found
    information: np.ndarray  # (6, 6) H / s
    sigma2: float  # residual scale s
    inliers: int
    converged: bool
    length_m: float  # RMS range of the source points: the lever arm a rotation is weighed with


class AdaptiveThreshold:
    """KISS-ICP's correspondence threshold from the model deviation of recent motions."""

    def __init__(self, initial_m: float, min_motion_m: float, max_range_m: float):
        self.initial = initial_m
        self.min_motion = min_motion_m
        self.max_range = max_range_m
        self.sse = 0.0
        self.samples = 0

    def update(self, deviation: np.ndarray) -> None:
        """``deviation`` = prediction^-1 @ result (4, 4)."""
        theta = rotation_angle(deviation)
        err = float(np.linalg.norm(deviation[:3, 3])) + 2.0 * self.max_range * np.sin(theta / 2.0)
        if err > self.min_motion and np.isfinite(err):
            self.sse += err * err
            self.samples += 1

    @property
    def sigma(self) -> float:
        return self.initial if self.samples == 0 else float(np.sqrt(self.sse / self.samples))


class CloudOdometry:
    """Scan-to-local-map GICP. ``seed(xyz, T)`` puts a scan into the map; ``register(xyz, T_pred)``
    aligns one and (when ``insert``) adds it at the pose found."""

    def __init__(self, cfg: CloudConfig):
        self.cfg = cfg
        self.map = small_gicp.GaussianVoxelMap(cfg.map_voxel_m)
        self.map.set_lru(horizon=cfg.map_horizon_frames, clear_cycle=cfg.map_clear_cycle)
        self.threshold = AdaptiveThreshold(cfg.initial_threshold_m, cfg.min_motion_m, cfg.max_range_m)
        self.scans = 0

    def preprocess(self, xyz: np.ndarray) -> small_gicp.PointCloud | None:
        """Cropped, voxel-downsampled cloud with covariances; None when fewer than 10 points stay."""
        c = self.cfg
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        r2 = np.einsum("ij,ij->i", p, p)
        p = p[np.isfinite(r2) & (r2 >= c.min_range_m ** 2) & (r2 <= c.max_range_m ** 2)]
        if len(p) < 10:
            return None
        pc = small_gicp.voxelgrid_sampling(p, c.source_voxel_m, num_threads=c.threads)
        if pc.size() < 10:
            return None
        small_gicp.estimate_covariances(pc, num_neighbors=c.neighbours, num_threads=c.threads)
        return pc

    def seed(self, xyz: np.ndarray, T_world_sensor: np.ndarray) -> bool:
        pc = self.preprocess(xyz)
        if pc is None:
            return False
        self.map.insert(pc, np.asarray(T_world_sensor, dtype=np.float64))
        self.scans += 1
        return True

    def register(self, xyz: np.ndarray, T_pred: np.ndarray, insert: bool = True) -> CloudSolution | None:
        """Align ``xyz`` (sensor frame) to the map from ``T_pred`` (T_world_sensor); None when the scan
        or the map is empty."""
        c = self.cfg
        pc = self.preprocess(xyz)
        if pc is None or self.scans == 0:
            return None
        sigma = self.threshold.sigma
        res = small_gicp.align(self.map, pc, np.asarray(T_pred, dtype=np.float64),
                               max_correspondence_distance=c.threshold_sigmas * sigma,
                               num_threads=c.threads, max_iterations=c.max_iterations)
        T = np.asarray(res.T_target_source, dtype=np.float64)
        n = int(res.num_inliers)
        s = 2.0 * float(res.error) / max(3 * n - 6, 1)
        s = max(s, 1e-12)
        info = np.asarray(res.H, dtype=np.float64) / s
        ok = n >= c.min_inliers and np.all(np.isfinite(T))
        if ok:
            self.threshold.update(np.linalg.inv(T_pred) @ T)
            if insert:
                self.map.insert(pc, T)
                self.scans += 1
        pts = np.asarray(pc.points())[:, :3]
        length = float(np.sqrt(np.mean(np.einsum("ij,ij->i", pts, pts))))
        converged = bool(res.converged) and bool(ok)
        return CloudSolution(T, 0.5 * (info + info.T), s, n, converged, max(length, 1.0))

    def covariance(self, sol: CloudSolution) -> tuple[np.ndarray, np.ndarray]:
        """(6, 6) covariance in gtsam Pose3 order and the degenerate directions (k, 6, unit).

        Rotations are weighed as the displacement they cause at the source's RMS range L (so that one
        threshold serves both), and the information is taken per inlier: GICP's point distributions are
        normalised to unit in-plane variance, so even the in-plane directions of a flat plane get
        ~100 per inlier at 0.5 m voxels (measured), a ray-cast parking lot >= 700. Below
        ``degeneracy_threshold`` a direction is degenerate and gets ``degenerate_sigma`` (m, or m at L
        for rotations)."""
        c = self.cfg
        d = np.array([1.0 / sol.length_m] * 3 + [1.0] * 3)  # xi = d * xi_scaled
        Hs = sol.information * d[:, None] * d[None, :]
        lam, V = np.linalg.eigh(Hs)
        good = lam / max(sol.inliers, 1) > c.degeneracy_threshold
        var = np.empty(6)
        var[good] = c.covariance_scale / lam[good]
        var[~good] = c.degenerate_sigma ** 2
        cov_s = (V * var) @ V.T
        weak = (V[:, ~good] * d[:, None]).T
        weak /= np.maximum(np.linalg.norm(weak, axis=1, keepdims=True), 1e-12)
        return cov_s * d[:, None] * d[None, :], weak
