"""``slam-movable dump-config``: the full configuration as YAML."""

from __future__ import annotations

from pathlib import Path

import typer

from slam_movable.cli.app import app
from slam_movable.config import load_config


@app.command("dump-config")
def dump_config(
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
) -> None:
    """Print the full configuration (defaults from configs/, plus --config) as YAML."""
    cfg = load_config(config)
    typer.echo(f"# slam-movable configuration; defaults from {Path(next(iter(cfg.sources.values()))).parent}")
    typer.echo(cfg.to_yaml(), nl=False)
