"""Reproduce the shipped segmentation weights in one command:

    .venv/bin/python tools/train_shipped.py [--work NEW_DIR] [--bench DIR] [--stage all]

Stages (``--stage`` runs one, ``all`` runs them in order, skipping what is already done):

1. ``data``: cast training frames from the simulator worlds ``cfg.segmentation.train_seeds`` (never
   the benchmark seed ``cfg.sim.seed``): every ``train_stride``-th sweep of each of the 7 sequences,
   at most ``train_per_sequence`` per sequence, projected into both views and cached under
   ``WORK/cache`` (validation = the last ``val_fraction`` of each sequence).
2. ``fv`` / ``bev``: train each net (``slam_movable.segmentation.train``), weights in ``WORK/fv.pt`` /
   ``WORK/bev.pt`` (resumable from ``*.ckpt``), logs in ``WORK/train_*.log``.
   ``fv_ft`` / ``bev_ft``: the second phase, a warm restart from those weights for
   ``cfg.segmentation.{fv,bev}_finetune_iterations`` at ``finetune_learning_rate`` -> ``WORK/fv_ft.pt``
   / ``WORK/bev_ft.pt`` (skipped when the budget is 0). The two views are independent: run them as
   two processes (``--stage fv`` and ``--stage bev``, then ``--stage fv_ft`` / ``--stage bev_ft``).
   ``fv_lite``: the third phase of the front view (skipped when ``fv_prune_iterations`` is 0): the
   phase-2 net (or ``--prune-from``) pruned to ``fv_prune_channels`` / ``fv_prune_fuse_kernels``
   (``segmentation/prune.py``) and fine-tuned for ``fv_prune_iterations`` -> ``WORK/fv_lite.pt``.
3. ``eval``: held-out evaluation of the learned filter on the benchmark world (``--bench``, default
   ``bench`` if ready, else ``bench_small``), every ``--eval-stride``-th frame of
   every sequence -> ``WORK/heldout.json``.
4. ``ship``: copy the weights into ``slam_movable/segmentation/weights/`` with ``card.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from slam_movable.config import load_config
from slam_movable.jsonio import write_json
from slam_movable.segmentation.data import cache_frames
from slam_movable.segmentation.filter import WEIGHTS_DIR
from slam_movable.sim.training_frames import plan_sim_frames, split_sim_frames

STAGES = ("data", "fv", "bev", "fv_ft", "bev_ft", "fv_lite", "eval", "ship")


def final_weights(cfg, work: Path, view: str) -> Path:
    """The weights that ship: the pruned front view's when it has a budget, else phase 2's when it has
    one, else phase 1's."""
    if view == "fv" and cfg.segmentation.fv_prune_iterations > 0:
        return work / "fv_lite.pt"
    if getattr(cfg.segmentation, f"{view}_finetune_iterations") > 0:
        return work / f"{view}_ft.pt"
    return work / f"{view}.pt"


def stage_data(cfg, work: Path) -> Path:
    from slam_movable.segmentation.projection import BevGrid, FrontViewGrid

    cache = work / "cache"
    seg = cfg.segmentation
    if (cache / "index.json").is_file():
        index = json.loads((cache / "index.json").read_text())
        same = (index.get("fv_grid") == FrontViewGrid.from_config(cfg).to_dict()
                and index.get("bev_grid") == BevGrid.from_config(cfg).to_dict()
                and index.get("seeds") == list(seg.train_seeds) and index.get("stride") == seg.train_stride
                and index.get("per_sequence") == seg.train_per_sequence)
        if not same:
            raise SystemExit(f"{cache}: built with other grids / seeds / sampling than the config; remove it "
                             f"or pick another --work folder")
        print(f"cache exists: {cache}")
        return cache
    items = plan_sim_frames(cfg, seg.train_seeds, seg.train_stride, seg.train_per_sequence)
    t0 = time.perf_counter()
    cache_frames(split_sim_frames(cfg, items), len(items), cfg, cache,
                 extra={"seeds": list(seg.train_seeds), "stride": seg.train_stride,
                        "per_sequence": seg.train_per_sequence, "benchmark_seed": cfg.sim.seed,
                        "cast_s": None})
    index = json.loads((cache / "index.json").read_text())
    index["cast_s"] = time.perf_counter() - t0
    write_json(cache / "index.json", index)
    print(f"cached {len(items)} frames in {index['cast_s']:.0f} s: {cache}")
    return cache


