"""Training sets of *points* (not projected images), so that every batch is augmented in 3D
(:mod:`.augment`) and projected afresh. ``cache_point_frames`` writes::

    out_dir/points.npy   (M, 4) float32   x, y, z, reflectivity of all frames, concatenated
    out_dir/rings.npy    (M,)   uint8     laser index (255 = none)
    out_dir/obj.npy      (M,)   int32     -1 static, -2 left out of the targets, >= 0 movable object id
    out_dir/offsets.npy  (N+1,) int64     frame k = rows offsets[k]:offsets[k+1]
    out_dir/index.json   kind "points", frames (description, split), grids, class counts

:class:`PointSet` has the interface the training loop needs (``batch``, ``train_idx``, ``val_idx``,
``images`` / ``targets`` of the validation images, ``counts``, ``grid``). Validation images are cast
once, two per validation frame: the scan as simulated, and its "real-like" variant (no rings,
cropped to the front camera's frustum, the kitti-like reflectivity; :func:`.augment.real_like`), so
that the kept weights are the ones that work on both; a real scan (a frame whose description names a
``real`` data set) gives its one image as it is.

With ``augment.paste_probability`` > 0 the movable objects of the real training frames form the
:class:`.augment.ObjectBank` that training scans get pasted objects from.

A frame's description may carry a sampling ``weight`` (default 1: training batches draw frames in
proportion to it, so that a handful of real scans can make a set share of every batch) and ``views``
(default both: a frame only some views can project, e.g. two 32-beam units that no 64-row front view
holds).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from slam_movable.errors import DataError
from slam_movable.jsonio import write_json
from slam_movable.segmentation.augment import (
    AugmentConfig,
    ObjectBank,
    PointScan,
    augment,
    real_like,
    small_object_points,
)
from slam_movable.segmentation.loss import SMALL
from slam_movable.segmentation.masks import ground_truth, scored, view_target
from slam_movable.segmentation.projection import BevGrid, FrontViewGrid, Projection
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import Config

NO_RING = 255
VIEWS = ("fv", "bev")  # a frame's ``views`` when its description names none


def object_ids(frame: Frame) -> np.ndarray:
    """Per-point object id (int32): -1 static, -2 unscored (``Frame.ignore``), else one id per movable
    instance (the SemanticKITTI instance bits; a movable point without them gets id 0)."""
    gt = ground_truth(frame)
    obj = np.full(len(frame), -1, dtype=np.int32)
    if frame.labels is not None:
        inst = (np.asarray(frame.labels, dtype=np.uint32) >> 16).astype(np.int32)
        obj[gt] = inst[gt]
    else:
        obj[gt] = 0
        for k, box in enumerate(b for b in (frame.boxes or []) if b.movable):
            obj[box.contains(frame.xyz) & gt] = k + 1
    obj[~scored(frame)] = -2
    return obj


def cache_point_frames(items: Iterable[tuple[Frame, dict, str]], cfg: Config, out_dir: Path | str, *,
                       progress: bool = True, extra: dict | None = None, total: int | None = None) -> Path:
    """Write (frame, description, split) items -- split "train" or "val" -- as a point cache."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fv_grid, bev_grid = FrontViewGrid.from_config(cfg), BevGrid.from_config(cfg)
    counts = {"fv": [0, 0], "bev": [0, 0], "points": [0, 0]}
    frames, offsets = [], [0]
    with (open(out / "points.raw", "wb") as f_pts, open(out / "rings.raw", "wb") as f_rings,
          open(out / "obj.raw", "wb") as f_obj):
        for frame, desc, split in tqdm(items, total=total, desc="caching points", disable=not progress):
            obj = object_ids(frame)
            rings = (np.full(len(frame), NO_RING, np.uint8) if frame.rings is None
                     else np.asarray(frame.rings).astype(np.uint8))
            f_pts.write(np.ascontiguousarray(frame.points, np.float32).tobytes())
            f_rings.write(rings.tobytes())
            f_obj.write(obj.tobytes())
            offsets.append(offsets[-1] + len(frame))
            if split == "train":
                gt, keep = obj >= 0, obj != -2
                for key, grid in (("fv", fv_grid), ("bev", bev_grid)):
                    if key not in desc.get("views", VIEWS):
                        continue
                    t = view_target(grid.project(frame), gt, keep)
                    counts[key][0] += int((t == 0).sum())
                    counts[key][1] += int((t == 1).sum())
                counts["points"][0] += int((obj == -1).sum())
                counts["points"][1] += int(gt.sum())
            frames.append({**desc, "split": split})
    if not frames:
        raise DataError(f"{out}: no frames to cache")
    m = offsets[-1]
    layout = (("points", np.float32, (m, 4)), ("rings", np.uint8, (m,)), ("obj", np.int32, (m,)))
    for name, dtype, shape in layout:
        raw = out / f"{name}.raw"
        arr = np.lib.format.open_memmap(out / f"{name}.npy", "w+", dtype, shape)
        arr[:] = np.fromfile(raw, dtype=dtype).reshape(shape)
        arr.flush()
        del arr
        raw.unlink()
    np.save(out / "offsets.npy", np.asarray(offsets, dtype=np.int64))
    index = {"kind": "points", "frames": frames, "fv_grid": fv_grid.to_dict(), "bev_grid": bev_grid.to_dict(),
             "counts": counts, **(extra or {})}
    write_json(out / "index.json", index)
    return out


