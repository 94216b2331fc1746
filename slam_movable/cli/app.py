"""The typer application every ``cmd_*.py`` module adds its commands to.

Every command runs inside :func:`slam_movable.outputs.claiming`: the output folders and map files it
checks are claimed (an OS lock each, see :mod:`slam_movable.outputs`) until it ends, so that a second
process writing the same output fails at its start, naming this one."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from typer.core import TyperGroup

from slam_movable.errors import SlamMovableError
from slam_movable.stages import FILTER_MODES

if TYPE_CHECKING:
    from slam_movable.config import Config

#: movable filter modes of every command with ``--filter`` (slam_movable.stages.FILTER_MODES)
FILTERS = FILTER_MODES


class _Commands(TyperGroup):
    """The command group: a :class:`SlamMovableError` from any command (bad input, a bad path, a
    failed run) is one ``error: ...`` line on stderr and exit status 2, no traceback -- in one place,
    for the console script and for ``CliRunner`` alike."""

    def invoke(self, ctx: Any) -> Any:  # a click Context (typer vendors its own click)
        try:
            return super().invoke(ctx)
        except SlamMovableError as exc:
            typer.echo(f"error: {exc}", err=True)
            ctx.exit(2)


app = typer.Typer(
    cls=_Commands,
    name="slam-movable",
    help="LiDAR SLAM that removes movable objects before mapping, and re-localizes and extends maps "
    "across days in one iSAM2 factor graph.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(ctx: typer.Context) -> None:
    """slam-movable: maps that last, re-localization across days."""
    from slam_movable.outputs import claiming

    # one logging set-up for every command: warnings and progress notes, "LEVEL logger: message"
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    # released when the command ends, however it ends (click closes the context)
    ctx.with_resource(claiming(f"slam-movable {ctx.invoked_subcommand or ''}".strip()))


def distinct(values: list[str], option: str) -> list[str]:
    """``values`` of a comma-separated ``option``, each once: ArgumentError naming the first one given
    twice (``-s 03,03`` would report two days and add one)."""
    from slam_movable.errors import ArgumentError

    seen: set[str] = set()
    for v in values:
        if v in seen:
            raise ArgumentError(f"{option} {','.join(values)}: '{v}' is given twice; give each once")
        seen.add(v)
    return values


def check_filter(mode: str, option: str = "--filter") -> str:
    """``mode`` if it is one of :data:`FILTERS`, else a usage error naming the option."""
    if mode not in FILTERS:
        raise typer.BadParameter(f"{option} must be one of {', '.join(FILTERS)}, not '{mode}'")
    return mode


WEIGHTS_OPTION_HELP = ("Learned filter's weights folder (fv.pt, bev.pt and the geometry-only pair, e.g. "
                       "written by train --real; default: segmentation.weights_dir, else the shipped ones).")


def with_weights(cfg: Config, weights: Path | None) -> Config:
    """``cfg`` with ``segmentation.weights_dir`` set to the folder ``weights`` (``--weights``), checked
    to hold the first pair's files; ``cfg`` as it is without one."""
    from slam_movable.errors import DataError

    if weights is None:
        return cfg
    seg = cfg.segmentation
    missing = [n for n in (seg.fv_weights, seg.bev_weights) if not (weights / n).is_file()]
    if not weights.is_dir() or missing:
        what = "is not a folder" if not weights.is_dir() else f"holds no {', '.join(missing)}"
        raise DataError(f"{weights}: --weights {what} (a weights folder, e.g. written by train --real)")
    return cfg.replace("segmentation", weights_dir=str(weights.resolve()))
