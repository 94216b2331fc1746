"""Multi-day map commands: ``extend-map`` (paper Sec. IV-C), ``merge-maps``, ``export`` and ``graph-info``.
See docs/multiday.md."""

from __future__ import annotations

from pathlib import Path

import typer

from slam_movable.cli.app import WEIGHTS_OPTION_HELP, app, check_filter, distinct, with_weights
from slam_movable.config import load_config
from slam_movable.viz.recorder import SPAWN_HELP


def _f(v: float | None, spec: str = ".3f") -> str:
    return "n/a" if v is None else format(v, spec)


@app.command("extend-map")
def extend_map_cmd(
    data: Path = typer.Argument(..., help="Dataset root holding the sequences (KITTI layout / simulator)."),
    sequences: str = typer.Option(..., "--sequences", "-s", help="Comma-separated, e.g. 01,03,07: the "
                                  "first is mapped (unless the map has it), each next added as a new day."),
    map_path: Path = typer.Option(..., "--map", "-m", help="Map file (SQLite); created if missing."),
    filter_mode: str = typer.Option("learned", "--filter", help="Movable filter: learned, oracle or none."),
    frames: int | None = typer.Option(None, "--frames", "-n", help="First N frames of each sequence."),
    weights: Path | None = typer.Option(None, "--weights", help=WEIGHTS_OPTION_HELP),
    out: Path | None = typer.Option(None, "--out", "-o", help="Run folder: metrics.json, TUM files, PNG."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    tight_map: bool = typer.Option(False, "--tight-map", help="Ablation: hold the map by tight priors (as "
                                   "localize does) instead of optimising it jointly; it is not rewritten."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out if it is a folder that is not "
                                   "empty, and a --map file that is not a map (a map is always extended)."),
    rerun: Path | None = typer.Option(None, "--rerun", help="Write a Rerun recording of the added days "
                                      "(each under world/seq<NN>)."),
    rerun_spawn: bool = typer.Option(False, "--rerun-spawn", help=SPAWN_HELP),
) -> None:
    """Multi-day map extension: localize each next sequence in the map so far, with the map's sessions
    free in the same iSAM2 graph (the first anchored), and append it with our optimised poses. Prints
    the map-extension fitness (composed trajectories ICP-aligned to DGPS, m^2) and per-session MAE."""
    check_filter(filter_mode)
    seqs = [s.strip() for s in sequences.split(",") if s.strip()]
    distinct(seqs, "--sequences")  # before any work: a day given twice is added once
    from slam_movable.eval.extension import extend_map, nothing_to_extend
    from slam_movable.localization.checks import check_extension_gps
    from slam_movable.outputs import check_folder, check_map
    from slam_movable.viz.recorder import check_rerun_options, recording

    # every output checked before the map is touched
    replace = check_map(map_path, "--map", overwrite)
    if out is not None:
        check_folder(out, "--out", overwrite)
    check_rerun_options(rerun, rerun_spawn)
    cfg = with_weights(load_config(config), weights)
    nothing_to_extend(seqs, map_path, fresh=replace)
    check_extension_gps(data, seqs, map_path, cfg, frames, fresh=replace)  # GPS far from the map
    if replace:
        map_path.unlink()  # not a map (checked above), replaced as --overwrite asks
    with recording(rerun, rerun_spawn, cfg, f"extend-map {','.join(seqs)} into {map_path.name}") as rec:
        res = extend_map(data, seqs, map_path, cfg, filter_mode, frames, out, progress=not quiet,
                         joint=not tight_map, recorder=rec)
    for s in res.sessions:
        extra = "" if s.mode != "extended" else (f", n_reloc {s.n_reloc}/{s.frames}, first_reloc "
                                                 f"{s.first_reloc}, localization MAE online "
                                                 f"{_f(s.mae_online)} final {_f(s.mae_final)} m")
        typer.echo(f"  {s.letter} {s.session} ({s.mode}): {s.keyframes} keyframes, MAE {_f(s.mae)} m{extra}")
    typer.echo(f"{map_path}: map-extension fitness {_f(res.fitness, '.4f')} m^2 (filter {filter_mode}, "
               f"{len(res.sessions)} sessions)" + (f"; run folder {out}" if out else ""))
    if rerun is not None:
        typer.echo(f"recording: {rerun} (open it with `rerun {rerun}`)")


@app.command("merge-maps")
def merge_maps_cmd(
    a: Path = typer.Argument(..., help="First map file (its sessions come first)."),
    b: Path = typer.Argument(..., help="Second map file (its sessions are re-lettered after A's)."),
    out: Path = typer.Option(..., "--out", "-o", help="New map file to write."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out if it exists."),
) -> None:
    """Merge two map files session by session into a new one (one transaction per session; the new file
    appears only when complete). A map is never merged with itself (the same file, or a copy)."""
    from slam_movable.mapping.merge import merge_maps
    from slam_movable.outputs import check_file

    check_file(out, "--out", overwrite)
    r = merge_maps(a, b, out, overwrite=overwrite)
    for old, new in r.renamed.items():
        typer.echo(f"  session {old} renamed to '{new}' (name taken)")
    letters = ", ".join(f"{k}={v}" for k, v in r.letters.items())
    typer.echo(f"{out}: {r.sessions} sessions ({letters}), {r.keyframes} keyframes, {r.factors} factors")


@app.command("export")
def export_cmd(
    map_path: Path = typer.Argument(..., help="Map file."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder to write."),
    session: str | None = typer.Option(None, "--session", help="Comma-separated sessions (default all)."),
    fmt: str = typer.Option("tum", "--format", help="Trajectory format: tum or kitti."),
    cloud: Path | None = typer.Option(None, "--cloud", help="Also write the map cloud (PLY), e.g. map.ply."),
    voxel: float = typer.Option(0.2, "--voxel", help="Voxel size (m) of the exported cloud; 0 = none."),
    kinds: str = typer.Option("edge,surface", "--kinds", help="Cloud kinds: edge, surface, static."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out (a folder that is not empty) "
                                   "and an absolute --cloud file that exists."),
) -> None:
    """Export the optimised keyframe trajectory of each session (TUM or KITTI, ENU T_world_sensor) and
    the map cloud."""
    from slam_movable.mapping.export import check_voxel, export_map
    from slam_movable.mapping.store import MapStore
    from slam_movable.outputs import check_file, check_folder

    check_voxel(voxel, "--voxel")  # as a config voxel size: finite, >= 0
    check_folder(out, "--out", overwrite)
    if cloud is not None:  # a relative --cloud lands in --out, replaced whole
        check_file(cloud if cloud.is_absolute() else out / cloud, "--cloud",
                   overwrite or not cloud.is_absolute())
    with MapStore(map_path) as store:
        r = export_map(store, out, session.split(",") if session else None, fmt, cloud,
                       tuple(k.strip() for k in kinds.split(",") if k.strip()), voxel)
    typer.echo(f"{out}: {len(r.files)} files, {r.keyframes} keyframes"
               + (f", cloud {r.cloud_points} points" if cloud else ""))


@app.command("graph-info")
def graph_info_cmd(
    map_path: Path = typer.Argument(..., help="Map file."),
    g2o: Path | None = typer.Option(None, "--g2o", help="Write the pose graph as g2o to this path."),
    as_json: Path | None = typer.Option(None, "--json", help="Write the diagnostics as JSON."),
    png: Path | None = typer.Option(None, "--png", help="Draw the graph over the map, worst factors marked."),
    worst: int = typer.Option(10, "--worst", min=0, help="How many of the worst factors to list."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --g2o / --json / --png files that "
                                   "exist."),
) -> None:
    """Sessions, keyframes, factors by type (count, whitened-residual chi2 mean and max), the worst
    factors, per-session position sigma from the marginals, connected parts, map-match fitness and
    extent of a map file (after extend-map: the joint graph)."""
    from slam_movable.graph.diagnostics import format_info, graph_info, write_g2o
    from slam_movable.graph.factor_diagnostics import format_diagnostics, map_diagnostics, plot_graph
    from slam_movable.jsonio import write_json
    from slam_movable.mapping.prior_map import PriorMap
    from slam_movable.mapping.store import MapStore
    from slam_movable.outputs import check_file

    if g2o is not None:
        check_file(g2o, "--g2o", overwrite)
        check_file(Path(f"{g2o}.keys.csv"), "--g2o", overwrite)
    if as_json is not None:
        check_file(as_json, "--json", overwrite)
    if png is not None:
        check_file(png, "--png", overwrite)
    cfg = load_config(config)
    with MapStore(map_path) as store:
        info = graph_info(store)
        diag, graph, values = map_diagnostics(store, cfg, worst)
        info.update(diag)
        n = write_g2o(store, cfg, g2o) if g2o is not None else None
        if png is not None:
            cloud = PriorMap(store, voxel_m=max(cfg.localization.map_voxel_m, 0.5)).cloud
            plot_graph(png, graph, values, diag, cloud, title=f"Graph of {map_path.name}")
    if as_json is not None:
        write_json(as_json, info)
    typer.echo(format_info(info))
    typer.echo(format_diagnostics(diag))
    if n is not None:
        typer.echo(f"{g2o}: {n} edges ({info['keyframes']} vertices; ids in {g2o}.keys.csv)")
