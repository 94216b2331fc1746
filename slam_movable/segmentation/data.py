"""Training sets: projected images and targets of many frames, cached on disk as memory-mapped arrays.

``build_cache(roots, cfg, out_dir)`` reads every frame of the simulated (or KITTI-layout) datasets
``roots`` once, projects it into both views and writes::

    out_dir/fv_x.npy   (N, 2, H, W)  float16   front-view images
    out_dir/fv_y.npy   (N, H, W)     int8      -1 empty or unlabelled (Frame.ignore), 0 static, 1 movable
    out_dir/bev_x.npy  (N, 6, H', W') float16  bird's-eye-view images
    out_dir/bev_y.npy  (N, H', W')   int8
    out_dir/index.json frames (root, sequence, index, split), grids, class counts

The split is per sequence: the last ``val_fraction`` of each sequence's frames is validation (blocks,
not random frames, so that near-identical neighbouring sweeps do not leak into validation).
Batches are random crops (FV: ``fv_crop_width`` columns; BEV: ``bev_crop`` square) with the paper's
50 % flips, which mirror the world left-right (y -> -y): FV columns and BEV columns reversed.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from slam_movable.errors import DataError
from slam_movable.jsonio import write_json
from slam_movable.segmentation.masks import ground_truth, scored, view_target
from slam_movable.segmentation.projection import BEV_CHANNELS, FV_CHANNELS, BevGrid, FrontViewGrid
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import Config


def build_cache(roots: Sequence[Path | str], cfg: Config, out_dir: Path | str, *,
                sequences: Sequence[str] | None = None, stride: int = 1, val_fraction: float | None = None,
                progress: bool = True) -> Path:
    """Project every ``stride``-th frame of the datasets ``roots`` into both views and cache them."""
    from slam_movable.io.kitti_odometry import KittiOdometry, kitti_sequences

    out = Path(out_dir)
    vf = cfg.segmentation.val_fraction if val_fraction is None else val_fraction
    plan: list[tuple[Path, str, int, str]] = []
    for root in map(Path, roots):
        names = list(sequences) if sequences else kitti_sequences(root)
        if not names:
            raise DataError(f"{root}: no sequences/NN/velodyne folder found")
        for name in names:
            n = len(KittiOdometry(root, name))
            picks = list(range(0, n, stride))
            n_val = round(len(picks) * vf)
            for k, i in enumerate(picks):
                plan.append((root, name, i, "val" if k >= len(picks) - n_val else "train"))
    if not plan:
        raise DataError(f"{', '.join(map(str, roots))}: no frames to cache")
    readers: dict[tuple[Path, str], KittiOdometry] = {}

    def frames() -> Iterator[tuple[Frame, dict, str]]:
        for root, name, i, split in plan:
            ds = readers.get((root, name))
            if ds is None:
                ds = readers[(root, name)] = KittiOdometry(root, name)
            yield ds[i], {"root": str(root), "sequence": name, "index": i}, split

    return cache_frames(frames(), len(plan), cfg, out, progress=progress,
                        extra={"roots": [str(r) for r in roots]})


def cache_frames(items: Iterable[tuple[Frame, dict, str]], n: int, cfg: Config, out_dir: Path | str, *,
                 progress: bool = True, extra: dict | None = None) -> Path:
    """Cache ``n`` (frame, description, split) items -- split "train" or "val" -- into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fv_grid = FrontViewGrid.from_config(cfg)
    bev_grid = BevGrid.from_config(cfg)
    fv_x = np.lib.format.open_memmap(out / "fv_x.npy", "w+", np.float16, (n, FV_CHANNELS, fv_grid.height,
                                                                        fv_grid.width))
    fv_y = np.lib.format.open_memmap(out / "fv_y.npy", "w+", np.int8, (n, fv_grid.height, fv_grid.width))
    bev_x = np.lib.format.open_memmap(out / "bev_x.npy", "w+", np.float16, (n, BEV_CHANNELS, bev_grid.height,
                                                                          bev_grid.width))
    bev_y = np.lib.format.open_memmap(out / "bev_y.npy", "w+", np.int8, (n, bev_grid.height, bev_grid.width))
    counts = {"fv": [0, 0], "bev": [0, 0], "points": [0, 0]}
    frames = []
    k = -1
    bar = tqdm(items, total=n, desc="caching frames", disable=not progress)
    for k, (frame, desc, split) in enumerate(bar):
        if k >= n:
            raise DataError(f"{out}: more frames than the {n} announced")
        gt = ground_truth(frame)
        keep = scored(frame)  # unlabelled points (Frame.ignore) are no target: pixels of only them are -1
        fvp = fv_grid.project(frame)
        bevp = bev_grid.project(frame)
        fy = view_target(fvp, gt, keep)
        by = view_target(bevp, gt, keep)
        fv_x[k] = fvp.image
        fv_y[k] = fy
        bev_x[k] = bevp.image
        bev_y[k] = by
        if split == "train":
            for key, t in (("fv", fy), ("bev", by)):
                counts[key][0] += int((t == 0).sum())
                counts[key][1] += int((t == 1).sum())
            counts["points"][0] += int((~gt & keep).sum())
            counts["points"][1] += int((gt & keep).sum())
        frames.append({**desc, "split": split})
    if k + 1 != n:
        raise DataError(f"{out}: got {k + 1} frames, {n} announced")
    for arr in (fv_x, fv_y, bev_x, bev_y):
        arr.flush()
    index = {"frames": frames, "fv_grid": fv_grid.to_dict(), "bev_grid": bev_grid.to_dict(),
             "counts": counts, **(extra or {})}
    write_json(out / "index.json", index, indent=1)
    return out


