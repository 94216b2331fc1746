#!/usr/bin/env python
"""Fine-tune the geometry-only pair (the nets every real scan goes to) on real labelled scans mixed
with simulator frames, and measure it by leave-one-group-out cross-validation over the training scans.

    .venv/bin/python tools/train_real.py --work DIR --stage data [--real-root ../shared/real]
    .venv/bin/python tools/train_real.py --work DIR --stage fv  --iterations N [--hold GROUP]
    .venv/bin/python tools/train_real.py --work DIR --stage bev --iterations N [--hold GROUP]
    .venv/bin/python tools/train_real.py --work DIR --stage eval --iterations N [--hold GROUP] [--json F]
    .venv/bin/python tools/train_real.py --work DIR --stage fusion [--iterations N --hold GROUP] [--json F]
    .venv/bin/python tools/train_real.py --work DIR --stage first-pair [--target 0.11] [--json F]

``data``: one point cache (``segmentation/pointdata.py``) of simulator frames of the training worlds
(``segmentation.train_seeds``; every ``--stride``-th sweep, at most ``--per-sequence`` per sequence)
and of every real training scan of ``--real-root`` (``*-train`` and ``squeezeseg-kitti-raw``; never
``kitti-object-dev``), each real scan tagged with its group and scene. Two 32-beam units (Argoverse 2)
fit no 64-row front view: their scans train the BEV net only.
``fv`` / ``bev``: a fold ``DIR/fold-GROUP`` (``--hold`` GROUP left out of training, ``all``: nothing
left out) shares the cache's arrays with its own split; the real scans are drawn as ``--real-share``
of every batch; warm start from the shipped geometry-only pair, both reflectivity channels off (the
pair's recipe); the weights of the last iteration (``VIEW_itNNNNNN.pt``) are the fold's result, so
that no held-out scan picks them.
``eval``: the fold's pair as the filter's geometry-only pair (real scans go there) on the held-out
group's scans, on ``kitti-object-dev`` (the reported figure; never used to choose), and with
``--sim`` on the unseen simulator world as cast and with reflectivity 0.
``fusion``: the pair's candidate score and cluster tolerance swept on the real training scans of
every group but ``--hold`` (:func:`stage_fusion`; dev printed beside, never chosen on).
``first-pair``: the first pair (with reflectivity) on the real sets, as read and with a per-scan
reflectivity scale, beside the geometry pair (:func:`stage_first_pair`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from slam_movable.config import Config, load_config  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402
from slam_movable.segmentation import finetune as ft  # noqa: E402

#: The real training scans: group -> (folder under the root, sequence or None). Groups are places and
#: sensors: a fold leaves one out whole (leave-one-group-out). Which views a scan trains is the
#: reader's and the front view's business (finetune.frame_views).
REAL_SETS: dict[str, list[tuple[str, str | None]]] = {
    "kitti-residential": [("semantickitti-train", "00"), ("squeezeseg-kitti-raw", None)],
    "kitti-object": [("kitti-object-train", None)],
    "other-sensors": [("vod-train", None), ("av2-train", "7fab2350"), ("av2-train", "adcf7d18")],
}
DEV = "kitti-object-dev"


def geometry_config(cfg: Config) -> Config:
    """The geometry-only pair's recipe (finetune.recipe_config)."""
    return ft.recipe_config(cfg)


def training_sets(root: Path) -> list[ft.RealSet]:
    out = []
    for group, sets in REAL_SETS.items():
        for folder, seq in sets:
            if (root / folder).is_dir():
                out.append(ft.RealSet(root / folder, seq, group))
            else:
                print(f"skipped (absent): {root / folder}")
    return out