def is_point_cache(cache_dir: Path | str) -> bool:
    index = Path(cache_dir) / "index.json"
    return index.is_file() and json.loads(index.read_text()).get("kind") == "points"


@dataclass
class PointSet:
    """One view of a point cache, augmented and projected per batch (see the module docstring)."""

    view: str
    points: np.ndarray
    rings: np.ndarray
    obj: np.ndarray
    offsets: np.ndarray
    frame_train: np.ndarray  # frame numbers of the training split
    frame_val: np.ndarray  # frame numbers behind the validation images
    images: np.ndarray  # (V, C, H, W) float16 validation images (plain and real-like per frame)
    targets: np.ndarray  # (V, H, W) int8
    counts: tuple[int, int]
    grid: FrontViewGrid | BevGrid
    aug: AugmentConfig
    n_beams: int
    path: Path
    kitti: object = None  # cfg.sim.kitti: the simulator profile kitti's reflectivity model
    small_weight: float = 1.0  # segmentation.small_object_weight: != 1 marks small objects' pixels 2
    train_p: np.ndarray | None = None  # sampling probability of each training frame (None: all alike)
    bank: ObjectBank | None = None  # real labelled objects to paste (augment.paste_probability > 0)

    @property
    def train_idx(self) -> np.ndarray:
        return self.frame_train

    @property
    def val_idx(self) -> np.ndarray:
        return np.arange(len(self.images))

    @classmethod
    def open(cls, cache_dir: Path | str, view: str, cfg: Config, max_val_frames: int = 30) -> PointSet:
        d = Path(cache_dir)
        if not is_point_cache(d):
            raise DataError(f"{d / 'index.json'}: not a point cache (cache_point_frames)")
        index = json.loads((d / "index.json").read_text())
        split = np.array([f["split"] for f in index["frames"]])
        grid = (FrontViewGrid.from_dict(index["fv_grid"]) if view == "fv"
                else BevGrid.from_dict(index["bev_grid"]))
        if isinstance(grid, FrontViewGrid):  # points are projected afresh: the configured columns
            # a training scan is never refused for its elevations: points off the table leave the view
            grid = replace(grid, column_offset=cfg.segmentation.fv_column_offset,
                           emitter_search_m=cfg.segmentation.ringless_emitter_height_m,
                           reflectivity=cfg.segmentation.fv_reflectivity, max_outside=1.0)
        else:
            grid = replace(grid, reflectivity=cfg.segmentation.bev_reflectivity)
        arrays = {n: np.load(d / f"{n}.npy", mmap_mode="r") for n in ("points", "rings", "obj")}
        offsets = np.load(d / "offsets.npy")
        in_view = np.array([view in f.get("views", VIEWS) for f in index["frames"]])
        val = np.flatnonzero((split == "val") & in_view)
        if len(val) > max_val_frames:
            val = val[np.linspace(0, len(val) - 1, max_val_frames).astype(int)]
        train = np.flatnonzero((split == "train") & in_view)
        weight = np.array([float(f.get("weight", 1.0)) for f in index["frames"]])[train]
        aug = cfg.segmentation.augment
        self = cls(view, arrays["points"], arrays["rings"], arrays["obj"], offsets,
                   train, val, np.zeros(0), np.zeros(0),
                   tuple(index["counts"][view]), grid, aug, len(cfg.sensor.elevations_deg), d, cfg.sim.kitti,
                   cfg.segmentation.small_object_weight)
        uniform = not len(weight) or weight.sum() <= 0 or np.allclose(weight, weight[0])
        self.train_p = None if uniform else weight / weight.sum()
        if aug.enabled and aug.paste_probability > 0:
            real_train = [int(k) for k in train if index["frames"][int(k)].get("real")]
            self.bank = ObjectBank.from_scans((self.scan(k) for k in real_train), aug.paste_min_points)
        imgs, tgts = [], []
        for k in val:
            scan = self.scan(int(k))
            real = bool(index["frames"][int(k)].get("real"))
            for variant in ((scan,) if real else (scan, real_like(scan, aug, cfg.sim.kitti))):
                proj, target = self.project(variant)
                imgs.append(proj.image.astype(np.float16))
                tgts.append(target.astype(np.int8))
        if imgs:
            self.images, self.targets = np.stack(imgs), np.stack(tgts)
        else:
            h, w = (grid.height, grid.width)
            self.images = np.zeros((0, 1, h, w), np.float16)
            self.targets = np.zeros((0, h, w), np.int8)
        return self

    def scan(self, k: int) -> PointScan:
        a, b = int(self.offsets[k]), int(self.offsets[k + 1])
        rings = np.asarray(self.rings[a:b]).astype(np.int64)
        return PointScan(np.array(self.points[a:b], dtype=np.float32),
                         None if len(rings) and rings[0] == NO_RING else rings, np.array(self.obj[a:b]))

    def project(self, scan: PointScan) -> tuple[Projection, np.ndarray]:
        """The view's projection and target of a scan (a scan without rings gets rows from elevation;
        one whose elevations do not fit the table keeps its rings)."""
        rings = None if scan.rings is None else scan.rings.astype(np.int16)
        source = f"{self.path} training scan"
        try:
            proj = self.grid.project(Frame(0, 0.0, scan.points, rings=None if scan.ringless else rings,
                                           source=source))
        except DataError:
            if rings is None or not scan.ringless:
                raise
            proj = self.grid.project(Frame(0, 0.0, scan.points, rings=rings, source=source))
        return proj, view_target(proj, scan.obj >= 0, scan.obj != -2)

    def _mark_small(self, proj: Projection, target: np.ndarray, scan: PointScan) -> np.ndarray:
        """``target`` with the movable pixels of small objects set to 2 (``loss.SMALL``) when
        ``small_weight`` != 1 (else as it is: the shipped recipe's targets)."""
        if self.small_weight == 1.0:
            return target
        pts = small_object_points(scan, self.aug.small_object_extent_m)
        idx = proj.index[pts]
        idx = idx[idx >= 0]
        flat = target.reshape(-1)
        flat[idx[flat[idx] == 1]] = SMALL
        return target

    def sample(self, k: int, rng: np.random.Generator, crop: tuple[int, int] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``k`` augmented and projected: image (C, h, w) float32, target (h, w) int64 (2 on
        small objects, see :meth:`_mark_small`); with ``crop`` (h, w), a crop around a random point of
        the (field-of-view cropped) scan, and only the points near that window go through the rest of
        the augmentation."""
        H, W = self.grid.height, self.grid.width
        ch, cw = crop if crop is not None else (H, W)
        ch, cw = min(ch, H), min(cw, W)
        grid = self.grid
        anchor: list[np.ndarray] = []

        def select(scan: PointScan) -> np.ndarray:
            if not len(scan.points) or (ch, cw) == (H, W):
                return np.ones(len(scan.points), dtype=bool)
            pool = None
            share = self.aug.small_object_anchor_probability
            if share > 0 and rng.random() < share:
                pool = small_object_points(scan, self.aug.small_object_extent_m)
            if pool is not None and len(pool):  # a crop around a pedestrian or cyclist
                p = scan.points[int(pool[rng.integers(len(pool))]), :3].astype(np.float64)
            else:
                p = scan.points[int(rng.integers(len(scan.points))), :3].astype(np.float64)
            anchor.append(p)
            if isinstance(grid, FrontViewGrid):
                az = np.degrees(np.arctan2(scan.points[:, 1], scan.points[:, 0]))
                half = cw / W * 180.0 + 10.0
                return np.abs((az - np.degrees(np.arctan2(p[1], p[0])) + 180.0) % 360.0 - 180.0) <= half
            half = max(ch, cw) * grid.cell_m / 2 + 3.0
            return (np.abs(scan.points[:, 0] - p[0]) <= half) & (np.abs(scan.points[:, 1] - p[1]) <= half)

        scan = augment(self.scan(k), self.aug, rng, self.n_beams, select=select, kitti=self.kitti,
                       bank=self.bank)
        if (ch, cw) == (H, W):
            proj, y = self.project(scan)
            return proj.image, self._mark_small(proj, y, scan)
        if anchor:
            p = anchor[0]
            if isinstance(grid, FrontViewGrid):
                r, c = H // 2, int(grid.columns(np.asarray(p[:3], np.float64)[None])[0])
            else:
                r = int((grid.x_max - p[0]) / grid.cell_m)
                c = int((grid.y_max - p[1]) / grid.cell_m)
        else:
            r, c = H // 2, W // 2
        r0 = int(np.clip(r - ch // 2 + rng.integers(-(ch // 4), ch // 4 + 1), 0, H - ch))
        c0 = c - cw // 2 + int(rng.integers(-(cw // 4), cw // 4 + 1))
        if isinstance(grid, BevGrid):  # project straight into the crop: a sub-grid of the full grid's cells
            c0 = int(np.clip(c0, 0, W - cw))
            g = grid
            sub = replace(g, x_min=g.x_max - (r0 + ch) * g.cell_m, x_max=g.x_max - r0 * g.cell_m,
                          y_min=g.y_max - (c0 + cw) * g.cell_m, y_max=g.y_max - c0 * g.cell_m)
            proj = sub.project(Frame(0, 0.0, scan.points, source=f"{self.path} training scan"))
            return proj.image, self._mark_small(proj, view_target(proj, scan.obj >= 0, scan.obj != -2), scan)
        proj, y = self.project(scan)
        y = self._mark_small(proj, y, scan)
        wrap = grid.half_fov_deg >= 180.0
        cols = np.mod(np.arange(c0, c0 + cw), W) if wrap else np.arange(cw) + int(np.clip(c0, 0, W - cw))
        return proj.image[:, r0:r0 + ch][:, :, cols], y[r0:r0 + ch][:, cols]

    def batch(self, rng: np.random.Generator, size: int, crop: tuple[int, int] | None,
              flip_probability: float) -> tuple[np.ndarray, np.ndarray]:
        """A random augmented batch: images (B, C, h, w) float32, targets (B, h, w) int64, crops around a
        random point of each scan (FV crops wrap around the 360 deg image)."""
        if self.train_p is not None:
            picks = rng.choice(self.train_idx, size=size, replace=True, p=self.train_p)
        else:  # uniform: the shipped recipe's draw, unchanged
            picks = rng.choice(self.train_idx, size=size, replace=len(self.train_idx) < size)
        xs, ys = [], []
        for k in picks:
            x, y = self.sample(int(k), rng, crop)
            if rng.random() < flip_probability:
                x = x[..., ::-1]
                y = y[..., ::-1]
            xs.append(x)
            ys.append(y)
        return (np.ascontiguousarray(np.stack(xs), dtype=np.float32),
                np.ascontiguousarray(np.stack(ys), dtype=np.int64))
