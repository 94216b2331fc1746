"""Data sets wrapped to misbehave in one controlled way, for the loops' tests."""

from __future__ import annotations

import numpy as np

from slam_movable.types import Frame


class EmptiedScan:
    """The sequence with scan ``index`` emptied (what a filter that removes everything would leave)."""

    def __init__(self, ds, index: int):
        self.ds, self.index = ds, index
        self.kind, self.path, self.origin = ds.kind, ds.path, ds.origin

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> Frame:
        f = self.ds[i]
        if i == self.index:
            f = f.select(np.zeros(len(f), dtype=bool))
        return f

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def info(self):
        return self.ds.info()
