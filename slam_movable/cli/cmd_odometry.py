"""``slam-movable odometry``: the front-end alone on any dataset (what a KISS-ICP user runs first).

Writes ``odometry.tum``, ``odometry.kitti``, ``groundtruth.tum`` (when the data has it),
``metrics.json`` and ``trajectory.png`` to ``--out`` (slam_movable/eval/odometry_run.py).
"""

from __future__ import annotations

from pathlib import Path

import typer

from slam_movable.cli.app import WEIGHTS_OPTION_HELP, app, check_filter, with_weights
from slam_movable.config import load_config
from slam_movable.viz.recorder import RERUN_HELP, SPAWN_HELP


@app.command("odometry")
def odometry_cmd(
    data: Path = typer.Argument(..., help="Dataset: KITTI odometry/raw/tracking, simulator output, ROS1/ROS2 "
                                "bag, or a folder of .bin/.pcd/.ply scans."),
    sequence: str | None = typer.Option(None, "--sequence", "-s", help="Sequence / drive, e.g. 01."),
    out: Path = typer.Option(..., "--out", "-o", help="Run folder to write."),
    filter_mode: str = typer.Option("none", "--filter", help="Movable filter: none, learned or oracle."),
    weights: Path | None = typer.Option(None, "--weights", help=WEIGHTS_OPTION_HELP),
    frames: int | None = typer.Option(None, "--frames", "-n", min=1, help="Only the first N frames."),
    kind: str | None = typer.Option(None, "--kind", help="Reader, when the path does not tell."),
    topic: str | None = typer.Option(None, "--topic", help="PointCloud2 topic of a bag."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out if it is a folder that is "
                                   "not empty."),
    rerun: Path | None = typer.Option(None, "--rerun", help=RERUN_HELP),
    rerun_spawn: bool = typer.Option(False, "--rerun-spawn", help=SPAWN_HELP),
) -> None:
    """LiDAR odometry (LeGO-LOAM features on organised scans, scan-to-map GICP on any other cloud):
    trajectory as TUM and KITTI poses, fps and per-stage ms, RTE/ATE when the data has ground truth."""
    check_filter(filter_mode)
    from slam_movable.eval.odometry_run import run_odometry
    from slam_movable.eval.run_folder import write_odometry_run
    from slam_movable.io import FirstFrames, open_dataset
    from slam_movable.io.rings import scan_layout
    from slam_movable.outputs import check_folder
    from slam_movable.viz.recorder import check_rerun_options, recording

    check_folder(out, "--out", overwrite)  # before any work
    check_rerun_options(rerun, rerun_spawn)
    cfg = with_weights(load_config(config), weights)
    ds = open_dataset(data, kind=kind, sequence=sequence, topic=topic, sensor=cfg.sensor)
    if frames is not None:
        ds = FirstFrames(ds, frames)
    with recording(rerun, rerun_spawn, cfg, f"odometry {data.name} seq {sequence}") as rec:
        run = run_odometry(ds, cfg, filter_mode, show_progress=not quiet, recorder=rec)
    m = write_odometry_run(out, run, {"data": str(data), "sequence": sequence, "filter": filter_mode,
                                      "scans": scan_layout(ds)})
    d = m["drift"]
    drift = (f", RTE {d['rte_percent']:.3f} %, ATE {d['ate_m']:.3f} m over {d['path_length_m']:.1f} m"
             if d else ", no ground truth")
    typer.echo(f"{out}: {m['frames']} frames, {m['registration']} registration, {m['fps']:.1f} fps{drift}")
    if rerun is not None:
        typer.echo(f"Recording: {rerun} (open it with `rerun {rerun}`)")