def stage_data(cfg: Config, work: Path, root: Path, stride: int, per_sequence: int) -> Path:
    from slam_movable.sim.training_frames import plan_sim_frames, split_sim_frames

    out = work / "cache_points"
    if (out / "index.json").is_file():
        print(f"cache exists: {out}")
        return out
    seeds = list(cfg.segmentation.train_seeds)
    items = plan_sim_frames(cfg, seeds, stride, per_sequence)
    t0 = time.perf_counter()
    ft.build_cache(cfg, out, training_sets(root), split_sim_frames(cfg, items),
                   extra={"seeds": seeds, "stride": stride, "per_sequence": per_sequence,
                          "benchmark_seed": cfg.sim.seed, "real_root": str(root)})
    print(f"cached in {time.perf_counter() - t0:.0f} s: {out}", flush=True)
    return out


def stage_train(cfg: Config, work: Path, view: str, hold: str, iterations: int, real_share: float) -> None:
    fold = work / f"fold-{hold}"
    cache = ft.weigh_real(work / "cache_points", fold, real_share, hold=None if hold == "all" else hold)
    with open(fold / f"train_{view}.log", "a") as log:
        def say(msg: str) -> None:
            print(msg, flush=True)
            log.write(f"{time.strftime('%H:%M:%S')} {msg}\n")
            log.flush()

        ft.train_views(cfg, cache, fold, iterations, views=(view,), log=say)


def _score(filt, ds_list) -> dict:
    from slam_movable.segmentation.evaluate import evaluate_frames

    frames = [ds[i] for ds in ds_list for i in range(len(ds))]
    r = evaluate_frames(filt, frames, total=len(frames), progress=False)
    return {k: r.get(k) for k in ("fused_iou", "precision", "recall", "fv_iou", "bev_iou", "frames",
                                  "geometry_frames", "labelled_share", "movable_points")}


def stage_eval(cfg: Config, work: Path, root: Path, hold: str, iterations: int | None, sim: bool) -> dict:
    from slam_movable.io import open_dataset
    from slam_movable.segmentation.filter import WEIGHTS_DIR, MovableFilter

    seg = cfg.segmentation
    if iterations is None:  # the shipped geometry pair: the baseline of every fold
        pair = (WEIGHTS_DIR / str(seg.geometry_fv_weights), WEIGHTS_DIR / str(seg.geometry_bev_weights))
    else:
        fold = work / f"fold-{hold}"
        pair = (fold / f"fv_it{iterations:06d}.pt", fold / f"bev_it{iterations:06d}.pt")
    # the pair on every scan, with the geometry pair's candidate score (as real scans meet it)
    cfg = cfg.replace("segmentation", candidate_score=seg.geometry_candidate_score)
    filt = MovableFilter.from_config(cfg, "learned", weights=pair)
    out: dict = {"pair": [str(p) for p in pair], "hold": hold}
    if hold != "all":
        sets = [open_dataset(root / folder, sequence=seq, sensor=cfg.sensor)
                for folder, seq in REAL_SETS[hold] if (root / folder).is_dir()]
        held = filt
        if hold == "other-sensors":  # two 32-beam units: the front view leaves most of their points out
            held = MovableFilter.from_config(cfg.replace("segmentation", ring_fallback_max_outside=1.0),
                                             "learned", weights=pair)
        out[f"heldout_{hold}"] = _score(held, sets)
    if (root / DEV).is_dir():
        out["dev"] = _score(filt, [open_dataset(root / DEV, sensor=cfg.sensor)])
    if sim:
        from slam_movable.segmentation.evaluate import evaluate_frames
        from slam_movable.segmentation.gap import EVAL_SEED, EVAL_SEQUENCE, zero_reflectivity
        from slam_movable.sim.training_frames import plan_sim_frames, sim_frames

        items = plan_sim_frames(cfg, [EVAL_SEED], 20, 20, sequences=[EVAL_SEQUENCE])
        frames = list(sim_frames(cfg, items))
        r = evaluate_frames(filt, frames, total=len(frames), progress=False)
        out["sim"] = {k: r.get(k) for k in ("fused_iou", "precision", "recall", "geometry_frames")}
        r = evaluate_frames(filt, zero_reflectivity(frames), total=len(frames), progress=False)
        out["sim_refl0"] = {k: r.get(k) for k in ("fused_iou", "precision", "recall", "geometry_frames")}
    print(json.dumps(out, indent=1))
    return out


