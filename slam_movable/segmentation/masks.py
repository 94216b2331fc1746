"""Ground-truth movable masks: from per-point SemanticKITTI labels, or from 3D boxes of movable
classes (so KITTI tracking / raw data with only boxes trains and evaluates the same way), and the
per-view training targets made from them."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.segmentation.projection import Projection
from slam_movable.types import Box3D, Frame


def mask_from_labels(labels: np.ndarray) -> np.ndarray:
    """Bool (N,): which points carry a movable SemanticKITTI class (instance bits ignored)."""
    return sk.is_movable(labels)


def mask_from_boxes(xyz: np.ndarray, boxes: Iterable[Box3D], margin_m: float = 0.0) -> np.ndarray:
    """Bool (N,): points (N, 3), sensor frame, metres, inside any box of a movable class grown by
    ``margin_m``. One vectorised test per box (boxes are few, points many)."""
    xyz = np.asarray(xyz)
    mask = np.zeros(len(xyz), dtype=bool)
    for box in boxes:
        if box.movable:
            mask |= box.contains(xyz, margin=margin_m)
    return mask


def ground_truth(frame: Frame, prefer: str = "labels") -> np.ndarray:
    """Movable mask of a frame: from its labels (``prefer="labels"``, default) or its boxes
    (``prefer="boxes"``), falling back to the other; :class:`DataError` naming the frame when it has
    neither."""
    order = ("labels", "boxes") if prefer == "labels" else ("boxes", "labels")
    for what in order:
        if what == "labels" and frame.labels is not None:
            return mask_from_labels(frame.labels)
        if what == "boxes" and frame.boxes is not None:
            return mask_from_boxes(frame.xyz, frame.boxes)
    raise DataError(f"{frame.source or 'frame'} #{frame.index}: no per-point labels and no 3D boxes, so no "
                    f"ground-truth movable mask")


def scored(frame: Frame) -> np.ndarray:
    """Bool (N,): the points that count in scores and targets (``Frame.ignore`` left out, e.g. points in
    KITTI DontCare / Misc boxes)."""
    if frame.ignore is None:
        return np.ones(len(frame), dtype=bool)
    return ~np.asarray(frame.ignore, dtype=bool)


def view_target(projection: Projection, point_mask: np.ndarray, scored_mask: np.ndarray | None = None
                ) -> np.ndarray:
    """Per-pixel target (H, W) int64 for a view: 1 movable, 0 static, -1 empty (ignored by the loss);
    with ``scored_mask``, pixels that hold only unscored points are -1 too."""
    target = projection.scatter_labels(point_mask)
    if scored_mask is not None and not scored_mask.all():
        h, w = target.shape
        any_scored = np.zeros(h * w, dtype=bool)
        ok = (projection.index >= 0) & scored_mask
        any_scored[projection.index[ok]] = True
        target.reshape(-1)[~any_scored] = -1
    return target
