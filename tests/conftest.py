"""Shared fixtures: small simulated data sets written once per session."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

from slam_movable.config import Config, default_config


@pytest.fixture(scope="session")
def simulated(tmp_path_factory) -> Callable[[list[str], int], Path]:
    """``simulated(sequences, frames)``: the benchmark world's first ``frames`` frames of
    ``sequences``, simulated into a temporary folder (once per distinct request)."""
    from slam_movable.sim import simulate

    made: dict[tuple[tuple[str, ...], int], Path] = {}

    def make(sequences: list[str], frames: int) -> Path:
        key = (tuple(sequences), frames)
        if key not in made:
            out = tmp_path_factory.mktemp("sim")
            simulate(out, sequences=list(sequences), frames=frames, progress=False)
            made[key] = out
        return made[key]

    return make


@pytest.fixture(scope="session")
def tool() -> Callable[[str], ModuleType]:
    """``tool(name)``: ``tools/<name>.py`` imported as a module (the tools are scripts, not a package)."""
    root = Path(__file__).resolve().parent.parent / "tools"

    def load(name: str) -> ModuleType:
        spec = importlib.util.spec_from_file_location(name, root / f"{name}.py")
        assert spec and spec.loader
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load


@pytest.fixture(scope="session")
def slow_start_cfg() -> Config:
    """The default config with keyframes every 0.3 m: the simulated car starts slowly, and short test
    runs need several keyframes."""
    return default_config().replace("mapping", keyframe_distance_m=0.3)


@pytest.fixture
def run(capsys) -> Callable[..., tuple[int, str]]:
    """``run(*args) -> (exit status, stdout + stderr)`` through the console entry point
    (``slam_movable.cli.main``), as a user's shell calls it."""
    from slam_movable.cli import main

    def call(*args: object) -> tuple[int, str]:
        code = main([str(a) for a in args])
        cap = capsys.readouterr()
        return code, cap.out + cap.err

    return call
