"""``slam-movable`` command line. Commands live in ``cmd_*.py`` modules beside this file, each adding
its commands to :data:`slam_movable.cli.app.app`; they parse arguments and call the library."""

from __future__ import annotations

import importlib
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
    _load_commands()
    try:  # the command group turns a SlamMovableError into one message and status 2 (cli/app.py)
        app(args=argv, prog_name="slam-movable")  # standalone: typer prints usage errors and exits
    except SlamMovableError as exc:  # raised outside a command (while the group is built)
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
