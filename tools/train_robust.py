"""Train the movable filter so that it holds on real LiDAR (docs/segmentation.md, "Simulator to real"):

    .venv/bin/python tools/train_robust.py --work DIR --stage data [--profile kitti] [--seeds 101 102 ...]
    .venv/bin/python tools/train_robust.py --work DIR --stage fv  --iterations N [--init shipped]
    .venv/bin/python tools/train_robust.py --work DIR --stage bev --iterations N [--init shipped]
    .venv/bin/python tools/train_robust.py --work DIR --stage eval --fv FILE --bev FILE [--json PATH]

``data``: cast every ``--stride``-th sweep (at most ``--per-sequence`` per sequence) of the simulator
worlds ``--seeds`` (never the benchmark seed, never ``--eval-seed``) into a *point* cache
(``segmentation/pointdata.py``): each training batch is then augmented in 3D (``augment`` in
configs/segmentation.yaml) and projected afresh. ``--profile`` picks a simulator profile
(``sim.profile``, docs/simulator.md).
``fv`` / ``bev``: warm start from ``--init`` (default: the shipped weights) with a fresh Adam at
``finetune_learning_rate``; the weights with the best validation IoU go to ``WORK/VIEW.pt``, a
snapshot every ``--snapshot-every`` iterations to ``WORK/VIEW_itNNNNNN.pt``.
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
from slam_movable.segmentation.filter import WEIGHTS_DIR
from slam_movable.segmentation.gap import EVAL_SEED, default_real, evaluate_pair, print_table


def stage_data(cfg: Config, work: Path, seeds: list[int], stride: int, per_sequence: int,
               eval_seed: int) -> Path:
    from slam_movable.segmentation.pointdata import cache_point_frames
    from slam_movable.segmentation.simdata import plan_sim_frames, sim_frames

    if eval_seed in seeds:
        raise SystemExit(f"seed {eval_seed} is the evaluation seed; train on others")
    out = work / "cache_points"
    if (out / "index.json").is_file():
        print(f"cache exists: {out}")
        return out
    items = plan_sim_frames(cfg, seeds, stride, per_sequence)
    groups: dict[tuple[int, str], list[int]] = {}
    for k, (seed, name, _) in enumerate(items):
        groups.setdefault((seed, name), []).append(k)
    val: set[int] = set()
    for ks in groups.values():
        val.update(ks[len(ks) - round(len(ks) * cfg.segmentation.val_fraction):])
    t0 = time.perf_counter()

    def frames():
        for k, frame in enumerate(sim_frames(cfg, items)):
            seed, name, i = items[k]
            yield frame, {"seed": seed, "sequence": name, "index": i}, "val" if k in val else "train"

    cache_point_frames(frames(), cfg, out, total=len(items),
                       extra={"seeds": seeds, "stride": stride, "per_sequence": per_sequence,
                              "profile": cfg.sim.profile, "benchmark_seed": cfg.sim.seed,
                              "eval_seed": eval_seed})
    print(f"cached {len(items)} frames in {time.perf_counter() - t0:.0f} s: {out}", flush=True)
    return out


def stage_train(cfg: Config, work: Path, view: str, iterations: int, init: Path | None,
                snapshot_every: int, val_every: int) -> dict:
    from slam_movable.segmentation.train import train_view

    seg = cfg.segmentation
    init = init or WEIGHTS_DIR / getattr(seg, f"{view}_weights")
    with open(work / f"train_{view}.log", "a") as log:
        def say(msg: str) -> None:
            print(msg, flush=True)
            log.write(f"{time.strftime('%H:%M:%S')} {msg}\n")
            log.flush()

        return train_view(cfg, view, work / "cache_points", work / f"{view}.pt", iterations=iterations,
                          resume=True, log=say, init=init, lr0=seg.finetune_learning_rate,
                          val_every=val_every, snapshot_every=snapshot_every)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--stage", choices=("data", "fv", "bev", "eval"), required=True)
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--profile", default=None, help="simulator profile for the training worlds (sim.profile)")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="default: segmentation.train_seeds")
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--per-sequence", type=int, default=20)
    ap.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--init", type=Path, default=None)
    ap.add_argument("--snapshot-every", type=int, default=250)
    ap.add_argument("--val-every", type=int, default=250)
    ap.add_argument("--fv", type=Path, default=None)
    ap.add_argument("--bev", type=Path, default=None)
    ap.add_argument("--real", type=Path, default=default_real())
    ap.add_argument("--sim-frames", type=int, default=20)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    if args.profile is not None:
        cfg = cfg.replace("sim", profile=args.profile)
    args.work.mkdir(parents=True, exist_ok=True)
    print(f"=== stage {args.stage} ({time.strftime('%H:%M:%S')})", flush=True)
    if args.stage == "data":
        seeds = args.seeds or list(cfg.segmentation.train_seeds)
        stage_data(cfg, args.work, seeds, args.stride, args.per_sequence, args.eval_seed)
    elif args.stage in ("fv", "bev"):
        stage_train(cfg, args.work, args.stage, args.iterations, args.init, args.snapshot_every,
                    args.val_every)
    else:
        res = evaluate_pair(cfg, args.fv, args.bev, args.real, args.eval_seed, args.sim_frames, progress=True)
        res["utc"] = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
        print_table(res)
        if args.json:
            args.json.write_text(json.dumps(res, indent=1, default=float))
            print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
