#!/usr/bin/env python
"""Process CPU time per frame of the whole front-end, stage by stage: deskew -> range image -> layout
test -> ground -> segmentation -> features -> registration, on the frames of a dataset.

    .venv/bin/python tools/bench_frontend.py --data bench --sequence 04 --frames 40 \\
        [--start 0] [--save out.npz] [--json out.json] [--profile out.prof]

Frames are read before the clock starts; the first frame is left out of the means (warm-up). CPU time
(``time.process_time``) is far steadier than wall time on a shared machine, but it still rises with the
load (caches, memory bandwidth): compare two checkouts one after the other on the same frames.
``--save`` writes every frame's features and the poses (``np.savez``), so that two checkouts can be
compared for bit-identical output.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from slam_movable.config import load_config  # noqa: E402
from slam_movable.features.extractor import FeatureExtractor  # noqa: E402
from slam_movable.io import open_dataset  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402
from slam_movable.odometry.odometry import Odometry  # noqa: E402

STAGES = ("deskew", "range_image", "layout", "ground", "segments", "features_from", "register")
FEATURES = ("range_image", "layout", "ground", "segments", "features_from")


def run(frames: list, cfg) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per-stage CPU ms of every frame, and the features and poses (for ``--save``)."""
    ex, od = FeatureExtractor(cfg), Odometry(cfg)
    ms: dict[str, list[float]] = {k: [] for k in STAGES}
    saved: dict[str, np.ndarray] = {}
    poses = []
    for i, frame in enumerate(frames):
        c = [time.process_time()]
        f = od.deskew(frame)
        c.append(time.process_time())
        img = ex.range_image(f)
        c.append(time.process_time())
        layout = ex.layout(f, img)
        c.append(time.process_time())
        if not layout.organised:
            raise SystemExit(f"frame {i}: not organised ({layout.reason}); this tool times the features path")
        ground = ex.ground(img)
        c.append(time.process_time())
        _, kept = ex.segments(img, ground)
        c.append(time.process_time())
        feats = ex.features_from(img, ground, kept, f.stamp)
        feats.cloud = f.xyz
        c.append(time.process_time())
        od.register(feats)
        c.append(time.process_time())
        for k, t0, t1 in zip(STAGES, c[:-1], c[1:], strict=True):
            ms[k].append(1e3 * (t1 - t0))
        for name in ("edges", "surfaces", "ground", "sharp", "flat"):
            saved[f"{name}_{i}"] = getattr(feats, name)
        poses.append(od.pose.copy())
    saved["poses"] = np.stack(poses)
    return {k: np.asarray(v) for k, v in ms.items()}, saved


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--sequence", default="00")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--save", type=Path, default=None, help="features and poses of every frame (.npz)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--profile", type=Path, default=None, help="cProfile stats (process time) here")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    ds = open_dataset(args.data, sequence=args.sequence)
    frames = [ds[i] for i in range(args.start, min(args.start + args.frames, len(ds)))]
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile(timer=time.process_time)
        prof.enable()
    ms, saved = run(frames, cfg)
    if prof is not None:
        prof.disable()
        prof.dump_stats(args.profile)
    ms["features"] = sum(ms[k] for k in FEATURES)
    ms["odometry"] = ms["deskew"] + ms["register"]
    warm = slice(1, None)
    out = {"frames": len(frames), "sequence": args.sequence, "start": args.start,
           "points_per_frame": float(np.mean([len(f) for f in frames])),
           "cpu_ms_per_frame": {k: {"mean": float(v[warm].mean()), "median": float(np.median(v[warm]))}
                                for k, v in ms.items()}}
    print(f"{len(frames)} frames of {args.sequence} from {args.start}, {out['points_per_frame']:.0f} points; "
          "CPU ms per frame (frames after the first)")
    for k, v in out["cpu_ms_per_frame"].items():
        print(f"  {k:<14} mean {v['mean']:7.2f}  median {v['median']:7.2f}")
    if args.save:
        np.savez(args.save, **saved)
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
