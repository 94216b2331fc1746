"""Training loop for one view (paper Sec. III-A "Training the Networks"), scaled to a CPU budget.

Adam (betas from ``cfg.paper.training``), learning rate ``learning_rate`` halved every
``lr_halve_every`` iterations after the first ``lr_halve_after`` -- the paper's schedule (150k / 50k of
400k) scaled by ``iterations / cfg.paper.training.iterations``; batch ``batch_size`` (10); 50 % flips;
class weight omega measured on the training split (capped at the paper's value) or the paper's value.
A checkpoint ``OUT.ckpt`` (net, optimiser, iteration, RNG state) is written every
``checkpoint_every`` iterations and at every validation; ``resume=True`` continues from it. Validation
IoU (movable pixels, full images of the validation split) is computed once per epoch (one pass over
the training frames); the weights with the best validation IoU are written to ``OUT``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tqdm import tqdm

from slam_movable.errors import ConfigError
from slam_movable.jsonio import write_json
from slam_movable.segmentation.data import CachedSet
from slam_movable.segmentation.loss import class_weight_from_counts, multires_loss
from slam_movable.segmentation.nets import build_net, movable_probability, pick_device, save_checkpoint

if TYPE_CHECKING:
    from slam_movable.config import Config
    from slam_movable.segmentation.pointdata import PointSet


def lr_at(iteration: int, cfg: Config, iterations: int, lr0: float | None = None) -> float:
    """Learning rate at ``iteration`` with the paper's halving schedule scaled to ``iterations``,
    starting from ``lr0`` (default: the paper's 1e-3)."""
    tr = cfg.paper.training
    scale = iterations / tr.iterations
    after = max(1, round(tr.lr_halve_after * scale))
    every = max(1, round(tr.lr_halve_every * scale))
    halvings = 0 if iteration < after else (iteration - after) // every + 1
    return (tr.learning_rate if lr0 is None else lr0) * 0.5 ** halvings


def iou_counts(prob: np.ndarray, target: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """(tp, fp, fn) of movable pixels over non-ignored targets."""
    valid = target >= 0
    pred = (prob >= threshold) & valid
    gt = (target == 1) & valid
    return np.array([(pred & gt).sum(), (pred & ~gt).sum(), (~pred & gt).sum()], dtype=np.int64)


def iou_of(counts: np.ndarray) -> float:
    tp, fp, fn = (int(c) for c in counts)
    return tp / (tp + fp + fn) if tp + fp + fn else float("nan")


def evaluate_view(net: torch.nn.Module, data: CachedSet | PointSet, indices: np.ndarray, device: torch.device,
                  batch: int = 4) -> float:
    """Pixel IoU of the movable class on full images ``indices`` of ``data``."""
    net.eval()
    counts = np.zeros(3, dtype=np.int64)
    with torch.inference_mode():
        for s in range(0, len(indices), batch):
            idx = indices[s:s + batch]
            x = torch.from_numpy(np.asarray(data.images[idx], dtype=np.float32)).to(device)
            prob = movable_probability(net(x, all_scales=False)[0]).cpu().numpy()
            counts += iou_counts(prob, np.asarray(data.targets[idx]))
    net.train()
    return iou_of(counts)


def _open_data(cfg: Config, view: str, cache_dir: Path | str) -> CachedSet | PointSet:
    """The training cache: a point cache (augmented and projected per batch) or an image cache."""
    from slam_movable.segmentation.pointdata import PointSet, is_point_cache

    data = (PointSet.open(cache_dir, view, cfg) if is_point_cache(cache_dir)
            else CachedSet.open(cache_dir, view))
    if len(data.train_idx) == 0:
        raise ConfigError(f"{cache_dir}: the training split holds no frames")
    return data


def _warm_start(cfg: Config, view: str, init: Path | str) -> tuple[torch.nn.Module, dict[str, Any]]:
    """A net of the architecture stored in the weights file ``init`` (a fine-tune keeps what it starts
    from, whatever widths are configured; checked against the paper's structure as a configured net is)
    holding its weights, and ``init``'s path and training history for the new metadata. A file of
    another view is a ConfigError."""
    from slam_movable.segmentation.nets import check_paper_structure, load_checkpoint, net_from_arch

    ck0 = load_checkpoint(init)
    if ck0.get("view") != view or "arch" not in ck0:
        raise ConfigError(f"{init}: holds a {ck0.get('view')} net, expected a {view} net")
    net = net_from_arch(view, ck0["arch"])
    check_paper_structure(view, net, cfg)
    net.load_state_dict(ck0["state_dict"])
    m0 = ck0.get("meta", {})
    return net, {"path": str(init), **{k: m0.get(k) for k in (
        "iterations", "best_iteration", "best_val_iou", "train_time_s", "history") if k in m0}}


def _class_weight(cfg: Config, view: str, data: CachedSet | PointSet) -> tuple[float, tuple[int, int]]:
    """The movable class weight omega (measured on the training split and capped, or the paper's) and
    the training crop (rows, columns) of ``view``."""
    seg = cfg.segmentation
    if view == "fv":
        paper_w, cap = cfg.paper.front_view.class_weight, seg.class_weight_cap_fv
        crop = (data.targets.shape[1], seg.fv_crop_width)
    else:
        paper_w, cap = cfg.paper.birds_eye_view.class_weight, seg.class_weight_cap_bev
        crop = (seg.bev_crop, seg.bev_crop)
    omega = paper_w if seg.class_weight == "paper" else class_weight_from_counts(*data.counts, cap)
    return omega, crop


def _resume(ckpt_path: Path, net: torch.nn.Module, opt: torch.optim.Optimizer,
            rng: np.random.Generator) -> tuple[int, float, list[dict[str, Any]], float]:
    """Restore net, optimiser and both random states from the checkpoint; returns its iteration, best
    validation IoU, history and elapsed seconds."""
    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    net.load_state_dict(ck["state_dict"])
    opt.load_state_dict(ck["optimizer"])
    rng.bit_generator.state = ck["rng"]
    torch.set_rng_state(ck["torch_rng"])
    return ck["iteration"], ck["best_val_iou"], ck["history"], ck.get("elapsed_s", 0.0)


def _val_indices(data: CachedSet | PointSet, val_frames: int) -> np.ndarray:
    """At most ``val_frames`` validation frames, spread evenly over the validation split."""
    val_idx = data.val_idx
    if len(val_idx) > val_frames:
        val_idx = val_idx[np.linspace(0, len(val_idx) - 1, val_frames).astype(int)]
    return val_idx


def _finish(out: Path, meta: dict[str, Any], history: list[dict[str, Any]],
            iterations: int) -> dict[str, Any]:
    """Rewrite the best weights with the complete history and write their metadata beside them as
    ``OUT.json``; returns that metadata."""
    if out.is_file():
        best_ck = torch.load(out, map_location="cpu", weights_only=True)
        best_ck["meta"].update({"history": history, "train_time_s": meta["train_time_s"],
                                "iterations": iterations})
        torch.save(best_ck, out)
        meta = best_ck["meta"]
    write_json(out.with_name(out.stem + ".json"), meta, indent=1)
    return meta


def train_view(cfg: Config, view: str, cache_dir: Path | str, out: Path | str, *,
               iterations: int | None = None, resume: bool = False, device: str | None = None,
               progress: bool = True, log: Callable[[str], None] = print,
               val_frames: int = 60, val_every: int | None = None, init: Path | str | None = None,
               lr0: float | None = None, snapshot_every: int | None = None) -> dict[str, Any]:
    """Train the ``view`` ("fv" / "bev") net on a cache (see :mod:`.data`); write the best weights to
    ``out`` and return the training metadata (also stored in the weights file). Validation runs every
    ``val_every`` iterations (default: once per epoch) on at most ``val_frames`` validation frames.

    ``init`` warm-starts from a weights file of the same architecture (a second training phase: fresh
    Adam, the halving schedule restarted at ``lr0`` and scaled to ``iterations``); its training
    history is kept in the metadata under ``init``. ``snapshot_every`` also keeps the weights of every
    that many iterations as ``OUT_itNNNNNN.pt`` (so that any of them can be evaluated later)."""
    if view not in ("fv", "bev"):
        raise ConfigError(f"unknown view '{view}' (choose fv or bev)")
    seg = cfg.segmentation
    tr = cfg.paper.training
    iterations = iterations or (seg.fv_iterations if view == "fv" else seg.bev_iterations)
    out = Path(out)
    ckpt_path = out.with_name(out.name + ".ckpt")
    data = _open_data(cfg, view, cache_dir)
    torch.manual_seed(seg.seed)
    rng = np.random.default_rng(seg.seed)
    dev = pick_device(device or seg.device)
    if dev.type == "cpu" and seg.num_threads > 0:
        torch.set_num_threads(seg.num_threads)
    init_meta = None
    if init is None:
        net = build_net(view, cfg)
    else:
        net, init_meta = _warm_start(cfg, view, init)
    net = net.to(dev)
    omega, crop = _class_weight(cfg, view, data)
    opt = torch.optim.Adam(net.parameters(), lr=tr.learning_rate, betas=tr.adam_betas)
    history: list[dict] = []
    start, best, elapsed0 = 0, -1.0, 0.0
    if resume and ckpt_path.is_file():
        start, best, history, elapsed0 = _resume(ckpt_path, net, opt, rng)
        log(f"resumed {view} from {ckpt_path} at iteration {start}")
    epoch_its = val_every or max(1, math.ceil(len(data.train_idx) / tr.batch_size))
    val_idx = _val_indices(data, val_frames)
    meta: dict[str, Any] = {"view": view, "iterations": iterations, "batch_size": tr.batch_size,
                            "class_weight": omega, "small_object_weight": seg.small_object_weight,
                            "train_frames": len(data.train_idx),
                            "val_frames": len(data.val_idx), "cache": str(cache_dir),
                            "device": dev.type, "seed": seg.seed,
                            "lr0": tr.learning_rate if lr0 is None else lr0}
    if init_meta is not None:
        meta["init"] = init_meta
    t0 = time.perf_counter()
    net.train()
    running = None

    def save_ckpt(it: int) -> None:
        save_checkpoint(ckpt_path, view, net, data.grid, meta,
                        {"optimizer": opt.state_dict(), "iteration": it, "best_val_iou": best,
                         "history": history, "rng": rng.bit_generator.state,
                         "torch_rng": torch.get_rng_state(),
                         "elapsed_s": elapsed0 + time.perf_counter() - t0})

    bar = tqdm(range(start, iterations), desc=f"train {view}", disable=not progress, initial=start,
               total=iterations)
    for it in bar:
        lr = lr_at(it, cfg, iterations, lr0)
        for g in opt.param_groups:
            g["lr"] = lr
        x, y = data.batch(rng, tr.batch_size, crop, tr.flip_probability)
        xt = torch.from_numpy(x).to(dev)
        yt = torch.from_numpy(y).to(dev)
        loss = multires_loss(net(xt), yt, omega, tr.loss_lambda, seg.small_object_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        lv = float(loss.detach())
        running = lv if running is None else 0.98 * running + 0.02 * lv
        bar.set_postfix(loss=f"{running:.3f}", lr=f"{lr:.1e}")
        done = it + 1
        if done % epoch_its == 0 or done == iterations:
            val = evaluate_view(net, data, val_idx, dev) if len(val_idx) else float("nan")
            history.append({"iteration": done, "loss": running, "val_iou": val, "lr": lr,
                            "elapsed_s": elapsed0 + time.perf_counter() - t0})
            log(f"{view} it {done}/{iterations} loss {running:.4f} val IoU {val:.4f} lr {lr:.1e}")
            if not np.isfinite(val) or val > best or best < 0:
                best = val if np.isfinite(val) else best
                meta.update({"best_iteration": done, "best_val_iou": val, "history": history,
                             "train_time_s": elapsed0 + time.perf_counter() - t0})
                save_checkpoint(out, view, net, data.grid, meta)
            save_ckpt(done)
        elif done % cfg.segmentation.checkpoint_every == 0:
            save_ckpt(done)
        if snapshot_every and done % snapshot_every == 0:
            save_checkpoint(out.with_name(f"{out.stem}_it{done:06d}.pt"), view, net, data.grid,
                            {**meta, "iteration": done, "loss": running})
    meta.update({"history": history, "train_time_s": elapsed0 + time.perf_counter() - t0,
                 "final_loss": running})
    return _finish(out, meta, history, iterations)
