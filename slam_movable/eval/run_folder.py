"""Run folders: of a localization (trajectories (TUM), relocalization.csv, metrics.json and plots), of a
map extension (:func:`write_extension_run`) and of the odometry alone (:func:`write_odometry_run`).

One writer for ``slam-movable localize``, ``extend-map``, ``odometry``, the demo, the experiment runners
and the benchmarks. Each run folder is written whole under a temporary name and renamed into place
(:func:`slam_movable.outputs.atomic_folder`): it replaces only what was at its path when the command
claimed it (a folder created there meanwhile, or files added to it, are kept, and the run is left beside
it as ``NAME.new-PID``, named in the error); a full disk is an error naming the folder, nothing of it left.
Frames without a pose (NaN: before any GPS fix or map match) are left out of every TUM
file (:meth:`slam_movable.types.Trajectory.to_tum` drops them).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.config import Config
from slam_movable.eval.odometry_run import OdometryRun
from slam_movable.eval.rows import MATCH_COLUMNS, match_rows
from slam_movable.jsonio import write_json
from slam_movable.outputs import atomic_folder

if TYPE_CHECKING:
    from slam_movable.eval.extension import ExtensionResult
    from slam_movable.loops.localization import LocalizationResult
    from slam_movable.types import Trajectory


def write_run(out: Path, res, cfg: Config, prior_map, extra: dict) -> dict:
    """Write the run folder (complete, under a temporary name, then renamed to ``out``, replacing only what
    was there when ``out`` was claimed, see the module's doc); returns the metrics."""
    from slam_movable.localization.checks import run_warnings

    warnings = run_warnings(res, cfg, str(extra.get("run", "")))
    with atomic_folder(out) as tmp:
        return _write_run(tmp, res, cfg, prior_map, {**extra, "warnings": warnings})


def _write_run(out: Path, res, cfg: Config, prior_map, extra: dict) -> dict:
    from slam_movable.eval.metrics import localization_metrics, position_errors
    from slam_movable.eval.plots import plot_error, plot_trajectory_map
    from slam_movable.io.writers import write_tum

    write_tum(out / "trajectory_online.tum", res.online)  # frames without a pose are left out
    write_tum(out / "trajectory_final.tum", res.final)
    if res.groundtruth is not None:
        write_tum(out / "groundtruth.tum", res.groundtruth)
    write_matches(out / "relocalization.csv", match_rows(res.attempts))
    accepted = np.array([r.accepted for r in res.records], dtype=bool)
    m = localization_metrics(res.online, res.final, res.groundtruth, accepted, res.overlap)
    n = max(len(res.records), 1)
    ms = res.stage_ms
    m.update(localized_counts(res))
    m.update({
        "fps": len(res.records) / res.seconds if res.seconds > 0 else None,
        "seconds": res.seconds,
        # the per-frame loop alone (without the start-up: the nets' compilation, the child processes)
        "loop_fps": len(res.records) / res.loop_seconds if res.loop_seconds > 0 else None,
        "loop_seconds": res.loop_seconds,
        "skipped_frames": [r.index for r in res.records if r.skipped],
        # With prefetch_frames > 0 the filter runs beside the other stages: "filter" is its own time,
        # "filter_wait" what the loop waited for it.
        "stage_ms_per_frame": {k: ms.get(k, 0.0) / n for k in ("filter", "features", "odometry", "matching",
                                                                "graph", *(["filter_wait"] if "filter_wait"
                                                                           in ms else []))},
        "stage_fps": {k: (n / (ms[k] / 1e3) if ms.get(k, 0) > 0 else None) for k in ms},
        "isam2_update_ms": res.update_ms,
        "isam2_update_ms_mean": float(np.mean(res.update_ms)) if res.update_ms else None,
        "graph": res.diagnostics,
        "paper_thresholds": cfg.paper.localization.model_dump(),
        "integrity": res.extra.get("integrity"),
        # the localization state machine: the state at the end, frames per state, every transition
        "states": res.extra.get("states"),
        # height priors by source: "ground" (scan ground over the map's ground grid), "keyframes"
        "height_priors": res.extra.get("height_priors"),
        # the odometry's frames on each path (features / gicp) and its switches between them
        "odometry_paths": res.extra.get("odometry_paths"),
        **extra,
    })
    diag = write_graph_diagnostics(out, res, prior_map)
    if diag is not None:
        keep = ("factor_types", "components", "session_position_sigma")
        m["graph_diagnostics"] = {k: diag[k] for k in keep}
    write_json(out / "metrics.json", m)
    stamps = res.online.stamps
    if res.groundtruth is not None and len(stamps):
        errs = {"online": position_errors(res.online, res.groundtruth),
                "final": position_errors(res.final, res.groundtruth)}
        plot_error(out / "error.png", stamps, errs, accepted, title=f"Position error, {extra.get('run', '')}")
    trajs = {"online": res.online, "final": res.final}
    if res.groundtruth is not None:
        trajs = {"ground truth (DGPS)": res.groundtruth, **trajs}
    plot_trajectory_map(out / "trajectory_map.png", prior_map.cloud, trajs, title="Trajectory over the map")
    return m


def write_matches(path: Path, rows: list[dict]) -> None:
    """relocalization.csv: one row per match attempt and per integrity event (``MATCH_COLUMNS``)."""
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=MATCH_COLUMNS)
        w.writeheader()
        w.writerows(rows)


