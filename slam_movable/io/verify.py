"""``slam-movable info --verify N``: read N evenly spaced frames in full through the dataset's reader,
and report every one that fails (its error names the file and the frame), and every one whose reader
dropped points farther than ``sensor.max_point_range_m`` from the sensor.

The checks of poses, calibration and GPS fixes run when the reader opens the dataset (a DataError
naming the file and the line), so ``info`` reports them with or without ``--verify``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from slam_movable.errors import DataError
from slam_movable.io.base import Dataset
from slam_movable.io.common import far_note


@dataclass
class Verified:
    """What :func:`verify_frames` found: points per good frame read, one line per frame that cannot be
    read (or holds no usable point), one line per frame that had points beyond the configured range."""

    counts: list[int] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    far: list[str] = field(default_factory=list)


def sample_indices(n_frames: int, n: int) -> list[int]:
    """``n`` evenly spaced frame indices of ``n_frames`` (every frame when ``n >= n_frames``)."""
    if n_frames <= 0 or n <= 0:
        return []
    return [int(i) for i in np.unique(np.linspace(0, n_frames - 1, min(n, n_frames)).round().astype(int))]


def verify_frames(ds: Dataset, n: int) -> Verified:
    """Read ``n`` evenly spaced frames of ``ds`` in full and say what is wrong with them."""
    out = Verified()
    for i in sample_indices(len(ds), n):
        try:
            frame = ds[i]
        except DataError as exc:
            out.problems.append(str(exc))
            continue
        out.counts.append(len(frame.points))
        note = far_note(frame.source) if frame.source else None
        if note is not None:
            out.far.append(note)
        if len(frame.points) == 0:
            where = frame.source or str(ds.path)
            where = where if f"frame {i}" in where else f"{where} (frame {i})"
            out.problems.append(f"{where}: no usable point (every point NaN/inf or farther than "
                                f"sensor.max_point_range_m)")
    return out
