"""``slam-movable info --verify N``: read N evenly spaced frames in full through the dataset's reader,
and report every one that fails (its error names the file and the frame)."""

from __future__ import annotations

import numpy as np

from slam_movable.errors import DataError
from slam_movable.io.base import Dataset


def sample_indices(n_frames: int, n: int) -> list[int]:
    """``n`` evenly spaced frame indices of ``n_frames`` (every frame when ``n >= n_frames``)."""
    if n_frames <= 0 or n <= 0:
        return []
    return [int(i) for i in np.unique(np.linspace(0, n_frames - 1, min(n, n_frames)).round().astype(int))]


def verify_frames(ds: Dataset, n: int) -> tuple[list[int], list[str]]:
    """(points per good frame read, one problem line per frame that cannot be read)."""
    counts, problems = [], []
    for i in sample_indices(len(ds), n):
        try:
            frame = ds[i]
        except DataError as exc:
            problems.append(str(exc))
            continue
        counts.append(len(frame.points))
        if len(frame.points) == 0:
            problems.append(f"{frame.source or ds.path} (frame {i}): no finite point")
    return counts, problems
