"""Multi-day map extension (paper Sec. IV-C): map the first sequence, then localize every next one in
the map so far and append it as a new session, the earlier sessions re-optimised jointly.

Implementation in progress; the signature is the contract for ``eval/experiments.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from slam_movable.config import Config


@dataclass
class SessionMetrics:
    """One session of an extension: ``mae`` (m, vs DGPS, no alignment) of its keyframe poses."""

    sequence: str
    session: str
    letter: str
    keyframes: int
    frames: int
    mae: float | None
    n_reloc: int = 0
    first_reloc: int | None = None
    seconds: float = 0.0


@dataclass
class ExtensionResult:
    """``fitness``: map-extension fitness (m^2): mean squared distance between the composed per-day
    trajectories and the ground truth after ICP alignment (paper: 0.26 unfiltered, 0.13 filtered)."""

    fitness: float | None
    sessions: list[SessionMetrics]
    store_path: Path
    filter_mode: str
    metrics: dict = field(default_factory=dict)


def extend_map(dataset_root: Path, sequences: list[str], store_path: Path, cfg: Config, filter_mode: str,
               frames: int | None = None, out: Path | None = None, progress: bool = True) -> ExtensionResult:
    """Map ``sequences[0]`` (or use the sessions already in ``store_path``), then extend the map with each
    next sequence; returns the map-extension fitness and per-session metrics."""
    raise RuntimeError("extend_map: implementation in progress")
