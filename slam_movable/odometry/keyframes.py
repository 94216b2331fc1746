"""Keyframe selection: a new keyframe once the sensor moved ``min_translation_m`` or turned
``min_rotation_rad`` since the last one; the per-frame odometry deltas and covariances in between
are composed into one relative pose for the graph's between-factor.

Composition (right perturbations, gtsam Pose3 tangent order (rx, ry, rz, tx, ty, tz)):
``A Exp(a) . B Exp(b) = AB Exp(Ad_{B^-1} a + b)``, so ``Sigma_AB = Ad_{B^-1} Sigma_A Ad_{B^-1}^T +
Sigma_B`` (the frames' errors taken as independent).
"""

from __future__ import annotations

import numpy as np

from slam_movable.config import Config, default_config
from slam_movable.odometry.odometry import adjoint, rotation_angle
from slam_movable.types import OdometryResult, invert


class KeyframeSelector:
    """Feed every frame's :class:`OdometryResult` to :meth:`update`; it returns the composed
    ``T_prevkey_currkey`` result when this frame is a keyframe, else None. The first frame is
    always a keyframe (its result is returned as given: identity delta)."""

    def __init__(self, cfg: Config | None = None):
        cfg = cfg or default_config()
        self.cfg = cfg.odometry.keyframes
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next frame is a keyframe again."""
        self._delta = np.eye(4)
        self._cov = np.zeros((6, 6))
        self._degenerate = np.zeros((0, 6))
        self._converged = True
        self._started = False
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
        A = invert(result.delta)
        Ad = adjoint(A)
        self._cov = Ad @ self._cov @ Ad.T + result.covariance
        if len(self._degenerate):
            moved = self._degenerate @ Ad.T  # earlier weak directions, seen in the new tangent
            self._degenerate = moved / np.linalg.norm(moved, axis=1, keepdims=True)
        if len(result.degenerate_directions):
            self._degenerate = _orthonormal_rows(np.vstack([self._degenerate, result.degenerate_directions]))
        self._delta = self._delta @ result.delta
        self._converged &= bool(result.converged)
        self.frames_since_keyframe += 1
        far = np.linalg.norm(self._delta[:3, 3]) >= self.cfg.min_translation_m
        if not far and rotation_angle(self._delta) < self.cfg.min_rotation_rad:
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
