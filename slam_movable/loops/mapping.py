"""Building a map (paper Sec. III-B "Ground Truth Map Building"): one session of keyframes with their
filtered feature clouds, posed by DGPS (the paper's GT-Map) or by our odometry + GPS graph."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from slam_movable.config import Config
from slam_movable.errors import ConfigError
from slam_movable.geodesy import LocalENU
from slam_movable.graph.backend import GraphBackend
from slam_movable.io.base import Dataset
from slam_movable.localization.relocalize import GpsDeadReckoning
from slam_movable.loops.frontend import (
    FrontEnd,
    StageClock,
    config_hash,
    gps_enu,
    map_clouds,
    map_descriptors,
    warn_empty,
)
from slam_movable.loops.prefetch import FilteredFrames
from slam_movable.mapping.store import KeyframeGps, MapStore, OdometryRecord, PriorRecord
from slam_movable.types import Frame, OdometryResult


@dataclass(frozen=True)
class MapBuildResult:
    session: str
    letter: str
    keyframes: int
    frames: int
    skipped: list[int]
    pose_source: str
    stage_ms: dict[str, float]
    seconds: float


class MapSession:
    """One map session being built, frame by frame: :meth:`add` each filtered frame, then
    :meth:`write` it into a store (one transaction). Keyframe poses: the frames' DGPS poses (the
    paper's GT-Map, ``pose_source`` "dgps") or our odometry + GPS graph ("graph")."""

    def __init__(self, cfg: Config, front_end: FrontEnd, pose_source: str, origin: LocalENU | None,
                 clock: StageClock | None = None):
        self.cfg, self.fe, self.source, self.origin = cfg, front_end, pose_source, origin
        self.clock = clock or StageClock()
        self.builder = GraphPoses(cfg) if pose_source == "graph" else None
        self.keyframes: list[tuple[Frame, OdometryResult, dict[str, np.ndarray], tuple | None]] = []
        self.skipped: list[int] = []
        self.frames = 0

    def add(self, frame: Frame, static: Frame, enu: tuple[np.ndarray, np.ndarray] | None = None) -> bool:
        """One frame and what the movable filter kept of it; True if it became a keyframe. ``enu``: its
        GPS fix already in the world frame (position, covariance), instead of the geodetic ``frame.gps``."""
        fe, clock = self.fe, self.clock
        self.frames += 1
        if len(static) == 0:
            warn_empty(frame)
            self.skipped.append(frame.index)
            return False
        with clock("features"):
            features = fe.extractor(fe.odometry.deskew(static))
        with clock("odometry"):
            odo = fe.odometry.register(features)  # also for a GT-Map: the deskew follows the odometry
            # the keyframe rule on our odometry, or for a GT-Map on the DGPS poses
            step = (fe.keyframes.update_pose(dgps_pose(frame)) if self.source == "dgps"
                    else fe.keyframes.update(odo))
        if step is None:
            return False
        fix = enu if enu is not None else gps_enu(frame, self.origin)
        with clock("graph"):
            if self.builder is not None:
                self.builder.add(step, fe.odometry.pose, fix)
        self.keyframes.append((frame, step, map_clouds(features, static, self.cfg), fix))
        return True

    def write(self, store: MapStore, session: str, source: str = "") -> str:
        """The session into ``store`` (one transaction); returns its letter."""
        cfg = self.cfg
        with self.clock("graph"):
            poses = self.builder.finish() if self.builder is not None else [
                k[0].gt_pose for k in self.keyframes if k[0].gt_pose is not None]
        sigmas = np.asarray(cfg.graph.prior.map_sigmas)
        with store.session_writer(session, day=None, sensor=cfg.sensor.name, config_hash=config_hash(cfg),
                                  pose_source=self.source, source=source) as w:
            for (frame, step, clouds, gps), pose in zip(self.keyframes, poses, strict=True):
                i = w.add_keyframe(frame.index, frame.stamp, pose, clouds, dgps=frame.gt_pose,
                                   gps=KeyframeGps.from_fix(gps), descriptors=map_descriptors(clouds, cfg))
                if self.source == "dgps":
                    w.add_factor(PriorRecord(pose, sigmas), i)
                elif i:
                    w.add_factor(OdometryRecord(step.delta, step.covariance), i - 1, i)
            return w.letter


def build_map(dataset: Dataset, store: MapStore, cfg: Config, filter_mode: str, session: str,
              show_progress: bool = True, front_end: FrontEnd | None = None) -> MapBuildResult:
    """Add ``dataset`` to ``store`` as session ``session`` (one transaction). Keyframe poses: DGPS
    ground truth when the data has it (the paper's GT-Map), else our odometry + GPS graph."""
    fe = front_end or FrontEnd.build(cfg, filter_mode)
    clock, t0 = StageClock(), time.perf_counter()
    source = cfg.mapping.pose_source
    if source == "auto":
        source = "dgps" if len(dataset) and dataset[0].gt_pose is not None else "graph"
    ms = MapSession(cfg, fe, source, dataset.origin, clock)
    for frame, static in FilteredFrames(dataset, fe.movable_filter, clock, show_progress,
                                        f"build-map {session}", cfg.segmentation.prefetch_frames):
        ms.add(frame, static)
    letter = ms.write(store, session, str(getattr(dataset, "path", "")))
    return MapBuildResult(session, letter, len(ms.keyframes), ms.frames, ms.skipped, source, dict(clock.ms),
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
        self.buffered: list[tuple[OdometryResult, np.ndarray, tuple | None]] = []

    def add(self, step: OdometryResult, T_odo: np.ndarray, gps: tuple | None) -> None:
        if gps is not None:
            self.dead.add_fix(T_odo, gps[0])
        if not self.graph.started:
            self.buffered.append((step, T_odo.copy(), gps))
            if self.dead.aligned:
                self._start()
            return
        self.graph.add_odometry(step)
        if gps is not None:
            self.graph.add_gps(*gps)
        self.graph.update()

    def _start(self) -> None:
        pr = self.cfg.graph.prior
        _, T0, _ = self.buffered[0]
        if self.dead.aligned:
            gps_sig = np.sqrt(np.mean([np.diag(g[1]) for _, _, g in self.buffered if g is not None], axis=0))
            sig = np.concatenate([pr.gps_anchor_rot_sigmas, gps_sig])  # heading from the GPS track
        else:
            sig = np.asarray(pr.first_sigmas)
        self.graph.start(self.dead.pose(T0), sig)
        for step, _, gps in self.buffered[1:]:
            self.graph.add_odometry(step)
            if gps is not None:
                self.graph.add_gps(*gps)
        self.graph.update()
        self.buffered = []

    def finish(self) -> list[np.ndarray]:
        if not self.graph.started and self.buffered:
            self._start()
        est = self.graph.estimates()
        return [est[i] for i in range(len(est))]
