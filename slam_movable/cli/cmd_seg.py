"""``slam-movable train | segment | eval-seg``: the learned movable-object filter."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import typer

from slam_movable.cli.app import app
from slam_movable.config import load_config
from slam_movable.errors import DataError

WEIGHTS_HELP = "Folder with fv.pt / bev.pt (default: the weights shipped in the package)."


def default_cache(data: list[Path], cfg_key: str) -> Path:
    digest = hashlib.sha1(("|".join(str(p.resolve()) for p in data) + cfg_key).encode()).hexdigest()[:10]
    return Path("/tmp/slam-movable-seg-cache") / f"{data[0].name}-{digest}"


def ensure_cache(data: list[Path], cfg, cache: Path | None, stride: int, progress: bool = True) -> Path:
    """Build (or reuse) the projected training cache of the datasets ``data``."""
    from slam_movable.segmentation.data import build_cache
    from slam_movable.segmentation.projection import BevGrid, FrontViewGrid

    grids = {"fv_grid": FrontViewGrid.from_config(cfg).to_dict(),
             "bev_grid": BevGrid.from_config(cfg).to_dict()}
    key = json.dumps(grids, sort_keys=True) + f"stride={stride}|val={cfg.segmentation.val_fraction}"
    cache = cache or default_cache(data, key)
    index = cache / "index.json"
    if index.is_file():
        old = json.loads(index.read_text())
        if (old.get("fv_grid") == grids["fv_grid"] and old.get("bev_grid") == grids["bev_grid"]
                and old.get("roots") == [str(p) for p in data]):
            typer.echo(f"reusing training cache {cache}")
            return cache
    typer.echo(f"building training cache {cache}")
    return build_cache(data, cfg, cache, stride=stride, progress=progress)


@app.command("train")
def train_cmd(
    data: list[Path] | None = typer.Option(None, "--data", help="Training dataset(s) (KITTI layout / "
                                           "simulated); repeat for several. Never the benchmark world."),
    real: list[Path] | None = typer.Option(None, "--real", help="Instead of --data: real labelled scans "
                                           "(SemanticKITTI, KITTI object, View-of-Delft, SqueezeSeg, "
                                           "Argoverse 2 as SemanticKITTI); repeat for several. Fine-tunes "
                                           "the geometry-only pair (the nets real scans go to) on them "
                                           "mixed with simulator frames; --out is then a weights folder "
                                           "for --weights."),
    sequences: str | None = typer.Option(None, "--sequences", help="With --real: only these sequences of "
                                         "KITTI-layout sets (e.g. 00,01,02; default: every one)."),
    view: str | None = typer.Option(None, "--view", help="fv (front view) or bev (bird's-eye view); with "
                                    "--real: both (default) or one of them."),
    out: Path = typer.Option(..., "--out", help="Weights file (.pt) to write; OUT.ckpt = resume state. "
                             "With --real: the weights folder (OUT.work: its cache and resume state)."),
    iterations: int | None = typer.Option(None, "--iterations", help="Iteration budget (default: config)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT.ckpt (with --real: OUT.work)."),
    init: Path | None = typer.Option(None, "--init", help="Warm start (a second phase) from these weights "
                                     "of the same architecture: fresh Adam, the schedule restarted."),
    lr: float | None = typer.Option(None, "--lr", help="Starting learning rate (default: the paper's 1e-3; "
                                    "with --init: the config's finetune_learning_rate)."),
    real_share: float | None = typer.Option(None, "--real-share", help="With --real: the share of every "
                                            "batch drawn from the real scans (default: config)."),
    cache: Path | None = typer.Option(None, "--cache", help="Folder for the projected training cache."),
    stride: int = typer.Option(1, "--stride", help="Use every k-th frame."),
    device: str | None = typer.Option(None, "--device", help="cpu, cuda or auto (default: config)."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out if it exists (else --resume)."),
) -> None:
    """Train the front-view or BEV segmentation net (paper Sec. III-A) on labelled scans, or (--real)
    fine-tune the filter on your own real labelled scans."""
    from slam_movable.outputs import check_file
    from slam_movable.segmentation.train import train_view

    cfg = load_config(config)
    if bool(data) == bool(real):
        raise DataError("give --data (train a net) or --real (fine-tune on real labelled scans), not both "
                        "and not neither")
    if real:
        _train_real(cfg, list(real), sequences, view, out, iterations, real_share, resume, overwrite, device)
        return
    assert data is not None
    check_file(out, "--out", overwrite or resume)
    if view not in ("fv", "bev"):
        raise DataError(f"--view must be fv or bev, not '{view}'")
    cache_dir = ensure_cache(data, cfg, cache, stride)
    if lr is None and init is not None:
        lr = cfg.segmentation.finetune_learning_rate
    meta = train_view(cfg, view, cache_dir, out, iterations=iterations, resume=resume, device=device,
                      log=typer.echo, init=init, lr0=lr)
    typer.echo(f"wrote {out}: best validation IoU {meta.get('best_val_iou', float('nan')):.4f} at iteration "
               f"{meta.get('best_iteration')} ({meta.get('train_time_s', 0.0) / 60:.1f} min)")


def _train_real(cfg, real: list[Path], sequences: str | None, view: str | None, out: Path,
                iterations: int | None, real_share: float | None, resume: bool, overwrite: bool,
                device: str | None) -> None:
    """``train --real``: segmentation/finetune.py's recipe, the simulator frames cast here."""
    import shutil

    from slam_movable.outputs import check_folder
    from slam_movable.segmentation import finetune as ft
    from slam_movable.sim.training_frames import plan_sim_frames, split_sim_frames

    views = ft.VIEWS if view in (None, "both") else (view,)
    if any(v not in ft.VIEWS for v in views):
        raise DataError(f"--view must be fv, bev or both, not '{view}'")
    check_folder(out, "--out", overwrite)
    seqs = [s.strip() for s in sequences.split(",") if s.strip()] if sequences else None
    sets = ft.real_sets(real, seqs)
    typer.echo(f"real labelled sets: {', '.join(s.name for s in sets)}")
    work = out.with_name(out.name + ".work")
    if work.exists() and not resume:
        if not overwrite:
            raise DataError(f"{work}: an earlier run's work folder; --resume continues it, --overwrite "
                            f"starts afresh")
        shutil.rmtree(work)
    rf = cfg.segmentation.real_finetune
    if device is not None:
        cfg = cfg.replace("segmentation", device=device)
    rcfg = ft.recipe_config(cfg)
    cache = work / "cache_points"
    if not (cache / "index.json").is_file():
        seeds = list(cfg.segmentation.train_seeds)
        items = plan_sim_frames(rcfg, seeds, rf.sim_stride, rf.sim_per_sequence)
        typer.echo(f"caching {len(items)} simulator frames (worlds {', '.join(map(str, seeds))}) and the "
                   f"real scans into {cache}")
        fresh = not work.exists()
        try:
            ft.build_cache(rcfg, cache, sets, split_sim_frames(rcfg, items),
                           extra={"seeds": seeds, "sim_stride": rf.sim_stride,
                                  "sim_per_sequence": rf.sim_per_sequence})
        except BaseException:
            shutil.rmtree(work if fresh else cache, ignore_errors=True)  # a bad scan leaves nothing behind
            raise
    share = rf.real_share if real_share is None else real_share
    weighted = ft.weigh_real(cache, work / "weighted", share)
    n_it = iterations or rf.iterations
    trained = ft.train_views(rcfg, weighted, work, n_it, views=views, log=typer.echo)
    seg = cfg.segmentation
    pair = {v: trained.get(v, ft.geometry_init(cfg, v)) for v in ft.VIEWS}
    index = json.loads((weighted / "index.json").read_text())
    card = {"recipe": "segmentation/finetune.py (configs/segmentation.yaml real_finetune)",
            "command": " ".join(["slam-movable train", *(f"--real {p}" for p in real),
                                 *([f"--sequences {sequences}"] if sequences else []), f"--out {out}",
                                 f"--iterations {n_it}", f"--real-share {share}"]),
            "real_sets": [{"path": str(s.path), "sequence": s.sequence} for s in sets],
            "real_scans": index["fold"]["real_train"], "real_share": share, "iterations": n_it,
            "views_trained": list(views), "init": {v: str(ft.geometry_init(cfg, v)) for v in ft.VIEWS},
            "sim_seeds": list(seg.train_seeds), "sim_stride": rf.sim_stride,
            "sim_per_sequence": rf.sim_per_sequence, "paste_probability": rf.paste_probability,
            "geometry_candidate_score": seg.geometry_candidate_score}
    ft.write_weights(cfg, pair, out, card)
    shutil.rmtree(work, ignore_errors=True)
    typer.echo(f"wrote {out}: the fine-tuned geometry-only pair ({', '.join(views)}) beside the shipped "
               f"first pair; use it with --weights {out} (segment, eval-seg, build-map, localize)")