def stage_fusion(cfg: Config, work: Path, root: Path, hold: str, iterations: int | None) -> dict:
    """The geometry pair's candidate score and cluster tolerance swept on the real *training* scans
    (every group but ``hold``; the shipped pair without ``--iterations``, else the fold's), each set's
    fused IoU on its labelled points; the setting with the best mean over sets is the choice.
    ``kitti-object-dev`` at every setting is printed beside it, never used to choose."""
    from slam_movable.io import open_dataset
    from slam_movable.segmentation.evaluate import point_counts
    from slam_movable.segmentation.filter import WEIGHTS_DIR, MovableFilter
    from slam_movable.segmentation.masks import ground_truth, scored

    seg = cfg.segmentation
    if iterations is None:
        pair = (WEIGHTS_DIR / str(seg.geometry_fv_weights), WEIGHTS_DIR / str(seg.geometry_bev_weights))
    else:
        fold = work / f"fold-{hold}"
        pair = (fold / f"fv_it{iterations:06d}.pt", fold / f"bev_it{iterations:06d}.pt")
    # every scan to the pair (as real scans meet it); two 32-beam units need the front view's test off
    cfg = cfg.replace("segmentation", ring_fallback_max_outside=1.0)
    filt = MovableFilter.from_config(cfg, "learned", weights=pair)
    sets: dict[str, list] = {}
    for group, members in REAL_SETS.items():
        if group == hold:
            continue
        for folder, seq in members:
            if (root / folder).is_dir():
                ds = open_dataset(root / folder, sequence=seq, sensor=cfg.sensor)
                sets[f"{folder}/{seq}" if seq else folder] = [ds[i] for i in range(len(ds))]
    dev = ([open_dataset(root / DEV, sensor=cfg.sensor)[i] for i in range(4)] if (root / DEV).is_dir()
           else [])
    # each scan's prediction and ground truth once; only the fusion runs per setting
    cache = {name: [(f, filt.predict(f), ground_truth(f), scored(f)) for f in frames]
             for name, frames in sets.items()}
    cache_dev = [(f, filt.predict(f), ground_truth(f), scored(f)) for f in dev]
    base = filt.cfg

    def iou(items, c: float, tol: float) -> tuple[float, float, float]:
        filt.cfg = base.replace("segmentation", candidate_score=c, geometry_candidate_score=c,
                                cluster_tolerance_m=tol)
        tp, fp, fn = (int(v) for v in sum((point_counts(filt.fuse(f, pred).removed, gt, ok)
                                           for f, pred, gt, ok in items), np.zeros(3, np.int64)))
        return tp / max(tp + fp + fn, 1), tp / max(tp + fp, 1), tp / max(tp + fn, 1)

    rows = []
    for c in np.round(np.arange(0.16, 0.295, 0.01), 3):
        for tol in (0.5, 0.8):
            per = {name: iou(items, float(c), tol) for name, items in cache.items()}
            d = iou(cache_dev, float(c), tol) if cache_dev else (float("nan"),) * 3
            mean = float(np.mean([v[0] for v in per.values()]))
            rows.append({"candidate_score": float(c), "cluster_tolerance_m": tol, "mean_iou": mean,
                         "sets": {k: dict(zip(("iou", "precision", "recall"), v, strict=True))
                                  for k, v in per.items()},
                         "dev": dict(zip(("iou", "precision", "recall"), d, strict=True))})
            print(f"cand {c:.2f} tol {tol}: mean IoU over sets {mean:.3f} "
                  + " ".join(f"{k.split('/')[0]} {v[0]:.3f}" for k, v in per.items())
                  + f" | dev {d[0]:.3f} (P {d[1]:.3f} R {d[2]:.3f})", flush=True)
    best = max(rows, key=lambda r: r["mean_iou"])
    print(f"chosen on the training sets: candidate score {best['candidate_score']}, tolerance "
          f"{best['cluster_tolerance_m']} (mean IoU {best['mean_iou']:.3f}); dev there "
          f"{best['dev']['iou']:.3f}")
    return {"pair": [str(p) for p in pair], "hold": hold, "rows": rows, "best": best}