def write_extension_run(out: Path, result: ExtensionResult,
                        trajs: dict[str, tuple[Trajectory, Trajectory | None]],
                        runs: dict[str, LocalizationResult]) -> None:
    """The run folder of a map extension (complete, or not there at all): ``metrics.json``,
    ``<session>.tum`` / ``<session>_gt.tum`` (stored keyframes), for each added day
    ``<session>_online.tum`` / ``_final.tum`` / ``_frames_gt.tum`` (every frame with a pose) and
    ``<session>_relocalization.csv``, and ``map_extension.png`` (the paper's Fig. 5).
    ``result``: an :class:`slam_movable.eval.extension.ExtensionResult`; ``trajs``: session name ->
    (keyframe trajectory, DGPS or None); ``runs``: session name -> LocalizationResult."""
    from slam_movable.eval.plots import plot_extension
    from slam_movable.io.writers import write_tum

    with atomic_folder(out) as tmp:
        for name, (est, gt) in trajs.items():
            write_tum(tmp / f"{name}.tum", est)
            if gt is not None:
                write_tum(tmp / f"{name}_gt.tum", gt)
        for name, res in runs.items():
            write_tum(tmp / f"{name}_online.tum", res.online)
            write_tum(tmp / f"{name}_final.tum", res.final)
            if res.groundtruth is not None:
                write_tum(tmp / f"{name}_frames_gt.tum", res.groundtruth)
            write_matches(tmp / f"{name}_relocalization.csv", match_rows(res.attempts))
        write_json(tmp / "metrics.json", result.metrics)
        maes = {s.session: s.mae for s in result.sessions}
        plot_extension(tmp / "map_extension.png", trajs, maes, result.filter_mode, result.fitness)


def localized_counts(res) -> dict:
    """``frames_localized`` (pose from the map, a match accepted within ``reloc.lost_after``
    keyframes), ``frames_lost`` (pose from the map, but none accepted for longer: odometry from the
    last match on while a recovery is tried), ``frames_not_localized`` (before the initial pose and
    while re-initialising: GPS dead reckoning, or no pose); the three add up to the frames.
    ``frames_without_pose`` (no GPS fix and no map pose yet: left out of the trajectories and of the
    MAE, never placed at an origin)."""
    loc = np.array([r.localized for r in res.records], dtype=bool)
    lost = loc & np.array([r.lost for r in res.records], dtype=bool)
    nopose = np.array([not np.all(np.isfinite(r.online)) for r in res.records], dtype=bool)
    out = {"frames_localized": int((loc & ~lost).sum()), "frames_lost": int(lost.sum()),
           "frames_not_localized": int((~loc).sum()), "frames_without_pose": int(nopose.sum())}
    return {**out, **accepted_errors(res)}


def accepted_errors(res) -> dict:
    """``accepted_error_max_m``: the largest position error (m, vs DGPS) at a frame whose pose came from
    an accepted map match (a confidently wrong pose shows here), ``accepted_over_1m`` how many such
    frames are more than 1 m off; ``first_overlap``: the first frame over the map (None: never)."""
    out: dict = {"accepted_error_max_m": None, "accepted_over_1m": None, "first_overlap": None}
    if res.groundtruth is None:
        return out
    err = np.linalg.norm(res.online.positions - res.groundtruth.positions, axis=1)
    acc = np.array([r.accepted for r in res.records], dtype=bool)
    if acc.any():
        out["accepted_error_max_m"] = float(np.nanmax(err[acc]))
        out["accepted_over_1m"] = int((err[acc] > 1.0).sum())
    if res.overlap is not None and np.asarray(res.overlap).any():
        out["first_overlap"] = int(np.flatnonzero(res.overlap)[0])
    return out


def write_graph_diagnostics(out: Path, res, prior_map) -> dict | None:
    """``graph_diagnostics.json`` (the run's graph: chi2 per factor type, worst factors, position
    sigmas, connected parts) and ``graph.png`` (the graph over the map); None without a graph."""
    from slam_movable.graph.factor_diagnostics import diagnose, plot_graph

    g = res.extra.get("graph")
    if g is None:
        return None
    graph, values, names = g
    diag = diagnose(graph, values, names)
    write_json(out / "graph_diagnostics.json", diag)
    plot_graph(out / "graph.png", graph, values, diag, prior_map.cloud, title="Run graph over the map")
    return diag


# ------------------------------------------------------------------ odometry alone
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
        # frames registered by each path ({"features": n, "gicp": m}) and the switches between them
        "frames_on_path": run.frames_on_path,
        "path_switches": run.path_switches,
        "degenerate_frames": run.degenerate_frames,
        "skipped_frames": run.skipped,
    }
    if run.groundtruth is not None and len(run.trajectory) >= 2:
        m["drift"] = drift_metrics(run.trajectory.poses, run.groundtruth.poses)
    else:
        m["drift"] = None
    return m


def write_odometry_run(out: Path, run: OdometryRun, extra: dict) -> dict:
    """The run folder of ``slam-movable odometry`` (:mod:`slam_movable.eval.odometry_run`: odometry.tum,
    odometry.kitti, groundtruth.tum, metrics.json, trajectory.png); returns the metrics."""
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
