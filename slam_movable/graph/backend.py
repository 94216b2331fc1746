"""The iSAM2 back-end: odometry between-factors, gated robust GPS factors and map-match factors.

Keys are ``gtsam.symbol(letter, i)``: one letter per session, ``i`` = keyframe index in the session.
The session being driven (mapping or localizing) has its own letter; keyframes of map sessions enter
the graph only when a match refers to them, each held by a tight prior (the map is not re-optimised
while localizing). Poses are T_world_sensor in the map's ENU world frame (metres, radians); covariances
are in gtsam's Pose3 tangent order (rx, ry, rz, tx, ty, tz).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from slam_movable.errors import SlamMovableError
from slam_movable.graph.config import GraphConfig
from slam_movable.graph.noise import gps_noise, match_noise, match_sigmas, odometry_noise, prior_noise
from slam_movable.types import OdometryResult


class GraphError(SlamMovableError):
    """The factor graph cannot be solved (names the variable gtsam complained about)."""


def key_name(key: int) -> str:
    """'a12' for gtsam.symbol('a', 12)."""
    return gtsam.Symbol(key).string()


@dataclass
class Decision:
    """What happened to a GPS fix or a map match: ``accepted`` or the ``reason`` it was not."""

    accepted: bool
    reason: str
    mahalanobis2: float = float("nan")
    sigma: float = float("nan")


@dataclass
class Diagnostics:
    """Counters and timings of the back-end; ``update_ms`` has one entry per iSAM2 update (keyframe)."""

    factors: dict[str, int] = field(default_factory=lambda: {"prior": 0, "odometry": 0, "gps": 0,
                                                              "map_match": 0, "map_prior": 0,
                                                              "height": 0})
    gps_skipped: dict[str, int] = field(default_factory=dict)
    match_rejected: dict[str, int] = field(default_factory=dict)
    update_ms: list[float] = field(default_factory=list)

    def count(self, table: dict[str, int], reason: str) -> None:
        table[reason] = table.get(reason, 0) + 1

    def to_dict(self) -> dict:
        ms = np.asarray(self.update_ms) if self.update_ms else np.zeros(1)
        return {"factors": dict(self.factors), "gps_skipped": dict(self.gps_skipped),
                "match_rejected": dict(self.match_rejected), "updates": len(self.update_ms),
                "isam2_update_ms_mean": float(ms.mean()), "isam2_update_ms_median": float(np.median(ms)),
                "isam2_update_ms_max": float(ms.max())}


class GraphBackend:
    """One iSAM2 graph for one driven session (letter ``letter``)."""

    def __init__(self, cfg: GraphConfig, letter: str = "b"):
        self.cfg = cfg
        self.letter = letter
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(cfg.isam2.relinearize_threshold)
        params.relinearizeSkip = cfg.isam2.relinearize_skip
        self.isam = gtsam.ISAM2(params)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._had_match = False
        self.n = 0  # keyframes of the driven session
        #: T_world_sensor of the newest keyframe: iSAM2's after an update, odometry-predicted since.
        #: Only this one is kept per update (the whole estimate is computed once, by :meth:`estimates`)
        self._newest = np.eye(4)
        self._cov: np.ndarray = np.diag(np.square(cfg.prior.first_sigmas))  # 6x6 of the newest key
        self._pending_cov = np.zeros((6, 6))  # odometry covariance added since the last update
        #: (index in the pending graph, measurement) of the newest odometry link until the next update
        self._pending_odometry: tuple[int, gtsam.Pose3] | None = None
        self._map_keys: set[int] = set()
        self._last_gps_xy: np.ndarray | None = None
        self.diag = Diagnostics()

    # ------------------------------------------------------------------ keys
    def key(self, i: int, letter: str | None = None) -> int:
        return gtsam.symbol(letter or self.letter, i)

    @property
    def started(self) -> bool:
        return self.n > 0

    # ------------------------------------------------------------------ factors
    def start(self, pose: np.ndarray, sigmas: np.ndarray | None) -> int:
        """First keyframe at ``pose`` (T_world_sensor). ``sigmas`` (6,) adds a prior; None adds none
        (the pose is then fixed by a map match added before the next :meth:`update`)."""
        if self.started:
            raise GraphError(f"graph of session '{self.letter}' already started")
        k = self.key(0)
        self._values.insert(k, gtsam.Pose3(np.asarray(pose, dtype=np.float64)))
        if sigmas is not None:
            sig = np.asarray(sigmas, dtype=np.float64)
            prior = gtsam.noiseModel.Diagonal.Sigmas(sig)
            self._graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(pose), prior))
            self.diag.factors["prior"] += 1
            self._cov = np.diag(np.square(sig))
        else:
            self._cov = np.diag(np.full(6, 1e4))
        self._newest = np.asarray(pose, dtype=np.float64).copy()
        self.n = 1
        return k

    def odometry_noise(self, cov: np.ndarray) -> tuple[gtsam.noiseModel.Base, np.ndarray]:
        """(noise model, covariance used) of an odometry link
        (:func:`slam_movable.graph.noise.odometry_noise`)."""
        return odometry_noise(self.cfg, cov)

    def add_odometry(self, odo: OdometryResult) -> int:
        """Next keyframe, ``odo.delta`` = T_prev_curr from the previous keyframe; returns its index."""
        if not self.started:
            raise GraphError("add_odometry before start(): the graph has no first keyframe")
        i = self.n
        noise, cov = self.odometry_noise(odo.covariance)
        delta = gtsam.Pose3(np.asarray(odo.delta, dtype=np.float64))
        self._graph.add(gtsam.BetweenFactorPose3(self.key(i - 1), self.key(i), delta, noise))
        pred = self._newest @ np.asarray(odo.delta, dtype=np.float64)
        self._values.insert(self.key(i), gtsam.Pose3(pred))
        self._newest = pred
        self._pending_cov = self._pending_cov + cov
        self._pending_odometry = (int(self._graph.size()) - 1, delta)
        self.diag.factors["odometry"] += 1
        self.n += 1
        return i

    def cut_odometry(self, pose: np.ndarray) -> bool:
        """A re-initialisation at ``pose`` (T_world_sensor of the newest keyframe) that says the track
        before it was wrong: the newest keyframe's odometry link, not yet in iSAM2, gets
        ``odometry.cut_sigmas`` and the keyframe starts at ``pose``, so the earlier keyframes' wrong
        matches stop holding it. False when that link is already in iSAM2 (nothing to cut)."""
        if self._pending_odometry is None:
            return False
        idx, delta = self._pending_odometry
        k0, k1 = self.key(self.n - 2), self.key(self.n - 1)
        sig = np.asarray(self.cfg.odometry.cut_sigmas, dtype=np.float64)
        loose = gtsam.noiseModel.Diagonal.Sigmas(sig)
        self._graph.replace(idx, gtsam.BetweenFactorPose3(k0, k1, delta, loose))
        T = np.asarray(pose, dtype=np.float64)
        self._values.update(k1, gtsam.Pose3(T))
        self._newest = T.copy()
        self._pending_cov = np.diag(np.square(sig))
        self._pending_odometry = None
        self.diag.factors["odometry_cut"] = self.diag.factors.get("odometry_cut", 0) + 1
        return True

    def predicted_pose(self) -> np.ndarray:
        """Current estimate of the newest keyframe (T_world_sensor)."""
        return self._newest.copy()

    def predicted_covariance(self) -> np.ndarray:
        """6x6 covariance of the newest keyframe: its last marginal plus odometry added since."""
        return self._cov + self._pending_cov

    def add_gps(self, enu: np.ndarray, cov: np.ndarray) -> Decision:
        """GPS fix (ENU metres, 3x3 covariance m^2) for the newest keyframe, gated as LIO-SAM does
        (skip while well constrained, minimum spacing) plus a Mahalanobis gate against jumps."""
        enu = np.asarray(enu, dtype=np.float64).reshape(3)
        cov = np.asarray(cov, dtype=np.float64).reshape(3, 3)
        d = self._gps_gate(enu, cov)
        if not d.accepted:
            self.diag.count(self.diag.gps_skipped, d.reason)
            return d
        noise = gps_noise(self.cfg, cov)
        self._graph.add(gtsam.GPSFactor(self.key(self.n - 1), gtsam.Point3(*enu), noise))
        self._last_gps_xy = enu[:2].copy()
        self.diag.factors["gps"] += 1
        return d

    def _gps_gate(self, enu: np.ndarray, cov: np.ndarray) -> Decision:
        g = self.cfg.gps
        if not g.use:
            return Decision(False, "disabled")
        if not (np.all(np.isfinite(enu)) and np.all(np.isfinite(cov))):
            return Decision(False, "invalid")
        if not self.started:
            return Decision(False, "no_pose")
        pose = self.predicted_pose()
        P = self.predicted_covariance()
        R = pose[:3, :3]
        P_pos = R @ P[3:, 3:] @ R.T  # tangent translation is in the body frame
        if P_pos[0, 0] < g.skip_below_pose_var_m2 and P_pos[1, 1] < g.skip_below_pose_var_m2:
            return Decision(False, "constrained")
        if self._last_gps_xy is not None and np.hypot(*(pose[:2, 3] - self._last_gps_xy)) < g.min_spacing_m:
            return Decision(False, "spacing")
        r = enu[:2] - pose[:2, 3]  # horizontal only: consumer GPS altitude is poor
        S = P_pos[:2, :2] + cov[:2, :2]
        try:
            m2 = float(r @ np.linalg.solve(S, r))
        except np.linalg.LinAlgError:
            return Decision(False, "invalid")
        if m2 > g.mahalanobis_gate:
            return Decision(False, "jump", m2)
        return Decision(True, "accepted", m2)

    def add_height(self, z: float, sigma: float) -> None:
        """Height prior on the newest keyframe: z (m, world) with 1-sigma ``sigma``; x and y are left free
        (a GPSFactor at the predicted x/y with 1 km sigmas there)."""
        pose = self.predicted_pose()
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e3, 1e3, sigma]))
        self._graph.add(gtsam.GPSFactor(self.key(self.n - 1), gtsam.Point3(pose[0, 3], pose[1, 3], z), noise))
        self.diag.factors["height"] += 1

    def match_noise(self, fitness: float) -> np.ndarray:
        """Sigmas (6,) of a map match of PCL fitness ``fitness`` (m^2)."""
        return match_sigmas(self.cfg, fitness)

    def add_map_match(self, map_letter: str, map_idx: int, map_pose: np.ndarray, T_match: np.ndarray,
                      fitness: float, gate: bool = True, robust: bool = True) -> Decision:
        """Map match: the newest keyframe registered at ``T_match`` (T_world_sensor) against map
        keyframe ``map_idx`` of session ``map_letter`` whose stored pose is ``map_pose``. Adds
        BetweenFactorPose3(map key, current key, map_pose^-1 T_match) with fitness-scaled robust noise;
        ``gate=False`` (the initial pose, a re-localization after the track was lost) skips the
        consistency gates; ``robust=False`` drops the kernel (a lost track's prediction is so far off that
        a kernel would weigh the correct match down to nothing)."""
        sig = self.match_noise(fitness)
        if gate:
            d = self._match_gate(T_match, sig)
            if not d.accepted:
                self.diag.count(self.diag.match_rejected, d.reason)
                return d
        else:
            d = Decision(True, "ungated", sigma=float(sig[3]))
        mk = gtsam.symbol(map_letter, map_idx)
        if mk not in self._map_keys:
            self._values.insert(mk, gtsam.Pose3(map_pose))
            self._graph.add(gtsam.PriorFactorPose3(mk, gtsam.Pose3(map_pose),
                                                   prior_noise(self.cfg.prior.map_sigmas)))
            self._map_keys.add(mk)
            self.diag.factors["map_prior"] += 1
        rel = np.linalg.inv(map_pose) @ np.asarray(T_match, dtype=np.float64)
        noise = match_noise(self.cfg, sig, robust)
        self._graph.add(gtsam.BetweenFactorPose3(mk, self.key(self.n - 1), gtsam.Pose3(rel), noise))
        self.diag.factors["map_match"] += 1
        self._had_match = True
        return Decision(True, d.reason, d.mahalanobis2, float(sig[3]))

    def add_map_session(self, values: dict[int, np.ndarray], factors: gtsam.NonlinearFactorGraph) -> None:
        """Map extension: map keyframes as FREE variables (``values``: gtsam key -> T_world_sensor) with
        the ``factors`` that tie them (their stored priors, odometry, GPS, earlier map matches).
        :meth:`add_map_match` then adds no tight prior for these keys, so the joint optimisation moves
        them. They enter iSAM2 with the first :meth:`update`."""
        for k, T in values.items():
            if k not in self._map_keys:
                self._values.insert(k, gtsam.Pose3(np.asarray(T, dtype=np.float64)))
                self._map_keys.add(k)
        self._graph.push_back(factors)
        self.diag.factors["map_session"] = self.diag.factors.get("map_session", 0) + int(factors.size())

    def map_estimates(self) -> dict[int, np.ndarray]:
        """gtsam key -> T_world_sensor of every map keyframe in the graph (after the last update)."""
        est = self.isam.calculateEstimate()
        return {k: est.atPose3(k).matrix() for k in self._map_keys if est.exists(k)}

    def gate(self, T_match: np.ndarray, fitness: float) -> Decision:
        """Would :meth:`add_map_match` with ``gate=True`` take a match at ``T_match`` of ``fitness``?"""
        return self._match_gate(np.asarray(T_match, dtype=np.float64), self.match_noise(fitness))

    def _match_gate(self, T_match: np.ndarray, sig: np.ndarray) -> Decision:
        m = self.cfg.map_match
        pred = self.predicted_pose()
        xi = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(pred) @ T_match)))
        P = self.predicted_covariance() + np.diag(np.square(sig))
        try:
            m2 = float(xi @ np.linalg.solve(P, xi))
        except np.linalg.LinAlgError:
            return Decision(False, "invalid")
        jump_t = float(np.linalg.norm((np.linalg.inv(pred) @ T_match)[:3, 3]))
        sigma_t = float(np.sqrt(np.trace(self.predicted_covariance()[3:, 3:])))
        if jump_t > max(m.max_jump_m, 3.0 * sigma_t) or np.linalg.norm(xi[:3]) > max(
                m.max_jump_rad, 3.0 * float(np.sqrt(np.trace(self.predicted_covariance()[:3, :3])))):
            return Decision(False, "jump", m2)
        if m2 > m.mahalanobis_gate:
            return Decision(False, "mahalanobis", m2)
        return Decision(True, "accepted", m2)

    # ------------------------------------------------------------------ solving
    def update(self, marginal: bool = True) -> np.ndarray:
        """One iSAM2 update with the factors added since the last; returns the newest keyframe's pose."""
        t0 = time.perf_counter()
        try:
            self.isam.update(self._graph, self._values)
            for _ in range(self.cfg.isam2.extra_updates if self._had_match else 0):
                self.isam.update()
            newest = self.key(self.n - 1)
            pose = self.isam.calculateEstimatePose3(newest).matrix()  # this key alone: O(1) per update
            if marginal:
                self._cov = np.asarray(self.isam.marginalCovariance(newest))
        except IndexError:
            raise GraphError(f"iSAM2: variable {key_name(self.key(self.n - 1))} is in no factor (session "
                             f"'{self.letter}'): start() without a prior needs a map match first") from None
        except RuntimeError as exc:
            msg = str(exc)
            if "Indeterminate" in msg or "ndeterminant" in msg:
                found = re.search(r"Symbol: (\w+)", msg)
                name = found.group(1) if found else "?"
                raise GraphError(f"iSAM2: indeterminate linear system near variable {name} (session "
                                 f"'{self.letter}', {self.n} keyframes): that pose is under-constrained "
                                 "(no odometry, prior or match ties it down)") from None
            raise GraphError(f"iSAM2 update failed at keyframe {self.n - 1}: {msg.strip()}") from None
        finally:
            self._graph = gtsam.NonlinearFactorGraph()
            self._values = gtsam.Values()
            self._had_match = False
            self._pending_odometry = None
        self._pending_cov = np.zeros((6, 6))
        self._newest = pose
        self.diag.update_ms.append((time.perf_counter() - t0) * 1e3)
        return np.asarray(pose)

    def estimates(self) -> dict[int, np.ndarray]:
        """idx -> T_world_sensor of every keyframe of the driven session (after the last update)."""
        est = self.isam.calculateEstimate()
        out = {}
        for i in range(self.n):
            k = self.key(i)
            if est.exists(k):
                out[i] = est.atPose3(k).matrix()
            elif self._values.exists(k):  # added since the last update: the odometry's prediction
                out[i] = self._values.atPose3(k).matrix()
        return out