def stage_train(cfg, work: Path, view: str, phase2: bool = False) -> dict | None:
    import torch

    seg = cfg.segmentation
    name = f"{view}_ft" if phase2 else view
    budget = getattr(seg, f"{view}_finetune_iterations" if phase2 else f"{view}_iterations")
    if budget <= 0:
        print(f"{name}: no budget in the config, skipped")
        return None
    out = work / f"{name}.pt"
    meta_file = work / f"{name}.json"
    if meta_file.is_file() and out.is_file() and not (work / f"{name}.pt.ckpt").is_file():
        ck = torch.load(out, map_location="cpu", weights_only=True)
        if (ck["meta"].get("iterations") == budget
                and list(ck["arch"]["channels"]) == list(getattr(seg, f"{view}_channels"))):
            print(f"{name} already trained: {out}")
            return json.loads(meta_file.read_text())
        raise SystemExit(f"{out}: trained with another budget or width than the config; remove it or pick "
                         f"another --work folder")
    init = None
    if phase2:
        init = work / f"{view}.pt"
        if not init.is_file() or (work / f"{view}.pt.ckpt").is_file():
            raise SystemExit(f"{init}: phase 1 of {view} is not finished; run --stage {view} first")
    return _train_logged(cfg, work, view, name, budget, init, seg.finetune_learning_rate if phase2 else None)


def _train_logged(cfg, work: Path, view: str, name: str, budget: int, init: Path | None,
                  lr0: float | None) -> dict:
    """``train_view`` of ``view`` on ``WORK/cache`` into ``WORK/<name>.pt`` (resumable; its log also
    in ``WORK/train_<name>.log``); the checkpoint is removed once done."""
    from slam_movable.segmentation.train import train_view

    with open(work / f"train_{name}.log", "a") as log:
        def say(msg: str) -> None:
            print(msg, flush=True)
            log.write(msg + "\n")
            log.flush()

        meta = train_view(cfg, view, work / "cache", work / f"{name}.pt", iterations=budget, resume=True,
                          log=say, init=init, lr0=lr0)
    (work / f"{name}.pt.ckpt").unlink(missing_ok=True)
    return meta


def stage_lite(cfg, work: Path, source: Path | None) -> dict | None:
    """Phase 3 of the front view: ``source`` (default: phase 2's weights) pruned to the configured
    narrower net and fine-tuned on the same cache."""
    from slam_movable.segmentation.nets import load_net, save_checkpoint
    from slam_movable.segmentation.prune import prune_front_view

    seg = cfg.segmentation
    if seg.fv_prune_iterations <= 0:
        print("fv_lite: no budget in the config (fv_prune_iterations), skipped")
        return None
    out = work / "fv_lite.pt"
    if out.is_file() and not (work / "fv_lite.pt.ckpt").is_file():
        print(f"fv_lite already trained: {out}")
        return json.loads((work / "fv_lite.json").read_text()) if (work / "fv_lite.json").is_file() else None
    source = source or work / "fv_ft.pt"
    if not source.is_file():
        raise SystemExit(f"{source}: no front-view weights to prune; run --stage fv_ft or give --prune-from")
    pruned = work / "fv_pruned.pt"
    if not pruned.is_file():
        net, grid, meta = load_net(source, "fv")
        small = prune_front_view(net, seg.fv_prune_channels, seg.fv_prune_fuse_kernels)
        save_checkpoint(pruned, "fv", small, grid, {"pruned_from": str(source), "source_meta": {
            k: meta.get(k) for k in ("iterations", "best_iteration", "best_val_iou") if k in meta}})
        print(f"pruned {source} -> {pruned}: {small.arch}")
    return _train_logged(cfg, work, "fv", "fv_lite", seg.fv_prune_iterations, pruned,
                         seg.finetune_learning_rate)


def default_bench() -> Path:
    if Path("runs/READY_bench").exists():
        return Path("bench")
    return Path("bench_small")


