"""Feature odometry (scan-to-scan refined against a local map) and keyframe selection.

``Odometry(cfg)``: ``deskew(frame)``, ``register(features) -> OdometryResult``, ``.pose``;
``KeyframeSelector(cfg).update(result) -> OdometryResult | None``. Settings in ``configs/odometry.yaml``.
"""

from slam_movable.odometry.keyframes import KeyframeSelector
from slam_movable.odometry.odometry import Odometry

__all__ = ["KeyframeSelector", "Odometry"]
