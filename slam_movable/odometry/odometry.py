"""Feature odometry: LeGO-LOAM's edge/planar features registered scan-to-scan, refined against a
small local map, with a constant-velocity prediction, a covariance and degeneracy detection.

One step (:meth:`Odometry.register`):

1. predict ``T_prev_curr`` with the last relative motion (constant velocity);
2. scan-to-scan: the sharp edges and flat points against the previous scan's edges and surfaces
   (point-to-line, point-to-plane), a joint robust Gauss-Newton over all 6 DoF (LeGO-LOAM solves
   z/roll/pitch from the ground and x/y/yaw from edges in two steps; with walls and edges both in one
   problem we solve them together);
3. refine: all edges and (a strided subset of) the surfaces against the local map -- the last
   ``local_map.frames`` frames that moved enough, in the world frame;
4. the Gauss-Newton information ``J^T W J`` of step 3, scaled by the residual variance, is the
   covariance of the relative pose; its eigen-directions below ``degeneracy_threshold`` are
   degenerate: the update keeps the prediction there (LOAM's solution
   remapping) and the covariance reports ``degenerate_sigma`` along them.

Poses are ``T_world_sensor`` with the world frame = the first scan's sensor frame. Perturbations are
on the right in the body frame, tangent order (rx, ry, rz, tx, ty, tz) -- gtsam's ``Pose3``
(``T * Expmap(xi)``), so the covariance is the between-factor's noise as is.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from dataclasses import dataclass

import numpy as np
import small_gicp
from scipy.spatial.transform import Rotation

from slam_movable.config import Config, default_config
from slam_movable.features.extractor import voxel_centroids
from slam_movable.features.range_image import columns_from_azimuth
from slam_movable.odometry.cloud import CloudOdometry
from slam_movable.odometry.config import OdometryConfig
from slam_movable.types import (
    FeatureSet,
    Frame,
    OdometryResult,
    finite_rows,
    invert,
    rotation_angle,
    transform_points,
)
from slam_movable.types import adjoint as adjoint  # re-exported: odometry.keyframes imports it from here

log = logging.getLogger("slam_movable.odometry")


# ------------------------------------------------------------------------------------ SE(3) helpers
# The odometry's increments live on SO(3) x R^3, not SE(3): a tangent vector (rx, ry, rz, tx, ty, tz)
# is the rotation vector and the translation as they are. This is not SE(3)'s exponential
# (``gtsam.Pose3.Expmap``, whose translation is V(w) t); the two agree to first order, so the Gauss-Newton
# steps and the covariance keep gtsam's tangent order and meaning, but the odometry's results depend on
# this chart (the constant-velocity prediction, the deskew, the yaw search): it is kept on purpose.
def exp_so3_r3(xi: np.ndarray) -> np.ndarray:
    """(4, 4) of the tangent vector (rx, ry, rz, tx, ty, tz) of SO(3) x R^3: the rotation of the
    rotation vector, the translation as is (not SE(3)'s exponential; see above)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
    T[:3, 3] = xi[3:]
    return T


def rigid(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation block projected back onto SO(3) (products of many poses drift off it,
    and the rigid-inverse formula amplifies that drift). ValueError for a non-finite ``T`` (an SVD of it
    would fail with an opaque ``LinAlgError``)."""
    T = np.asarray(T, dtype=np.float64)
    if not np.all(np.isfinite(T)):
        raise ValueError(f"rigid: the pose holds non-finite values ({int(np.sum(~np.isfinite(T)))} of "
                         f"{T.size} entries NaN or inf): it cannot be projected onto SE(3)")
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = T[:3, 3]
    return out


def log_so3_r3(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`exp_so3_r3`: (rotation vector, translation) = (rx, ry, rz, tx, ty, tz)."""
    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])


# ------------------------------------------------------------------------------------ targets
class KdTree:
    """Exact k nearest neighbours of (N, 3) float64 points: small_gicp's C++ k-d tree (nanoflann), one
    thread. Its 5-NN queries take about half the CPU time of scipy's ``cKDTree`` on our feature clouds
    and return the same neighbours in the same (ascending distance) order."""

    def __init__(self, points: np.ndarray):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self._tree = small_gicp.KdTree(self.points, num_threads=1)

    def __len__(self) -> int:
        return len(self.points)

    def query(self, q: np.ndarray, k: int, distance_upper_bound: float = np.inf, workers: int = 1
              ) -> tuple[np.ndarray, np.ndarray]:
        """As ``cKDTree.query`` for k >= 1 (always 2-D results): distances (M, k), ``inf`` where a
        neighbour is not strictly closer than ``distance_upper_bound``, and indices (M, k) int64,
        ``len(self)`` there. ``workers``: query threads (-1: every core)."""
        threads = (os.cpu_count() or 1) if workers < 0 else max(1, workers)
        idx, sq = self._tree.batch_knn_search(np.ascontiguousarray(q, dtype=np.float64), k,
                                              num_threads=threads)
        idx = np.asarray(idx).astype(np.int64)
        d = np.sqrt(np.asarray(sq))
        far = ~(sq < distance_upper_bound * distance_upper_bound)
        if far.any():
            d[far] = np.inf
            idx[far] = len(self.points)
        return d, idx


