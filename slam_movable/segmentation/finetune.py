"""Fine-tuning the filter on real labelled scans: ``slam-movable train --real DIR`` (docs/segmentation.md,
"Fine-tune it on your own labelled scans") and ``tools/train_real.py`` (its cross-validation).

The recipe (``configs/segmentation.yaml``, ``real_finetune``): the geometry-only pair -- the nets every
real scan goes to -- is warm-started from the shipped one with both reflectivity channels held at 0
(:func:`recipe_config`). One point cache (:mod:`.pointdata`) holds the real labelled scans and
simulator frames of the training worlds, so that the nets keep what they learned of the simulator's
scenes; the real scans are drawn as ``real_share`` of every batch (:func:`weigh_real`), every batch is
augmented in 3D (:mod:`.augment`, with copy-paste of the real scans' labelled objects into other real
and simulated scans); the weights of the last iteration are the result, so that no held-out scan picks
them. The simulator frames are cast by the caller (this package never imports the simulator).

The result is a weights folder: the fine-tuned pair as ``fv_geometry.pt`` / ``bev_geometry.pt`` beside
copies of the first pair (``fv.pt`` / ``bev.pt``), so ``--weights OUT`` gives a filter that sends real
scans (reflectivity outside the first pair's domain) to the fine-tuned nets, as the shipped one does,
and ``card_real.json`` with the recipe, the data and the command.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from slam_movable.errors import ConfigError, DataError
from slam_movable.jsonio import write_json
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import Config
    from slam_movable.segmentation.projection import FrontViewGrid

VIEWS = ("fv", "bev")


@dataclass(frozen=True)
class RealSet:
    """One real labelled data set (a folder the readers open, and its sequence where it has several);
    ``group``: the scene group it belongs to (a cross-validation fold leaves a group out whole)."""

    path: Path
    sequence: str | None
    group: str

    @property
    def name(self) -> str:
        return f"{self.path.name}/{self.sequence}" if self.sequence else self.path.name


def real_sets(paths: Sequence[Path | str], sequences: Sequence[str] | None = None) -> list[RealSet]:
    """The data sets of ``paths``: a KITTI-layout folder holding several sequences gives one set per
    sequence (only ``sequences`` when given), each its own group; any other folder one set."""
    from slam_movable.io.kitti_odometry import kitti_sequences

    out: list[RealSet] = []
    for p in map(Path, paths):
        if not p.exists():
            raise DataError(f"{p}: no such data set (--real)")
        seqs = kitti_sequences(p) if p.is_dir() else []
        if sequences:
            missing = [s for s in sequences if seqs and s not in seqs]
            if missing:
                raise DataError(f"{p}: no sequence {', '.join(missing)} (have: {', '.join(seqs)})")
            seqs = [s for s in seqs if s in sequences]
        if len(seqs) > 1 or (sequences and seqs):
            out.extend(RealSet(p, s, f"{p.name}/{s}") for s in seqs)
        else:
            out.append(RealSet(p, seqs[0] if seqs else None, p.name))
    return out


def frame_views(frame: Frame, grid: FrontViewGrid) -> tuple[str, ...]:
    """The views a real scan trains: both, unless the front view ``grid`` cannot hold it as inference
    would -- rings of another laser count (a 32-beam unit fills half of a 64-row image), or, without
    rings, too many points outside the laser table's elevation span (the ``ring_fallback_max_outside``
    test that inference refuses such a scan by) --: then the BEV only."""
    if frame.rings is not None and len(frame.rings):
        return VIEWS if int(frame.rings.max()) + 1 == grid.height else ("bev",)
    try:
        grid.project(frame)
    except DataError:
        return ("bev",)
    return VIEWS


def real_frames(sets: Sequence[RealSet], cfg: Config) -> Iterator[tuple[Frame, dict]]:
    """(frame, description) of every scan of ``sets``; a set whose scans carry no labels (neither
    per-point labels nor boxes) or no labelled movable point at all is refused, named."""
    from slam_movable.io import open_dataset
    from slam_movable.segmentation.masks import ground_truth
    from slam_movable.segmentation.projection import FrontViewGrid

    grid = FrontViewGrid.from_config(cfg)
    for rs in sets:
        ds = open_dataset(rs.path, sequence=rs.sequence, sensor=cfg.sensor)
        if len(ds) == 0:
            raise DataError(f"{rs.path}: no scans (--real)")
        movable = 0
        for i in range(len(ds)):
            f = ds[i]
            if f.labels is None and f.boxes is None:
                raise DataError(f"{f.source or rs.path} (frame {i}): no labels; train --real needs labelled "
                                f"scans (SemanticKITTI .label files, KITTI object / View-of-Delft label_2 "
                                f"boxes, SqueezeSeg .npy labels)")
            movable += int(ground_truth(f).sum())
            scene = f"{rs.name}/{Path(f.source.split(' ')[0]).stem}" if not rs.sequence else rs.name
            yield f, {"real": rs.path.name, "group": rs.group, "scene": scene,
                      "views": list(frame_views(f, grid)), "source": f.source}
        if movable == 0:
            raise DataError(f"{rs.path}: not one labelled movable point in {len(ds)} scans (--real)")


def recipe_config(cfg: Config) -> Config:
    """The geometry-only pair's recipe (as the shipped pair was trained, card_geometry.json): both
    reflectivity channels held at 0, the simulator's kitti profile with a street's clutter for the
    simulator frames, and copy-paste at ``real_finetune.paste_probability``."""
    seg = cfg.segmentation
    cfg = cfg.replace("segmentation", fv_reflectivity=False, bev_reflectivity=False,
                      augment=seg.augment.model_copy(update={
                          "paste_probability": seg.real_finetune.paste_probability}))
    cfg = cfg.replace("sim", profile="kitti")
    return cfg.replace("sim", street=cfg.sim.street.model_copy(update={"enabled": True}))


def build_cache(cfg: Config, out: Path, sets: Sequence[RealSet],
                sim_items: Iterable[tuple[Frame, dict, str]], *, progress: bool = True,
                extra: dict | None = None) -> Path:
    """The point cache ``out`` of the simulator items (frame, description, split) and of every real
    scan of ``sets`` (all in the training split)."""
    from slam_movable.segmentation.pointdata import cache_point_frames

    def frames() -> Iterator[tuple[Frame, dict, str]]:
        yield from sim_items
        for frame, desc in real_frames(sets, cfg):
            yield frame, desc, "train"

    meta = {"real_sets": [{"path": str(s.path), "sequence": s.sequence, "group": s.group} for s in sets],
            **(extra or {})}
    return cache_point_frames(frames(), cfg, out, progress=progress, extra=meta)


def weigh_real(cache: Path, out: Path, real_share: float, hold: str | None = None) -> Path:
    """``out/cache_points``: the arrays of the point cache ``cache`` (linked, not copied) with each real
    training scan weighted so that real scans make ``real_share`` of every batch; the scans of group
    ``hold`` (a cross-validation fold's test scans) are neither trained nor validated on."""
    if not 0.0 < real_share < 1.0:
        raise ConfigError(f"real_share must lie in (0, 1), got {real_share}")
    dst = out / "cache_points"
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("points.npy", "rings.npy", "obj.npy", "offsets.npy"):
        if not (dst / name).exists():
            os.symlink((cache / name).resolve(), dst / name)
    index = json.loads((cache / "index.json").read_text())
    frames = index["frames"]
    real_train = [f for f in frames if f.get("real") and f.get("group") != hold]
    if not real_train:
        raise DataError(f"{cache}: no real training scans{' outside group ' + hold if hold else ''}")
    n_sim = sum(1 for f in frames if not f.get("real") and f["split"] == "train")
    w = real_share / (1.0 - real_share) * max(n_sim, 1) / len(real_train)
    for f in frames:
        if f.get("real"):
            if hold is not None and f.get("group") == hold:
                f["views"] = []
            f["weight"] = w
    index["fold"] = {"hold": hold, "real_share": real_share, "real_weight": w, "real_train": len(real_train)}
    write_json(dst / "index.json", index)
    return dst


def geometry_init(cfg: Config, view: str) -> Path:
    """The shipped geometry-only net of ``view``: the warm start."""
    from slam_movable.segmentation.filter import WEIGHTS_DIR

    name = getattr(cfg.segmentation, f"geometry_{view}_weights")
    if not name:
        raise ConfigError(f"segmentation.geometry_{view}_weights is null: no geometry-only pair to fine-tune")
    return WEIGHTS_DIR / str(name)


def train_views(cfg: Config, cache: Path, work: Path, iterations: int, *, views: Sequence[str] = VIEWS,
                log: Callable[[str], None] = print, progress: bool = True) -> dict[str, Path]:
    """Fine-tune each of ``views`` on ``cache`` (a :func:`weigh_real` cache) into ``work``; the weights
    of the last iteration per view (``VIEW_itNNNNNN.pt``; resumed from ``work/VIEW.pt.ckpt``)."""
    from slam_movable.segmentation.train import train_view

    seg = cfg.segmentation
    out: dict[str, Path] = {}
    for view in views:
        last = work / f"{view}_it{iterations:06d}.pt"
        if not last.is_file():
            train_view(cfg, view, cache, work / f"{view}.pt", iterations=iterations, resume=True, log=log,
                       init=geometry_init(cfg, view), lr0=seg.finetune_learning_rate, val_every=iterations,
                       snapshot_every=iterations, progress=progress)
        if not last.is_file():
            raise DataError(f"{last}: training ended without the last iteration's weights")
        out[view] = last
    return out


def write_weights(cfg: Config, pair: dict[str, Path], out: Path, card: dict[str, Any]) -> Path:
    """The weights folder ``out`` (see the module docstring), written whole into a temporary folder
    and moved into place, so that an interrupted run leaves no half folder."""
    from slam_movable.outputs import atomic_folder
    from slam_movable.segmentation.filter import WEIGHTS_DIR

    seg = cfg.segmentation
    with atomic_folder(out) as tmp:
        for name in (seg.fv_weights, seg.bev_weights):
            shutil.copy2(WEIGHTS_DIR / name, tmp / name)
        shutil.copy2(pair["fv"], tmp / str(seg.geometry_fv_weights))
        shutil.copy2(pair["bev"], tmp / str(seg.geometry_bev_weights))
        written = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        write_json(tmp / "card_real.json", {**card, "written": written})
    return out
