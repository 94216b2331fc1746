"""The loops' frame source: reading and filtering ahead in a worker thread gives the same frames, in
order, as doing it inline, and a bad frame's error still reaches the caller with its name."""

import numpy as np
import pytest

from slam_movable import labels as sk
from slam_movable.config import default_config
from slam_movable.errors import DataError
from slam_movable.loops.frontend import StageClock
from slam_movable.loops.prefetch import FilteredFrames
from slam_movable.segmentation.filter import MovableFilter
from slam_movable.types import Frame


class ListDataset:
    """Frames built in memory; frame ``bad`` raises like a corrupt file."""

    def __init__(self, n: int, bad: int | None = None):
        rng = np.random.default_rng(3)
        self.frames = []
        for i in range(n):
            pts = np.column_stack([rng.uniform(-20, 20, (500, 3)), rng.uniform(0, 1, 500)])
            lab = np.where(rng.uniform(size=500) < 0.3, sk.CAR, sk.BUILDING).astype(np.uint32)
            self.frames.append(Frame(i, 0.1 * i, pts, labels=lab, source=f"scan_{i:03d}.bin"))
        self.bad = bad
        self.reads: list[int] = []

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> Frame:
        self.reads.append(i)
        if i == self.bad:
            raise DataError(f"scan_{i:03d}.bin: truncated file")
        return self.frames[i]

    def __iter__(self):
        return (self[i] for i in range(len(self)))


@pytest.mark.parametrize("prefetch", [1, 3])
def test_prefetch_gives_the_inline_frames_in_order(prefetch):
    filt = MovableFilter.from_config(default_config(), "oracle")
    ds = ListDataset(7)
    inline = [(f.index, len(s)) for f, s in FilteredFrames(ds, filt, StageClock(), False, "t", 0)]
    clock = StageClock()
    ahead = [(f.index, len(s)) for f, s in FilteredFrames(ds, filt, clock, False, "t", prefetch)]
    assert ahead == inline and [i for i, _ in ahead] == list(range(7))
    assert all(n < 500 for _, n in ahead)  # the oracle removed the cars
    assert clock.ms["filter"] > 0 and "filter_wait" in clock.ms


def test_prefetch_raises_the_bad_frame_and_stops_reading():
    filt = MovableFilter.from_config(default_config(), "none")
    ds = ListDataset(9, bad=4)
    seen = []
    with pytest.raises(DataError, match=r"scan_004\.bin"):
        for f, _ in FilteredFrames(ds, filt, StageClock(), False, "t", 2):
            seen.append(f.index)
    assert seen == [0, 1, 2, 3]
    assert max(ds.reads) <= 4 + 2  # nothing read far past the failure


def test_the_learned_filter_in_two_threads_keeps_what_it_keeps_inline(simulated):
    """Views of frame k+1 beside the fusion of frame k (MovableFilter.stages): the same kept points."""
    from slam_movable.io import open_dataset

    filt = MovableFilter.from_config(default_config(), "learned")
    assert filt.stages() is not None
    ds = open_dataset(simulated(["01", "03"], 30), sequence="01")
    inline = [s.points for _, s in FilteredFrames(ds, filt, StageClock(), False, "t", 0)]
    clock = StageClock()
    ahead = [s.points for _, s in FilteredFrames(ds, filt, clock, False, "t", 1)]
    assert len(ahead) == len(inline) == 30
    assert all(np.array_equal(a, b) for a, b in zip(ahead, inline, strict=True))
    assert any(len(a) < len(f) for a, f in zip(ahead, ds, strict=True))  # it removed points
    assert clock.ms["filter"] > 0 and clock.ms["filter_cpu"] > 0


def test_a_fusion_error_reaches_the_caller():
    class Broken(MovableFilter):
        def stages(self):
            def predict(frame):
                return frame.index

            def fuse(frame, pred):
                if pred == 3:
                    raise DataError(f"{frame.source}: fusion failed")
                return MovableFilter.from_config(default_config(), "none")(frame)
            return predict, fuse

    filt = Broken(default_config(), "none")
    seen = []
    with pytest.raises(DataError, match=r"scan_003\.bin: fusion failed"):
        for f, _ in FilteredFrames(ListDataset(8), filt, StageClock(), False, "t", 1):
            seen.append(f.index)
    assert seen == [0, 1, 2]


def test_a_loop_that_reads_ahead_runs_the_views_as_loop_parallel_views_says():
    """The loops that filter in a read-ahead thread take ``loop_parallel_views``; a filter called
    inline (the streaming API, ``prefetch_frames: 0``) keeps ``parallel_views``."""
    from slam_movable.loops.frontend import FrontEnd

    cfg = default_config().replace("segmentation", parallel_views=True, loop_parallel_views=False)
    assert not FrontEnd.build(cfg, "learned").movable_filter.predictor.parallel
    assert FrontEnd.build(cfg, "learned", reads_ahead=False).movable_filter.predictor.parallel
    inline = cfg.replace("segmentation", prefetch_frames=0)
    assert FrontEnd.build(inline, "learned").movable_filter.predictor.parallel
    both = cfg.replace("segmentation", loop_parallel_views=True)
    assert FrontEnd.build(both, "learned").movable_filter.predictor.parallel
