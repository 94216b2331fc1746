"""Localizing in a map (paper Sec. III-B): the per-frame loop -- filter, features, odometry, GPS, map
match, graph update -- as :class:`LocalizationRun`, one frame at a time (``feed``, ``step``) or over a
data set (:func:`localize`). The run keeps every frame's record and match attempt; the rows and files
made of them are built in :mod:`slam_movable.eval`."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.config import Config
from slam_movable.geodesy import LocalENU
from slam_movable.io.base import Dataset
from slam_movable.localization.integrity import IntegrityEvent
from slam_movable.localization.localizer import MapLocalizer, State, Transition
from slam_movable.localization.relocalize import Match
from slam_movable.loops.frontend import FrontEnd, StageClock, gps_enu, match_source, warn_empty
from slam_movable.loops.prefetch import FilteredFrames
from slam_movable.loops.processes import frame_count, loop_processes
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.odometry.odometry import path_report
from slam_movable.types import FeatureSet, Frame, OdometryResult, Trajectory
from slam_movable.viz.recorder import NO_RECORDER, Recorder

if TYPE_CHECKING:
    from slam_movable.localization.worker import PendingMatch


#: a GPS fix in the world frame: (ENU position m (3,), covariance m^2 (3, 3))
GpsEnu = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class FrameRecord:
    """Per frame: the online pose, and how to rebuild the final one (keyframe index + offset)."""

    index: int
    stamp: float
    online: np.ndarray
    key: int  # graph index of the frame's (last) keyframe, -1 before the graph exists
    offset: np.ndarray  # T_key_frame
    gt: np.ndarray | None
    accepted: bool = False
    skipped: bool = False
    #: the pose comes from the map (TRACKING or LOST); False before the initial pose (GPS dead
    #: reckoning, or no pose at all: NaN) and while SUSPENDED
    localized: bool = False
    #: map-localized, but no map match accepted for ``localization.reloc.lost_after`` keyframes or more
    #: (the state LOST): the pose is odometry from the last match on, a recovery is being tried
    lost: bool = False
    state: str = State.INITIALIZING.value


@dataclass(frozen=True)
class Attempt:
    """One entry of the run's match log, in order: a map-match attempt (``match``, and whether the
    graph took it) or an integrity event (``event``), at frame ``frame``."""

    frame: int
    match: Match | None = None
    accepted: bool = False
    event: IntegrityEvent | None = None


@dataclass(frozen=True)
class LocalizedFrame:
    """One processed frame of the localization loop, for callers that keep more than the records."""

    frame: Frame
    static: Frame
    features: FeatureSet
    step: OdometryResult
    gps: tuple[np.ndarray, np.ndarray] | None
    match: Match | None  # as the graph took it (its z from the map's height)
    accepted: bool
    record: FrameRecord
    position: int  # of ``record`` in the run's records


@dataclass
class LocalizationResult:
    online: Trajectory
    final: Trajectory
    groundtruth: Trajectory | None
    records: list[FrameRecord]
    attempts: list[Attempt]  # relocalization.csv: :func:`slam_movable.eval.rows.match_rows`
    stage_ms: dict[str, float]
    update_ms: list[float]
    diagnostics: dict
    seconds: float  # the whole call: building the front-end and the children, the loop, stopping them
    #: the per-frame loop alone, from the first frame read to the last frame finished (``seconds`` less
    #: the start-up -- the nets' compilation, the child processes -- and their shutdown)
    loop_seconds: float
    overlap: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _Pending:
    """A frame between its odometry and its map match."""

    frame: Frame
    static: Frame
    features: FeatureSet
    step: OdometryResult
    fix: tuple[np.ndarray, np.ndarray] | None
    T_odo: np.ndarray
    source: np.ndarray
    early: PendingMatch | None


class LocalizationRun:
    """One localization run in ``prior_map``: :meth:`feed` it each frame with what the movable filter
    kept (or :meth:`step` a raw frame), then :meth:`finish`.

    With a match worker (:meth:`MapLocalizer.prefetch_match`, see :func:`loop_processes`), frame k's map
    registration runs in the worker process while frame k+1's features and odometry are computed here;
    frame k is finished (match, graph update, record) before frame k+1 touches the localizer, so the
    graph sees the same calls in the same order as without the worker: :meth:`feed` then returns the
    frames it finished (none, one or two), :meth:`flush` the last one."""

    def __init__(self, cfg: Config, prior_map: PriorMap, front_end: FrontEnd, origin: LocalENU | None,
                 reloc: bool = True, use_gps: bool = True, loc: MapLocalizer | None = None):
        self.cfg, self.prior_map, self.fe, self.origin = cfg, prior_map, front_end, origin
        self.loc = loc or MapLocalizer(cfg, prior_map, reloc=reloc, use_gps=use_gps)
        self.clock = StageClock()
        self.records: list[FrameRecord] = []
        self.attempts: list[Attempt] = []
        self.transitions: list[Transition] = []
        self.state_frames: Counter[str] = Counter()
        self._pending: _Pending | None = None
        self.t0 = time.perf_counter()
        self._loop: list[float] = []  # [start, end] of the per-frame loop

    # ------------------------------------------------------------------ frames in
    def run(self, frames: Iterable[tuple[Frame, Frame]]) -> Iterator[LocalizedFrame]:
        """Every ``(frame, static)`` of ``frames`` fed in order; yields each finished frame."""
        self._loop = [time.perf_counter()]
        for frame, static in frames:
            yield from self.feed(frame, static)
        yield from self.flush()
        self._loop.append(time.perf_counter())

    def step(self, frame: Frame, enu: GpsEnu | None = None) -> LocalizedFrame | None:
        """One raw frame, filtered here and finished at once (no read-ahead, no worker); None when the
        filter left nothing of it (its record then repeats the previous pose, flagged skipped).
        ``enu``: as for :meth:`feed`."""
        with self.clock("filter"):
            static = self.fe.movable_filter(frame).static
        done = self.feed(frame, static, enu) + self.flush()
        return done[-1] if done and done[-1].frame is frame else None

    def feed(self, frame: Frame, static: Frame, enu: GpsEnu | None = None) -> list[LocalizedFrame]:
        """Features, odometry, GPS and the map match of one filtered frame; returns the frames finished.
        ``enu``: the frame's GPS fix already in the world frame (position m, 3x3 covariance m^2), used
        instead of its geodetic ``frame.gps``."""
        out: list[LocalizedFrame] = []
        fe, loc, clock = self.fe, self.loc, self.clock
        if len(static) == 0:
            out += self.flush()
            warn_empty(frame)
            self.records.append(self._skipped(frame))
            return out
        with clock("features"):
            features = fe.extractor(fe.odometry.deskew(static))
        with clock("odometry"):
            step = fe.odometry.register(features)
        T_odo = fe.odometry.pose.copy()
        out += self.flush()  # the previous frame's match ran in the worker meanwhile
        fix = (enu if enu is not None else gps_enu(frame, self.origin)) if loc.use_gps else None
        with clock("graph"):
            loc.add_odometry(step, T_odo)
            loc.add_gps(frame.stamp, fix, T_odo)
        source = match_source(features, self.cfg)
        early = loc.prefetch_match(source)
        self._pending = _Pending(frame, static, features, step, fix, T_odo, source, early)
        if self._pending.early is None:  # nothing runs in the worker: finish the frame now
            out += self.flush()
        return out

    def flush(self) -> list[LocalizedFrame]:
        """The frame waiting for its match worker, finished (empty when none waits)."""
        p, self._pending = self._pending, None
        return [] if p is None else [self._finish(p)]

    def _finish(self, p: _Pending) -> LocalizedFrame:
        """Map match, graph update and the frame's record (the second half of one loop step)."""
        loc, clock, frame, features = self.loc, self.clock, p.frame, p.features
        with clock("matching"):
            match = loc.match(p.source, frame.stamp, p.early)
        with clock("graph"):
            accepted, match = loc.add_map_match(match, features.surfaces[features.ground])
            loc.update()
        online, key, offset = loc.pose(p.T_odo)
        rec = FrameRecord(frame.index, frame.stamp, online, key, offset, frame.gt_pose, accepted,
                          localized=loc.map_localized, lost=loc.state is State.LOST, state=loc.state.value)
        self.records.append(rec)
        self.state_frames[rec.state] += 1
        if match is not None:
            self.attempts.append(Attempt(frame.index, match, accepted))
        events, moves = loc.take_events()
        for ev in events:
            ev.frame = frame.index
            if ev.kind != "ambiguous":  # an ambiguous attempt is its own match row already
                self.attempts.append(Attempt(frame.index, event=ev))
        self.transitions += [replace(t, frame=frame.index) for t in moves]
        return LocalizedFrame(frame, p.static, features, p.step, p.fix, match, accepted, rec,
                              len(self.records) - 1)

    def _skipped(self, frame: Frame) -> FrameRecord:
        """An emptied scan: the frame keeps the previous frame's pose (no odometry to move it)."""
        self.state_frames[self.loc.state.value] += 1
        if self.records:
            p = self.records[-1]
            return replace(p, index=frame.index, stamp=frame.stamp, online=p.online.copy(),
                           offset=p.offset.copy(), gt=frame.gt_pose, accepted=False, skipped=True)
        dead = self.loc.dead
        pose = dead.pose(np.eye(4)) if dead.has_fix else np.full((4, 4), np.nan)
        return FrameRecord(frame.index, frame.stamp, pose, -1, np.eye(4), frame.gt_pose, False, True)

    # ------------------------------------------------------------------ results
    def finish(self) -> LocalizationResult:
        """The run's trajectories (online, and final: the graph's smoothed keyframes), records, match
        log, timings and reports."""
        self.flush()
        loc, records = self.loc, self.records
        now = time.perf_counter()
        loop = self._loop[1] - self._loop[0] if len(self._loop) == 2 else now - self.t0
        stamps = np.array([r.stamp for r in records])
        online = Trajectory.from_list(stamps, [r.online for r in records])
        est = loc.graph.estimates() if loc.has_graph else {}
        final = Trajectory.from_list(stamps, [est[r.key] @ r.offset if r.key in est else r.online
                                              for r in records])
        gt = None
        if records and all(r.gt is not None for r in records):
            gt = Trajectory.from_list(stamps, [r.gt for r in records if r.gt is not None])
        overlap = None
        if gt is not None:
            overlap = self.prior_map.distance_to_map(gt.positions[:, :2]) <= self.cfg.localization.overlap_m
        extra = {"integrity": loc.integrity_report(), "graph": run_graph(loc, self.prior_map),
                 "height_priors": dict(loc.height_sources),
                 "odometry_paths": path_report(self.fe.odometry),
                 "states": {"final": loc.state.value, "frames": dict(self.state_frames),
                            "transitions": [t.to_dict() for t in self.transitions]}}
        return LocalizationResult(online, final, gt, records, list(self.attempts), dict(self.clock.ms),
                                  list(loc.graph.diag.update_ms), loc.graph.diag.to_dict(), now - self.t0,
                                  loop, overlap, extra)