def _frames(ds, max_frames: int | None, stride: int):
    idx = list(range(0, len(ds), max(1, stride)))
    if max_frames is not None:
        idx = idx[:max_frames]
    return idx, (ds[i] for i in idx)


@app.command("segment")
def segment_cmd(
    data: Path = typer.Argument(..., help="Dataset (any kind slam-movable reads)."),
    out: Path = typer.Option(..., "--out", help="Folder for the NNNNNN.label predictions."),
    sequence: str | None = typer.Option(None, "--sequence", help="Sequence (KITTI layout)."),
    mode: str = typer.Option("learned", "--mode", help="learned, oracle or none."),
    weights: Path | None = typer.Option(None, "--weights", help=WEIGHTS_HELP),
    png: bool = typer.Option(False, "--png", help="Also write top-down PNG overlays."),
    png_every: int = typer.Option(10, "--png-every", help="One overlay every k scans."),
    max_frames: int | None = typer.Option(None, "--frames", help="At most this many scans."),
    stride: int = typer.Option(1, "--stride", help="Every k-th scan."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out if it is a folder that is "
                                   "not empty."),
) -> None:
    """Write SemanticKITTI-style .label files: movable points get class 10 (car; any movable class
    reads the same through labels.is_movable), static points 0 (unlabeled)."""
    from tqdm import tqdm

    from slam_movable import labels as sk
    from slam_movable.io.detect import open_dataset
    from slam_movable.loops.frontend import int8_calibration
    from slam_movable.outputs import atomic_folder, check_folder
    from slam_movable.segmentation.filter import MovableFilter

    check_folder(out, "--out", overwrite)
    cfg = load_config(config)
    filt = MovableFilter.from_config(cfg, mode, weights, calibration=int8_calibration(cfg))
    ds = open_dataset(data, sequence=sequence, sensor=cfg.sensor)
    idx, frames = _frames(ds, max_frames, stride)
    n_removed = n_points = n_geometry = 0
    with atomic_folder(out) as tmp:  # the folder appears when every label file is written
        for k, frame in zip(idx, tqdm(frames, total=len(idx), desc="segment"), strict=True):
            res = filt(frame)
            n_geometry += int(res.geometry)
            lab = np.where(res.removed, sk.CAR, sk.UNLABELED).astype(np.uint32)
            lab.tofile(tmp / f"{k:06d}.label")
            n_removed += int(res.removed.sum())
            n_points += len(frame)
            if png and k % max(1, png_every) == 0:
                write_overlay(tmp / f"{k:06d}.png", frame, res.removed, frame.movable_mask())
    geometry = (f"; {n_geometry} scans without reflectivity or outside the first nets' reflectivity "
                f"domain, by the geometry-only nets" if n_geometry else "")
    typer.echo(f"wrote {len(idx)} label files to {out}: {n_removed} of {n_points} points movable "
               f"({mode} filter{geometry})")


