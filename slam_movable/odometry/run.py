"""Odometry alone over a dataset (``slam-movable odometry``): filter, features, registration per frame,
and the run folder it writes.

The run folder holds ``odometry.tum`` (T_world_sensor, world = the first scan's sensor frame, one pose
per frame), ``odometry.kitti`` (the same poses as KITTI 3x4 rows), ``groundtruth.tum`` (when every
frame has a ground-truth pose, expressed in its first pose's frame), ``metrics.json`` (fps, per-stage
ms, the registration mode, RTE / RRE / ATE against ground truth) and ``trajectory.png`` (top view).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from slam_movable.config import Config
from slam_movable.errors import DataError
from slam_movable.io.base import Dataset
from slam_movable.jsonio import write_json
from slam_movable.outputs import atomic_folder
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


def run_odometry(dataset: Dataset, cfg: Config, filter_mode: str = "none", show_progress: bool = True,
                 recorder: Recorder = NO_RECORDER) -> OdometryRun:
    """Filter, deskew, extract and register every frame of ``dataset``; ``recorder`` (slam_movable.viz)
    records each scan and pose in the first scan's frame (default: nothing)."""
    from slam_movable.pipeline import FrontEnd, StageClock, filtered_frames

    fe = FrontEnd.build(cfg, filter_mode)
    recorder.attach(fe, None, dataset)
    clock, t0 = StageClock(), time.perf_counter()
    stamps: list[float] = []
    poses: list[np.ndarray] = []
    gts: list[np.ndarray | None] = []
    skipped: list[int] = []
    for frame, static in filtered_frames(dataset, fe.movable_filter, clock, show_progress, "odometry",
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
                       list(fe.odometry.rescued))


def odometry_metrics(run: OdometryRun) -> dict:
    """metrics.json of a run: fps, per-stage ms per frame, mode, drift against ground truth."""
    from slam_movable.eval.odometry_metrics import drift_metrics

    n = max(len(run.trajectory), 1)
    ms = run.stage_ms
    stages = ("filter", "features", "odometry", *(("filter_wait",) if "filter_wait" in ms else ()))
    m: dict = {
        "frames": len(run.trajectory),
        "fps": len(run.trajectory) / run.seconds if run.seconds > 0 else None,
        "seconds": run.seconds,
        # with the learned filter in its worker thread, "filter" is its own time and "filter_wait" what
        # the loop waited for it
        "stage_ms_per_frame": {k: ms.get(k, 0.0) / n for k in stages},
        "registration": run.mode,
        "switch_to_gicp": run.switch,
        "rescued_frames": run.rescued,
        "skipped_frames": run.skipped,
    }
    if run.groundtruth is not None and len(run.trajectory) >= 2:
        m["drift"] = drift_metrics(run.trajectory.poses, run.groundtruth.poses)
    else:
        m["drift"] = None
    return m


def write_odometry_run(out: Path, run: OdometryRun, extra: dict) -> dict:
    """Write the run folder (see the module docstring); returns the metrics."""
    with atomic_folder(out) as tmp:  # complete under a temporary name, then renamed to ``out``
        return _write_odometry_run(tmp, run, extra)


def _write_odometry_run(out: Path, run: OdometryRun, extra: dict) -> dict:
    from slam_movable.eval.plots import plot_trajectory_map
    from slam_movable.io.writers import write_kitti_poses, write_tum

    m = {**odometry_metrics(run), **extra}
    write_tum(out / "odometry.tum", run.trajectory)
    write_kitti_poses(out / "odometry.kitti", run.trajectory)
    trajs = {"odometry": run.trajectory}
    if run.groundtruth is not None:
        write_tum(out / "groundtruth.tum", run.groundtruth)
        trajs = {"ground truth": run.groundtruth, **trajs}
    write_json(out / "metrics.json", m)
    plot_trajectory_map(out / "trajectory.png", np.zeros((0, 3)), trajs,
                        title=f"Odometry ({run.mode}), world = first scan's sensor frame")
    return m
