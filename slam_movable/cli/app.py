"""The typer application every ``cmd_*.py`` module adds its commands to."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="slam-movable",
    help="LiDAR SLAM that removes movable objects before mapping, and re-localizes and extends maps "
    "across days in one iSAM2 factor graph.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """slam-movable: maps that last, re-localization across days."""
