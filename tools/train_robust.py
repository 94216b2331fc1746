"""Train the movable filter so that it holds on real LiDAR (docs/segmentation.md, "Simulator to real"):

    .venv/bin/python tools/train_robust.py --work DIR --stage data [--profile kitti] [--street] [--seeds ...]
    .venv/bin/python tools/train_robust.py --work DIR --stage fv  --iterations N [--init shipped]
    .venv/bin/python tools/train_robust.py --work DIR --stage bev --iterations N [--init shipped]
    .venv/bin/python tools/train_robust.py --work DIR --stage eval --fv FILE --bev FILE [--json PATH]

``data``: cast every ``--stride``-th sweep (at most ``--per-sequence`` per sequence) of the simulator
worlds ``--seeds`` (never the benchmark seed, never ``--eval-seed``) into a *point* cache
(``segmentation/pointdata.py``): each training batch is then augmented in 3D (``augment`` in
configs/segmentation.yaml) and projected afresh. ``--profile`` picks a simulator profile
(``sim.profile``, docs/simulator.md); ``--street`` builds them with a real street's clutter and people
(``sim.street``).
``fv`` / ``bev``: warm start from ``--init`` (default: the shipped weights) with a fresh Adam at
``finetune_learning_rate``; the weights with the best validation IoU go to ``WORK/VIEW.pt``, a
snapshot every ``--snapshot-every`` iterations to ``WORK/VIEW_itNNNNNN.pt``.
``ship``: copy ``--fv`` / ``--bev`` into ``slam_movable/segmentation/weights/`` with a new
``card.json`` (the previous card kept under ``previous``; ``--geometry``: as the geometry-only pair for
scans without reflectivity, ``geometry_*`` names and ``card_geometry.json``), the figures of
``--figures`` (an ``eval`` JSON of those weights) and of ``--baseline`` (the same for the weights they
replace) included.
``eval``: the figures of one pair of weights (see :func:`evaluate_pair`): the real KITTI object frames
(``--real``, skipped when absent), the unseen-seed simulator (seed ``--eval-seed``, day 2, sequence
03) as cast and with reflectivity set to 0.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from slam_movable.config import Config, load_config
from slam_movable.jsonio import write_json
from slam_movable.segmentation.filter import WEIGHTS_DIR
from slam_movable.segmentation.gap import EVAL_SEED, EVAL_SEQUENCE, default_real, evaluate_pair, print_table


def stage_data(cfg: Config, work: Path, seeds: list[int], stride: int, per_sequence: int,
               eval_seed: int) -> Path:
    from slam_movable.segmentation.pointdata import cache_point_frames
    from slam_movable.sim.training_frames import plan_sim_frames, split_sim_frames

    if eval_seed in seeds:
        raise SystemExit(f"seed {eval_seed} is the evaluation seed; train on others")
    out = work / "cache_points"
    if (out / "index.json").is_file():
        print(f"cache exists: {out}")
        return out
    items = plan_sim_frames(cfg, seeds, stride, per_sequence)
    t0 = time.perf_counter()
    cache_point_frames(split_sim_frames(cfg, items), cfg, out, total=len(items),
                       extra={"seeds": seeds, "stride": stride, "per_sequence": per_sequence,
                              "profile": cfg.sim.profile, "street": cfg.sim.street.enabled,
                              "benchmark_seed": cfg.sim.seed,
                              "eval_seed": eval_seed})
    print(f"cached {len(items)} frames in {time.perf_counter() - t0:.0f} s: {out}", flush=True)
    return out


def stage_train(cfg: Config, work: Path, view: str, iterations: int, init: Path | None,
                snapshot_every: int, val_every: int, scratch: bool = False) -> dict:
    """Train ``view`` on ``work``'s point cache: warm-started from ``init`` (default: the shipped
    weights) at ``finetune_learning_rate``, or with ``scratch`` from He initialisation at the paper's
    learning rate (a net that never saw the first recipe's shortcuts)."""
    from slam_movable.segmentation.train import train_view

    seg = cfg.segmentation
    init = None if scratch else init or WEIGHTS_DIR / getattr(seg, f"{view}_weights")
    with open(work / f"train_{view}.log", "a") as log:
        def say(msg: str) -> None:
            print(msg, flush=True)
            log.write(f"{time.strftime('%H:%M:%S')} {msg}\n")
            log.flush()

        return train_view(cfg, view, work / "cache_points", work / f"{view}.pt", iterations=iterations,
                          resume=True, log=say, init=init,
                          lr0=None if scratch else seg.finetune_learning_rate,
                          val_every=val_every, snapshot_every=snapshot_every)


def stage_ship(cfg: Config, work: Path, fv: Path, bev: Path, figures: Path, baseline: Path | None,
               geometry: bool = False, heldout: Path | None = None, domain: Path | None = None,
               sweep: Path | None = None) -> dict:
    import subprocess

    import torch

    seg = cfg.segmentation
    prefix = "geometry_" if geometry else ""
    if geometry and not (seg.geometry_fv_weights and seg.geometry_bev_weights):
        raise SystemExit("ship --geometry: segmentation.geometry_fv_weights / geometry_bev_weights are null")
    old_card_file = WEIGHTS_DIR / (seg.geometry_card if geometry else seg.card)
    old = json.loads(old_card_file.read_text()) if old_card_file.is_file() else {}
    index = json.loads((work / "cache_points" / "index.json").read_text())
    if geometry:
        recipe = ("geometry only (both reflectivity channels off): the pair for scans without reflectivity "
                  "or outside the first pair's reflectivity domain (docs/segmentation.md, 'Geometry only')")
    elif seg.augment.enabled:
        recipe = ("trained with the augmentation against the simulator's shortcuts (docs/segmentation.md, "
                  "'Simulator to real')")
    else:
        recipe = ("the first pair, fine-tuned on the simulator's training worlds as cast (no augmentation): "
                  "for scans inside its reflectivity domain (docs/segmentation.md, 'Shipped weights')")
    what = "slam-movable learned movable-object filter (paper Sec. III-A), both views, " + recipe
    card: dict = {"what": what, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    try:
        card["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                        check=True, cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        card["commit"] = "unknown"
    card["data"] = {"source": "slam_movable.sim worlds cast in memory, cached as points and augmented per "
                              "batch (segmentation/pointdata.py, augment.py)",
                    "seeds": index.get("seeds"), "benchmark_seed_excluded": index.get("benchmark_seed"),
                    "eval_seed_excluded": index.get("eval_seed"), "profile": index.get("profile"),
                    "street": index.get("street", False),
                    "stride": index.get("stride"), "per_sequence": index.get("per_sequence"),
                    "frames": len(index["frames"]),
                    "train_frames": sum(f["split"] == "train" for f in index["frames"]),
                    "val_frames": sum(f["split"] == "val" for f in index["frames"]),
                    "class_counts_train": index["counts"], "augment": seg.augment.model_dump()}
    for view, src in (("fv", fv), ("bev", bev)):
        ck = torch.load(src, map_location="cpu", weights_only=True)
        meta = ck["meta"]
        dst = WEIGHTS_DIR / str(getattr(seg, f"{prefix}{view}_weights"))
        torch.save({k: ck[k] for k in ("view", "arch", "grid", "state_dict")} | {"meta": {
            k: meta[k] for k in ("view", "iterations", "best_iteration", "best_val_iou", "class_weight",
                                 "train_time_s", "seed", "device", "iteration") if k in meta}}, dst)
        card[view] = {k: meta.get(k) for k in ("iterations", "iteration", "best_iteration", "best_val_iou",
                                               "class_weight", "train_time_s", "batch_size", "device",
                                               "seed", "lr0")}
        card[view].update({"source_file": str(src), "warm_start": (meta.get("init") or {}).get("path"),
                           "grid": ck["grid"], "arch": ck["arch"],
                           "parameters": int(sum(v.numel() for v in ck["state_dict"].values())),
                           "file_bytes": dst.stat().st_size,
                           "val_history": [{"iteration": h["iteration"], "val_iou": h["val_iou"]}
                                           for h in meta.get("history", [])]})
    card["figures"] = json.loads(figures.read_text())
    if baseline is not None:
        card["figures_previous_weights"] = json.loads(baseline.read_text())
    card["fusion"] = {"candidate_score": seg.geometry_candidate_score if geometry else seg.candidate_score,
                      "cluster_tolerance_m": seg.cluster_tolerance_m,
                      **cfg.paper.fusion.model_dump()}
    card["inference"] = {"bev_inference_range_m": seg.bev_inference_range_m,
                         "parallel_views": seg.parallel_views, "num_threads": seg.num_threads,
                         "inference_dtype": seg.inference_dtype}
    if geometry:
        card["inference"]["no_reflectivity_share"] = seg.no_reflectivity_share
    if sweep is not None:  # tools/bench_segmentation.py fusion --json: the choice of candidate_score
        card["fusion_sweep"] = json.loads(sweep.read_text())
    if heldout is not None:  # tools/train_shipped.py --stage eval: the benchmark world, every k-th frame
        card["heldout_benchmark"] = json.loads(heldout.read_text())
    if domain is not None:  # tools/bench_segmentation.py domain --json
        d = json.loads(domain.read_text())
        card["reflectivity_domain"] = {
            "measured": d["reflectivity_domain"], "configured": seg.reflectivity_domain,
            "what": "per-scan median reflectivity (returns > 0) where this pair holds up; a scan outside "
                    "the configured domain goes to the geometry-only pair (card_geometry.json)",
            "command": "tools/bench_segmentation.py domain", "measurement": d}
    card["command"] = "python tools/train_robust.py (stages data, fv, bev, eval, ship)"
    card["previous"] = {k: old.get(k) for k in ("created_utc", "commit", "data", "heldout_benchmark")}
    write_json(old_card_file, card)
    print(f"shipped {WEIGHTS_DIR}")
    return card


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--stage", choices=("data", "fv", "bev", "eval", "ship"), required=True)
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--profile", default=None, help="simulator profile for the training worlds (sim.profile)")
    ap.add_argument("--street", action="store_true",
                    help="data: training worlds with a real street's clutter and people (sim.street)")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="default: segmentation.train_seeds")
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--per-sequence", type=int, default=20)
    ap.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--init", type=Path, default=None)
    ap.add_argument("--scratch", action="store_true", help="fv / bev: from He initialisation, not --init")
    ap.add_argument("--snapshot-every", type=int, default=250)
    ap.add_argument("--val-every", type=int, default=250)
    ap.add_argument("--fv", type=Path, default=None)
    ap.add_argument("--bev", type=Path, default=None)
    ap.add_argument("--real", type=Path, default=default_real())
    ap.add_argument("--sim-frames", type=int, default=20)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figures", type=Path, default=None, help="ship: eval JSON of --fv / --bev")
    ap.add_argument("--baseline", type=Path, default=None, help="ship: eval JSON of the replaced weights")
    ap.add_argument("--heldout", type=Path, default=None,
                    help="ship: held-out benchmark JSON of --fv / --bev (train_shipped.py --stage eval)")
    ap.add_argument("--domain", type=Path, default=None,
                    help="ship: reflectivity domain JSON of --fv / --bev (bench_segmentation.py domain)")
    ap.add_argument("--sweep", type=Path, default=None,
                    help="ship: validation sweep JSON behind candidate_score (bench_segmentation.py fusion)")
    ap.add_argument("--geometry", action="store_true",
                    help="ship: as the geometry-only pair for scans without reflectivity (geometry_* names)")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    if args.profile is not None:
        cfg = cfg.replace("sim", profile=args.profile)
    if args.street:
        cfg = cfg.replace("sim", street=cfg.sim.street.model_copy(update={"enabled": True}))
    args.work.mkdir(parents=True, exist_ok=True)
    print(f"=== stage {args.stage} ({time.strftime('%H:%M:%S')})", flush=True)
    if args.stage == "data":
        seeds = args.seeds or list(cfg.segmentation.train_seeds)
        stage_data(cfg, args.work, seeds, args.stride, args.per_sequence, args.eval_seed)
    elif args.stage == "ship":
        if not (args.fv and args.bev and args.figures):
            raise SystemExit("ship needs --fv, --bev and --figures")
        stage_ship(cfg, args.work, args.fv, args.bev, args.figures, args.baseline, args.geometry,
                   args.heldout, args.domain, args.sweep)
    elif args.stage in ("fv", "bev"):
        stage_train(cfg, args.work, args.stage, args.iterations, args.init, args.snapshot_every,
                    args.val_every, args.scratch)
    else:
        from slam_movable.sim.training_frames import spread_frames

        sim = spread_frames(cfg, args.eval_seed, EVAL_SEQUENCE, args.sim_frames)
        res = evaluate_pair(cfg, args.fv, args.bev, args.real, sim,
                            {"seed": args.eval_seed, "sequence": EVAL_SEQUENCE}, progress=True)
        res["utc"] = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
        print_table(res)
        if args.json:
            write_json(args.json, res)
            print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
