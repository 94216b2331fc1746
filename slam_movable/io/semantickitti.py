"""SemanticKITTI ``.label`` files: one uint32 per point, low 16 bits the class, high 16 the instance.

Class ids and the *movable* classes are in :mod:`slam_movable.labels` (car, bicycle, bus, motorcycle,
on-rails, truck, other-vehicle, person, bicyclist, motorcyclist and every ``moving-*`` variant).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.io.common import read_array


def read_label(path: Path | str, n_points: int | None = None) -> np.ndarray:
    """(N,) uint32 labels of one scan; with ``n_points`` a count mismatch is a DataError naming the file."""
    labels = read_array(Path(path), np.uint32, "label", allow_empty=n_points == 0)
    if n_points is not None and len(labels) != n_points:
        raise DataError(f"{path}: {len(labels)} labels for a scan of {n_points} points")
    return labels


def write_label(path: Path | str, labels: np.ndarray) -> None:
    """Write (N,) SemanticKITTI labels as little-endian uint32 (the folder is created)."""
    arr = np.asarray(labels)
    if arr.ndim != 1:
        raise DataError(f"{path}: labels must be one value per point, got shape {arr.shape}")
    if arr.size and (arr.min() < 0 or arr.max() > np.iinfo(np.uint32).max):
        raise DataError(f"{path}: label values out of the uint32 range")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arr.astype("<u4").tofile(path)


def movable_mask(labels: np.ndarray) -> np.ndarray:
    """Which points carry a movable class (static or moving variant)."""
    return sk.is_movable(labels)


def unlabelled_mask(labels: np.ndarray) -> np.ndarray:
    """Which points carry no class: SemanticKITTI's "unlabeled" (0) and "outlier" (1), which its own
    benchmark leaves out of every score."""
    cls = sk.semantic(labels)
    return (cls == sk.UNLABELED) | (cls == sk.OUTLIER)


def class_histogram(labels: np.ndarray) -> dict[str, int]:
    """Point count per class name (unknown ids as their number), largest first."""
    ids, counts = np.unique(sk.semantic(labels), return_counts=True)
    hist = {sk.NAMES.get(int(i), str(int(i))): int(c) for i, c in zip(ids, counts, strict=True)}
    return dict(sorted(hist.items(), key=lambda kv: -kv[1]))
