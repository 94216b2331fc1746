"""Benchmarks of the movable filter (figures printed, ``--json PATH`` writes them). Not a test.

    .venv/bin/python tools/bench_segmentation.py latency [--data DIR --sequence NN] [--weights DIR]
                                                 [--no-reflectivity]
    .venv/bin/python tools/bench_segmentation.py grid --data DIR --sequence NN
    .venv/bin/python tools/bench_segmentation.py fusion --val-of runs/segtrain/cache --weights DIR
    .venv/bin/python tools/bench_segmentation.py real [--weights DIR | --fv F --bev B] [--real DIR]
    .venv/bin/python tools/bench_segmentation.py objects [--weights DIR | --fv F --bev B] [--real DIR]
    .venv/bin/python tools/bench_segmentation.py classes [--weights DIR | --fv F --bev B] [--seed S]
    .venv/bin/python tools/bench_segmentation.py domain [--seed 777 --sequence 02 --frames 10]
                                                 [--scales ...] [--train-frames 4]

``latency``: per-stage milliseconds of the learned filter (projection, FV net, BEV net, fusion) on
real scans (``--data``) or cast toy scenes; the two views run concurrently as in the config
(``parallel_views``), or one after the other with ``--serial`` on ``--threads`` torch threads.
Then, unless ``--serial``, the same frames *streamed* as the localization loop runs the filter
(``loops.prefetch.FilteredFrames``: the views of frame k+1 beside the fusion of frame k, in two threads):
``streamed_ms_per_frame`` is the time between two filtered frames, the rate the filter sustains.
``--no-reflectivity``: the same scans with reflectivity 0, which the filter sends to its geometry-only
pair (``pair`` in the figures says which pair ran).
With no shipped/given weights it times freshly initialised nets of the configured size (the cost of a
forward pass does not depend on the weights; the fusion time then does, so say which).
``grid``: the full-mode BEV extent / cell-size sweep behind ``configs/segmentation.yaml``: for each
(range R, cell) the share of ground-truth movable points inside the grid, the best 3D IoU a perfect
BEV net could reach at that cell size (every point of a cell holding a movable point is called
movable), and the BEV net's forward time.
``fusion``: the fusion choices of ``configs/segmentation.yaml`` (candidate score, cluster
tolerance, BEV inference extent ``--bev-ranges``) swept on the *validation* frames of a training
cache (``--val-of``; re-cast from the simulator), never on the benchmark world: 3D IoU, precision
and recall for each setting.
``real``: the simulator-to-real figures (``segmentation/gap.py``): per view and fused, on the real
KITTI object frames (``--real``, default ``../shared/real/kitti-object-dev`` beside the checkout;
skipped with a note when absent), on ``--frames`` scans of sequence 03 (day 2) of the unseen world
``--seed`` (default 555) as cast, and the same with reflectivity 0.
``objects``: where the filter goes wrong on the real frames: per frame the removed, true-positive,
false-positive and missed points, then per ground-truth object (Euclidean clusters of its movable
points at 0.5 m) and per false-positive cluster of >= ``--min-cluster`` points: position, extent,
range, mean p_FV / p_BEV / fused score (NaN: the view does not see it, e.g. beyond the BEV's extent)
and mean reflectivity.
``classes``: each view's mean p(movable) per class, people, vehicles and static points, within
``--max-range`` metres, on frames of the simulator world ``--seed`` (default 109, no weights trained
on it) cast with street realism (``sim.street``: walking people, clutter), ``--frames`` of them spread
over sequences 02, 04 and 06: which view knows pedestrians, and which cars.
``domain``: the first pair's reflectivity domain (``reflectivity_domain`` in
``configs/segmentation.yaml``). The per-scan median reflectivity (returns > 0) of the first pair's
training scans (``--train-frames`` spread over each sequence of each ``train_seeds`` world); then,
on ``--frames`` scans of sequence ``--sequence`` of the unseen world ``--seed`` (default 777: no
weights were trained on it, and it is neither the benchmark's nor the real-gap evaluation's), the
first pair's fused IoU with every reflectivity scaled by each of ``--scales`` (clipped to 1), against
the geometry-only pair's (which reads no reflectivity). The scales where the first pair stays at or
above the geometry pair, interpolated between the grid points, times the training scans' lowest and
highest median, give the domain: the shipped filter sends a scan outside it to the geometry pair.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from slam_movable.config import load_config
from slam_movable.jsonio import write_json
from slam_movable.loops.frontend import int8_calibration
from slam_movable.segmentation.masks import ground_truth
from slam_movable.segmentation.nets import BevNet, build_net, fold_batchnorm, parameter_count
from slam_movable.segmentation.projection import BevGrid, FrontViewGrid

#: The tests' folder: the toy scenes of the no-data latency run come from tests/scenes/toy.py.
TESTS = Path(__file__).resolve().parent.parent / "tests"


def load_frames(args, cfg) -> list:
    if args.data:
        from slam_movable.io.detect import open_dataset

        ds = open_dataset(args.data, sequence=args.sequence)
        idx = np.linspace(0, len(ds) - 1, min(args.frames, len(ds))).astype(int)
        return [ds[int(i)] for i in idx]
    if args.seed is not None:
        from slam_movable.sim.training_frames import plan_sim_frames, sim_frames

        items = plan_sim_frames(cfg, [args.seed], 1, sequences=[args.sequence] if args.sequence else None)
        picks = np.linspace(0, len(items) - 1, min(args.frames, len(items))).astype(int)
        return list(sim_frames(cfg, [items[i] for i in picks]))
    sys.path.insert(0, str(TESTS))
    from scenes.toy import toy_parking_frame

    e = cfg.sensor.elevations_deg
    return [toy_parking_frame(e, cfg.sensor.columns, cfg.sensor.mount_height_m, seed=s, index=s)
            for s in range(args.frames)]


def time_net(net: torch.nn.Module, shape: tuple[int, ...], reps: int = 10) -> float:
    net = fold_batchnorm(net.eval()).to(memory_format=torch.channels_last)
    x = torch.rand(*shape).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        for _ in range(3):
            net(x, all_scales=False)
        t = time.perf_counter()
        for _ in range(reps):
            net(x, all_scales=False)
    return (time.perf_counter() - t) / reps * 1e3


def bench_latency(args, cfg) -> dict:
    from slam_movable.segmentation.filter import WEIGHTS_DIR, MovableFilter
    from slam_movable.segmentation.nets import DualViewPredictor

    wdir = Path(args.weights) if args.weights else WEIGHTS_DIR
    untrained = not (wdir / cfg.segmentation.fv_weights).is_file()
    if untrained:
        tmp = Path(tempfile.mkdtemp())
        from slam_movable.segmentation.nets import save_checkpoint

        for view, grid in (("fv", FrontViewGrid.from_config(cfg)), ("bev", BevGrid.from_config(cfg))):
            save_checkpoint(tmp / getattr(cfg.segmentation, f"{view}_weights"), view, build_net(view, cfg),
                            grid, {"untrained": True})
        wdir = tmp
    cfg = cfg.replace("segmentation", parallel_views=not args.serial)
    calibration = int8_calibration(cfg)  # the loop's int8 calibration (used only with inference_int8)
    if args.fv or args.bev:  # a pair by hand: the shipped file for the view not given
        seg = cfg.segmentation
        pair = (Path(args.fv or wdir / seg.fv_weights), Path(args.bev or wdir / seg.bev_weights))
        filt = MovableFilter.from_config(cfg, "learned", weights=pair, calibration=calibration)
    else:
        filt = MovableFilter.from_config(cfg, "learned", wdir, calibration=calibration)
    if args.serial:  # parallel mode runs each view on one torch thread
        torch.set_num_threads(args.threads)
    frames = load_frames(args, cfg)
    if args.no_reflectivity:
        from slam_movable.segmentation.gap import zero_reflectivity

        frames = list(zero_reflectivity(frames))
    stages: dict[str, list[float]] = {}
    geometry = filt(frames[0]).geometry  # warm-up (and the geometry pair's load, when it runs)
    pred: DualViewPredictor = filt.geometry_predictor() if geometry else filt.predictor
    cpu = []
    for f in frames:
        c0 = time.process_time()
        res = filt(f)
        cpu.append((time.process_time() - c0) * 1e3)
        for k, v in res.timings_ms.items():
            stages.setdefault(k, []).append(v)
    out = {"weights": "untrained (random init)" if untrained else str(wdir),
           "pair": "geometry only (no reflectivity)" if geometry else "first",
           "views": "serial" if args.serial else "parallel (one torch thread per view)",
           "threads": args.threads if args.serial else 2,
           "frames": len(frames), "points_mean": float(np.mean([len(f) for f in frames])),
           "fv_params": parameter_count(pred.fv_net), "bev_params": parameter_count(pred.bev_net),
           "fv_shape": [pred.fv_grid.height, pred.fv_grid.width],
           "bev_shape": [pred.bev_grid.height, pred.bev_grid.width]}
    out.update({f"ms_{k}": float(np.mean(v)) for k, v in stages.items()})
    out["ms_total_p90"] = float(np.percentile(stages["total"], 90))
    # CPU time of the process per frame (all threads): on a shared machine the wall time above is
    # inflated by other jobs; cpu_ms / threads is what the filter costs on idle cores (if it scales).
    out["cpu_ms_per_frame"] = float(np.mean(cpu))
    if not args.serial:
        out.update(bench_streamed(filt, frames))
    return out


def bench_streamed(filt, frames: list) -> dict:
    """The filter as the localization loop runs it (``loops.prefetch.FilteredFrames`` with prefetch): the
    views of frame k+1 in one thread beside the fusion of frame k in another, nothing else running.
    Wall ms between consecutive filtered frames (so the first frame, whose views start alone, is left
    out), and the process CPU of the whole run per frame."""
    from slam_movable.loops.frontend import StageClock
    from slam_movable.loops.prefetch import FilteredFrames

    stamps = []
    c0 = time.process_time()
    for _ in FilteredFrames(frames, filt, StageClock(), False, "filter", prefetch=2):
        stamps.append(time.perf_counter())
    cpu = (time.process_time() - c0) * 1e3
    gaps = np.diff(stamps)
    return {"streamed_ms_per_frame": float(gaps.mean() * 1e3),
            "streamed_ms_p90": float(np.percentile(gaps, 90) * 1e3),
            "streamed_cpu_ms_per_frame": cpu / len(frames)}


def bench_grid(args, cfg) -> dict:
    frames = load_frames(args, cfg)
    gts = [ground_truth(f) for f in frames]
    rows = []
    for R in args.ranges:
        for cell in args.cells:
            grid = BevGrid(-R, R, -R, R, cell, cfg.sensor.mount_height_m, cfg.segmentation.bev_z_scale_m)
            inside = tp = fp = mov = 0
            for f, gt in zip(frames, gts, strict=True):
                idx = grid.cells(f.xyz)
                ok = idx >= 0
                mov += int(gt.sum())
                inside += int((gt & ok).sum())
                cell_mov = np.zeros(grid.height * grid.width, bool)
                cell_mov[idx[ok & gt]] = True
                pred = np.zeros(len(f), bool)
                pred[ok] = cell_mov[idx[ok]]
                tp += int((pred & gt).sum())
                fp += int((pred & ~gt).sum())
            net_ms = time_net(BevNet(tuple(cfg.segmentation.bev_channels)), (1, 6, grid.height, grid.width),
                              reps=5)
            rows.append({"range_m": R, "cell_m": cell, "shape": [grid.height, grid.width],
                         "movable_inside": inside / max(mov, 1),
                         "best_iou_inside": tp / max(tp + fp + (inside - tp), 1),
                         "best_iou_all": tp / max(tp + fp + (mov - tp), 1), "bev_net_ms": net_ms})
            r = rows[-1]
            print(f"R {R:5.1f} m cell {cell:.2f} m {r['shape']}: movable inside {r['movable_inside']:.3f} "
                  f"best IoU inside {r['best_iou_inside']:.3f} best IoU all {r['best_iou_all']:.3f} "
                  f"BEV net {net_ms:.1f} ms", flush=True)
    return {"frames": len(frames), "threads": args.threads, "rows": rows}


def bench_fusion(args, cfg) -> dict:
    from slam_movable.segmentation.filter import WEIGHTS_DIR, fuse_scores, select_movable
    from slam_movable.segmentation.nets import DualViewPredictor
    from slam_movable.sim.training_frames import sim_frames

    index = json.loads((Path(args.val_of) / "index.json").read_text())
    val = [(f["seed"], f["sequence"], f["index"]) for f in index["frames"] if f["split"] == "val"]
    val = [val[i] for i in np.linspace(0, len(val) - 1, min(args.frames, len(val))).astype(int)]
    wdir = Path(args.weights) if args.weights else WEIGHTS_DIR
    seg = cfg.segmentation
    fv_file = args.fv or wdir / seg.fv_weights
    bev_file = args.bev or wdir / seg.bev_weights
    ranges = args.bev_ranges or [seg.bev_inference_range_m]
    preds = {r: DualViewPredictor.load(cfg.replace("segmentation", bev_inference_range_m=r), fv_file,
                                       bev_file) for r in ranges}
    fus = cfg.paper.fusion
    caches: dict[float, list] = {r: [] for r in ranges}
    for f in sim_frames(cfg, val):
        gt = ground_truth(f)
        for r, pred in preds.items():
            p = pred.predict(f)
            caches[r].append((f.xyz.copy(), gt, p.p_fv, p.p_bev))
    rows = []
    # "paper": the paper's rule read literally -- candidates are the points either view calls movable
    # (p >= 0.5), and the cluster's mean fused score against 0.13 decides; a number: our per-point
    # candidate score (with it >= 0.13 the cluster test only enforces the 50-point minimum).
    cands = (["paper"] if args.paper_rule else []) + list(args.candidates)
    for (bev_range, cache), cp, tol in ((rc, cp, tol) for rc in caches.items() for cp in cands
                                        for tol in args.tolerances):
        c = np.zeros(3, np.int64)
        for xyz, gt, pf, pb in cache:
            score = fuse_scores(pf, pb, fus.fv_weight, fus.bev_weight)
            if cp == "paper":
                with np.errstate(invalid="ignore"):
                    cand = (pf >= 0.5) | (pb >= 0.5)
            else:
                cand = score >= cp
            rem = select_movable(xyz, score, cand, tolerance=tol, min_points=fus.cluster_min_points,
                                 threshold=fus.cluster_threshold, radius=fus.removal_radius_m)
            c += [(rem & gt).sum(), (rem & ~gt).sum(), (~rem & gt).sum()]
        tp, fp, fn = (int(v) for v in c)
        rows.append({"bev_range_m": bev_range, "candidate_score": cp, "cluster_tolerance_m": tol,
                     "iou": tp / max(tp + fp + fn, 1), "precision": tp / max(tp + fp, 1),
                     "recall": tp / max(tp + fn, 1)})
        r = rows[-1]
        print(f"BEV R {bev_range:4.1f} cand {cp} tol {tol:.2f}: IoU {r['iou']:.4f} "
              f"P {r['precision']:.4f} R {r['recall']:.4f}", flush=True)
    return {"frames": len(val), "split": "validation of the training worlds", "fv": str(fv_file),
            "bev": str(bev_file), "rows": rows}


def _real_folder(args) -> Path | None:
    """The real KITTI object folder (``--real``, default ``../shared/real/kitti-object-dev``), or None
    with a note when it is absent."""
    from slam_movable.segmentation.gap import default_real

    real = args.real or default_real()
    if real is None or not Path(real).is_dir():
        where = real or "../shared/real/kitti-object-dev"
        print(f"real KITTI frames not found ({where}): real figures skipped")
        return None
    return Path(real)


def _weight_files(args, cfg) -> tuple[Path | None, Path | None]:
    """(fv, bev) weight files from ``--fv`` / ``--bev`` / ``--weights``; (None, None): the shipped ones."""
    if args.fv is None and args.bev is None and not args.weights:
        return None, None
    from slam_movable.segmentation.filter import WEIGHTS_DIR

    wdir = Path(args.weights) if args.weights else WEIGHTS_DIR
    return (args.fv or wdir / cfg.segmentation.fv_weights), (args.bev or wdir / cfg.segmentation.bev_weights)


def bench_real(args, cfg) -> dict:
    from slam_movable.segmentation.gap import EVAL_SEED, EVAL_SEQUENCE, evaluate_pair, print_table
    from slam_movable.sim.training_frames import spread_frames

    real = _real_folder(args)
    fv, bev = _weight_files(args, cfg)
    seed = EVAL_SEED if args.seed is None else args.seed
    sim = spread_frames(cfg, seed, EVAL_SEQUENCE, args.frames)
    res = evaluate_pair(cfg, fv, bev, real, sim,
                        {"seed": seed, "sequence": EVAL_SEQUENCE})
    res["utc"] = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    print_table(res)
    return res


def bench_objects(args, cfg) -> dict:
    from slam_movable.io import open_dataset
    from slam_movable.segmentation.filter import MovableFilter, euclidean_clusters

    real = _real_folder(args)
    if real is None:
        return {"frames": []}
    fv, bev = _weight_files(args, cfg)
    filt = MovableFilter.from_config(cfg, "learned", weights=(fv, bev) if fv is not None else None)
    ds = open_dataset(real)

    def group(frame, res, idx: np.ndarray) -> dict:
        xyz = frame.xyz[idx].astype(np.float64)
        with np.errstate(invalid="ignore"):
            return {"points": len(idx), "centre_m": np.round(xyz.mean(0), 2).tolist(),
                    "extent_m": np.round(xyz.max(0) - xyz.min(0), 2).tolist(),
                    "z_min_m": round(float(xyz[:, 2].min()), 2),
                    "range_m": round(float(np.hypot(xyz[:, 0], xyz[:, 1]).mean()), 1),
                    "p_fv": float(np.nanmean(res.p_fv[idx])) if np.isfinite(res.p_fv[idx]).any() else None,
                    "p_bev": float(np.nanmean(res.p_bev[idx])) if np.isfinite(res.p_bev[idx]).any() else None,
                    "score": float(np.mean(res.score[idx])), "removed": float(res.removed[idx].mean()),
                    "reflectivity": float(frame.points[idx, 3].mean())}

    def clusters(frame, mask: np.ndarray, min_points: int) -> list[np.ndarray]:
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            return []
        lab = euclidean_clusters(frame.xyz[idx], 0.5)
        return [idx[lab == c] for c in np.unique(lab) if (lab == c).sum() >= min_points]

    frames = []
    for i in range(len(ds)):
        frame = ds[i]
        res = filt(frame)
        gt = np.asarray(frame.movable_mask(), dtype=bool)
        scored = ~frame.ignore if frame.ignore is not None else np.ones(len(frame), dtype=bool)
        rem = res.removed & scored
        tp, fp, fn = int((rem & gt).sum()), int((rem & ~gt).sum()), int((~rem & gt & scored).sum())
        static = ~gt & scored
        row = {"frame": frame.source or str(i), "points": len(frame), "movable": int((gt & scored).sum()),
               "removed": int(rem.sum()), "tp": tp, "fp": fp, "fn": fn, "iou": tp / max(tp + fp + fn, 1),
               "fv_static_fp": float(np.mean(res.p_fv[static] >= 0.5)),
               "objects": [group(frame, res, m) for m in clusters(frame, gt & scored, 20)],
               "false_positives": [group(frame, res, m)
                                   for m in clusters(frame, rem & ~gt, args.min_cluster)]}
        frames.append(row)
        print(f"{row['frame']}: {row['movable']} movable, {row['removed']} removed: TP {tp} FP {fp} FN {fn} "
              f"IoU {row['iou']:.2f}; FV calls {row['fv_static_fp']:.0%} of the static points movable")
        for kind, items in (("object", row["objects"]), ("false positive", row["false_positives"])):
            for g in items:
                p = " ".join(f"{k} {g[k]:.2f}" if g[k] is not None else f"{k} -"
                             for k in ("p_fv", "p_bev", "score"))
                print(f"  {kind:14s} {g['points']:5d} pts at {g['centre_m']} ({g['range_m']} m), extent "
                      f"{g['extent_m']}, z_min {g['z_min_m']}: {p}, removed {g['removed']:.0%}")
    return {"real": str(real), "fv": str(fv) if fv else "shipped", "bev": str(bev) if bev else "shipped",
            "frames": frames}


def bench_classes(args, cfg) -> dict:
    from slam_movable import labels as sk
    from slam_movable.segmentation.filter import MovableFilter
    from slam_movable.sim.training_frames import sim_frames

    seed = args.seed if args.seed is not None else 109
    street = cfg.replace("sim", street=cfg.sim.street.model_copy(update={"enabled": True}))
    per_seq = max(1, args.frames // 3)
    items = [(seed, s, int(k)) for s in ("02", "04", "06") for k in np.linspace(20, 330, per_seq)]
    fv, bev = _weight_files(args, cfg)
    filt = MovableFilter.from_config(cfg, "learned", weights=(fv, bev) if fv is not None else None)
    groups = {"people": [sk.PERSON, sk.MOVING_PERSON], "vehicles": [sk.CAR, sk.MOVING_CAR, sk.TRUCK,
                                                                   sk.MOVING_TRUCK, sk.OTHER_VEHICLE]}
    sums: dict[str, list[float]] = {k: [0, 0.0, 0.0] for k in (*groups, "static")}
    for frame in sim_frames(street, items):
        res = filt(frame)
        near = np.hypot(frame.xyz[:, 0], frame.xyz[:, 1]) < args.max_range
        sem = sk.semantic(frame.labels)
        masks = {k: near & np.isin(sem, v) for k, v in groups.items()}
        masks["static"] = near & ~sk.is_movable(frame.labels)
        for k, m in masks.items():  # a view that does not see a point counts as p = 0 there
            sums[k][0] += int(m.sum())
            sums[k][1] += float(np.nan_to_num(res.p_fv[m], nan=0.0).sum())
            sums[k][2] += float(np.nan_to_num(res.p_bev[m], nan=0.0).sum())
    out = {k: {"points": int(n), "p_fv": fvs / max(n, 1), "p_bev": bevs / max(n, 1)}
           for k, (n, fvs, bevs) in sums.items()}
    for k, v in out.items():
        print(f"{k:9s} {v['points']:9d} points within {args.max_range:g} m: mean p_FV {v['p_fv']:.3f}, "
              f"p_BEV {v['p_bev']:.3f}")
    return {"seed": seed, "frames": len(items), "max_range_m": args.max_range,
            "fv": str(fv) if fv else "shipped", "bev": str(bev) if bev else "shipped", "classes": out}


def _crossing(scales: list[float], first: list[float], geometry: float) -> tuple[float, float]:
    """The lowest and highest scale at which ``first`` (the first pair's IoU per scale, ascending
    scales) is still >= ``geometry``, interpolated linearly in log scale between grid points; the grid's
    own end when the first pair holds up there (NaN, NaN when it never does)."""
    ok = [f >= geometry for f in first]
    if not any(ok):
        return float("nan"), float("nan")
    i0 = ok.index(True)
    i1 = len(ok) - 1 - ok[::-1].index(True)

    def between(a: int, b: int) -> float:  # a holds up, b does not
        t = (first[a] - geometry) / (first[a] - first[b])
        return float(np.exp(np.log(scales[a]) + t * (np.log(scales[b]) - np.log(scales[a]))))

    lo = scales[0] if i0 == 0 else between(i0, i0 - 1)
    hi = scales[-1] if i1 == len(ok) - 1 else between(i1, i1 + 1)
    return lo, hi


def bench_domain(args, cfg) -> dict:
    import dataclasses

    from slam_movable.segmentation.evaluate import evaluate_frames
    from slam_movable.segmentation.filter import WEIGHTS_DIR, MovableFilter, reflectivity_median
    from slam_movable.segmentation.gap import zero_reflectivity
    from slam_movable.sim.training_frames import plan_sim_frames, sim_frames, spread_frames

    seg = cfg.segmentation
    items = plan_sim_frames(cfg, seg.train_seeds, 1, per_sequence=args.train_frames)
    train = [reflectivity_median(f) for f in tqdm(sim_frames(cfg, items), total=len(items),
                                                  desc="training scans")]
    t_lo, t_hi = float(np.nanmin(train)), float(np.nanmax(train))
    print(f"training scans ({len(train)}, seeds {list(seg.train_seeds)}): median reflectivity "
          f"{t_lo:.4f}-{t_hi:.4f}")
    seed = 777 if args.seed is None else args.seed
    sequence = args.sequence or "02"
    frames = spread_frames(cfg, seed, sequence, args.frames)
    first = MovableFilter.from_config(cfg, "learned", weights=(WEIGHTS_DIR / seg.fv_weights,
                                                               WEIGHTS_DIR / seg.bev_weights))
    routed = MovableFilter.from_config(cfg, "learned")
    if routed.geometry_weights is None:
        raise SystemExit("domain: the shipped filter has no geometry-only pair to compare with")
    geometry = evaluate_frames(routed, zero_reflectivity(frames), progress=False)["fused_iou"]
    print(f"world {seed} sequence {sequence}, {len(frames)} scans: geometry-only pair {geometry:.3f}")
    scales = sorted(args.scales)
    rows = []
    for s in scales:
        scans = []
        for f in frames:
            p = f.points.copy()
            p[:, 3] = np.clip(p[:, 3] * s, 0.0, 1.0)
            scans.append(dataclasses.replace(f, points=p))
        r = evaluate_frames(first, scans, progress=False)
        med = float(np.median([reflectivity_median(f) for f in scans]))
        rows.append({"scale": s, "median": med} | {k: r[k] for k in ("fused_iou", "fv_iou", "bev_iou",
                                                                     "fv_static_fp")})
        print(f"scale {s:5.2f}  median {med:.3f}  first pair fused {r['fused_iou']:.3f}  "
              f"FV {r['fv_iou']:.3f}  BEV {r['bev_iou']:.3f}  FV static FP {r['fv_static_fp']:.3f}")
    s_lo, s_hi = _crossing(scales, [r["fused_iou"] for r in rows], geometry)
    domain = [round(t_lo * s_lo, 3), round(t_hi * s_hi, 3)]
    print(f"the first pair holds up at scales {s_lo:.2f}-{s_hi:.2f}: "
          f"reflectivity_domain: [{domain[0]}, {domain[1]}]")
    return {"train_seeds": list(seg.train_seeds), "train_scans": len(train), "train_median": [t_lo, t_hi],
            "seed": seed, "sequence": sequence, "frames": len(frames), "geometry_fused_iou": geometry,
            "scales": rows, "holds_up_at": [s_lo, s_hi], "reflectivity_domain": domain}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["latency", "grid", "fusion", "real", "objects", "classes",
                                         "domain"])
    ap.add_argument("--max-range", type=float, default=20.0, help="classes: points within this range (m)")
    ap.add_argument("--min-cluster", type=int, default=30, help="objects: smallest false-positive cluster")
    ap.add_argument("--real", type=Path, default=None, help="real: KITTI object folder")
    ap.add_argument("--val-of", type=Path, default=Path("runs/segtrain/cache"))
    ap.add_argument("--candidates", type=float, nargs="+", default=[0.1, 0.15, 0.2, 0.22, 0.25])
    ap.add_argument("--paper-rule", action="store_true",
                    help="fusion: also the paper's rule (candidates: either view p >= 0.5)")
    ap.add_argument("--tolerances", type=float, nargs="+", default=[0.3, 0.5, 0.8])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--sequence", default=None)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=None, help="cast frames of this (non-benchmark) sim world")
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--fv", type=Path, default=None, help="fusion: front-view weights file (else --weights)")
    ap.add_argument("--bev", type=Path, default=None, help="fusion: BEV weights file (else --weights)")
    ap.add_argument("--bev-ranges", type=float, nargs="+", default=None,
                    help="fusion: full-mode BEV inference extents R to compare (default: the config's)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--ranges", type=float, nargs="+", default=[24.0, 32.0, 40.0, 48.0])
    ap.add_argument("--cells", type=float, nargs="+", default=[0.1, 0.15, 0.2, 0.25])
    ap.add_argument("--serial", action="store_true",
                    help="latency: run the views one after the other on --threads torch threads")
    ap.add_argument("--no-reflectivity", action="store_true",
                    help="latency: the scans with reflectivity 0 (the filter's geometry-only pair)")
    ap.add_argument("--scales", type=float, nargs="+",
                    default=[0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.5],
                    help="domain: the reflectivity scales to try")
    ap.add_argument("--train-frames", type=int, default=4,
                    help="domain: scans per training sequence for the training median range")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--config", type=Path, default=None, help="a user config file over configs/ (e.g. int8)")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    args.threads = args.threads or cfg.segmentation.num_threads
    torch.set_num_threads(args.threads)
    benches = {"latency": bench_latency, "grid": bench_grid, "fusion": bench_fusion, "real": bench_real,
               "objects": bench_objects, "classes": bench_classes,
               "domain": bench_domain}
    res = benches[args.what](args, cfg)
    res["note"] = "2-core machine shared with the rest of the team while measuring"
    print(json.dumps(res, indent=1))
    if args.json:
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
