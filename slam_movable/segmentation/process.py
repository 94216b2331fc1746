"""The learned movable filter in a process of its own (:mod:`slam_movable.child`).

In a thread beside the loop's main thread the filter waits for Python's GIL after each of its numpy
and inference calls, and the main thread waits for it in turn: on this project's 2-core machine the
filter took 104 ms a frame beside a busy thread instead of 54 ms alone (docs/frontend.md "Processes").
:class:`FilterProcess` is called like a :class:`~slam_movable.segmentation.filter.MovableFilter`
(``filt(frame) -> FilterResult``): it sends the frame's points and rings to a child holding the same
filter (the same weights and config), gets back the removed mask, the stage timings and which pair of
nets ran, and gathers the kept points here, as the filter does, so ``static`` is the same bit for bit.
``p_fv`` / ``p_bev`` / ``score`` are not sent back (None).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.child import Child, serve
from slam_movable.segmentation.filter import Calibration, FilterResult, MovableFilter, keep_points
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import Config


class FilterProcess(Child):
    """A child running ``MovableFilter.from_config(cfg, mode, weights=weights,
    geometry_weights=geometry_weights, calibration=calibration)`` (``calibration`` is sent to the child:
    a picklable callable, such as a ``functools.partial`` of a module-level function)."""

    def __init__(self, cfg: Config, mode: str, weights: tuple[Path, Path] | None = None,
                 geometry_weights: tuple[Path, Path] | None = None, calibration: Calibration | None = None):
        super().__init__("slam_movable.segmentation.process", "movable-filter", cfg, mode, weights,
                         geometry_weights, calibration)
        self.mode = mode

    @classmethod
    def like(cls, filt: MovableFilter) -> FilterProcess:
        """A child holding the same filter as ``filt`` (a learned filter built by ``from_config``), its
        geometry-only pair included."""
        return cls(filt.cfg, filt.mode, filt.weights, filt.geometry_weights, filt.calibration)

    def __call__(self, frame: Frame) -> FilterResult:
        t0 = time.perf_counter()
        light = Frame(frame.index, frame.stamp, frame.points, rings=frame.rings, source=frame.source)
        removed, timings, geometry = self.call("removed", light).result()
        t1 = time.perf_counter()
        static = keep_points(frame, np.flatnonzero(~removed))
        timings["removal"] = (time.perf_counter() - t1) * 1e3
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return FilterResult(static, removed, self.mode, timings, geometry=geometry)


class _Served:
    """The child's side: the filter, answering with the removed mask and the timings only."""

    def __init__(self, cfg: Config, mode: str, weights: tuple[Path, Path] | None,
                 geometry_weights: tuple[Path, Path] | None, calibration: Calibration | None):
        self.filt = MovableFilter.from_config(cfg, mode, weights=weights, geometry_weights=geometry_weights,
                                              calibration=calibration)

    def removed(self, frame: Frame) -> tuple[np.ndarray, dict[str, float], bool]:
        res = self.filt(frame)
        return res.removed, res.timings_ms, res.geometry


if __name__ == "__main__":
    serve(_Served)
