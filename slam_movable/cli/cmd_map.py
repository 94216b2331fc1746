"""``slam-movable build-map`` and ``slam-movable localize``: the paper's map building and re-localization.

The run folder of ``localize`` holds ``trajectory_online.tum``, ``trajectory_final.tum``,
``groundtruth.tum`` (when the data has DGPS), ``relocalization.csv``, ``metrics.json``,
``error.png`` (position error over time, the paper's Fig. 3) and ``trajectory_map.png``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from slam_movable.cli.app import app
from slam_movable.config import load_config
from slam_movable.errors import SlamMovableError

FILTERS = ("learned", "oracle", "none")


def _fail(exc: SlamMovableError) -> None:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2)


def _check_filter(mode: str) -> None:
    if mode not in FILTERS:
        raise typer.BadParameter(f"--filter must be one of {', '.join(FILTERS)}, not '{mode}'")


def _setup_logging() -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")


@app.command("build-map")
def build_map_cmd(
    data: Path = typer.Argument(..., help="Dataset (KITTI-layout folder, simulator output, bag, ...)."),
    sequence: str | None = typer.Option(None, "--sequence", "-s", help="Sequence, e.g. 01."),
    map_path: Path = typer.Option(..., "--map", "-m", help="Map file (SQLite); created if missing."),
    filter_mode: str = typer.Option("learned", "--filter", help="Movable filter: learned, oracle or none."),
    session: str | None = typer.Option(None, "--session", help="Session name (default: seq<NN>)."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Build (or extend with one more session) a map: filtered LeGO-LOAM features per keyframe, poses
    from DGPS when the data has it (the paper's GT-Map), ground features dropped."""
    _check_filter(filter_mode)
    _setup_logging()
    try:
        from slam_movable.io import open_dataset
        from slam_movable.mapping.store import MapStore
        from slam_movable.pipeline import FrontEnd, build_map

        cfg = load_config(config)
        ds = open_dataset(data, sequence=sequence)
        fe = FrontEnd.build(cfg, filter_mode)  # a missing learned filter fails before the map is touched
        name = session or f"seq{sequence or Path(data).name}"
        created = not map_path.exists()
        try:
            with MapStore(map_path, create=True, zlib_level=cfg.mapping.zlib_level) as store:
                res = build_map(ds, store, cfg, filter_mode, name, show_progress=not quiet, front_end=fe)
        except BaseException:
            if created and map_path.exists():
                map_path.unlink()  # nothing of ours was in it
            raise
    except SlamMovableError as exc:
        _fail(exc)
    typer.echo(f"{map_path}: session '{res.session}' (letter {res.letter}) with {res.keyframes} keyframes "
               f"from {res.frames} frames, poses from {res.pose_source}, {res.seconds:.1f} s"
               + (f", {len(res.skipped)} empty scans skipped" if res.skipped else ""))


@app.command("localize")
def localize_cmd(
    data: Path = typer.Argument(..., help="Dataset to localize."),
    sequence: str | None = typer.Option(None, "--sequence", "-s", help="Sequence, e.g. 03."),
    map_path: Path = typer.Option(..., "--map", "-m", help="Map file built by build-map."),
    out: Path = typer.Option(..., "--out", "-o", help="Run folder to write."),
    filter_mode: str = typer.Option("learned", "--filter", help="Movable filter: learned, oracle or none."),
    sessions: str | None = typer.Option(None, "--sessions", help="Comma-separated map sessions (all)."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    no_reloc: bool = typer.Option(False, "--no-reloc", help="Initial pose only, then odometry alone (the "
                                  "paper's LeGO-LOAM baseline)."),
    no_gps: bool = typer.Option(False, "--no-gps", help="Ignore every GPS fix: the initial pose from place "
                                "recognition (Scan Context) against the map's keyframes."),
) -> None:
    """Localize a sequence in a map: initial pose (GPS + 45 deg rotation sweep + ICP, fitness < 0.4),
    then continuous re-localization (fitness < 0.3) as factors of one iSAM2 graph."""
    _check_filter(filter_mode)
    _setup_logging()
    try:
        from slam_movable.eval.run_folder import write_run
        from slam_movable.io import open_dataset
        from slam_movable.mapping.prior_map import PriorMap
        from slam_movable.mapping.store import MapStore
        from slam_movable.pipeline import localize

        cfg = load_config(config)
        ds = open_dataset(data, sequence=sequence)
        with MapStore(map_path) as store:
            prior = PriorMap(store, sessions.split(",") if sessions else None,
                             voxel_m=cfg.localization.map_voxel_m)
        res = localize(ds, prior, cfg, filter_mode, show_progress=not quiet, reloc=not no_reloc,
                       use_gps=not no_gps)
        m = write_run(out, res, cfg, prior, {"run": f"{data.name} seq {sequence} in {map_path.name}",
                                             "filter": filter_mode, "map": str(map_path),
                                             "sequence": sequence, "reloc": not no_reloc,
                                             "gps": not no_gps})
    except SlamMovableError as exc:
        _fail(exc)

    def f(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.3f}"

    typer.echo(f"{out}: {m['frames']} frames, first_reloc {m['first_reloc']}, n_reloc {m['n_reloc']}, "
               f"MAE online {f(m['mae_online'])} m, final {f(m['mae_final'])} m, {m['fps']:.1f} fps")
