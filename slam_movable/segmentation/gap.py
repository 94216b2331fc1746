"""Figures of the simulator-to-real gap of the learned filter (docs/segmentation.md, "Simulator to
real"): one pair of weights on the real KITTI object frames (when they exist), on an unseen simulator
world as cast, and on the same scans with reflectivity set to 0. Used by ``tools/train_robust.py``
(checkpoint evaluation) and ``tools/bench_segmentation.py real``, which cast the simulator frames
(``spread_frames`` of ``sim/training_frames.py``, seed ``EVAL_SEED``, sequence ``EVAL_SEQUENCE``)
and hand them in: the learned filter does not import the simulator."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from slam_movable.segmentation.filter import WEIGHTS_DIR, MovableFilter
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import Config

_REPO = Path(__file__).resolve().parents[2]
#: Where the real validation frames are looked for (never copied into the repository).
REAL_CANDIDATES = (_REPO.parent / "shared" / "real" / "kitti-object-dev",
                   _REPO.parent.parent / "shared" / "real" / "kitti-object-dev")
EVAL_SEED = 555  # a simulator world no weights were trained on (training seeds: configs/segmentation.yaml)
EVAL_SEQUENCE = "03"  # day 2 of that world


def default_real() -> Path | None:
    """The KITTI object validation folder beside the checkout, or None when there is none."""
    return next((p for p in REAL_CANDIDATES if p.is_dir()), None)


def zero_reflectivity(frames: Iterable[Frame]) -> Iterator[Frame]:
    """The same frames with every reflectivity set to 0 (copies; the inputs are left as they are)."""
    for f in frames:
        pts = f.points.copy()
        pts[:, 3] = 0.0
        yield dataclasses.replace(f, points=pts)


def evaluate_pair(cfg: Config, fv: Path | None, bev: Path | None, real: Path | None, sim: Sequence[Frame],
                  sim_source: dict[str, Any] | None = None, progress: bool = False) -> dict:
    """Figures of the learned filter with weights ``fv`` / ``bev`` (None: the shipped ones): per view
    and fused, on the real frames (when ``real`` exists), on the simulator frames ``sim`` as cast and
    with reflectivity 0 (none when ``sim`` is empty; ``sim_source``, e.g. the world's seed and the
    sequence, is stored with their figures). ``fv_static_fp``: share of the static points the front view
    calls movable. ``fv`` and ``bev`` None: the shipped filter as a user gets it, which sends scans
    without reflectivity, or outside the first pair's reflectivity domain (the real KITTI frames), to its
    geometry-only pair (``geometry_frames`` counts them); weights given:
    that pair alone on every scan."""
    from slam_movable.io.detect import open_dataset
    from slam_movable.segmentation.evaluate import evaluate_frames

    shipped = WEIGHTS_DIR / cfg.segmentation.fv_weights, WEIGHTS_DIR / cfg.segmentation.bev_weights
    weights = None if fv is None and bev is None else (fv or shipped[0], bev or shipped[1])
    filt = MovableFilter.from_config(cfg, "learned", weights=weights)
    keys = ("fv_iou", "bev_iou", "fused_iou", "precision", "recall", "fv_static_fp", "bev_static_fp",
            "ms_per_frame", "frames", "movable_points", "points", "geometry_frames")
    out: dict = {"fv": str(fv or "shipped"), "bev": str(bev or "shipped")}
    if real is not None and real.is_dir():
        ds = open_dataset(real)
        per = [evaluate_frames(filt, [ds[i]], progress=False) for i in range(len(ds))]
        r = evaluate_frames(filt, (ds[i] for i in range(len(ds))), total=len(ds), progress=progress)
        out["real"] = {k: r[k] for k in keys} | {"path": str(real),
                                                 "per_frame_fused_iou": [p["fused_iou"] for p in per]}
    else:
        out["real"] = None
    if not sim:
        return out
    frames = list(sim)
    about = dict(sim_source or {})
    r = evaluate_frames(filt, frames, total=len(frames), progress=progress)
    out["sim"] = {k: r[k] for k in keys} | about
    r = evaluate_frames(filt, zero_reflectivity(frames), total=len(frames), progress=progress)
    out["sim_refl0"] = {k: r[k] for k in keys} | about
    return out


def print_table(res: dict) -> None:
    """The figures of :func:`evaluate_pair` as a small table on stdout."""
    print(f"{'set':<10} {'fv_iou':>7} {'bev_iou':>7} {'fused':>7} {'P':>6} {'R':>6} {'fvFP':>6} {'bevFP':>6}")
    for name in ("real", "sim", "sim_refl0"):
        r = res.get(name)
        if not r:
            print(f"{name:<10} (skipped: no data)")
            continue
        print(f"{name:<10} {r['fv_iou']:7.3f} {r['bev_iou']:7.3f} {r['fused_iou']:7.3f} "
              f"{r['precision']:6.3f} {r['recall']:6.3f} {r['fv_static_fp']:6.3f} {r['bev_static_fp']:6.3f}")