def stage_first_pair(cfg: Config, root: Path, target: float) -> dict:
    """Can the first pair (with reflectivity) serve real scans? On every real 64-beam set and dev: the
    geometry pair, the first pair on the reflectivity as read, and the first pair on each scan's
    reflectivity scaled so that its median return is ``target`` (fused IoU / precision / recall on
    labelled points; the filter as a user gets it otherwise)."""
    from dataclasses import replace as dc_replace

    from slam_movable.io import open_dataset
    from slam_movable.segmentation.filter import MovableFilter, reflectivity_median

    first = cfg.replace("segmentation", reflectivity_domain=None, geometry_fv_weights=None,
                        geometry_bev_weights=None)
    f_first = MovableFilter.from_config(first, "learned")
    f_geo = MovableFilter.from_config(cfg, "learned")

    def scaled(f):
        pts = f.points.copy()
        med = reflectivity_median(f)
        if med > 0:
            pts[:, 3] = np.clip(pts[:, 3] * (target / med), 0.0, 1.0)
        return dc_replace(f, points=pts)

    out: dict = {"target_median": target, "sets": {}}
    sets = [("semantickitti-train", "00"), ("squeezeseg-kitti-raw", None), ("kitti-object-train", None),
            ("vod-train", None), (DEV, None)]
    for folder, seq in sets:
        if not (root / folder).is_dir():
            continue
        ds = open_dataset(root / folder, sequence=seq, sensor=cfg.sensor)
        frames = [ds[i] for i in range(len(ds))]
        r = {"medians": [reflectivity_median(f) for f in frames], "geometry": _score(f_geo, [frames]),
             "first": _score(f_first, [frames]),
             "first_scaled": _score(f_first, [[scaled(f) for f in frames]])}
        out["sets"][folder] = r
        print(folder, " ".join(f"{k} {v['fused_iou']:.3f}/{v['precision']:.2f}/{v['recall']:.2f}"
                               for k, v in r.items() if k != "medians"), flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--stage", choices=("data", "fv", "bev", "eval", "fusion", "first-pair"), required=True)
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--real-root", type=Path, default=ROOT.parent / "shared" / "real")
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--per-sequence", type=int, default=10)
    ap.add_argument("--hold", default="all", choices=("all", *REAL_SETS))
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--real-share", type=float, default=0.5)
    ap.add_argument("--sim", action="store_true", help="eval: also the unseen simulator world")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--target", type=float, default=0.11, help="first-pair: the median reflectivity a scan "
                    "is scaled to (the middle of the first pair's training domain)")
    args = ap.parse_args(argv)
    cfg = geometry_config(load_config(args.config))
    args.work.mkdir(parents=True, exist_ok=True)
    if args.stage == "data":
        stage_data(cfg, args.work, args.real_root, args.stride, args.per_sequence)
    elif args.stage in ("fv", "bev"):
        if args.iterations is None:
            raise SystemExit("--iterations is needed")
        stage_train(cfg, args.work, args.stage, args.hold, args.iterations, args.real_share)
    elif args.stage == "first-pair":
        res = stage_first_pair(load_config(args.config), args.real_root, args.target)
        if args.json:
            write_json(args.json, res)
    elif args.stage == "fusion":
        res = stage_fusion(cfg, args.work, args.real_root, args.hold, args.iterations)
        if args.json:
            write_json(args.json, res)
    else:
        res = stage_eval(cfg, args.work, args.real_root, args.hold, args.iterations, args.sim)
        if args.json:
            write_json(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