@dataclass
class CachedSet:
    """One view of a cache: images (N, C, H, W) float16 and targets (N, H, W) int8, memory-mapped."""

    view: str
    images: np.ndarray
    targets: np.ndarray
    train_idx: np.ndarray
    val_idx: np.ndarray
    counts: tuple[int, int]  # (static, movable) pixels of the training split
    grid: FrontViewGrid | BevGrid
    path: Path

    @classmethod
    def open(cls, cache_dir: Path | str, view: str) -> CachedSet:
        d = Path(cache_dir)
        index_file = d / "index.json"
        if not index_file.is_file():
            raise DataError(f"{index_file}: not a training cache (run build_cache / `slam-movable train`)")
        index = json.loads(index_file.read_text())
        split = np.array([f["split"] for f in index["frames"]])
        grid = (FrontViewGrid.from_dict(index["fv_grid"]) if view == "fv"
                else BevGrid.from_dict(index["bev_grid"]))
        images = np.load(d / f"{view}_x.npy", mmap_mode="r")
        targets = np.load(d / f"{view}_y.npy", mmap_mode="r")
        return cls(view, images, targets, np.flatnonzero(split == "train"), np.flatnonzero(split == "val"),
                   tuple(index["counts"][view]), grid, d)

    def batch(self, rng: np.random.Generator, size: int, crop: tuple[int, int] | None,
              flip_probability: float) -> tuple[np.ndarray, np.ndarray]:
        """A random training batch: images (B, C, h, w) float32, targets (B, h, w) int64."""
        picks = rng.choice(self.train_idx, size=size, replace=len(self.train_idx) < size)
        H, W = self.targets.shape[1:]
        ch, cw = crop if crop is not None else (H, W)
        ch, cw = min(ch, H), min(cw, W)
        xs, ys = [], []
        for k in picks:
            r0 = int(rng.integers(0, H - ch + 1))
            c0 = int(rng.integers(0, W - cw + 1))
            x = np.asarray(self.images[k, :, r0:r0 + ch, c0:c0 + cw], dtype=np.float32)
            y = np.asarray(self.targets[k, r0:r0 + ch, c0:c0 + cw], dtype=np.int64)
            if rng.random() < flip_probability:
                x = x[..., ::-1]
                y = y[..., ::-1]
            xs.append(x)
            ys.append(y)
        return np.ascontiguousarray(np.stack(xs)), np.ascontiguousarray(np.stack(ys))
