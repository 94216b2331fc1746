"""Multi-day parking-lot simulator: an HDL-64E S3 cast into a seeded supermarket parking lot over three
days, with DGPS ground truth, a consumer GPS, per-point SemanticKITTI labels and 3D boxes.

``simulate(out, ...)`` writes the KITTI-like layout documented in ``docs/simulator.md``. Importing this
package is cheap (Open3D is only imported when a scene is built).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from slam_movable.config import Config

__all__ = ["simulate"]


def simulate(
    out: Path,
    cfg: Config | None = None,
    seed: int | None = None,
    sequences: list[str] | None = None,
    frames: int | None = None,
    bag: bool = False,
    preview: bool = False,
    progress: bool = True,
) -> Path:
    """Simulate the benchmark (or the world of another ``seed``) and write it to ``out``.

    ``seed`` None is the benchmark seed ``cfg.sim.seed``; ``sequences`` picks a subset of "01".."07";
    ``frames`` caps the frames per sequence; ``bag`` also writes a ROS2 bag per sequence under
    ``out/bags/NN``; ``preview`` writes PNGs under ``out/preview``. Returns ``out``.
    """
    from slam_movable.sim.sequence import run_simulation

    return run_simulation(
        Path(out),
        cfg=cfg,
        seed=seed,
        sequences=sequences,
        frames=frames,
        bag=bag,
        preview=preview,
        progress=progress,
    )
