"""``slam-movable demo``: the end-to-end path on a short simulated data set, said plainly.

It simulates the first frames of the benchmark's sequences 01 (day 1, nearly empty lot) and 03 (day 2,
slightly crowded), builds a map from 01 and re-localizes 03 in it twice: with the learned movable
filter on map and scans (the paper's "Reloc. Filtered"), and unfiltered ("Reloc. Full"). The weights
never saw this world (they are trained on other seeds of the simulator).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

from slam_movable.cli.app import app
from slam_movable.config import load_config
from slam_movable.jsonio import write_json
from slam_movable.viz.recorder import SPAWN_HELP

DEMO_SEQUENCES = ("01", "03")
METHODS = (("learned", "Reloc. Filtered (learned filter)"), ("none", "Reloc. Full (no filter)"))


def _simulate_once(data: Path, frames: int, cfg) -> None:
    """Simulate the demo sequences unless the same ones are already on disk."""
    from slam_movable.sim import simulate

    manifest = data / "manifest.json"
    if manifest.exists():
        m = json.loads(manifest.read_text())
        if m.get("frames_cap") == frames and all((data / "sequences" / s).is_dir() for s in DEMO_SEQUENCES):
            typer.echo(f"[1/3] simulated data already in {data}")
            return
    typer.echo(f"[1/3] simulating sequences {', '.join(DEMO_SEQUENCES)} ({frames} frames each) into {data}")
    simulate(data, cfg=cfg, sequences=list(DEMO_SEQUENCES), frames=frames)
    m = json.loads(manifest.read_text())
    m["frames_cap"] = frames
    write_json(manifest, m)


@app.command("demo")
def demo(
    out: Path = typer.Option(Path("runs/demo"), "--out", "-o", help="Folder for data, maps and runs."),
    frames: int = typer.Option(150, "--frames", "-n", min=20, help="Frames per simulated sequence."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    rerun: Path | None = typer.Option(None, "--rerun", help="Write a Rerun recording of both runs "
                                      "(world/learned, world/none); open it with `rerun FILE.rrd`."),
    rerun_spawn: bool = typer.Option(False, "--rerun-spawn", help=SPAWN_HELP),
) -> None:
    """Simulate two days of the parking lot, build a map on day 1, re-localize day 2 with and without
    the learned movable filter, and print the paper's metrics (1st_r, #_r, MAE)."""
    from slam_movable.outputs import check_folder
    from slam_movable.viz.recorder import check_rerun_options, recording

    check_rerun_options(rerun, rerun_spawn)
    check_folder(out, "--out", reuse=True)  # a workspace: the simulated data is reused
    t0 = time.perf_counter()
    cfg = load_config(config)
    data = out / "data"
    _simulate_once(data, frames, cfg)
    with recording(rerun, rerun_spawn, cfg, "demo: seq 03 in the map of seq 01") as rec:
        rows = _runs(data, out, cfg, rec)
    _report(rows, frames, time.perf_counter() - t0)
    if rerun is not None:
        typer.echo(f"Recording: {rerun} (open it with `rerun {rerun}`)")


def _runs(data: Path, out: Path, cfg, rec) -> list:
    from slam_movable.eval.run_folder import write_run
    from slam_movable.io import open_dataset
    from slam_movable.loops.frontend import FrontEnd
    from slam_movable.loops.localization import localize
    from slam_movable.loops.mapping import build_map
    from slam_movable.mapping.prior_map import PriorMap
    from slam_movable.mapping.store import MapStore

    rows = []
    for mode, label in METHODS:
        map_path = out / f"map01_{mode}.db"
        map_path.unlink(missing_ok=True)
        typer.echo(f"[2/3] building the day-1 map from sequence 01, filter '{mode}' -> {map_path}")
        with MapStore(map_path, create=True, zlib_level=cfg.mapping.zlib_level) as store:
            build_map(open_dataset(data, sequence="01"), store, cfg, mode, "seq01",
                      front_end=FrontEnd.build(cfg, mode))
        typer.echo(f"[3/3] localizing day-2 sequence 03 in that map, filter '{mode}'")
        with MapStore(map_path) as store:
            prior = PriorMap.for_localization(store, cfg)
        rec.scope(mode)
        res = localize(open_dataset(data, sequence="03"), prior, cfg, mode, recorder=rec)
        run = out / f"run03_{mode}"
        m = write_run(run, res, cfg, prior, {"run": f"demo seq 03 in map 01 ({mode})", "filter": mode,
                                             "map": str(map_path), "sequence": "03", "reloc": True})
        rows.append((label, m, run))
    return rows


def _report(rows: list, frames: int, seconds: float) -> None:
    typer.echo(f"\nDemo: map from simulated sequence 01 (day 1), sequence 03 (day 2) re-localized in it, "
               f"first {frames} frames of each, {seconds:.0f} s in all.")
    typer.echo(f"{'method':36s} {'1st_r':>6s} {'#_r':>6s} {'MAE online (m)':>15s} {'MAE final (m)':>14s} "
               f"{'fps':>6s}")
    for label, m, _ in rows:
        def f(v) -> str:
            return "n/a" if v is None else f"{v:.3f}"

        typer.echo(f"{label:36s} {m['first_reloc']!s:>6s} {m['n_reloc']:>6d} {f(m['mae_online']):>15s} "
                   f"{f(m['mae_final']):>14s} {m['fps']:6.1f}")
    typer.echo("Run folders (trajectories as TUM, relocalization.csv, metrics.json, error.png, "
               "trajectory_map.png): " + ", ".join(str(r) for _, _, r in rows))
    typer.echo("Simulated data: the weights of the learned filter were trained on other seeds of the "
               "simulator, never on this world.")
