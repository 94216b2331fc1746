"""The per-frame stages every loop shares: the front-end built from the config (filter, features,
odometry, keyframe rule), the stage clock, and what a frame gives the graph and the map."""

from __future__ import annotations

import hashlib
import logging
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial

import numpy as np

from slam_movable.config import Config
from slam_movable.geodesy import LocalENU
from slam_movable.registration.icp import voxel_downsample
from slam_movable.stages import FeatureExtraction, FrameFilter, FrameOdometry, KeyframeRule
from slam_movable.types import FeatureSet, Frame

log = logging.getLogger("slam_movable.loops")
STAGES = ("filter", "features", "odometry", "matching", "graph")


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
    def build(cls, cfg: Config, filter_mode: str, reads_ahead: bool | None = None) -> FrontEnd:
        """The stages of ``cfg``. ``reads_ahead``: whether the loop filters in a read-ahead thread
        (:class:`~slam_movable.loops.prefetch.FilteredFrames`; default: ``segmentation.prefetch_frames``
        > 0): its learned filter then runs the two views as ``segmentation.loop_parallel_views`` says,
        else as ``parallel_views`` says (a filter called inline, by the streaming API)."""
        from slam_movable.features.extractor import FeatureExtractor
        from slam_movable.odometry.keyframes import KeyframeSelector
        from slam_movable.odometry.odometry import Odometry
        from slam_movable.segmentation.filter import MovableFilter

        seg = cfg.segmentation
        ahead = seg.prefetch_frames > 0 if reads_ahead is None else reads_ahead
        fcfg = cfg.replace("segmentation", parallel_views=seg.loop_parallel_views) if ahead else cfg
        filt = MovableFilter.from_config(fcfg, filter_mode, calibration=int8_calibration(cfg))
        return cls(filt, FeatureExtractor(cfg), Odometry(cfg), KeyframeSelector(cfg))


def int8_calibration(cfg: Config) -> Callable[[], list[Frame]]:
    """The scans int8 inference is calibrated on: the simulator's (cast only if a view runs in int8 and
    its calibrated graph is not cached yet)."""
    from slam_movable.sim.training_frames import int8_calibration_frames

    return partial(int8_calibration_frames, cfg)


def gps_enu(frame: Frame, origin: LocalENU | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The frame's GPS fix as (ENU position m, 3x3 covariance m^2) in the world frame of ``origin``
    (the data set's georeference); None without a valid fix or an origin."""
    fix = frame.gps
    if fix is None or origin is None or not fix.valid:
        return None
    return np.asarray(origin.to_enu(fix.lat, fix.lon, fix.alt), dtype=np.float64), fix.covariance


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


def match_source(features: FeatureSet, cfg: Config) -> np.ndarray:
    """The points of a scan that are matched against the map (``localization.source``)."""
    return features.edges if cfg.localization.source == "edges" else features.map_points()


def config_hash(cfg: Config) -> str:
    return hashlib.sha256(cfg.to_yaml().encode()).hexdigest()[:16]


def warn_empty(frame: Frame) -> None:
    src = frame.source or "dataset"  # readers name the frame in the source already: "FILE (frame 7)"
    where = src if f"frame {frame.index}" in src else f"{src} frame {frame.index}"
    log.warning("%s: no points left after the movable filter; frame skipped", where)