def write_overlay(path: Path, frame, removed: np.ndarray, gt: np.ndarray | None,
                  extent_m: float = 40.0) -> None:
    """Top-down PNG: kept points grey, removed points red; with ground truth, missed movable points blue."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xyz = frame.xyz
    near = np.all(np.abs(xyz[:, :2]) < extent_m, axis=1)
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    keep = near & ~removed
    ax.scatter(xyz[keep, 1], xyz[keep, 0], s=0.2, c="0.6", linewidths=0)
    ax.scatter(xyz[near & removed, 1], xyz[near & removed, 0], s=0.4, c="red", linewidths=0, label="removed")
    if gt is not None:
        miss = near & gt & ~removed
        ax.scatter(xyz[miss, 1], xyz[miss, 0], s=0.4, c="blue", linewidths=0, label="missed movable")
    ax.set_xlim(extent_m, -extent_m)
    ax.set_ylim(-extent_m, extent_m)
    ax.set_aspect("equal")
    ax.set_xlabel("y [m] (left)")
    ax.set_ylabel("x [m] (forward)")
    ax.set_title(f"{frame.source} #{frame.index}")
    ax.legend(loc="upper right", markerscale=10)
    fig.savefig(path)
    plt.close(fig)


@app.command("eval-seg")
def eval_seg_cmd(
    data: Path = typer.Argument(..., help="Labelled dataset (labels or boxes)."),
    sequence: str | None = typer.Option(None, "--sequence", help="Sequence (KITTI layout)."),
    weights: Path | None = typer.Option(None, "--weights", help=WEIGHTS_HELP),
    json_out: Path | None = typer.Option(None, "--json", help="Write the figures to this JSON file."),
    max_frames: int | None = typer.Option(None, "--frames", help="At most this many scans."),
    stride: int = typer.Option(1, "--stride", help="Every k-th scan."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace the --json file if it exists."),
) -> None:
    """Per-view IoU, fused 3D IoU, precision, recall and latency of the learned filter, over the labelled
    points (the share of them is printed: points a data set leaves unlabelled count in no figure)."""
    from slam_movable.io.detect import open_dataset
    from slam_movable.jsonio import write_json
    from slam_movable.loops.frontend import int8_calibration
    from slam_movable.outputs import check_file
    from slam_movable.segmentation.evaluate import evaluate_frames
    from slam_movable.segmentation.filter import MovableFilter

    if json_out is not None:
        check_file(json_out, "--json", overwrite)
    cfg = load_config(config)
    filt = MovableFilter.from_config(cfg, "learned", weights, calibration=int8_calibration(cfg))
    ds = open_dataset(data, sequence=sequence, sensor=cfg.sensor)
    idx, frames = _frames(ds, max_frames, stride)
    res = evaluate_frames(filt, frames, total=len(idx))
    res.update({"data": str(data), "sequence": sequence, "stride": stride,
                "weights": str(weights) if weights else "shipped"})
    for key in ("fv_iou", "bev_iou", "fused_iou", "precision", "recall", "ms_per_frame"):
        typer.echo(f"{key:>13}: {res[key]:.4f}")
    rest = "; the rest unlabelled" if res["labelled_points"] < res["points"] else ""
    typer.echo(f"{'labelled':>13}: {res['labelled_share']:.4f}  ({res['labelled_points']} of {res['points']} "
               f"points scored{rest})")
    geometry = (f"; {res['geometry_frames']} on the geometry-only nets" if res["geometry_frames"] else "")
    typer.echo(f"{'frames':>13}: {res['frames']}  "
               f"(movable points {res['movable_points']} of {res['labelled_points']} labelled{geometry})")
    if json_out is not None:
        write_json(json_out, res, indent=1)
        typer.echo(f"wrote {json_out}")
