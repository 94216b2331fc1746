"""The loops of the paper: building a map (Sec. III-B "Ground Truth Map Building"), localizing in it
(initial pose + continuous re-localization) and adding one more day to a map (Sec. IV-C,
:func:`extend_session`, the localization loop with the map's sessions free in its graph), each reading
stage by stage.

Frames: ``T_odo`` is the odometry's accumulated pose (its own frame, first scan = identity); every
other pose is T_world_sensor in the map's ENU world frame (metres). Per-stage times are milliseconds.
"""

from __future__ import annotations

import hashlib
import logging
import os
import queue
import threading
import time
from collections import Counter, defaultdict, deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from slam_movable.config import Config
from slam_movable.errors import ConfigError, DataError, MapStoreError
from slam_movable.graph.backend import GraphBackend
from slam_movable.io.base import Dataset
from slam_movable.localization.hypotheses import GpsWindow, distinct
from slam_movable.localization.integrity import IntegrityEvent, IntegrityMonitor
from slam_movable.localization.relocalize import GpsDeadReckoning, Match, Relocalizer
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import (
    LETTERS,
    KeyframeGps,
    MapMatchRecord,
    MapStore,
    OdometryRecord,
    PriorRecord,
)
from slam_movable.odometry.keyframes import compose
from slam_movable.registration.icp import voxel_downsample
from slam_movable.stages import FeatureExtraction, FrameFilter, FrameOdometry, KeyframeRule
from slam_movable.types import (
    FeatureSet,
    Frame,
    OdometryResult,
    Trajectory,
    invert,
    transform_points,
)
from slam_movable.viz.recorder import NO_RECORDER, Recorder

if TYPE_CHECKING:
    from slam_movable.child import Child
    from slam_movable.localization.correlative import CorrelativeMatcher
    from slam_movable.localization.placerec import PlaceRecognizer
    from slam_movable.localization.worker import PendingMatch

log = logging.getLogger("slam_movable.pipeline")
STAGES = ("filter", "features", "odometry", "matching", "graph")
#: columns of relocalization.csv (one row per match attempt and per integrity event)
MATCH_COLUMNS = ["frame", "accepted", "fitness", "map_keyframe", "kind", "fitness_ok", "overlap", "icp_ms",
                 "reason", "gps_chi2", "rival_fitness", "hypotheses"]


