"""``slam-movable build-map`` and ``slam-movable localize``: the paper's map building and re-localization.

The run folder of ``localize`` holds ``trajectory_online.tum``, ``trajectory_final.tum``,
``groundtruth.tum`` (when the data has DGPS), ``relocalization.csv``, ``metrics.json``,
``error.png`` (position error over time, the paper's Fig. 3) and ``trajectory_map.png``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from slam_movable.cli.app import WEIGHTS_OPTION_HELP, app, check_filter, distinct, with_weights
from slam_movable.config import load_config
from slam_movable.viz.recorder import RERUN_HELP, SPAWN_HELP


@app.command("build-map")
def build_map_cmd(
    data: Path = typer.Argument(..., help="Dataset (KITTI-layout folder, simulator output, bag, ...)."),
    sequence: str | None = typer.Option(None, "--sequence", "-s", help="Sequence, e.g. 01."),
    map_path: Path | None = typer.Option(None, "--map", "-m", help="Map file (SQLite); created if missing."),
    filter_mode: str = typer.Option("learned", "--filter", help="Movable filter: learned, oracle or none "
                                    "(batch: a comma-separated list)."),
    session: str | None = typer.Option(None, "--session", help="Session name (default: seq<NN>)."),
    sequences: str | None = typer.Option(None, "--sequences", help="Batch: comma-separated sequences, one "
                                         "map each, DIR/map<NN>_<filter>.db (existing maps are kept)."),
    map_dir: Path | None = typer.Option(None, "--map-dir", help="Batch: folder of the maps."),
    frames: int | None = typer.Option(None, "--frames", "-n", min=2, help="Batch: first N frames only."),
    workers: int = typer.Option(1, "--workers", "-j", min=1, help="Batch: maps built at a time (N > 1: a "
                                "local Ray with N CPUs)."),
    ray_address: str | None = typer.Option(None, "--ray-address", help="Batch: build on this Ray cluster."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    weights: Path | None = typer.Option(None, "--weights", help=WEIGHTS_OPTION_HELP),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a --map file that is not a map "
                                   "(e.g. 0 bytes); a map file is always extended, never replaced."),
) -> None:
    """Build (or extend with one more session) a map: filtered LeGO-LOAM features per keyframe, poses
    from DGPS when the data has it (the paper's GT-Map), ground features dropped. Batch form:
    ``--sequences 01,03 --map-dir DIR`` builds one map per sequence (and filter), in parallel with
    ``--workers N`` or ``--ray-address``."""
    if sequences is not None or map_dir is not None:
        _build_maps_batch(data, sequences, map_dir, filter_mode, frames, workers, ray_address, config, quiet,
                          weights, conflicts=[n for n, v in (("--sequence", sequence), ("--map", map_path),
                                                    ("--session", session)) if v is not None])
        return
    if map_path is None:
        raise typer.BadParameter("give --map FILE (one sequence), or --sequences and --map-dir (a batch)")
    check_filter(filter_mode)
    from slam_movable.io import open_dataset
    from slam_movable.loops.frontend import FrontEnd
    from slam_movable.loops.mapping import build_map
    from slam_movable.mapping.store import MapStore
    from slam_movable.outputs import check_map

    replace = check_map(map_path, "--map", overwrite)
    cfg = with_weights(load_config(config), weights)
    ds = open_dataset(data, sequence=sequence, sensor=cfg.sensor)
    fe = FrontEnd.build(cfg, filter_mode)  # a missing learned filter fails before the map is touched
    name = session or f"seq{sequence or Path(data).name}"
    if replace:
        map_path.unlink()  # not a map (checked above), replaced as --overwrite asks
    created = not map_path.exists()
    try:
        with MapStore(map_path, create=True, zlib_level=cfg.mapping.zlib_level) as store:
            res = build_map(ds, store, cfg, filter_mode, name, show_progress=not quiet, front_end=fe)
    except BaseException:
        if created:  # nothing of ours was in it
            for p in (map_path, map_path.with_name(map_path.name + "-journal")):
                p.unlink(missing_ok=True)
        raise
    typer.echo(f"{map_path}: session '{res.session}' (letter {res.letter}) with {res.keyframes} keyframes "
               f"from {res.frames} frames, poses from {res.pose_source}, {res.seconds:.1f} s"
               + (f", {len(res.skipped)} empty scans skipped" if res.skipped else ""))


def _build_maps_batch(data: Path, sequences: str | None, map_dir: Path | None, filters: str,
                      frames: int | None, workers: int, ray_address: str | None, config: Path | None,
                      quiet: bool, weights: Path | None, conflicts: list[str]) -> None:
    """``build-map DATA --sequences 01,03 --map-dir DIR``: one map per sequence and filter, each a task."""
    if sequences is None or map_dir is None:
        raise typer.BadParameter("the batch form needs both --sequences and --map-dir")
    if conflicts:
        raise typer.BadParameter(f"{', '.join(conflicts)}: for one sequence only; the batch form names its "
                                 "maps DIR/map<NN>_<filter>.db")
    chosen = [f.strip() for f in filters.split(",") if f.strip()]
    for f in chosen:
        check_filter(f)
    seqs = [s.strip() for s in sequences.split(",") if s.strip()]
    distinct(seqs, "--sequences")
    distinct(chosen, "--filter")
    from tqdm import tqdm

    from slam_movable.eval.batch import build_maps
    from slam_movable.eval.executor import make_executor
    from slam_movable.io import open_dataset

    cfg = with_weights(load_config(config), weights)
    for s in seqs:  # a wrong name fails now, not after the other maps
        open_dataset(data, sequence=s, sensor=cfg.sensor)
    bar = tqdm(total=len(seqs) * len(chosen), desc="build-map", unit=" map", disable=quiet)

    def done(task, o) -> None:
        bar.update(1)
        bar.write(f"{task.key}: " + (f"FAILED: {o.error}" if not o.ok else _built(o.value)))

    with make_executor(workers, ray_address, cfg) as executor:
        outcomes = build_maps(data, seqs, chosen, map_dir, cfg, executor, frames, done)
    bar.close()
    failed = [k for k, o in outcomes.items() if not o.ok]
    typer.echo(f"{map_dir}: {len(outcomes) - len(failed)} of {len(outcomes)} maps ready"
               + (f"; FAILED: {', '.join(f'{s} {f}' for s, f in failed)}" if failed else ""))
    if failed:
        raise typer.Exit(1)


def _built(v: dict) -> str:
    if not v["built"]:
        return f"{v['path']} exists, kept"
    return (f"{v['path']}: {v['keyframes']} keyframes from {v['frames']} frames, poses from "
            f"{v['pose_source']}, {v['seconds']:.1f} s")


@app.command("localize")
def localize_cmd(
    data: Path = typer.Argument(..., help="Dataset to localize."),
    sequence: str | None = typer.Option(None, "--sequence", "-s", help="Sequence, e.g. 03."),
    map_path: Path = typer.Option(..., "--map", "-m", help="Map file built by build-map."),
    out: Path = typer.Option(..., "--out", "-o", help="Run folder to write."),
    filter_mode: str = typer.Option("learned", "--filter", help="Movable filter: learned, oracle or none."),
    sessions: str | None = typer.Option(None, "--sessions", help="Comma-separated map sessions (all)."),
    weights: Path | None = typer.Option(None, "--weights", help=WEIGHTS_OPTION_HELP),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    no_reloc: bool = typer.Option(False, "--no-reloc", help="Initial pose only, then odometry alone (the "
                                  "paper's LeGO-LOAM baseline)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out if it is a folder that is "
                                   "not empty."),
    rerun: Path | None = typer.Option(None, "--rerun", help=RERUN_HELP),
    rerun_spawn: bool = typer.Option(False, "--rerun-spawn", help=SPAWN_HELP),
    no_gps: bool = typer.Option(False, "--no-gps", help="Ignore every GPS fix: the initial pose from place "
                                "recognition (correlative scan matching against the whole map, Scan "
                                "Context against its keyframes)."),
) -> None:
    """Localize a sequence in a map: initial pose (GPS + 45 deg rotation sweep + ICP, fitness < 0.4),
    then continuous re-localization (fitness < 0.3) as factors of one iSAM2 graph."""
    check_filter(filter_mode)
    from slam_movable.eval.run_folder import write_run
    from slam_movable.io import open_dataset
    from slam_movable.io.rings import scan_layout
    from slam_movable.localization.checks import check_gps_near_map
    from slam_movable.loops.localization import localize
    from slam_movable.mapping.prior_map import PriorMap
    from slam_movable.mapping.store import MapStore
    from slam_movable.outputs import check_folder
    from slam_movable.viz.recorder import check_rerun_options, recording

    check_folder(out, "--out", overwrite)
    check_rerun_options(rerun, rerun_spawn)
    cfg = with_weights(load_config(config), weights)
    with MapStore(map_path) as store:
        prior = PriorMap.for_localization(store, cfg, sessions.split(",") if sessions else None)
    ds = open_dataset(data, sequence=sequence, sensor=cfg.sensor)
    if not no_gps:  # GPS as far from the map as another place: refused before the run
        check_gps_near_map(ds, prior.positions, cfg, data, map_path)
    name = f"localize {data.name} seq {sequence} in {map_path.name}"
    with recording(rerun, rerun_spawn, cfg, name) as rec:
        res = localize(ds, prior, cfg, filter_mode, show_progress=not quiet, reloc=not no_reloc,
                       use_gps=not no_gps, recorder=rec)
    m = write_run(out, res, cfg, prior, {"run": f"{data.name} seq {sequence} in {map_path.name}",
                                         "filter": filter_mode, "map": str(map_path),
                                         "sequence": sequence, "reloc": not no_reloc,
                                         "gps": not no_gps, "scans": scan_layout(ds)})

    def f(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.3f}"

    typer.echo(f"{out}: {m['frames']} frames, first_reloc {m['first_reloc']}, n_reloc {m['n_reloc']}, "
               f"MAE online {f(m['mae_online'])} m, final {f(m['mae_final'])} m, {m['fps']:.1f} fps")
    if rerun is not None:
        typer.echo(f"recording: {rerun} (open it with `rerun {rerun}`)")
