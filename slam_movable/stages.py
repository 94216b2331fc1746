"""The per-frame stages of every loop, as Protocols: what :class:`slam_movable.loops.frontend.FrontEnd` holds.

A loop filters a frame (:class:`FrameFilter`), deskews it and registers its features
(:class:`FrameOdometry`, after a :class:`FeatureExtraction`), then asks :class:`KeyframeRule` whether the
motion since the last keyframe makes a new one. The classes that implement them are
``segmentation.filter.MovableFilter``, ``features.extractor.FeatureExtractor``,
``odometry.odometry.Odometry`` and ``odometry.keyframes.KeyframeSelector``; a wrapper (the Rerun
recorder's filter hook) or a test double only needs the members named here.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from slam_movable.types import FeatureSet, Frame, OdometryResult

#: the movable filter's modes (``--filter``): the learned nets (the paper's), the ground-truth labels
#: (a labelled upper bound, never a silent substitute for the nets) or none
FILTER_MODES = ("learned", "oracle", "none")


class FilteredFrame(Protocol):
    """What a movable filter returns for one frame (``segmentation.filter.FilterResult``)."""

    @property
    def static(self) -> Frame:
        """The kept points (every per-point array follows)."""
        ...

    @property
    def removed(self) -> np.ndarray:
        """(N,) bool mask over the input points: True where a point was removed."""
        ...


class FrameFilter(Protocol):
    """Removes the points of movable objects from a frame (``segmentation.filter.MovableFilter``)."""

    def __call__(self, frame: Frame, /) -> FilteredFrame: ...


class FeatureExtraction(Protocol):
    """Edge and surface features of a (deskewed) frame (``features.extractor.FeatureExtractor``)."""

    def __call__(self, frame: Frame, /) -> FeatureSet: ...


class FrameOdometry(Protocol):
    """Scan-to-map odometry (``odometry.odometry.Odometry``): ``pose`` is ``T_world_sensor`` after the
    last :meth:`register`."""

    pose: np.ndarray
    mode: str
    switch: dict | None
    rescued: list[int]

    def deskew(self, frame: Frame, /) -> Frame: ...

    def register(self, features: FeatureSet, /) -> OdometryResult: ...


class KeyframeRule(Protocol):
    """Composes the per-frame motion and says when a frame is a keyframe
    (``odometry.keyframes.KeyframeSelector``)."""

    def update(self, result: OdometryResult, /) -> OdometryResult | None: ...

    def update_pose(self, pose: np.ndarray, /) -> OdometryResult | None: ...
