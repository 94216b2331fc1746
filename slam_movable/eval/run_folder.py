"""The run folder of a localization: trajectories (TUM), relocalization.csv, metrics.json and plots.

One writer for ``slam-movable localize``, the demo, the experiment runner and the benchmarks.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from slam_movable.config import Config
from slam_movable.jsonio import write_json
from slam_movable.outputs import atomic_folder


def write_run(out: Path, res, cfg: Config, prior_map, extra: dict) -> dict:
    """Write the run folder (complete, under a temporary name, then renamed to ``out``, replacing an
    existing one); returns the metrics."""
    from slam_movable.localization.checks import run_warnings

    warnings = run_warnings(res, cfg, str(extra.get("run", "")))
    with atomic_folder(out) as tmp:
        return _write_run(tmp, res, cfg, prior_map, {**extra, "warnings": warnings})


def _write_run(out: Path, res, cfg: Config, prior_map, extra: dict) -> dict:
    from slam_movable.eval.metrics import localization_metrics, position_errors
    from slam_movable.eval.plots import plot_error, plot_trajectory_map
    from slam_movable.io.writers import write_tum

    write_tum(out / "trajectory_online.tum", res.online)
    write_tum(out / "trajectory_final.tum", res.final)
    if res.groundtruth is not None:
        write_tum(out / "groundtruth.tum", res.groundtruth)
    with (out / "relocalization.csv").open("w", newline="") as fh:
        cols = ["frame", "accepted", "fitness", "map_keyframe", "kind", "fitness_ok", "overlap", "icp_ms"]
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(res.matches)
    accepted = np.array([r.accepted for r in res.records], dtype=bool)
    m = localization_metrics(res.online, res.final, res.groundtruth, accepted, res.overlap)
    n = max(len(res.records), 1)
    ms = res.stage_ms
    m.update({
        "fps": len(res.records) / res.seconds if res.seconds > 0 else None,
        "seconds": res.seconds,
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
        **extra,
    })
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
