#!/usr/bin/env python
"""Time the LeGO-LOAM front-end stage by stage (range image, ground, segmentation, features).

    .venv/bin/python tools/bench_features.py --data bench_small --sequence 03 --json out.json
    .venv/bin/python tools/bench_features.py --synthetic 20          # ray-cast scans, no data needed

Prints per-stage wall milliseconds (mean / median / p90) per scan, the total in process CPU time (less
sensitive to a shared machine), points per scan and feature counts;
``--json`` writes them. Frames are read before the clock starts. The target is <= 20 ms per 120k-point
scan on 2 cores; say in any report whether the machine was shared.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the ray-cast test scenes (tests/scenes/)

from scenes.synthetic import parking_lot, render  # noqa: E402

from slam_movable.config import load_config  # noqa: E402
from slam_movable.errors import SlamMovableError  # noqa: E402
from slam_movable.features.extractor import FeatureExtractor  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402
from slam_movable.types import make_pose  # noqa: E402

STAGES = ("range_image", "ground", "segmentation", "features", "total")


def _frames(args, cfg):
    if args.synthetic:
        scene = parking_lot(seed=0)
        for i in range(args.synthetic):
            yield render(scene, cfg.sensor, make_pose(t=[-20 + 0.5 * i, 0.0, cfg.sensor.mount_height_m]),
                         velocity=np.array([0, 0, 0.01, 0.5, 0, 0]), seed=i, stamp=0.1 * i, index=i)
        return
    from slam_movable.io import open_dataset

    ds = open_dataset(args.data, sequence=args.sequence)
    n = len(ds) if args.frames is None else min(args.frames, len(ds))
    for i in range(n):
        yield ds[i]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--sequence", default="00")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--synthetic", type=int, default=0, help="time N ray-cast scans instead of --data")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.data is None and not args.synthetic:
        ap.error("give --data DIR or --synthetic N")
    try:
        cfg = load_config(args.config)
        frames = list(tqdm(_frames(args, cfg), unit=" frames", desc="reading"))
    except SlamMovableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ex = FeatureExtractor(cfg)
    times = {k: [] for k in STAGES}
    counts = {k: [] for k in ("points", "edges", "sharp", "surfaces", "flat", "ground")}
    ex(frames[0])  # warm-up (imports, caches)
    cpu = []
    for frame in tqdm(frames, unit=" frames", desc="extracting"):
        c0 = time.process_time()
        t0 = time.perf_counter()
        img = ex.range_image(frame)
        t1 = time.perf_counter()
        ground = ex.ground(img)
        t2 = time.perf_counter()
        _, kept = ex.segments(img, ground)
        t3 = time.perf_counter()
        feats = ex.features_from(img, ground, kept, frame.stamp)
        t4 = time.perf_counter()
        cpu.append(1000.0 * (time.process_time() - c0))
        for k, dt in zip(STAGES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0), strict=True):
            times[k].append(1000.0 * dt)
        counts["points"].append(len(frame))
        counts["edges"].append(len(feats.edges))
        counts["sharp"].append(len(feats.sharp))
        counts["surfaces"].append(len(feats.surfaces))
        counts["flat"].append(len(feats.flat))
        counts["ground"].append(int(feats.ground.sum()))
    out = {"frames": len(frames), "source": "synthetic" if args.synthetic else str(args.data),
           "sequence": None if args.synthetic else args.sequence,
           "ms": {k: {"mean": float(np.mean(v)), "median": float(np.median(v)),
                      "p90": float(np.percentile(v, 90))} for k, v in times.items()},
           "per_scan": {k: float(np.mean(v)) for k, v in counts.items()},
           "cpu_ms_total": {"mean": float(np.mean(cpu)), "median": float(np.median(cpu))}}
    print(f"{len(frames)} scans, {out['per_scan']['points']:.0f} points each")
    print(f"{'stage':<14} {'mean ms':>8} {'median':>8} {'p90':>8}")
    for k in STAGES:
        m = out["ms"][k]
        print(f"{k:<14} {m['mean']:>8.2f} {m['median']:>8.2f} {m['p90']:>8.2f}")
    per = out["per_scan"]
    print(f"{'total (cpu)':<14} {out['cpu_ms_total']['mean']:>8.2f} {out['cpu_ms_total']['median']:>8.2f}")
    print("features per scan: " + ", ".join(f"{k} {v:.0f}" for k, v in per.items() if k != "points"))
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