@dataclass
class _Target:
    """Edge and surface clouds (float64 (N, 3)) with their k-d trees."""

    edges: np.ndarray
    surfaces: np.ndarray

    def __post_init__(self) -> None:
        self.edge_tree = KdTree(self.edges) if len(self.edges) >= 5 else None
        self.surf_tree = KdTree(self.surfaces) if len(self.surfaces) >= 5 else None
        # x, y, z as separate contiguous arrays: neighbourhoods are gathered one coordinate at a time
        self.edge_xyz = tuple(np.ascontiguousarray(self.edges[:, d], dtype=np.float64) for d in range(3))
        self.surf_xyz = tuple(np.ascontiguousarray(self.surfaces[:, d], dtype=np.float64) for d in range(3))


@dataclass
class _Solution:
    T: np.ndarray
    H: np.ndarray  # information J^T W J (6, 6)
    rows: int
    sigma2: float  # weighted mean squared residual (m^2)
    degenerate: np.ndarray  # (k, 6) unit vectors
    converged: bool


class Odometry:
    """Frame-to-frame feature odometry. ``deskew(frame)`` before extraction, then
    ``register(features)`` once per frame; ``pose`` is the accumulated ``T_world_sensor``."""

    def __init__(self, cfg: Config | None = None):
        cfg = cfg or default_config()
        self.cfg: OdometryConfig = cfg.odometry
        self.period = cfg.sensor.period_s
        self.pose = np.eye(4)
        self.velocity = np.eye(4)  # T_prev_curr of the last step
        self._last_dt = self.period
        self._last_stamp: float | None = None
        self._prev: _Target | None = None
        self._map_frames: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.cfg.local_map.frames)
        self._map: _Target | None = None
        self._last_map_pose: np.ndarray | None = None
        self._time_of_column: np.ndarray | None = None  # sweep time fraction per azimuth bin
        self._deskew_xi = np.zeros(6)  # motion the last deskew assumed (zero: not deskewed)
        self._mid_prev = np.eye(4)  # pose at the middle of the previous sweep
        self._columns = cfg.sensor.columns
        self.frames = 0
        self.workers = self.cfg.workers  # KD-tree query threads (-1: all cores)
        self.mode = "features"  # "gicp" once the run switched to scan-to-map GICP (any cloud)
        self.switch: dict | None = None  # frame and reason of that switch
        self.rescued: list[int] = []  # frames the feature registration rejected and GICP registered
        self._gicp: CloudOdometry | None = None
        self._prev_cloud: np.ndarray | None = None

    # -------------------------------------------------------------------------------- deskew
    def deskew(self, frame: Frame) -> Frame:
        """The sweep with every point moved to the sensor frame at ``frame.stamp``, assuming the
        sensor keeps the last relative motion (constant velocity); unchanged without per-point
        times, before the second registered frame or when ``deskew`` is off."""
        if frame.times is None or not self.cfg.deskew or len(frame) == 0:
            return frame
        if self.frames < 2:
            # no velocity yet: remember when the scanner looks where, to undistort these first scans'
            # features once the motion is known (see _undistort_first_frames)
            self._learn_time_of_column(frame)
            return frame
        xi = log_so3_r3(self.velocity)
        if not np.all(np.isfinite(xi)):
            return frame
        s = frame.times.astype(np.float32) * np.float32(1.0 / self._last_dt)  # fraction of one step
        s[~np.isfinite(s)] = 0.0
        w = xi[:3]
        theta = float(np.linalg.norm(w))
        src = frame.points
        x, y, z = src[:, 0], src[:, 1], src[:, 2]
        t = xi[3:].astype(np.float32)
        # column by column into the output (no (N, 3) temporaries, no BLAS: its threads spin on a
        # shared machine)
        pts = np.empty_like(src)
        pts[:, 3] = src[:, 3]
        out = [pts[:, d] for d in range(3)]
        for d, c in enumerate((x, y, z)):
            np.add(c, s * t[d], out=out[d])
        if theta > 1e-12:
            k = (w / theta).astype(np.float32)
            ang = s * np.float32(theta)
            if theta < 0.1:  # series to 4th order: < 1e-5 m error at 100 m
                a2 = ang * ang
                sn = ang * (1.0 - a2 / 6.0)
                omc = a2 * (0.5 - a2 / 24.0)
            else:
                sn, omc = np.sin(ang), 1.0 - np.cos(ang)
            # Rodrigues: R p = p + sin(a) k x p + (1 - cos(a)) (k (k.p) - p)
            kdp = x * k[0] + y * k[1] + z * k[2]
            out[0] += sn * (k[1] * z - k[2] * y) + omc * (k[0] * kdp - x)
            out[1] += sn * (k[2] * x - k[0] * z) + omc * (k[1] * kdp - y)
            out[2] += sn * (k[0] * y - k[1] * x) + omc * (k[2] * kdp - z)
        # the motion assumed over one inter-frame step: register() needs it (see _mid_sweep)
        self._deskew_xi = xi
        return Frame(frame.index, frame.stamp, pts, frame.times, frame.rings, frame.gps, frame.gt_pose,
                     frame.labels, frame.boxes, frame.source)

    def _learn_time_of_column(self, frame: Frame) -> None:
        if frame.times is None:
            return
        ok = np.isfinite(frame.times) & finite_rows(frame.xyz)
        if not ok.any():
            return
        col = columns_from_azimuth(frame.xyz[ok], self._columns)
        s = frame.times[ok].astype(np.float64) / self.period
        cnt = np.bincount(col, minlength=self._columns)
        tot = np.bincount(col, weights=s, minlength=self._columns)
        table = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
        if np.isnan(table).all():
            return
        idx = np.arange(self._columns)
        good = ~np.isnan(table)
        self._time_of_column = np.interp(idx, idx[good], table[good])

    def _undistort(self, xyz: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """Points (sensor frame) moved by ``Exp(s xi)``, ``s`` the sweep-time fraction looked up from
        their azimuth: deskews a scan that was not, or corrects one deskewed with the wrong motion."""
        if self._time_of_column is None or len(xyz) == 0:
            return xyz
        s = self._time_of_column[columns_from_azimuth(xyz, self._columns)] * (self.period / self._last_dt)
        R = Rotation.from_rotvec(s[:, None] * xi[None, :3]).as_matrix()
        return np.einsum("nij,nj->ni", R, xyz) + s[:, None] * xi[None, 3:]

    def _undistort_first_frames(self) -> None:
        """After the second scan the motion is known: deskew the two scans already in the local map,
        so that they agree with the deskewed scans that follow."""
        xi = log_so3_r3(self.velocity)
        poses = [np.eye(4), self.pose]
        frames = list(self._map_frames)
        self._map_frames.clear()
        for (e, s), T in zip(frames, poses, strict=False):
            Ti = invert(T)
            e_loc = self._undistort(transform_points(Ti, e), xi)
            s_loc = self._undistort(transform_points(Ti, s), xi)
            self._map_frames.append((transform_points(T, e_loc), transform_points(T, s_loc)))
        if self._prev is not None:
            prev = self._prev
            self._prev = _Target(self._undistort(prev.edges, xi), self._undistort(prev.surfaces, xi))
        self._mid_prev = self.pose @ exp_so3_r3(0.5 * xi)
        self._rebuild_map()

    # -------------------------------------------------------------------------------- register
    def register(self, features: FeatureSet) -> OdometryResult:
        """Relative motion ``T_prev_curr`` from the previous frame to this one, with covariance.
        The first call returns the identity (the first frame defines the world frame)."""
        cfg = self.cfg
        edges = _finite(features.edges)
        surfs = _finite(features.surfaces)
        sharp = _finite(features.sharp) if features.sharp is not None else edges
        flat = _finite(features.flat) if features.flat is not None else surfs
        stamp = float(features.stamp)
        if self._last_stamp is not None and stamp > self._last_stamp:
            dt = stamp - self._last_stamp
        else:
            dt = self._last_dt
        if self.mode == "gicp" or self._switch_to_cloud(features):
            return self._register_cloud(features, dt, stamp)
        if self.frames == 0:
            self._prev = _Target(edges, surfs)
            self._add_to_map(edges, surfs, self.pose, force=True)
            return self._first_frame(features, stamp)

        pred = self._prediction(dt)
        delta, refined = pred, False
        if self._prev is not None and cfg.yaw_search.enabled:
            structure = _finite(features.surfaces[~features.ground]) if len(features.ground) else surfs
            pred = self._yaw_search(np.vstack([sharp, structure]), self._prev, pred)
            delta = pred
        if cfg.scan_to_scan and self._prev is not None:
            sol1 = self._solve(sharp, flat, self._prev, pred)
            if sol1.rows >= 6:
                delta, refined = sol1.T, True
        sol = self._solve(edges, _stride(surfs, cfg.registration.max_source_surfaces), self._map,
                          self.pose @ delta, anneal=not refined)
        edges, surfs, sol = self._redeskew(edges, surfs, sol)
        jump = invert(self.pose @ pred) @ sol.T
        sane = (np.linalg.norm(jump[:3, 3]) <= cfg.registration.max_jump_m
                and rotation_angle(jump) <= cfg.registration.max_jump_rad and np.all(np.isfinite(sol.T)))
        if sol.rows >= 6 and sane:
            delta = invert(self.pose) @ sol.T
            cov = self._covariance(sol)
            degenerate = sol.degenerate
            converged = sol.converged
        else:  # nothing to match, or a jump away from the prediction: keep the prediction, unconstrained
            delta, cov, degenerate, converged = self._rescue(features, pred)

        delta = self._advance(delta, dt, stamp)
        self._prev_cloud = features.cloud
        self._prev = _Target(edges, surfs)
        self._add_to_map(edges, surfs, self.pose, force=self.frames == 1)
        self.frames += 1
        if self.frames == 2 and self.cfg.deskew and self._time_of_column is not None:
            self._undistort_first_frames()
        return OdometryResult(delta, cov, degenerate, converged)

    # -------------------------------------------------------------------------------- shared steps
    def _first_frame(self, features: FeatureSet, stamp: float) -> OdometryResult:
        self._mid_prev = exp_so3_r3(0.5 * self._deskew_xi)
        self._deskew_xi = np.zeros(6)
        self.frames = 1
        self._last_stamp = stamp
        self._prev_cloud = features.cloud
        return OdometryResult(np.eye(4), self._floor_cov(np.zeros((6, 6))), np.zeros((0, 6)), True)

    def _prediction(self, dt: float) -> np.ndarray:
        """Constant velocity, scaled to this frame's time step."""
        scale = dt / self._last_dt if self._last_dt > 0 else 1.0
        if abs(scale - 1.0) <= 1e-6:
            return self.velocity.copy()
        return exp_so3_r3(log_so3_r3(self.velocity) * scale)

    def _sane(self, pred: np.ndarray, T: np.ndarray) -> bool:
        """``T`` (T_world_sensor) within ``max_jump_m`` / ``max_jump_rad`` of the prediction."""
        rc = self.cfg.registration
        jump = invert(self.pose @ pred) @ T
        return bool(np.all(np.isfinite(T)) and np.linalg.norm(jump[:3, 3]) <= rc.max_jump_m
                    and rotation_angle(jump) <= rc.max_jump_rad)

    def _unconstrained(self, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        cov = self._floor_cov(np.eye(6) * self.cfg.registration.degenerate_sigma ** 2)
        return pred, cov, np.eye(6), False

    def _advance(self, delta: np.ndarray, dt: float, stamp: float) -> np.ndarray:
        """Move the pose by ``delta``; velocity, stamps and deskew state for the next frame."""
        delta = rigid(delta)
        self.pose = rigid(self.pose @ delta)
        # Velocity from mid-sweep poses. A deskew with a wrong velocity v + e shifts the cloud by about
        # e/2 (its mean sweep time), so the pose at the stamp comes out e/2 off; feeding that pose's
        # delta back as the next velocity makes an oscillation that does not decay. The pose at mid
        # sweep, stamp pose * Exp(xi_used / 2), cancels the shift (KISS-ICP deskews to mid sweep).
        mid = self.pose @ exp_so3_r3(0.5 * self._deskew_xi)
        self.velocity = rigid(invert(self._mid_prev) @ mid)
        self._mid_prev = mid
        self._deskew_xi = np.zeros(6)
        self._last_dt = dt
        self._last_stamp = stamp
        return delta

    # -------------------------------------------------------------------------------- any cloud (GICP)
    def _switch_to_cloud(self, features: FeatureSet) -> bool:
        """Send the rest of the run to GICP when the scan is not organised or its feature set is too
        small (``configs/odometry.yaml cloud``); logged once."""
        c = self.cfg.cloud
        if c.mode == "features" or features.cloud is None:
            return False
        if not features.organised:
            reason = features.layout or "scan not organised"
        elif len(features.edges) < c.min_edges or len(features.surfaces) < c.min_surfaces:
            reason = (f"feature set too small ({len(features.edges)} edges < {c.min_edges} or "
                      f"{len(features.surfaces)} planar points < {c.min_surfaces})")
        else:
            return False
        self.mode = "gicp"
        self.switch = {"frame": self.frames, "reason": reason}
        log.info("odometry: scan-to-map GICP from frame %d on (%s)", self.frames, reason)
        self._gicp = CloudOdometry(c)
        if self.frames > 0 and self._prev_cloud is not None:
            self._gicp.seed(self._prev_cloud, self.pose)
        return True

    def _register_cloud(self, features: FeatureSet, dt: float, stamp: float) -> OdometryResult:
        gicp = self._gicp
        if gicp is None:
            raise RuntimeError("odometry: scan-to-map GICP before the switch to it")
        cloud = features.cloud if features.cloud is not None else np.zeros((0, 3))
        if self.frames == 0 or gicp.scans == 0:
            gicp.seed(cloud, self.pose)
            if self.frames == 0:
                return self._first_frame(features, stamp)
        pred = self._prediction(dt)
        sol = gicp.register(cloud, self.pose @ pred)
        if sol is not None and sol.inliers >= self.cfg.cloud.min_inliers and self._sane(pred, sol.T):
            cov, degenerate = gicp.covariance(sol)
            delta, cov, converged = invert(self.pose) @ sol.T, self._floor_cov(cov), sol.converged
        else:
            delta, cov, degenerate, converged = self._unconstrained(pred)
        delta = self._advance(delta, dt, stamp)
        self.frames += 1
        self._prev_cloud = cloud
        return OdometryResult(delta, cov, degenerate, converged)

    def _rescue(self, features: FeatureSet, pred: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """A frame the feature registration could not place: GICP of its scan against the previous
        scan from the prediction (``cloud.rescue_failed_frames``), else the prediction, unconstrained."""
        c = self.cfg.cloud
        if not c.rescue_failed_frames or features.cloud is None or self._prev_cloud is None:
            return self._unconstrained(pred)
        pair = CloudOdometry(c)
        if not pair.seed(self._prev_cloud, np.eye(4)):
            return self._unconstrained(pred)
        sol = pair.register(features.cloud, pred, insert=False)
        if sol is None or sol.inliers < c.min_inliers or not self._sane(pred, self.pose @ sol.T):
            return self._unconstrained(pred)
        if not self.rescued:
            log.info("odometry: frame %d rejected by the feature registration, registered by GICP "
                     "against the previous scan (logged once)", self.frames)
        self.rescued.append(self.frames)
        cov, degenerate = pair.covariance(sol)
        return sol.T, self._floor_cov(cov), degenerate, sol.converged

    # -------------------------------------------------------------------------------- internals
    def _add_to_map(self, edges: np.ndarray, surfs: np.ndarray, pose: np.ndarray, force: bool = False
                    ) -> None:
        lm = self.cfg.local_map
        if not force and self._last_map_pose is not None:
            rel = invert(self._last_map_pose) @ pose
            moved = np.linalg.norm(rel[:3, 3]) >= lm.add_translation_m
            if not moved and rotation_angle(rel) < lm.add_rotation_rad:
                return
        self._map_frames.append((transform_points(pose, edges), transform_points(pose, surfs)))
        self._last_map_pose = pose.copy()
        self._rebuild_map()

    def _rebuild_map(self) -> None:
        lm = self.cfg.local_map
        centre = self._last_map_pose[:3, 3] if self._last_map_pose is not None else np.zeros(3)
        e = _within_range(np.vstack([f[0] for f in self._map_frames]), centre, lm.max_range_m)
        s = _within_range(np.vstack([f[1] for f in self._map_frames]), centre, lm.max_range_m)
        self._map = _Target(voxel_centroids(e, lm.voxel_m).astype(np.float64),
                            voxel_centroids(s, lm.voxel_m).astype(np.float64))

    def _redeskew(self, edges: np.ndarray, surfs: np.ndarray, sol: _Solution
                  ) -> tuple[np.ndarray, np.ndarray, _Solution]:
        """When the motion found differs much from the one the deskew assumed (the yaw rate jumped),
        deskew the features again with the difference (sweep time from the azimuth) and refine."""
        rd = self.cfg.redeskew
        if not self.cfg.deskew or self._time_of_column is None or self.frames < 2 or sol.rows < 6:
            return edges, surfs, sol
        for _ in range(rd.iterations):
            xi = log_so3_r3(invert(self.pose) @ sol.T)
            corr = xi - self._deskew_xi
            small_turn = np.degrees(np.linalg.norm(corr[:3])) < rd.rotation_deg
            if small_turn and np.linalg.norm(corr[3:]) < rd.translation_m:
                break
            edges, surfs = self._undistort(edges, corr), self._undistort(surfs, corr)
            self._deskew_xi = xi
            new = self._solve(edges, _stride(surfs, self.cfg.registration.max_source_surfaces), self._map,
                              sol.T, anneal=False)
            if new.rows < 6:
                break
            sol = new
        return edges, surfs, sol

    def _yaw_search(self, src: np.ndarray, target: _Target, T0: np.ndarray) -> np.ndarray:
        """The prediction, or a yaw-rotated copy of it that fits the target clearly better.

        Constant velocity fails when the yaw rate jumps (a vehicle pivoting at a lane end turns
        15-35 deg between two sweeps): points 20 m out then land metres from their match, beyond the
        correspondence radius. Score each yaw offset in +-``range_deg`` by the truncated mean squared
        nearest-neighbour distance of up to ``points`` non-ground source points; take the best when it
        beats the prediction's score by ``accept_ratio``. Searched only when the prediction scores
        above ``trigger_score_m2``."""
        ys = self.cfg.yaw_search
        tree = target.surf_tree
        if tree is None or len(src) < 10:
            return T0
        p = _stride(src, ys.points)
        trunc = ys.truncate_m
        offsets = np.radians(np.arange(-ys.range_deg, ys.range_deg + 1e-9, ys.step_deg))
        offsets = offsets[np.argsort(np.abs(offsets))]  # 0 first
        scores = np.empty(len(offsets))
        cands = []
        for k, yaw in enumerate(offsets):
            T = T0 @ exp_so3_r3(np.array([0.0, 0.0, yaw, 0.0, 0.0, 0.0]))
            q = p @ T[:3, :3].T + T[:3, 3]
            d, _ = tree.query(q, k=1, distance_upper_bound=trunc, workers=self.workers)
            scores[k] = np.mean(np.minimum(d[:, 0], trunc) ** 2)
            cands.append(T)
            if k == 0 and scores[0] <= ys.trigger_score_m2:
                return T0  # the prediction fits: no search
        best = int(np.argmin(scores))
        if best != 0 and scores[best] < ys.accept_ratio * scores[0]:
            return cands[best]
        return T0

    def _solve(self, src_edges: np.ndarray, src_surfs: np.ndarray, target: _Target | None,
               T0: np.ndarray, anneal: bool = True) -> _Solution:
        """Robust Gauss-Newton of ``T`` (target <- source) from ``T0``; ``anneal`` starts with a wide
        robust kernel (for a prediction that may be far off) and narrows it to ``kernel_m``."""
        rc = self.cfg.registration
        T = T0.copy()
        H = np.zeros((6, 6))
        rows, sigma2, degenerate, converged = 0, 0.0, np.zeros((0, 6)), False
        if target is None:
            return _Solution(T, H, 0, 0.0, np.eye(6), False)
        corr, small_step = None, False
        for it in range(rc.max_iterations):
            # re-associate while the steps are large; near the optimum a Gauss-Newton step on the
            # same pairs is as good and skips the KD-tree queries and the PCA
            if corr is None or not small_step:
                corr = self._correspondences(src_edges, src_surfs, target, T)
            n, c, p = corr
            rows = len(n)
            if rows < 6:
                break
            R, t = T[:3, :3], T[:3, 3]
            q = p @ R.T + t
            r = np.einsum("ij,ij->i", n, q - c)
            m = n @ R  # R^T n, row-wise
            J = np.hstack([_cross(p, m), m])
            # annealed kernel: wide while the prediction may be far off, kernel_m once close
            k2 = max(rc.kernel_m, rc.max_correspondence_m * 0.5 ** (it + 1) if anneal else 0.0) ** 2
            w = (k2 / (k2 + r * r)) ** 2  # Geman-McClure
            Jw = J * w[:, None]
            H = Jw.T @ J
            g = Jw.T @ r
            sigma2 = float(np.sum(w * r * r) / max(np.sum(w), 1e-9))
            lam, V = np.linalg.eigh(H)
            good = lam > rc.degeneracy_threshold
            degenerate = V[:, ~good].T
            dx = -(V[:, good] @ ((V[:, good].T @ g) / lam[good]))
            T = rigid(T @ exp_so3_r3(dx))
            rot_deg, trans_m = np.degrees(np.linalg.norm(dx[:3])), np.linalg.norm(dx[3:])
            small_step = bool(rot_deg < 10 * rc.stop_rotation_deg and trans_m < 10 * rc.stop_translation_m)
            if k2 <= rc.kernel_m ** 2 and rot_deg < rc.stop_rotation_deg and trans_m < rc.stop_translation_m:
                converged = True
                break
        return _Solution(T, H, rows, sigma2, degenerate, converged)

    def _correspondences(self, src_edges: np.ndarray, src_surfs: np.ndarray, target: _Target,
                         T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows (normal n, point c on the target feature, source point p): residual n . (T p - c).
        An edge gives two rows (the two directions across its line)."""
        rc = self.cfg.registration
        ns, cs, ps = [], [], []
        if target.edge_tree is not None and len(src_edges):
            nb, ok, p = self._neighbours(target.edge_tree, target.edge_xyz, src_edges, T)
            if ok.any():
                p = p[ok]
                mean, lam, _, direction, d = _pca(*(c[ok] for c in nb))
                along = _dot3(d, [u[:, None] for u in direction.T])
                off = np.sqrt(np.maximum(_dot3(d, d) - along ** 2, 0.0)).max(axis=1)
                line = (lam[:, 1] < rc.line_max_ratio * lam[:, 2]) & (off < rc.line_max_distance_m)
                for across in _perpendiculars(direction[line]):  # two directions across the line
                    ns.append(across)
                    cs.append(mean[line])
                    ps.append(p[line])
        if target.surf_tree is not None and len(src_surfs):
            nb, ok, p = self._neighbours(target.surf_tree, target.surf_xyz, src_surfs, T)
            if ok.any():
                p = p[ok]
                mean, lam, normal, _, d = _pca(*(c[ok] for c in nb))
                thick = np.abs(_dot3(d, [u[:, None] for u in normal.T])).max(axis=1)
                plane = (lam[:, 0] < rc.plane_max_ratio * lam[:, 1]) & (thick < rc.plane_max_thickness_m)
                ns.append(normal[plane])
                cs.append(mean[plane])
                ps.append(p[plane])
        if not ns:
            z = np.zeros((0, 3))
            return z, z, z
        return np.vstack(ns), np.vstack(cs), np.vstack(ps)

    def _neighbours(self, tree: KdTree, cloud: tuple[np.ndarray, ...], src: np.ndarray, T: np.ndarray
                    ) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
        """The ``knn`` nearest target points of each source point moved by ``T``, as x, y, z arrays
        (M, k) gathered from ``cloud`` (the target's coordinates); ``ok``: all k within
        ``max_correspondence_m``."""
        rc = self.cfg.registration
        p = src.astype(np.float64)
        q = p @ T[:3, :3].T + T[:3, 3]
        k = min(rc.knn, len(tree))
        d, idx = tree.query(q, k=k, distance_upper_bound=rc.max_correspondence_m, workers=self.workers)
        ok = np.isfinite(d[:, -1])
        idx = np.where(ok[:, None], idx, 0)
        return tuple(np.take(c, idx) for c in cloud), ok, p  # np.take: several times faster than c[idx]

    def _covariance(self, sol: _Solution) -> np.ndarray:
        rc = self.cfg.registration
        lam, V = np.linalg.eigh(sol.H)
        good = lam > rc.degeneracy_threshold
        inv = np.zeros(6)
        inv[good] = rc.covariance_scale * max(sol.sigma2, 1e-6) / lam[good]
        inv[~good] = rc.degenerate_sigma ** 2
        cov = (V * inv) @ V.T
        return self._floor_cov(cov)

    def _floor_cov(self, cov: np.ndarray) -> np.ndarray:
        rc = self.cfg.registration
        floor = np.array([rc.min_sigma_rotation_rad] * 3 + [rc.min_sigma_translation_m] * 3) ** 2
        cov = 0.5 * (cov + cov.T) + np.diag(floor)
        return cov


def _finite(xyz: np.ndarray | None) -> np.ndarray:
    if xyz is None:
        return np.zeros((0, 3))
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    return xyz[finite_rows(xyz)]


def _within_range(xyz: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """The rows of ``xyz`` (N, 3) closer than ``radius`` to ``centre``: the same rows and distances as
    ``np.linalg.norm(xyz - centre, axis=1) < radius`` (the same sums, in the same order), a column at
    a time and gathered with ``take``: several times faster on the local map's 90 k points."""
    d = [np.subtract(xyz[:, k], centre[k]) for k in range(3)]
    sq = d[0] * d[0]
    sq += d[1] * d[1]
    sq += d[2] * d[2]
    return xyz.take(np.flatnonzero(np.sqrt(sq) < radius), axis=0)


def _stride(xyz: np.ndarray, n_max: int) -> np.ndarray:
    if len(xyz) <= n_max:
        return xyz
    return xyz[:: int(np.ceil(len(xyz) / n_max))]


def _pca(nx: np.ndarray, ny: np.ndarray, nz: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """Mean (M, 3), eigenvalues ascending (M, 3), smallest and largest eigenvector (M, 3) each, and the
    deviations from the mean (x, y, z, (M, k) each) of the neighbourhoods given by their coordinates
    ``nx``, ``ny``, ``nz`` (M, k) each."""
    m = [c.mean(axis=1) for c in (nx, ny, nz)]
    x, y, z = (c - mc[:, None] for c, mc in zip((nx, ny, nz), m, strict=True))
    cov = ((x * x).mean(1), (y * y).mean(1), (z * z).mean(1), (x * y).mean(1), (x * z).mean(1),
           (y * z).mean(1))
    lam, v_small, v_large = sym3_eig(cov)
    return np.stack(m, axis=1), lam, v_small, v_large, (x, y, z)


def _dot3(a: tuple[np.ndarray, ...] | list[np.ndarray], b: tuple[np.ndarray, ...] | list[np.ndarray]
          ) -> np.ndarray:
    """Dot products of 3-vectors given by their components, summed as ``(x + z) + y``: the order
    ``np.einsum`` sums three products in (its pairwise SIMD loop), so the results are bit-identical
    to the einsum on (..., 3) arrays this replaces."""
    return (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]


def _null_vector(a: tuple[np.ndarray, ...], lam: np.ndarray) -> np.ndarray:
    """Unit vector spanning the null space of ``A - lam I`` (A given by its six entries a00, a11, a22,
    a01, a02, a12): the largest cross product of two of its rows."""
    a00, a11, a22, a01, a02, a12 = a
    r0 = (a00 - lam, a01, a02)
    r1 = (a01, a11 - lam, a12)
    r2 = (a02, a12, a22 - lam)
    def cross(u: tuple, v: tuple) -> tuple:
        return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])

    best = cross(r0, r1)
    best_n = _dot3(best, best)
    for u, v in ((r0, r2), (r1, r2)):
        c = cross(u, v)
        n = _dot3(c, c)
        take = n > best_n
        best = tuple(np.where(take, ci, bi) for ci, bi in zip(c, best, strict=True))
        best_n = np.where(take, n, best_n)
    norm = np.sqrt(best_n)
    ok = norm > 1e-30
    div = np.maximum(norm, 1e-30)
    return np.stack([np.where(ok, b / div, fill) for b, fill in zip(best, (0.0, 0.0, 1.0), strict=True)],
                    axis=1)


def sym3_eig(A: np.ndarray | tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form eigen-decomposition of symmetric 3x3 matrices (M, 3, 3), or their six entries
    (a00, a11, a22, a01, a02, a12) (trigonometric method, ~10x faster than a LAPACK call per matrix):
    eigenvalues ascending (M, 3), the eigenvectors of the smallest and of the largest. Vectors are
    arbitrary where those eigenvalues repeat."""
    if isinstance(A, np.ndarray):
        A = (A[:, 0, 0], A[:, 1, 1], A[:, 2, 2], A[:, 0, 1], A[:, 0, 2], A[:, 1, 2])
    a00, a11, a22, a01, a02, a12 = A
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    p = np.sqrt(np.maximum(p2, 0.0) / 6.0)
    ps = np.where(p > 1e-30, p, 1.0)
    b00, b11, b22 = (a00 - q) / ps, (a11 - q) / ps, (a22 - q) / ps
    b01, b02, b12 = a01 / ps, a02 / ps, a12 / ps
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    phi = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    big = q + 2.0 * p * np.cos(phi)
    small = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    mid = 3.0 * q - big - small
    lam = np.stack([small, mid, big], axis=1)
    return lam, _null_vector(A, small), _null_vector(A, big)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _perpendiculars(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (M, 3) perpendicular to the unit directions ``d`` and to each other."""
    helper = np.where(np.abs(d[:, [0]]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = _cross(d, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, _cross(d, e1)