def stage_eval(cfg, work: Path, bench: Path, stride: int) -> dict:
    from slam_movable.io.kitti_odometry import KittiOdometry, kitti_sequences
    from slam_movable.segmentation.evaluate import evaluate_frames
    from slam_movable.segmentation.filter import MovableFilter

    manifest = json.loads((bench / "manifest.json").read_text())
    if manifest.get("seed") in cfg.segmentation.train_seeds:
        raise SystemExit(f"{bench}: world seed {manifest.get('seed')} was used for training")
    filt = MovableFilter.from_config(cfg, "learned", weights=(final_weights(cfg, work, "fv"),
                                                              final_weights(cfg, work, "bev")))
    per_seq = {}
    for name in kitti_sequences(bench):
        ds = KittiOdometry(bench, name)
        idx = list(range(0, len(ds), stride))
        per_seq[name] = evaluate_frames(filt, (ds[i] for i in idx), total=len(idx))
        r = per_seq[name]
        print(f"seq {name}: fused IoU {r['fused_iou']:.4f} P {r['precision']:.4f} R {r['recall']:.4f} "
              f"fv {r['fv_iou']:.4f} bev {r['bev_iou']:.4f} {r['ms_per_frame']:.1f} ms", flush=True)
    # Pool the point counts over sequences (IoU of the union of all evaluated frames).
    def pooled(key_iou: str) -> float:
        return float(np.mean([r[key_iou] for r in per_seq.values()]))

    tp = sum(r["recall"] * r["movable_points"] for r in per_seq.values())
    fn = sum((1 - r["recall"]) * r["movable_points"] for r in per_seq.values())
    fp = sum(tp_s / r["precision"] - tp_s if r["precision"] > 0 else 0.0
             for r, tp_s in ((r, r["recall"] * r["movable_points"]) for r in per_seq.values()))
    res = {"bench": str(bench), "bench_seed": manifest.get("seed"), "stride": stride,
           "fused_iou": tp / (tp + fp + fn) if tp + fp + fn else float("nan"),
           "precision": tp / (tp + fp) if tp + fp else float("nan"),
           "recall": tp / (tp + fn) if tp + fn else float("nan"),
           "fv_iou_mean": pooled("fv_iou"), "bev_iou_mean": pooled("bev_iou"),
           "ms_per_frame": float(np.mean([r["ms_per_frame"] for r in per_seq.values()])),
           "sequences": per_seq}
    write_json(work / "heldout.json", res)
    print(f"held-out: fused IoU {res['fused_iou']:.4f} P {res['precision']:.4f} R {res['recall']:.4f}")
    return res


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent.parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def stage_ship(cfg, work: Path) -> dict:
    import torch

    seg = cfg.segmentation
    WEIGHTS_DIR.mkdir(parents=True, exist_ok=True)
    card: dict = {"what": "slam-movable learned movable-object filter (paper Sec. III-A), both views",
                  "commit": git_commit(), "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    index = json.loads((work / "cache" / "index.json").read_text())
    card["data"] = {"source": "slam_movable.sim worlds, cast in memory (sim/training_frames.py)",
                    "seeds": index.get("seeds"), "benchmark_seed_excluded": index.get("benchmark_seed"),
                    "stride": index.get("stride"), "per_sequence": index.get("per_sequence"),
                    "frames": len(index["frames"]),
                    "train_frames": sum(f["split"] == "train" for f in index["frames"]),
                    "val_frames": sum(f["split"] == "val" for f in index["frames"]),
                    "class_counts_train": index["counts"]}
    for view in ("fv", "bev"):
        src = final_weights(cfg, work, view)
        ck = torch.load(src, map_location="cpu", weights_only=True)
        meta = ck["meta"]
        phase1 = meta.get("init")
        dst = WEIGHTS_DIR / getattr(seg, f"{view}_weights")
        # Ship only what inference needs.
        torch.save({k: ck[k] for k in ("view", "arch", "grid", "state_dict")} | {"meta": {
            k: meta[k] for k in ("view", "iterations", "best_iteration", "best_val_iou", "class_weight",
                                 "train_time_s", "seed", "device") if k in meta}}, dst)
        card[view] = {k: meta.get(k) for k in ("iterations", "best_iteration", "best_val_iou", "class_weight",
                                               "train_time_s", "batch_size", "device", "seed", "lr0")}
        if src.name == "fv_lite.pt" and phase1:  # phase 3: warm-started from a pruned copy (stage_lite)
            pruned_meta = torch.load(phase1["path"], map_location="cpu", weights_only=True)["meta"]
            card[view]["phase"] = 3
            card[view]["pruned_from"] = pruned_meta.get("pruned_from")
            card[view]["phase2"] = pruned_meta.get("source_meta")
        elif phase1:
            card[view]["phase1"] = {k: phase1.get(k) for k in ("iterations", "best_iteration", "best_val_iou",
                                                               "train_time_s")}
            card[view]["phase1"]["val_history"] = [{"iteration": h["iteration"], "val_iou": h["val_iou"]}
                                                   for h in phase1.get("history", [])]
        card[view]["grid"] = ck["grid"]
        card[view]["arch"] = ck["arch"]
        card[view]["parameters"] = int(sum(v.numel() for v in ck["state_dict"].values()))
        card[view]["file_bytes"] = dst.stat().st_size
        card[view]["val_history"] = [{"iteration": h["iteration"], "val_iou": h["val_iou"]}
                                     for h in meta.get("history", [])]
    held = work / "heldout.json"
    if held.is_file():
        h = json.loads(held.read_text())
        card["heldout_benchmark"] = {k: v for k, v in h.items() if k != "sequences"}
        card["heldout_benchmark"]["per_sequence"] = {
            n: {k: r[k] for k in ("fused_iou", "precision", "recall", "fv_iou", "bev_iou", "ms_per_frame",
                                  "frames")} for n, r in h["sequences"].items()}
    card["fusion"] = {"candidate_score": seg.candidate_score, "cluster_tolerance_m": seg.cluster_tolerance_m,
                      **cfg.paper.fusion.model_dump()}
    card["inference"] = {"bev_inference_range_m": seg.bev_inference_range_m,
                         "parallel_views": seg.parallel_views, "num_threads": seg.num_threads,
                         "inference_dtype": seg.inference_dtype}
    fusion_val = work / "fusion_val.json"
    if fusion_val.is_file():  # the validation sweep behind the fusion settings
        fv = json.loads(fusion_val.read_text())
        card["fusion"]["validation_sweep"] = {"frames": fv.get("frames"), "rows": fv.get("rows")}
    card["command"] = "python tools/train_shipped.py"
    notes = work / "NOTES.txt"
    if notes.is_file():
        card["notes"] = notes.read_text().strip().splitlines()
    write_json(WEIGHTS_DIR / seg.card, card)
    print(f"shipped {WEIGHTS_DIR}")
    plot_curves(card, work / "training_curves.png")
    return card


def plot_curves(card: dict, path: Path) -> None:
    """Validation IoU against iteration for both views, phase 2 drawn after phase 1."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for view, colour in (("fv", "tab:blue"), ("bev", "tab:orange")):
        c = card[view]
        p1 = c.get("phase1", {}).get("val_history", [])
        off = c.get("phase1", {}).get("iterations", 0) if p1 else 0
        if p1:
            ax.plot([h["iteration"] for h in p1], [h["val_iou"] for h in p1], color=colour, alpha=0.5,
                    label=f"{view} phase 1")
        h2 = c.get("val_history", [])
        ax.plot([off + h["iteration"] for h in h2], [h["val_iou"] for h in h2], color=colour,
                label=f"{view}{' phase 2' if p1 else ''} (best {c['best_val_iou']:.3f})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("validation IoU (movable pixels / cells)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("runs/segtrain2"))
    ap.add_argument("--bench", type=Path, default=None)
    ap.add_argument("--eval-stride", type=int, default=5)
    ap.add_argument("--stage", choices=[*STAGES, "all", "train"], default="all")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--prune-from", type=Path, default=None,
                    help="fv_lite: the front-view weights to prune (default WORK/fv_ft.pt)")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    args.work.mkdir(parents=True, exist_ok=True)
    stages = {"all": STAGES,
              "train": ("data", "fv", "bev", "fv_ft", "bev_ft", "fv_lite")}.get(args.stage, (args.stage,))
    for st in stages:
        print(f"=== stage {st} ({time.strftime('%H:%M:%S')})", flush=True)
        if st == "data":
            stage_data(cfg, args.work)
        elif st in ("fv", "bev"):
            stage_train(cfg, args.work, st)
        elif st in ("fv_ft", "bev_ft"):
            stage_train(cfg, args.work, st[:-3], phase2=True)
        elif st == "fv_lite":
            stage_lite(cfg, args.work, args.prune_from)
        elif st == "eval":
            stage_eval(cfg, args.work, args.bench or default_bench(), args.eval_stride)
        elif st == "ship":
            stage_ship(cfg, args.work)
    if args.stage == "all":
        shutil.copy(args.work / "heldout.json", args.work / "heldout_final.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