def run_graph(loc: MapLocalizer, prior_map: PriorMap) -> tuple | None:
    """(factor graph, values, key letter -> session name) of the run's iSAM2 graph, for diagnostics."""
    if not loc.has_graph:
        return None
    names = {s.letter: s.name for s in prior_map.sessions}
    names[loc.graph.letter] = "this run"
    return loc.graph.isam.getFactorsUnsafe(), loc.graph.isam.calculateEstimate(), names


def localize(dataset: Dataset, prior_map: PriorMap, cfg: Config, filter_mode: str,
             show_progress: bool = True, reloc: bool = True, use_gps: bool = True,
             recorder: Recorder = NO_RECORDER) -> LocalizationResult:
    """Localize ``dataset`` in ``prior_map``; the loop of the paper's Sec. III-B. ``reloc=False``: no
    continuous re-localization after the initial pose (odometry only, the paper's LeGO-LOAM baseline);
    ``use_gps=False``: every GPS fix ignored (the initial pose from place recognition). ``recorder``
    (slam_movable.viz): records every frame (default: nothing)."""
    run = LocalizationRun(cfg, prior_map, FrontEnd.build(cfg, filter_mode), dataset.origin, reloc=reloc,
                          use_gps=use_gps)
    return drive(run, dataset, recorder, show_progress, "localize")


def drive(run: LocalizationRun, dataset: Dataset, recorder: Recorder, show_progress: bool, label: str,
          on_frame: Callable[[LocalizedFrame], None] | None = None) -> LocalizationResult:
    """``run`` over every frame of ``dataset``: the filter reading ahead (:class:`FilteredFrames`), the
    child processes of :func:`loop_processes`, ``recorder`` and ``on_frame`` called for each finished
    frame; returns :meth:`LocalizationRun.finish` (after the children stopped)."""
    recorder.attach(run.fe, run.prior_map, dataset)
    with loop_processes(run.fe, run.loc, frame_count(dataset), recorder):
        frames = FilteredFrames(dataset, run.fe.movable_filter, run.clock, show_progress, label,
                                run.cfg.segmentation.prefetch_frames)
        for lf in run.run(frames):
            recorder.localized(lf, lf.record, run.loc, run.clock)
            if on_frame is not None:
                on_frame(lf)
    res = run.finish()
    recorder.finished(res)
    return res
