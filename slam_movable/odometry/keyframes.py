"""Keyframe selection, the project's one rule: a new keyframe once the sensor moved
``mapping.keyframe_distance_m`` or turned ``mapping.keyframe_angle_rad`` since the last one
(``configs/mapping.yaml``). Every loop that selects keyframes uses :class:`KeyframeSelector`:
``build-map`` on our odometry (:meth:`KeyframeSelector.update`) or on DGPS
(:meth:`KeyframeSelector.update_pose`) and ``extend-map`` on the localization loop's odometry.
(Localization itself keeps every frame: the paper re-localizes each one.) The per-frame odometry
deltas and covariances in between are composed into one relative pose for the graph's between-factor,
the covariances transported with the adjoint (:func:`compose`).

Composition (right perturbations, gtsam Pose3 tangent order (rx, ry, rz, tx, ty, tz)):
``A Exp(a) . B Exp(b) = AB Exp(Ad_{B^-1} a + b)``, so ``Sigma_AB = Ad_{B^-1} Sigma_A Ad_{B^-1}^T +
Sigma_B`` (the frames' errors taken as independent).
"""

from __future__ import annotations

import numpy as np

from slam_movable.config import Config, default_config
from slam_movable.odometry.odometry import adjoint, rotation_angle
from slam_movable.types import OdometryResult, invert


def transport_covariance(cov: np.ndarray, delta: np.ndarray, step_cov: np.ndarray) -> np.ndarray:
    """Covariance of ``A . delta`` from ``cov`` of A and ``step_cov`` of the step ``delta`` (T_A_B):
    ``Ad_{delta^-1} cov Ad_{delta^-1}^T + step_cov`` (independent errors, right perturbations)."""
    Ad = adjoint(invert(delta))
    return Ad @ cov @ Ad.T + step_cov


def compose(a: OdometryResult, b: OdometryResult) -> OdometryResult:
    """The relative motion ``a`` then ``b`` as one result: deltas multiplied, covariances composed with
    the adjoint (:func:`transport_covariance`), converged when both were (weak directions dropped)."""
    return OdometryResult(a.delta @ b.delta, transport_covariance(a.covariance, b.delta, b.covariance),
                          np.zeros((0, 6)), bool(a.converged) and bool(b.converged))


class KeyframeSelector:
    """Feed every frame's :class:`OdometryResult` to :meth:`update`; it returns the composed
    ``T_prevkey_currkey`` result when this frame is a keyframe, else None. The first frame is
    always a keyframe (its result is returned as given: identity delta). A loop with absolute poses
    (DGPS) feeds them to :meth:`update_pose` instead."""

    def __init__(self, cfg: Config | None = None):
        cfg = cfg or default_config()
        self.distance_m = cfg.mapping.keyframe_distance_m
        self.angle_rad = cfg.mapping.keyframe_angle_rad
        self._key_pose: np.ndarray | None = None
        self.reset()

    def is_keyframe(self, delta: np.ndarray) -> bool:
        """The rule: ``delta`` (T_lastkey_frame) moved ``keyframe_distance_m`` or turned
        ``keyframe_angle_rad``."""
        return bool(np.linalg.norm(delta[:3, 3]) >= self.distance_m
                    or rotation_angle(delta) >= self.angle_rad)

    def update_pose(self, pose: np.ndarray) -> OdometryResult | None:
        """The rule on absolute poses (T_world_sensor, e.g. DGPS): the relative pose from the last
        keyframe (zero covariance) when this pose is a keyframe, else None; the first pose is one."""
        pose = np.asarray(pose, dtype=np.float64)
        if self._key_pose is None:
            self._key_pose = pose.copy()
            return OdometryResult(np.eye(4), np.zeros((6, 6)))
        d = invert(self._key_pose) @ pose
        if not self.is_keyframe(d):
            return None
        self._key_pose = pose.copy()
        return OdometryResult(d, np.zeros((6, 6)))

    def reset(self) -> None:
        """Forget everything: the next frame is a keyframe again."""
        self._delta = np.eye(4)
        self._cov = np.zeros((6, 6))
        self._degenerate = np.zeros((0, 6))
        self._converged = True
        self._started = False
        self._key_pose = None
        self.frames_since_keyframe = 0

    @property
    def pending(self) -> OdometryResult:
        """The motion composed since the last keyframe (not yet emitted)."""
        return OdometryResult(self._delta.copy(), self._cov.copy(), self._degenerate.copy(), self._converged)

    def update(self, result: OdometryResult) -> OdometryResult | None:
        """Add one frame's relative motion; the composed result since the last keyframe when this
        frame becomes a keyframe, else None."""
        if not self._started:
            self._started = True
            return result
        Ad = adjoint(invert(result.delta))
        self._cov = transport_covariance(self._cov, result.delta, result.covariance)
        if len(self._degenerate):
            moved = self._degenerate @ Ad.T  # earlier weak directions, seen in the new tangent
            self._degenerate = moved / np.linalg.norm(moved, axis=1, keepdims=True)
        if len(result.degenerate_directions):
            self._degenerate = _orthonormal_rows(np.vstack([self._degenerate, result.degenerate_directions]))
        self._delta = self._delta @ result.delta
        self._converged &= bool(result.converged)
        self.frames_since_keyframe += 1
        if not self.is_keyframe(self._delta):
            return None
        out = self.pending
        out.covariance = 0.5 * (out.covariance + out.covariance.T)
        self._delta = np.eye(4)
        self._cov = np.zeros((6, 6))
        self._degenerate = np.zeros((0, 6))
        self._converged = True
        self.frames_since_keyframe = 0
        return out


def _orthonormal_rows(v: np.ndarray) -> np.ndarray:
    """An orthonormal basis (rows) of the span of the rows of ``v``."""
    if len(v) == 0:
        return v
    _, s, vt = np.linalg.svd(v, full_matrices=False)
    return vt[s > 1e-6 * max(s[0], 1e-12)]
