"""Odometry alone over a dataset (``slam-movable odometry``): filter, features, registration per frame.
Its run folder is written by :func:`slam_movable.eval.run_folder.write_odometry_run`.

The run folder holds ``odometry.tum`` (T_world_sensor, world = the first scan's sensor frame, one pose
per frame), ``odometry.kitti`` (the same poses as KITTI 3x4 rows), ``groundtruth.tum`` (when every
frame has a ground-truth pose, expressed in its first pose's frame), ``metrics.json`` (fps, per-stage
ms, the registration mode, the frames on each path and the switches between them, RTE / RRE / ATE
against ground truth) and ``trajectory.png`` (top view).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from slam_movable.config import Config
from slam_movable.errors import DataError
from slam_movable.io.base import Dataset
from slam_movable.types import Trajectory, invert
from slam_movable.viz.recorder import NO_RECORDER, Recorder

log = logging.getLogger("slam_movable.odometry")


@dataclass
class OdometryRun:
    """What one odometry run produced: one pose per frame (an emptied scan keeps the last pose)."""

    trajectory: Trajectory
    groundtruth: Trajectory | None
    stage_ms: dict[str, float]
    seconds: float
    mode: str  # "features" (LeGO-LOAM) or "gicp" (any cloud), the mode the run ended in
    switch: dict | None  # frame and reason of the switch to GICP, None when there was none
    skipped: list[int] = field(default_factory=list)
    rescued: list[int] = field(default_factory=list)  # frames the features could not place, GICP did
    #: frames registered by each path, {"features": n, "gicp": m} (None: an odometry that does not
    #: count them)
    frames_on_path: dict[str, int] | None = None
    #: every change of path: {"frame" (the first on the new path), "to", "reason"}
    path_switches: list[dict] | None = None
    #: frames whose registration had a degenerate direction (None: an odometry that does not count)
    degenerate_frames: int | None = None


def run_odometry(dataset: Dataset, cfg: Config, filter_mode: str = "none", show_progress: bool = True,
                 recorder: Recorder = NO_RECORDER) -> OdometryRun:
    """Filter, deskew, extract and register every frame of ``dataset``; ``recorder`` (slam_movable.viz)
    records each scan and pose in the first scan's frame (default: nothing)."""
    from slam_movable.loops.frontend import FrontEnd, StageClock
    from slam_movable.loops.prefetch import FilteredFrames
    from slam_movable.odometry.odometry import path_report

    fe = FrontEnd.build(cfg, filter_mode)
    recorder.attach(fe, None, dataset)
    clock, t0 = StageClock(), time.perf_counter()
    stamps: list[float] = []
    poses: list[np.ndarray] = []
    gts: list[np.ndarray | None] = []
    skipped: list[int] = []
    for frame, static in FilteredFrames(dataset, fe.movable_filter, clock, show_progress, "odometry",
                                         cfg.segmentation.prefetch_frames if filter_mode == "learned" else 0):
        stamps.append(frame.stamp)
        gts.append(frame.gt_pose)
        if len(static) == 0:
            log.warning("%s frame %d: no points left after the movable filter; it keeps the last pose",
                        frame.source or "dataset", frame.index)
            skipped.append(frame.index)
            poses.append(poses[-1] if poses else np.eye(4))
            continue
        with clock("features"):
            features = fe.extractor(fe.odometry.deskew(static))
        with clock("odometry"):
            fe.odometry.register(features)
        poses.append(fe.odometry.pose.copy())
        recorder.pose(frame.index, frame.stamp, poses[-1], frame=frame, static=static,
                      gt=None if frame.gt_pose is None or gts[0] is None else invert(gts[0]) @ frame.gt_pose,
                      clock=clock)
    seconds = time.perf_counter() - t0
    if not stamps:
        raise DataError(f"{dataset.path}: no frames to run the odometry on")
    traj = Trajectory.from_list(stamps, poses)
    gt = None
    if all(g is not None for g in gts):
        g = np.stack([g for g in gts if g is not None])
        gt = Trajectory(traj.stamps.copy(), invert(g[0])[None] @ g)
    return OdometryRun(traj, gt, dict(clock.ms), seconds, fe.odometry.mode, fe.odometry.switch, skipped,
                       list(fe.odometry.rescued), **path_report(fe.odometry))
