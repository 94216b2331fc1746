"""``slam-movable`` command line. Commands live in ``cmd_*.py`` modules beside this file, each adding
its commands to :data:`slam_movable.cli.app.app`; they parse arguments and call the library."""

from __future__ import annotations

import importlib
import logging
import pkgutil
import sys

from slam_movable.cli.app import app
from slam_movable.errors import SlamMovableError

__all__ = ["app", "main", "run"]


def _load_commands() -> None:
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("cmd_"):
            importlib.import_module(f"{__name__}.{info.name}")


def main(argv: list[str] | None = None) -> int:
    """Entry point: user errors are printed as one message and exit with status 2, no traceback."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    _load_commands()
    try:
        app(args=argv, prog_name="slam-movable")  # standalone: typer prints usage errors and exits
    except SlamMovableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"error: {exc.filename}: no such file or folder", file=sys.stderr)
        return 2
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return 0


if __name__ == "__main__":
    sys.exit(main())


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
