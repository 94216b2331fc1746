"""The child processes of a run: the learned filter and the map registrations beside the loop."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from slam_movable.localization.localizer import MapLocalizer
from slam_movable.loops.frontend import FrontEnd
from slam_movable.viz.recorder import NO_RECORDER, Recorder

if TYPE_CHECKING:
    from slam_movable.child import Child


@contextmanager
def loop_processes(fe: FrontEnd, loc: MapLocalizer, frames: int | None,
                   recorder: Recorder = NO_RECORDER) -> Iterator[None]:
    """For the ``with`` block, the learned filter of ``fe`` and the map registrations of ``loc`` in
    child processes, per ``execution.processes`` (``auto``: runs of at least ``min_frames`` frames --
    ``frames`` None: a stream without a length, counted as long -- without a viewer), ready (built)
    before the block begins; they are stopped at the end and the in-process stages put back. The filter
    goes to a child only when it reads ahead (``segmentation.prefetch_frames`` > 0: the worker thread
    then waits on the child) and is a learned :class:`MovableFilter` built by ``from_config``."""
    from slam_movable.segmentation.filter import MovableFilter

    p = loc.cfg.execution.processes
    n = p.min_frames if frames is None else frames

    def wanted(setting: str) -> bool:  # the children's pipes are POSIX file descriptors
        auto = setting == "auto" and n >= p.min_frames and not recorder.enabled
        return (setting == "on" or auto) and os.name == "posix"

    inline_filter = fe.movable_filter
    children: list[Child] = []
    try:
        if (wanted(p.filter) and loc.cfg.segmentation.prefetch_frames > 0
                and isinstance(inline_filter, MovableFilter) and inline_filter.mode == "learned"
                and inline_filter.weights is not None):
            from slam_movable.segmentation.process import FilterProcess

            fe.movable_filter = FilterProcess.like(inline_filter)
            children.append(fe.movable_filter)
        if wanted(p.matching) and loc.reloc:
            from slam_movable.localization.worker import MatchWorker

            loc.relocalizer.registrar = MatchWorker(loc.cfg, loc.relocalizer.map)
            children.append(loc.relocalizer.registrar)
        for c in children:  # started side by side; their start-up ends before the loop's first frame
            c.wait_ready()
        yield
    finally:
        fe.movable_filter = inline_filter
        loc.relocalizer.registrar = loc.relocalizer
        for c in children:
            c.close()


def frame_count(dataset: object) -> int | None:
    """len(dataset), or None for a stream without a length."""
    try:
        return len(dataset)  # type: ignore[arg-type]
    except TypeError:
        return None
