"""The filter's read-ahead: frames read and filtered by worker threads while the loop processes the
frame before, in order, errors raised in the loop for the frame they name."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator

from tqdm import tqdm

from slam_movable.io.base import Dataset
from slam_movable.loops.frontend import StageClock
from slam_movable.stages import FrameFilter
from slam_movable.types import Frame

_DONE = object()


def progress(dataset: Dataset, show: bool, what: str) -> tqdm:
    return tqdm(dataset, total=len(dataset), unit=" frames", desc=what, disable=not show, dynamic_ncols=True)


class FilteredFrames:
    """``for frame, static in FilteredFrames(...)``: every frame of ``dataset`` in order, ``static``
    being what the movable filter keeps.

    With ``prefetch > 0`` a worker thread reads and filters up to ``prefetch`` frames ahead (a
    bounded queue) while the caller processes the current one (the filter's inference and numpy kernels
    release the GIL), so on two cores the loop costs about max(filter, rest) per frame, not the sum.
    A learned filter (:meth:`MovableFilter.stages`) runs as two threads one frame apart: the views
    (projections, nets) of frame k+1 beside the fusion of frame k. ``clock`` then gets the filter's own
    time under "filter" (its stages' times added), the CPU time its threads spent on it under
    "filter_cpu" (the nets run in the calling thread, one inference thread each; with
    ``parallel_views`` the CPU of the views' worker thread is added) and the time the loop waited for
    it under "filter_wait". A reader or filter error is raised in the loop, for the frame it names;
    leaving the loop early stops the threads."""

    def __init__(self, dataset: Dataset, movable_filter: FrameFilter, clock: StageClock, show: bool,
                 what: str, prefetch: int = 0):
        self.dataset, self.filter, self.clock = dataset, movable_filter, clock
        self.show, self.what, self.prefetch = show, what, prefetch
        self._stop = threading.Event()
        self._results: queue.Queue = queue.Queue(maxsize=max(prefetch, 1))
        self._handoff: queue.Queue = queue.Queue(maxsize=1)  # views -> fusion (two-stage filter only)
        split = movable_filter.stages() if hasattr(movable_filter, "stages") else None
        self._split: tuple[Callable, Callable] | None = split

    def __iter__(self) -> Iterator[tuple[Frame, Frame]]:
        if self.prefetch <= 0:
            for frame in progress(self.dataset, self.show, self.what):
                with self.clock("filter"):
                    static = self.filter(frame).static
                yield frame, static
            return
        workers = [threading.Thread(target=self._produce, name="filter", daemon=True)]
        if self._split is not None:
            workers.append(threading.Thread(target=self._fuse, name="filter-fusion", daemon=True))
        bar = tqdm(total=len(self.dataset), unit=" frames", desc=self.what, disable=not self.show,
                   dynamic_ncols=True)
        for w in workers:
            w.start()
        try:
            while True:
                with self.clock("filter_wait"):
                    item = self._results.get()
                if item is _DONE:
                    return
                if isinstance(item, BaseException):
                    raise item
                frame, static, ms, cpu = item
                self.clock.ms["filter"] += ms
                self.clock.ms["filter_cpu"] += cpu
                bar.update(1)
                yield frame, static
        finally:
            self._stop.set()
            for w in workers:
                w.join()
            bar.close()

    def _put(self, q: queue.Queue, item: object) -> bool:
        while not self._stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self) -> None:
        """Read and filter (or run the first stage), in order."""
        split = self._split
        out, first = (self._results, lambda f: self.filter(f).static) if split is None else (self._handoff,
                                                                                           split[0])
        try:
            frames = iter(self.dataset)
            while not self._stop.is_set():
                t0, c0 = time.perf_counter(), time.thread_time()
                frame = next(frames, None)
                if frame is None:
                    break
                done = first(frame)
                # a prediction's views may have run partly in a worker thread of their own
                pool = getattr(done, "timings_ms", {}).get("pool_cpu", 0.0)
                item = (frame, done, (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3 + pool)
                if not self._put(out, item):
                    return
        except BaseException as exc:  # handed to the loop, raised there
            self._put(out, exc)
            return
        self._put(out, _DONE)

    def _fuse(self) -> None:
        """The second stage of a two-stage filter, in order."""
        assert self._split is not None
        second = self._split[1]
        while not self._stop.is_set():
            try:
                item = self._handoff.get(timeout=0.05)
            except queue.Empty:
                continue
            if item is _DONE or isinstance(item, BaseException):
                self._put(self._results, item)
                return
            frame, pred, ms, cpu = item
            try:
                t0, c0 = time.perf_counter(), time.thread_time()
                static = second(frame, pred).static
                item = (frame, static, ms + (time.perf_counter() - t0) * 1e3,
                        cpu + (time.thread_time() - c0) * 1e3)
            except BaseException as exc:
                self._put(self._results, exc)
                return
            if not self._put(self._results, item):
                return
