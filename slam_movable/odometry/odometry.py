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

A scan the feature path cannot take (not organised, or too few features: ``configs/odometry.yaml
cloud``) sends the run to scan-to-map GICP (:mod:`slam_movable.odometry.cloud`); after
``cloud.return_after_scans`` scans in a row that it can take again, the feature path is re-seeded from
the current pose and takes the run back. ``frames_on_path`` counts the frames of each path,
``switches`` lists the changes.

The registration kernels (the SO(3) x R^3 chart, the k-d tree, the Gauss-Newton of step 2-3, the
closed-form PCA) are in :mod:`slam_movable.odometry.matching`.

Poses are ``T_world_sensor`` with the world frame = the first scan's sensor frame. Perturbations are
on the right in the body frame, tangent order (rx, ry, rz, tx, ty, tz) -- gtsam's ``Pose3``
(``T * Expmap(xi)``), so the covariance is the between-factor's noise as is.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from slam_movable.config import Config, default_config
from slam_movable.features.extractor import voxel_centroids
from slam_movable.features.range_image import columns_from_azimuth
from slam_movable.odometry.cloud import CloudOdometry
from slam_movable.odometry.config import OdometryConfig
from slam_movable.odometry.matching import KdTree as KdTree  # re-exported, as the kernels below (tests)
from slam_movable.odometry.matching import Solution, Target, exp_so3_r3, log_so3_r3, rigid, solve
from slam_movable.odometry.matching import _dot3 as _dot3
from slam_movable.odometry.matching import _null_vector as _null_vector
from slam_movable.odometry.matching import _pca as _pca
from slam_movable.odometry.matching import sym3_eig as sym3_eig
from slam_movable.stages import FrameOdometry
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
        self._prev: Target | None = None
        self._map_frames: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.cfg.local_map.frames)
        self._map: Target | None = None
        self._last_map_pose: np.ndarray | None = None
        self._time_of_column: np.ndarray | None = None  # sweep time fraction per azimuth bin
        self._deskew_xi = np.zeros(6)  # motion the last deskew assumed (zero: not deskewed)
        self._mid_prev = np.eye(4)  # pose at the middle of the previous sweep
        self._columns = cfg.sensor.columns
        self.frames = 0
        self.workers = self.cfg.workers  # KD-tree query threads (-1: all cores)
        self.mode = "features"  # "gicp" while the run is on scan-to-map GICP (any cloud)
        self.switch: dict | None = None  # frame and reason of the first switch to GICP
        #: every change of path, in order: {"frame": the first frame on the new path (frames counted
        #: from 0 as registered), "to": "gicp" or "features", "reason"}
        self.switches: list[dict] = []
        #: frames registered by each path (the first frame counts on the path that took it)
        self.frames_on_path: dict[str, int] = {"features": 0, "gicp": 0}
        #: frames whose registration had degenerate directions (reported with degenerate_sigma there)
        self.degenerate_frames = 0
        self.rescued: list[int] = []  # frames the feature registration rejected and GICP registered
        self._gicp: CloudOdometry | None = None
        self._prev_cloud: np.ndarray | None = None
        # on GICP: the latest scans in a row that the feature path could take (edges, surfaces in the
        # sensor frame, the pose GICP gave them): they re-seed the feature path (_return_to_features)
        self._usable: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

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
        return replace(frame, points=pts)  # every other field kept (ignore, labels, boxes, ...)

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
            self._prev = Target(self._undistort(prev.edges, xi), self._undistort(prev.surfaces, xi))
        self._mid_prev = self.pose @ exp_so3_r3(0.5 * xi)
        self._rebuild_map()

    # -------------------------------------------------------------------------------- register
    def register(self, features: FeatureSet) -> OdometryResult:
        """Relative motion ``T_prev_curr`` from the previous frame to this one, with covariance.
        The first call returns the identity (the first frame defines the world frame)."""
        result = self._register(features)
        self.degenerate_frames += int(len(result.degenerate_directions) > 0)
        return result

    def _register(self, features: FeatureSet) -> OdometryResult:
        """:meth:`register` on the path the frame takes (GICP or the features)."""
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
            self.frames_on_path["gicp"] += 1
            result = self._register_cloud(features, dt, stamp)
            self._maybe_return(features, edges, surfs)
            return result
        self.frames_on_path["features"] += 1
        if self.frames == 0:
            self._prev = Target(edges, surfs)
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
        self._prev = Target(edges, surfs)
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
    def _unusable(self, features: FeatureSet) -> str | None:
        """Why the feature path cannot take this scan (not organised, or a feature set below
        ``cloud.min_edges`` / ``min_surfaces``), None when it can: the one test of both the switch to
        GICP and the return from it."""
        c = self.cfg.cloud
        if not features.organised:
            return features.layout or "scan not organised"
        if len(features.edges) < c.min_edges or len(features.surfaces) < c.min_surfaces:
            return (f"feature set too small ({len(features.edges)} edges < {c.min_edges} or "
                    f"{len(features.surfaces)} planar points < {c.min_surfaces})")
        return None

    def _switch_to_cloud(self, features: FeatureSet) -> bool:
        """Send the run to GICP when the feature path cannot take the scan (:meth:`_unusable`,
        ``configs/odometry.yaml cloud``), until ``cloud.return_after_scans`` scans in a row allow it
        again (:meth:`_maybe_return`); each switch is logged."""
        c = self.cfg.cloud
        if c.mode == "features" or features.cloud is None:
            return False
        reason = self._unusable(features)
        if reason is None:
            return False
        self.mode = "gicp"
        self.switches.append({"frame": self.frames, "to": "gicp", "reason": reason})
        if self.switch is None:
            self.switch = {"frame": self.frames, "reason": reason}
        log.info("odometry: frame %d: scan-to-map GICP (%s)", self.frames, reason)
        self._gicp = CloudOdometry(c)
        self._usable = []
        if self.frames > 0 and self._prev_cloud is not None:
            self._gicp.seed(self._prev_cloud, self.pose)
        return True

    def _maybe_return(self, features: FeatureSet, edges: np.ndarray, surfs: np.ndarray) -> None:
        """After a scan registered by GICP: when it is the ``cloud.return_after_scans``-th in a row
        that the feature path can take, return to the feature path (:meth:`_return_to_features`).
        Never with ``cloud.mode`` gicp."""
        c = self.cfg.cloud
        if c.mode != "auto" or self._unusable(features) is not None:
            self._usable = []
            return
        self._usable.append((edges, surfs, self.pose.copy()))
        if len(self._usable) >= c.return_after_scans:
            self._return_to_features()

    def _return_to_features(self) -> None:
        """Re-seed the feature path from the current pose: its previous scan is the latest one, its
        local map the scans of the passing run at the poses GICP gave them (the map from before the
        switch is dropped: its frames were placed before the degenerate scans). Motion, deskew and
        stamps carry on; the GICP map is dropped (a later switch starts a fresh one)."""
        usable, self._usable = self._usable, []
        edges, surfs, _ = usable[-1]
        self._prev = Target(edges, surfs)
        self._map_frames.clear()
        self._last_map_pose = None
        for k, (e, s, T) in enumerate(usable):
            self._add_to_map(e, s, T, force=k == 0)
        self._gicp = None
        self.mode = "features"
        since = next(e["frame"] for e in reversed(self.switches) if e["to"] == "gicp")
        reason = f"{len(usable)} scans in a row with enough features"
        self.switches.append({"frame": self.frames, "to": "features", "reason": reason})
        log.info("odometry: frame %d: back to the feature odometry (%s; GICP for frames %d-%d)",
                 self.frames, reason, since, self.frames - 1)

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
        self._map = Target(voxel_centroids(e, lm.voxel_m).astype(np.float64),
                            voxel_centroids(s, lm.voxel_m).astype(np.float64))

    def _redeskew(self, edges: np.ndarray, surfs: np.ndarray, sol: Solution
                  ) -> tuple[np.ndarray, np.ndarray, Solution]:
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

    def _yaw_search(self, src: np.ndarray, target: Target, T0: np.ndarray) -> np.ndarray:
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

    def _solve(self, src_edges: np.ndarray, src_surfs: np.ndarray, target: Target | None,
               T0: np.ndarray, anneal: bool = True) -> Solution:
        """:func:`slam_movable.odometry.matching.solve` with this odometry's settings."""
        return solve(self.cfg.registration, self.workers, src_edges, src_surfs, target, T0, anneal)

    def _covariance(self, sol: Solution) -> np.ndarray:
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


def path_report(odometry: FrameOdometry) -> dict:
    """What metrics.json reports of a run's paths: ``frames_on_path`` ({"features": n, "gicp": m},
    frames registered by each), ``path_switches`` (:attr:`Odometry.switches`) and
    ``degenerate_frames`` (frames with a degenerate direction); None for each for an odometry that
    does not count them (a test double of the stage)."""
    if not isinstance(odometry, Odometry):
        return {"frames_on_path": None, "path_switches": None, "degenerate_frames": None}
    return {"frames_on_path": dict(odometry.frames_on_path),
            "path_switches": [dict(e) for e in odometry.switches],
            "degenerate_frames": odometry.degenerate_frames}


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