class StageClock:
    """Milliseconds spent per stage, summed over the run: ``with clock("filter"): ...``."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.ms[stage] += (time.perf_counter() - t0) * 1e3


@dataclass
class FrontEnd:
    """The per-frame stages built from the config: filter, feature extractor, odometry, keyframes."""

    movable_filter: FrameFilter
    extractor: FeatureExtraction
    odometry: FrameOdometry
    keyframes: KeyframeRule

    @classmethod
    def build(cls, cfg: Config, filter_mode: str) -> FrontEnd:
        from slam_movable.features.extractor import FeatureExtractor
        from slam_movable.odometry.keyframes import KeyframeSelector
        from slam_movable.odometry.odometry import Odometry
        from slam_movable.segmentation.filter import MovableFilter

        return cls(MovableFilter.from_config(cfg, filter_mode), FeatureExtractor(cfg), Odometry(cfg),
                   KeyframeSelector(cfg))


def gps_enu(frame: Frame, dataset: Dataset) -> tuple[np.ndarray, np.ndarray] | None:
    """The frame's GPS fix as (ENU position m, 3x3 covariance m^2) in the dataset's world frame."""
    fix = frame.gps
    if fix is None or dataset.origin is None or not fix.valid:
        return None
    return np.asarray(dataset.origin.to_enu(fix.lat, fix.lon, fix.alt), dtype=np.float64), fix.covariance


def map_clouds(features: FeatureSet, static: Frame, cfg: Config) -> dict[str, np.ndarray]:
    """What a map keyframe keeps (sensor frame): edges, surfaces (ground dropped when the paper says
    so), and optionally a voxelled copy of the filtered scan."""
    surfaces = features.surfaces_no_ground if cfg.paper.mapping.drop_ground_features else features.surfaces
    v = cfg.mapping.feature_voxel_m
    out = {"edge": voxel_downsample(features.edges, v), "surface": voxel_downsample(surfaces, v)}
    if cfg.mapping.store_static:
        out["static"] = voxel_downsample(static.xyz, cfg.mapping.static_voxel_m)
    return out


def map_descriptors(clouds: dict[str, np.ndarray], cfg: Config) -> dict[str, np.ndarray]:
    """Place-recognition descriptors a map keyframe stores (Scan Context of its feature clouds)."""
    from slam_movable.localization.placerec import keyframe_descriptors

    return keyframe_descriptors(clouds, cfg.localization.placerec, cfg.sensor.mount_height_m)


def config_hash(cfg: Config) -> str:
    return hashlib.sha256(cfg.to_yaml().encode()).hexdigest()[:16]


def progress(dataset: Dataset, show: bool, what: str):
    return tqdm(dataset, total=len(dataset), unit=" frames", desc=what, disable=not show, dynamic_ncols=True)


def filtered_frames(dataset: Dataset, movable_filter: FrameFilter, clock: StageClock, show: bool, what: str,
                    prefetch: int = 0) -> Iterator[tuple[Frame, Frame]]:
    """``(frame, static)`` for every frame of ``dataset`` in order: ``static`` is what the movable
    filter keeps.

    With ``prefetch > 0`` a worker thread reads and filters up to ``prefetch`` frames ahead (a
    bounded queue) while the caller processes the current one (the filter's inference and numpy kernels
    release the GIL), so on two cores the loop costs about max(filter, rest) per frame, not the sum.
    A learned filter (:meth:`MovableFilter.stages`) runs as two threads one frame apart: the views
    (projections, nets) of frame k+1 beside the fusion of frame k. ``clock`` then gets the filter's own
    time under "filter" (its stages' times added) and the time the loop waited for it under
    "filter_wait". A reader or filter error is raised here, for the frame it names.
    """
    if prefetch <= 0:
        for frame in progress(dataset, show, what):
            with clock("filter"):
                static = movable_filter(frame).static
            yield frame, static
        return
    done = object()
    stop = threading.Event()
    split = movable_filter.stages() if hasattr(movable_filter, "stages") else None
    results: queue.Queue = queue.Queue(maxsize=prefetch)
    handoff: queue.Queue = queue.Queue(maxsize=1)  # views -> fusion (two-stage filter only)

    def put(q: queue.Queue, item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:  # read and filter (or the first stage), in order
        out, first = (results, lambda f: movable_filter(f).static) if split is None else (handoff, split[0])
        try:
            frames = iter(dataset)
            while not stop.is_set():
                t0 = time.perf_counter()
                frame = next(frames, None)
                if frame is None:
                    break
                if not put(out, (frame, first(frame), (time.perf_counter() - t0) * 1e3)):
                    return
        except BaseException as exc:  # handed to the caller, raised there
            put(out, exc)
            return
        put(out, done)

    def fuse() -> None:  # the second stage of a two-stage filter, in order
        assert split is not None
        while not stop.is_set():
            try:
                item = handoff.get(timeout=0.05)
            except queue.Empty:
                continue
            if item is done or isinstance(item, BaseException):
                put(results, item)
                return
            frame, pred, ms = item
            try:
                t0 = time.perf_counter()
                static = split[1](frame, pred).static
                item = (frame, static, ms + (time.perf_counter() - t0) * 1e3)
            except BaseException as exc:
                put(results, exc)
                return
            if not put(results, item):
                return

    workers = [threading.Thread(target=produce, name="filter", daemon=True)]
    if split is not None:
        workers.append(threading.Thread(target=fuse, name="filter-fusion", daemon=True))
    bar = tqdm(total=len(dataset), unit=" frames", desc=what, disable=not show, dynamic_ncols=True)
    for w in workers:
        w.start()
    try:
        while True:
            with clock("filter_wait"):
                item = results.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            frame, static, ms = item
            clock.ms["filter"] += ms
            bar.update(1)
            yield frame, static
    finally:
        stop.set()
        for w in workers:
            w.join()
        bar.close()


def warn_empty(frame: Frame) -> None:
    src = frame.source or "dataset"  # readers name the frame in the source already: "FILE (frame 7)"
    where = src if f"frame {frame.index}" in src else f"{src} frame {frame.index}"
    log.warning("%s: no points left after the movable filter; frame skipped", where)


# ======================================================================================== mapping
@dataclass
class MapBuildResult:
    session: str
    letter: str
    keyframes: int
    frames: int
    skipped: list[int]
    pose_source: str
    stage_ms: dict[str, float]
    seconds: float


def build_map(dataset: Dataset, store: MapStore, cfg: Config, filter_mode: str, session: str,
              show_progress: bool = True, front_end: FrontEnd | None = None) -> MapBuildResult:
    """Add ``dataset`` to ``store`` as session ``session`` (one transaction). Keyframe poses: DGPS
    ground truth when the data has it (the paper's GT-Map), else our odometry + GPS graph."""
    fe = front_end or FrontEnd.build(cfg, filter_mode)
    clock, t0 = StageClock(), time.perf_counter()
    source = cfg.mapping.pose_source
    if source == "auto":
        source = "dgps" if len(dataset) and dataset[0].gt_pose is not None else "graph"
    builder = GraphPoses(cfg) if source == "graph" else None
    keyframes, skipped, frames = [], [], 0
    for frame, static in filtered_frames(dataset, fe.movable_filter, clock, show_progress,
                                         f"build-map {session}", cfg.segmentation.prefetch_frames):
        frames += 1
        if len(static) == 0:
            warn_empty(frame)
            skipped.append(frame.index)
            continue
        with clock("features"):
            features = fe.extractor(fe.odometry.deskew(static))
        with clock("odometry"):
            odo = fe.odometry.register(features)  # also for a GT-Map: the deskew follows the odometry
            # the keyframe rule on our odometry, or for a GT-Map on the DGPS poses
            step = (fe.keyframes.update_pose(dgps_pose(frame)) if source == "dgps"
                    else fe.keyframes.update(odo))
        if step is None:
            continue
        with clock("graph"):
            if builder is not None:
                builder.add(step, fe.odometry.pose, gps_enu(frame, dataset))
        keyframes.append((frame, step, map_clouds(features, static, cfg), gps_enu(frame, dataset)))
    with clock("graph"):
        poses = builder.finish() if builder is not None else [k[0].gt_pose for k in keyframes
                                                              if k[0].gt_pose is not None]
    sigmas = np.asarray(cfg.graph.prior.map_sigmas)
    with store.session_writer(session, day=None, sensor=cfg.sensor.name, config_hash=config_hash(cfg),
                              pose_source=source, source=str(getattr(dataset, "path", ""))) as w:
        for (frame, step, clouds, gps), pose in zip(keyframes, poses, strict=True):
            i = w.add_keyframe(frame.index, frame.stamp, pose, clouds, dgps=frame.gt_pose,
                               gps=KeyframeGps.from_fix(gps), descriptors=map_descriptors(clouds, cfg))
            if source == "dgps":
                w.add_factor(PriorRecord(pose, sigmas), i)
            elif i:
                w.add_factor(OdometryRecord(step.delta, step.covariance), i - 1, i)
        letter = w.letter
    return MapBuildResult(session, letter, len(keyframes), frames, skipped, source, dict(clock.ms),
                          time.perf_counter() - t0)


def dgps_pose(frame: Frame) -> np.ndarray:
    """The frame's DGPS pose, which a GT-Map needs (ConfigError without one)."""
    if frame.gt_pose is None:
        raise ConfigError(f"{frame.source}: frame {frame.index} has no DGPS pose; build with "
                          f"mapping.pose_source: graph")
    return frame.gt_pose


class GraphPoses:
    """Keyframe poses from our own odometry + GPS graph, for data without DGPS. The graph starts once
    the GPS track spans a few metres (the heading is then known); without GPS, at the odometry frame."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.graph = GraphBackend(cfg.graph, "a")
        self.dead = GpsDeadReckoning(cfg.localization.dead_reckoning.min_span_m)
        self.pending: list[tuple[OdometryResult, np.ndarray, tuple | None]] = []

    def add(self, step: OdometryResult, T_odo: np.ndarray, gps: tuple | None) -> None:
        if gps is not None:
            self.dead.add_fix(T_odo, gps[0])
        if not self.graph.started:
            self.pending.append((step, T_odo.copy(), gps))
            if self.dead.aligned:
                self._start()
            return
        self.graph.add_odometry(step)
        if gps is not None:
            self.graph.add_gps(*gps)
        self.graph.update()

    def _start(self) -> None:
        pr = self.cfg.graph.prior
        _, T0, _ = self.pending[0]
        if self.dead.aligned:
            gps_sig = np.sqrt(np.mean([np.diag(g[1]) for _, _, g in self.pending if g is not None], axis=0))
            sig = np.concatenate([pr.gps_anchor_rot_sigmas, gps_sig])  # heading from the GPS track
        else:
            sig = np.asarray(pr.first_sigmas)
        self.graph.start(self.dead.pose(T0), sig)
        for step, _, gps in self.pending[1:]:
            self.graph.add_odometry(step)
            if gps is not None:
                self.graph.add_gps(*gps)
        self.graph.update()
        self.pending = []

    def finish(self) -> list[np.ndarray]:
        if not self.graph.started and self.pending:
            self._start()
        est = self.graph.estimates()
        return [est[i] for i in range(len(est))]


# ======================================================================================== localization
@dataclass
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
    #: the pose comes from the map (an accepted initial pose, integrity not lost since); False before
    #: the initial pose (GPS dead reckoning, or no pose at all: NaN) and while re-initialising
    localized: bool = False
    #: localized, but no map match accepted for ``localization.reloc.lost_after`` keyframes or more:
    #: the pose is odometry from the last match on (the track is lost; a recovery is being tried)
    lost: bool = False


@dataclass
class LocalizationResult:
    online: Trajectory
    final: Trajectory
    groundtruth: Trajectory | None
    records: list[FrameRecord]
    matches: list[dict]  # relocalization.csv rows
    stage_ms: dict[str, float]
    update_ms: list[float]
    diagnostics: dict
    seconds: float  # the whole call: building the front-end and the children, the loop, stopping them
    #: the per-frame loop alone, from the first frame read to the last frame finished (``seconds`` less
    #: the start-up -- the nets' compilation, the child processes -- and their shutdown)
    loop_seconds: float
    overlap: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


class Localizer:
    """State of one localization run: before the initial pose, GPS dead reckoning and a buffer of
    keyframes; from it on, the iSAM2 graph holding them (every frame is a keyframe: the paper
    re-localizes every frame). ``reloc=False`` is the paper's "LeGO-LOAM" baseline: the initial pose as
    usual, then odometry only (no map matches, GPS or height factors after it).

    Every initial pose and re-initialisation passes the ambiguity check of
    :mod:`slam_movable.localization.hypotheses` (fitness AND consistency with the recent GPS fixes, the
    best clearly better than the best distinct rival). While localized, the integrity monitor
    (:mod:`slam_movable.localization.integrity`) compares the GPS fixes with the estimate; when they
    consistently disagree the localized state is dropped (``suspended``: the online pose is GPS dead
    reckoning again) until a re-initialisation is accepted."""

    def __init__(self, cfg: Config, prior_map: PriorMap, reloc: bool = True, use_gps: bool = True):
        self.cfg = cfg
        self.reloc = reloc
        self.use_gps = use_gps  # False: every GPS fix ignored (localize --no-gps)
        # the Scan Context database, built on the first start without GPS
        self._placerec: PlaceRecognizer | None = None
        self._correlative: CorrelativeMatcher | None = None
        used = set(prior_map.letters.values())
        self.graph = GraphBackend(cfg.graph, next(c for c in LETTERS if c not in used))
        self.relocalizer = Relocalizer(cfg, prior_map)
        self.dead = GpsDeadReckoning(cfg.localization.dead_reckoning.min_span_m)
        hp = cfg.localization.hypotheses
        self.window = GpsWindow(hp.gps_window, hp.gps_window_s)
        self.monitor = IntegrityMonitor(cfg.localization.integrity)
        self.events: list[IntegrityEvent] = []
        self._new_events: list[IntegrityEvent] = []
        self.scans: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=max(hp.accumulate_scans, 1))
        self.ambiguous = 0  # consecutive refused (ambiguous) initial / re-initialisation attempts
        self.suspended = False  # integrity lost: waiting for a re-initialisation
        self._attempts = 0  # keyframes since the localized state was dropped (paces the sweeps)
        self.pending: list[tuple[OdometryResult, np.ndarray]] = []  # (step, T_odo) before the initial pose
        self.T_odo_key = np.eye(4)  # odometry pose at the newest keyframe
        self.last_gps: tuple[float, np.ndarray, np.ndarray] | None = None
        self.stamp = 0.0
        self.n_keys = 0
        self.lost = 0  # keyframes since the last accepted map match
        self.height_sources: Counter[str] = Counter()  # height priors by source: ground, keyframes

    @property
    def localized(self) -> bool:
        """The graph exists (an initial pose was accepted once)."""
        return self.graph.started

    @property
    def map_localized(self) -> bool:
        """The pose comes from the map now: localized and integrity not lost."""
        return self.graph.started and not self.suspended

    @property
    def track_lost(self) -> bool:
        """Map-localized, but the last ``reloc.lost_after`` keyframes had no accepted map match."""
        return self.map_localized and self.lost >= self.cfg.localization.reloc.lost_after

    def add_odometry(self, step: OdometryResult, T_odo: np.ndarray) -> None:
        self.T_odo_key = T_odo.copy()
        self.n_keys += 1
        self._attempts += 1
        if self.localized:
            self.graph.add_odometry(step)
        else:
            self.pending.append((step, T_odo.copy()))

    def add_gps(self, stamp: float, fix: tuple[np.ndarray, np.ndarray] | None, T_odo: np.ndarray) -> None:
        self.stamp = stamp
        if fix is None:
            return
        self.last_gps = (stamp, fix[0], T_odo.copy())
        self.dead.add_fix(T_odo, fix[0])
        self.window.add(stamp, fix[0], fix[1], T_odo)
        if self.localized and self.reloc:
            if not self.suspended:
                self._check_integrity(stamp, fix)
            self.graph.add_gps(*fix)

    def _check_integrity(self, stamp: float, fix: tuple[np.ndarray, np.ndarray]) -> None:
        est = self.graph.predicted_pose()
        chi2 = self.monitor.gps(fix[0], fix[1], est)
        if self.monitor.lost(chi2):
            r = float(np.hypot(*np.mean([w[0] for w in self.monitor.window], axis=0)))
            self._event(IntegrityEvent("integrity_lost", stamp, chi2=chi2, residual_m=r,
                                       detail=f"mean GPS residual of the last {len(self.monitor.window)} "
                                              f"fixes {r:.1f} m beyond the gate"))
            log.warning("integrity lost at t=%.2f s: the GPS disagrees with the estimate by %.1f m "
                        "(chi2 %.1f > %.2f); re-initialising", stamp, r, chi2, self.monitor.p.gps_gate)
            self.suspended = True
            self._attempts = 0
            self.monitor.reset()

    def _event(self, ev: IntegrityEvent) -> None:
        self.events.append(ev)
        self._new_events.append(ev)

    def take_events(self) -> list[IntegrityEvent]:
        """Events since the last call (the loop stamps them with the frame index)."""
        out, self._new_events = self._new_events, []
        return out

    def gps_guess(self, stamp: float) -> np.ndarray | None:
        """GPS position for the initial pose: the newest fix, if recent enough."""
        if self.last_gps is None or stamp - self.last_gps[0] > self.cfg.localization.initial.max_gps_age_s:
            return None
        return self.last_gps[1]

    def gps_chi2(self, T: np.ndarray) -> float:
        """Consistency of a hypothesis T (pose of the newest keyframe) with the recent GPS fixes."""
        return self.window.chi2(T, self.T_odo_key, self.stamp)

    def placerec_seeds(self, source: np.ndarray) -> list[tuple[np.ndarray, str]]:
        """Pose hypotheses from place recognition: global correlative scan matching of the scan's
        occupancy against the map's, and Scan Context against the map keyframes."""
        p = self.cfg.localization.placerec
        if not p.use:
            return []
        seeds: list[tuple[np.ndarray, str]] = []
        if p.correlative.use:
            if self._correlative is None:
                from slam_movable.localization.correlative import matcher_for

                self._correlative = matcher_for(self.relocalizer.map, p.correlative,
                                                self.cfg.sensor.mount_height_m,
                                                self.cfg.localization.fitness.source_range_m)
            seeds += [(c.T, "correlative") for c in self._correlative.query(source)]
        if self._placerec is None:
            from slam_movable.localization.placerec import recognizer_for

            self._placerec = recognizer_for(self.relocalizer.map, p, self.cfg.sensor.mount_height_m)
        return seeds + [(c.T, "placerec") for c in self._placerec.query(source)]

    def _source(self, source: np.ndarray, gps: bool = True) -> np.ndarray:
        """This scan, or after an ambiguous attempt (or for a start without GPS, with
        ``hypotheses.no_gps_accumulate``) the last keyframes' scans merged by odometry."""
        merge = self.ambiguous > 0 or (not gps and self.cfg.localization.hypotheses.no_gps_accumulate)
        if not merge or len(self.scans) < 2:
            return source
        inv = invert(self.T_odo_key)
        parts = [source] + [transform_points(inv @ T, pts) for T, pts in list(self.scans)[:-1]]
        return np.vstack(parts)

    def _reloc_due(self) -> bool:
        """This keyframe gets a continuous re-localization (localized, integrity kept, its turn)."""
        every = self.cfg.localization.reloc.every_n_keyframes
        return self.localized and not self.suspended and self.reloc and not (self.n_keys - 1) % every

    def prefetch_match(self, source: np.ndarray) -> PendingMatch | None:
        """With a :class:`~slam_movable.localization.worker.MatchWorker`: hand it the registration that
        :meth:`match` of ``source`` starts with (the continuous re-localization at the prediction), and
        return at once; pass the result to :meth:`match` as ``early``. None when there is no worker or
        no such registration is due. The Localizer must not change in between."""
        reg = self.relocalizer.registrar
        if reg is self.relocalizer or not self._reloc_due():
            return None
        return reg.submit_match(source, self.graph.predicted_pose())

    def match(self, source: np.ndarray, stamp: float, early: PendingMatch | None = None) -> Match | None:
        """Initial pose until it is found, then continuous re-localization; when the track is lost,
        the wide coarse pass from the prediction (GPS-gated), and the initial-pose sweep every few
        keyframes; after an integrity loss, only the ambiguity-checked sweep. ``early``: the
        :meth:`prefetch_match` of this ``source``."""
        self.scans.append((self.T_odo_key.copy(), np.asarray(source, dtype=np.float64)))
        rc = self.cfg.localization.reloc
        paper = self.cfg.paper.localization
        if self.localized and not self.suspended:
            if not self._reloc_due():
                return None
            pred = self.graph.predicted_pose()
            m = early.result() if early is not None else self.relocalizer.match(source, pred)
            if m.accepted or self.lost < rc.lost_after:
                return m
            m = self.relocalizer.recover(source, pred, self.gps_chi2)
            if m.accepted or (self.lost - rc.lost_after) % rc.reinit_every:
                return m
            # a re-initialization is held to the re-localization threshold, not the initial one
            guess = self.gps_guess(stamp)
            seeds = [(pred, "prediction")] + (self.placerec_seeds(source) if guess is None else [])
            thr = self._bound(paper.reloc_fitness_max, gps=guess is not None)
            r = self.relocalizer.initial(source, guess, thr, self.gps_chi2, seeds)
            if r is not None:
                r.kind = "reinit"
            return r or m
        if self.localized and not self.reloc:
            return None
        if (self._attempts - 1) % self.cfg.localization.initial.every_n_keyframes:
            return None
        guess = self.gps_guess(stamp)
        src = self._source(source, gps=guess is not None)
        seeds = self.placerec_seeds(src) if guess is None else []  # a start without GPS
        if guess is None and not seeds:
            return None
        thr = self._bound(paper.reloc_fitness_max if self.suspended else paper.init_fitness_max,
                          gps=guess is not None)
        start = self.relocalizer.initial(src, guess, thr, self.gps_chi2, seeds)
        if start is not None and self.suspended:
            start.kind = "reinit"
        return start

    def _bound(self, threshold: float, gps: bool) -> float:
        """The fitness bound of an initial pose or re-initialisation: ``threshold`` (the paper's), and
        without GPS at most ``hypotheses.no_gps_fitness_max`` (no GPS consistency to check, so the
        fitness carries its weight)."""
        return threshold if gps else min(threshold, self.cfg.localization.hypotheses.no_gps_fitness_max)

    def height(self, T: np.ndarray, ground: np.ndarray | None) -> tuple[float, float, str] | None:
        """(z, 1-sigma, source) the map gives pose ``T`` (x/y, heading) whose scan's ground points are
        ``ground`` (sensor frame). ``ground``: the scan's ground over the map's ground grid; else
        ``keyframes``: the nearby map keyframes' z (the mount height over the same ground), within
        ``graph.height.max_distance_m``. None without either (or with ``graph.height.use`` off)."""
        grid, h = self.relocalizer.map.ground, self.cfg.graph.height
        if not h.use:
            return None
        if grid is not None and ground is not None and len(ground):
            off = grid.offset(transform_points(T, ground), h.ground_min_points)
            if off is not None and off.spread <= h.ground_max_mad_m:
                return T[2, 3] + off.dz, h.ground_sigma_m + h.ground_sigma_per_mad * off.spread, "ground"
        z, d = self.relocalizer.map.height_at(T[:2, 3], h.neighbours)
        if d <= h.max_distance_m:
            return z, h.sigma_m + h.sigma_per_m * d, "keyframes"
        return None

    def add_map_match(self, match: Match | None, ground: np.ndarray | None = None) -> bool:
        """Turn an accepted match into a factor (the first one starts the graph); True if added.
        ``ground``: the scan's ground points (sensor frame). Map matching without ground features
        barely sees z (from far off, an initial ICP went 2 m up along walls), so an accepted match
        takes its z from the map's height (:meth:`height`), and every keyframe gets that height as a
        prior. Where the map gives no height (far from every keyframe, its ground not under the scan),
        a match while localized keeps the predicted z (odometry, whose ground features see z) rather
        than the ICP's: on the world of seed 2020 the ICP's z crept 2 m up over 90 such frames."""
        if match is not None and match.accepted:
            fix = self.height(match.T, ground)
            z = fix[0] if fix is not None else self.graph.predicted_pose()[2, 3] if self.localized else None
            if z is not None:
                match.T = match.T.copy()
                match.T[2, 3] = z
        if match is not None and match.reason == "ambiguous":
            self.ambiguous += 1
            self._event(IntegrityEvent("ambiguous", self.stamp, chi2=match.gps_chi2,
                                       detail=f"{match.kind}: best fitness {match.fitness:.3f}, distinct "
                                              f"rival {match.rival_fitness:.3f}"))
        ok = self._add_map_match(match)
        self.lost = 0 if ok else self.lost + 1
        if self.localized and self.reloc:
            fix = self.height(self.graph.predicted_pose(), ground)
            if fix is not None:
                self.graph.add_height(fix[0], fix[1])
                self.height_sources[fix[2]] += 1
        return ok

    def _add_map_match(self, match: Match | None) -> bool:
        if match is None or not match.accepted:
            return False
        self.ambiguous = 0
        if self.localized and match.kind == "reinit":
            self._cut_if_distinct(match)
        if self.localized:
            if self.suspended:  # re-initialised: the ambiguity check accepted a pose again
                self.suspended = False
                self.monitor.reset()
                self._event(IntegrityEvent("reinitialised", self.stamp, chi2=match.gps_chi2,
                                           detail=f"fitness {match.fitness:.3f}, "
                                                  f"{match.hypotheses} hypotheses"))
                return self.graph.add_map_match(match.map_letter, match.map_idx, match.map_pose, match.T,
                                                match.fitness, gate=False, robust=False).accepted
            # while lost, the prediction is what is wrong: no graph gate, no kernel against the map
            # (the match passed the GPS consistency gate, and a re-initialisation the ambiguity check)
            pred = self.graph.predicted_pose()
            normal = match.kind == "reloc" and self.lost < self.cfg.localization.reloc.lost_after
            ok = self.graph.add_map_match(match.map_letter, match.map_idx, match.map_pose, match.T,
                                          match.fitness, gate=normal, robust=normal).accepted
            if ok:
                self.monitor.match(pred, match.T)
            return ok
        # initial pose: the buffered keyframes enter the graph, placed by odometry back from T_init
        T_world_odo = match.T @ invert(self.T_odo_key)
        self.graph.start(T_world_odo @ self.pending[0][1], None)
        for step, _ in self.pending[1:]:
            self.graph.add_odometry(step)
        self.pending = []
        self.monitor.reset()
        return self.graph.add_map_match(match.map_letter, match.map_idx, match.map_pose, match.T,
                                        match.fitness, gate=False, robust=False).accepted

    def _cut_if_distinct(self, match: Match) -> None:
        """A re-initialisation DISTINCT from the prediction (``hypotheses.distinct_m`` / ``_deg``) says
        the track before it was wrong: cut the odometry link into it (:meth:`GraphBackend.cut_odometry`),
        so the earlier keyframes' wrong matches stop holding the new pose; an integrity event says so."""
        pred = self.graph.predicted_pose()
        if not distinct(pred, match.T, self.cfg.localization.hypotheses):
            return
        if self.graph.cut_odometry(match.T):
            jump = float(np.hypot(*(match.T[:2, 3] - pred[:2, 3])))
            self._event(IntegrityEvent("track_cut", self.stamp, chi2=match.gps_chi2, residual_m=jump,
                                       detail=f"re-initialised {jump:.1f} m from the prediction: the "
                                              "track before it was wrong, odometry link cut"))

    def update(self) -> None:
        if self.localized:
            self.graph.update()

    def pose(self, T_odo: np.ndarray) -> tuple[np.ndarray, int, np.ndarray]:
        """(online T_world_sensor, graph key index or -1, T_key_frame) for the odometry pose T_odo. Not
        localized: GPS dead reckoning; before any GPS fix and map pose there is no pose (NaN), never
        the odometry origin."""
        offset = invert(self.T_odo_key) @ T_odo
        if self.localized:
            pose = self.graph.predicted_pose() @ offset
            if self.suspended:
                pose = self.dead.pose(T_odo)
            return pose, self.graph.n - 1, offset
        pose = self.dead.pose(T_odo) if self.dead.has_fix else np.full((4, 4), np.nan)
        return pose, len(self.pending) - 1, offset

    def integrity_report(self) -> dict:
        """What metrics.json reports under ``integrity``."""
        kinds = [e.kind for e in self.events]
        return {**self.monitor.summary(), "events": [e.to_dict() for e in self.events],
                **{k: kinds.count(k) for k in ("integrity_lost", "reinitialised", "ambiguous", "track_cut")},
                "suspended_at_end": self.suspended}


def localize(dataset: Dataset, prior_map: PriorMap, cfg: Config, filter_mode: str,
             show_progress: bool = True, reloc: bool = True, use_gps: bool = True,
             recorder: Recorder = NO_RECORDER) -> LocalizationResult:
    """Localize ``dataset`` in ``prior_map``; the loop of the paper's Sec. III-B. ``reloc=False``: no
    continuous re-localization after the initial pose (odometry only, the paper's LeGO-LOAM baseline);
    ``use_gps=False``: every GPS fix ignored (the initial pose from place recognition). ``recorder``
    (slam_movable.viz): records every frame (default: nothing)."""
    fe, clock, t0 = FrontEnd.build(cfg, filter_mode), StageClock(), time.perf_counter()
    loc = Localizer(cfg, prior_map, reloc=reloc, use_gps=use_gps)
    records: list[FrameRecord] = []
    matches: list[dict] = []
    recorder.attach(fe, prior_map, dataset)
    with loop_processes(fe, loc, dataset, recorder):
        t_loop = time.perf_counter()
        for lf in localization_steps(dataset, fe, loc, clock, records, matches, show_progress, "localize"):
            recorder.localized(lf, records[-1], loc, clock)
        loop_s = time.perf_counter() - t_loop
    res = finish_localization(records, matches, loc, prior_map, clock, time.perf_counter() - t0, loop_s)
    recorder.finished(res)
    return res


@contextmanager
def loop_processes(fe: FrontEnd, loc: Localizer, dataset: Dataset, recorder: Recorder = NO_RECORDER
                   ) -> Iterator[None]:
    """For the ``with`` block, the learned filter of ``fe`` and the map registrations of ``loc`` in
    child processes, per ``execution.processes`` (``auto``: runs of at least ``min_frames`` frames
    without a viewer), ready (built) before the block begins; they are stopped at the end and the
    in-process stages put back. The filter goes to a child only when it reads ahead
    (``segmentation.prefetch_frames`` > 0: the worker thread then waits on the child) and is a learned
    :class:`MovableFilter` built by ``from_config``."""
    from slam_movable.segmentation.filter import MovableFilter

    p = loc.cfg.execution.processes
    try:
        n = len(dataset)
    except TypeError:  # a stream without a length
        n = p.min_frames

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


@dataclass
class LocalizedFrame:
    """One processed frame of the localization loop, for callers that keep more than the records."""

    frame: Frame
    static: Frame
    features: FeatureSet
    step: OdometryResult
    gps: tuple[np.ndarray, np.ndarray] | None
    match: Match | None
    accepted: bool


def localization_steps(dataset: Dataset, fe: FrontEnd, loc: Localizer, clock: StageClock,
                       records: list[FrameRecord], matches: list[dict], show_progress: bool,
                       label: str) -> Iterator[LocalizedFrame]:
    """The per-frame loop of the paper's localization (filter, features, odometry, GPS, map match,
    graph update). Appends one :class:`FrameRecord` per frame to ``records`` and one row per match
    attempt to ``matches``; yields every frame that was not emptied by the filter.

    With a match worker (:meth:`Localizer.prefetch_match`), frame k's map registration runs in the
    worker process while frame k+1's features and odometry are computed here; frame k is finished
    (match, graph update, record, yield) before frame k+1 touches the Localizer, so the graph sees the
    same calls in the same order as without the worker."""
    pending: _Pending | None = None
    for frame, static in filtered_frames(dataset, fe.movable_filter, clock, show_progress, label,
                                         loc.cfg.segmentation.prefetch_frames):
        if len(static) == 0:
            if pending is not None:
                yield _finish_frame(pending, loc, clock, records, matches)
                pending = None
            warn_empty(frame)
            records.append(skipped_record(frame, records, loc))
            continue
        with clock("features"):
            features = fe.extractor(fe.odometry.deskew(static))
        with clock("odometry"):
            step = fe.odometry.register(features)
        T_odo = fe.odometry.pose.copy()
        if pending is not None:  # the previous frame's match ran in the worker meanwhile
            yield _finish_frame(pending, loc, clock, records, matches)
        fix = gps_enu(frame, dataset) if loc.use_gps else None
        with clock("graph"):
            loc.add_odometry(step, T_odo)
            loc.add_gps(frame.stamp, fix, T_odo)
        source = match_source(features, loc.cfg)
        pending = _Pending(frame, static, features, step, fix, T_odo, source, loc.prefetch_match(source))
        if pending.early is None:  # nothing runs in the worker: finish the frame now
            yield _finish_frame(pending, loc, clock, records, matches)
            pending = None
    if pending is not None:
        yield _finish_frame(pending, loc, clock, records, matches)


@dataclass
class _Pending:
    """A frame of :func:`localization_steps` between its odometry and its map match."""

    frame: Frame
    static: Frame
    features: FeatureSet
    step: OdometryResult
    fix: tuple[np.ndarray, np.ndarray] | None
    T_odo: np.ndarray
    source: np.ndarray
    early: PendingMatch | None


def _finish_frame(p: _Pending, loc: Localizer, clock: StageClock, records: list[FrameRecord],
                  matches: list[dict]) -> LocalizedFrame:
    """Map match, graph update and the frame's record (the second half of one loop step)."""
    frame, features = p.frame, p.features
    with clock("matching"):
        match = loc.match(p.source, frame.stamp, p.early)
    with clock("graph"):
        accepted = loc.add_map_match(match, features.surfaces[features.ground])
        loc.update()
    online, key, offset = loc.pose(p.T_odo)
    records.append(FrameRecord(frame.index, frame.stamp, online, key, offset, frame.gt_pose, accepted,
                               localized=loc.map_localized, lost=loc.track_lost))
    if match is not None:
        matches.append(match_row(frame.index, match, accepted))
    for ev in loc.take_events():
        ev.frame = frame.index
        if ev.kind != "ambiguous":  # an ambiguous attempt is its own match row already
            matches.append(event_row(ev))
    return LocalizedFrame(frame, p.static, features, p.step, p.fix, match, accepted)


def match_source(features: FeatureSet, cfg: Config) -> np.ndarray:
    return features.edges if cfg.localization.source == "edges" else features.map_points()


def skipped_record(frame: Frame, records: list[FrameRecord], loc: Localizer) -> FrameRecord:
    """An emptied scan: the frame keeps the previous frame's pose (no odometry to move it)."""
    if records:
        p = records[-1]
        return FrameRecord(frame.index, frame.stamp, p.online.copy(), p.key, p.offset.copy(), frame.gt_pose,
                           False, True, p.localized, p.lost)
    pose = loc.dead.pose(np.eye(4)) if loc.dead.has_fix else np.full((4, 4), np.nan)
    return FrameRecord(frame.index, frame.stamp, pose, -1, np.eye(4), frame.gt_pose, False, True)


def _num(v: float, nd: int = 4) -> float | str:
    return round(float(v), nd) if np.isfinite(v) else ""


def match_row(index: int, match: Match, accepted: bool) -> dict:
    return {"frame": index, "accepted": int(accepted), "fitness": float(match.fitness),
            "map_keyframe": f"{match.map_letter}{match.map_idx}" if match.map_idx >= 0 else "",
            "fitness_ok": int(match.accepted), "overlap": round(float(match.overlap), 4),
            "kind": match.kind, "icp_ms": round(match.time_ms, 2), "reason": match.reason,
            "gps_chi2": _num(match.gps_chi2, 3), "rival_fitness": _num(match.rival_fitness),
            "hypotheses": match.hypotheses or ""}


def event_row(ev: IntegrityEvent) -> dict:
    """An integrity event as a relocalization.csv row (kind = the event, reason = its detail)."""
    return {"frame": ev.frame, "accepted": 0, "fitness": "", "map_keyframe": "", "fitness_ok": "",
            "overlap": "", "kind": ev.kind, "icp_ms": "", "reason": ev.detail, "gps_chi2": _num(ev.chi2, 3),
            "rival_fitness": "", "hypotheses": ""}


def finish_localization(records: list[FrameRecord], matches: list[dict], loc: Localizer,
                        prior_map: PriorMap, clock: StageClock, seconds: float, loop_seconds: float
                        ) -> LocalizationResult:
    stamps = np.array([r.stamp for r in records])
    online = Trajectory.from_list(stamps, [r.online for r in records])
    est = loc.graph.estimates() if loc.localized else {}
    final = Trajectory.from_list(stamps, [est[r.key] @ r.offset if r.key in est else r.online
                                          for r in records])
    gt = None
    if records and all(r.gt is not None for r in records):
        gt = Trajectory.from_list(stamps, [r.gt for r in records if r.gt is not None])
    overlap = None
    if gt is not None:
        overlap = prior_map.distance_to_map(gt.positions[:, :2]) <= prior_map_overlap_m(loc.cfg)
    extra = {"integrity": loc.integrity_report(), "graph": run_graph(loc, prior_map),
             "height_priors": dict(loc.height_sources)}
    return LocalizationResult(online, final, gt, records, matches, dict(clock.ms),
                              list(loc.graph.diag.update_ms), loc.graph.diag.to_dict(), seconds, loop_seconds,
                              overlap, extra)


def run_graph(loc: Localizer, prior_map: PriorMap) -> tuple | None:
    """(factor graph, values, key letter -> session name) of the run's iSAM2 graph, for diagnostics."""
    if not loc.localized:
        return None
    names = {s.letter: s.name for s in prior_map.sessions}
    names[loc.graph.letter] = "this run"
    return loc.graph.isam.getFactorsUnsafe(), loc.graph.isam.calculateEstimate(), names


def prior_map_overlap_m(cfg: Config) -> float:
    """A frame 'overlaps the map' when a map keyframe lies within this x/y distance (m)."""
    return cfg.localization.overlap_m


# ======================================================================================== one more day
@dataclass
class _Kept:
    """A frame of the localization loop that the keyframe rule makes a keyframe of the new session."""

    frame_pos: int  # position in the records list
    index: int
    stamp: float
    clouds: dict[str, np.ndarray]
    gps: KeyframeGps | None
    dgps: np.ndarray | None
    step: OdometryResult  # odometry since the previous keyframe, composed by the KeyframeSelector
    match: Match | None = None  # the accepted Match of this frame, if any


def extend_session(dataset: Dataset, store: MapStore, cfg: Config, filter_mode: str, session: str,
                   show_progress: bool = True, front_end: FrontEnd | None = None, joint: bool = True,
                   recorder: Recorder = NO_RECORDER) -> tuple[dict, LocalizationResult]:
    """Map extension (paper Sec. IV-C), one new day: the localization loop (:func:`localization_steps`)
    over ``dataset`` in every session of ``store``, with the earlier sessions as FREE variables of the
    same iSAM2 graph (:func:`slam_movable.graph.map_factors.map_session_factors`); the keyframe rule
    (:class:`slam_movable.odometry.keyframes.KeyframeSelector`) picks the new session's keyframes from
    it. Then writes it as session ``session`` (our poses, DGPS beside them for evaluation) and rewrites
    the earlier sessions' poses, all in one transaction. ``joint=False`` (ablation): the map is held by
    tight priors as in :func:`localize` and not rewritten. Returns (info dict, LocalizationResult)."""
    from slam_movable.graph.map_factors import map_session_factors

    infos = store.sessions()
    if not infos:
        raise MapStoreError(f"{store.path}: the map holds no session to extend")
    prior = PriorMap.for_localization(store, cfg)
    fe = front_end or FrontEnd.build(cfg, filter_mode)
    clock, t0 = StageClock(), time.perf_counter()
    loc = Localizer(cfg, prior)
    counts: dict[str, int] = {}
    if joint:
        values, factors, counts = map_session_factors(store, cfg, infos[0])
        loc.graph.add_map_session(values, factors)
    records: list[FrameRecord] = []
    matches: list[dict] = []
    kept: list[_Kept] = []
    recorder.scope(session)
    recorder.attach(fe, prior, dataset)
    with loop_processes(fe, loc, dataset, recorder):
        t_loop = time.perf_counter()
        for lf in localization_steps(dataset, fe, loc, clock, records, matches, show_progress,
                                     f"extend {session}"):
            recorder.localized(lf, records[-1], loc, clock)
            step = fe.keyframes.update(lf.step)
            if step is not None:
                clouds = map_clouds(lf.features, lf.static, cfg)
                kept.append(_Kept(len(records) - 1, lf.frame.index, lf.frame.stamp, clouds,
                                  KeyframeGps.from_fix(lf.gps), lf.frame.gt_pose, step,
                                  lf.match if lf.accepted else None))
        loop_s = time.perf_counter() - t_loop
    res = finish_localization(records, matches, loc, prior, clock, time.perf_counter() - t0, loop_s)
    recorder.finished(res)
    where = getattr(dataset, "path", "")
    if not kept:
        raise DataError(f"{where}: no usable frame to add as session '{session}'")
    # our final (smoothed) estimate of the kept frames; frames before any GPS fix or map pose have none
    poses = [res.final.poses[k.frame_pos] for k in kept]
    if not any(np.all(np.isfinite(T)) for T in poses):
        raise DataError(f"{where}: no frame of session '{session}' has a pose (no GPS fix and no map match)")
    map_est = loc.graph.map_estimates() if loc.localized and joint else {}
    letter, n, moved = _write_extension(store, cfg, session, dataset, loc, kept, poses, map_est)
    info = {"letter": letter, "keyframes": n, "frames": len(records), "map_factors": counts,
            "map_keyframes_moved_mean_m": float(np.mean(moved)) if moved else 0.0,
            "map_keyframes_moved_max_m": float(np.max(moved)) if moved else 0.0}
    return info, res


def _write_extension(store: MapStore, cfg: Config, session: str, dataset: Dataset, loc: Localizer,
                     kept: list[_Kept], poses: list[np.ndarray], map_est: dict[int, np.ndarray]
                     ) -> tuple[str, int, list[float]]:
    """The new session (its kept frames with a pose; the odometry of a frame left out is composed into
    the next link) and the earlier sessions' re-optimised poses, in one transaction. Returns (letter,
    keyframes written, how far each earlier keyframe moved in m)."""
    import gtsam

    infos = store.sessions()
    n = 0
    with store.session_writer(session, day=None, sensor=cfg.sensor.name, config_hash=config_hash(cfg),
                              pose_source="extension", source=str(getattr(dataset, "path", ""))) as w:
        if w.letter != loc.graph.letter:
            raise MapStoreError(f"{store.path}: session letter {w.letter} differs from the graph's "
                                f"{loc.graph.letter}: the map's letters are not in order")
        link: OdometryResult | None = None  # odometry since the last keyframe written
        for k, pose in zip(kept, poses, strict=True):
            link = k.step if link is None else compose(link, k.step)
            if not np.all(np.isfinite(pose)):
                continue
            i = w.add_keyframe(k.index, k.stamp, pose, k.clouds, dgps=k.dgps, gps=k.gps,
                               descriptors=map_descriptors(k.clouds, cfg))
            if i:
                w.add_factor(OdometryRecord(link.delta, link.covariance), i - 1, i)
            link = None
            n += 1
            m = k.match
            if m is not None:
                rec = MapMatchRecord(invert(m.map_pose) @ m.T, m.fitness, loc.graph.match_noise(m.fitness))
                w.add_factor(rec, gtsam.symbol(m.map_letter, m.map_idx), gtsam.symbol(w.letter, i))
        moved = []
        for s in infos:
            for kf in store.keyframes(s.id):
                T = map_est.get(gtsam.symbol(s.letter, kf.idx))
                if T is not None:
                    moved.append(float(np.linalg.norm(T[:3, 3] - kf.pose[:3, 3])))
                    w.update_pose(s.id, kf.idx, T)
        letter = w.letter
    return letter, n, moved
