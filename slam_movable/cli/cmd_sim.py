"""``slam-movable simulate``: the multi-day parking-lot benchmark (or another seed's world)."""

from __future__ import annotations

from pathlib import Path

import typer

from slam_movable.cli.app import app
from slam_movable.config import load_config


@app.command("simulate")
def simulate_cmd(
    out: Path = typer.Option(
        ..., "--out", "-o", help="Output folder (KITTI-like layout, docs/simulator.md)."
    ),
    sequences: str | None = typer.Option(
        None, "--sequences", "-s", help="Comma-separated subset, e.g. 01,03."
    ),
    frames: int | None = typer.Option(None, "--frames", "-n", help="Cap on frames per sequence."),
    seed: int | None = typer.Option(
        None, "--seed", help="World seed (default: the benchmark seed of sim.yaml)."
    ),
    bag: bool = typer.Option(False, "--bag", help="Also write a ROS2 bag per sequence under OUT/bags/NN."),
    preview: bool = typer.Option(False, "--preview", help="Write preview PNGs under OUT/preview."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out if it is a folder that is not "
                                   "empty."),
) -> None:
    """Simulate the HDL-64E parking-lot data set: 7 sequences over 3 days, labels, boxes, DGPS, GPS."""
    from slam_movable.outputs import atomic_folder, check_folder
    from slam_movable.sim import simulate

    check_folder(out, "--out", overwrite)
    cfg = load_config(config)
    seqs = [s.strip() for s in sequences.split(",") if s.strip()] if sequences else None
    with atomic_folder(out) as tmp:  # the data set appears when complete
        simulate(tmp, cfg=cfg, seed=seed, sequences=seqs, frames=frames, bag=bag, preview=preview,
                 progress=not quiet)
    typer.echo(f"wrote {out}")
