#!/usr/bin/env python
"""Time the dataset readers: opening a dataset and reading frames (random access), any supported path.

    .venv/bin/python tools/bench_io.py runs/sim --sequence 01 --frames 50 --json out.json

Prints open time (ms), mean / median / max frame read time (ms), points per frame and the read rate
in frames and million points per second. The machine may be shared: say so when quoting figures.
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

from slam_movable.errors import SlamMovableError  # noqa: E402
from slam_movable.io import open_dataset  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", type=Path)
    ap.add_argument("--sequence", default=None)
    ap.add_argument("--kind", default=None)
    ap.add_argument("--topic", default=None)
    ap.add_argument("--frames", type=int, default=50, help="frames to read (evenly spaced)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args(argv)
    try:
        t0 = time.perf_counter()
        ds = open_dataset(args.path, kind=args.kind, sequence=args.sequence, topic=args.topic)
        open_ms = 1e3 * (time.perf_counter() - t0)
        idx = np.unique(np.linspace(0, len(ds) - 1, min(args.frames, len(ds))).astype(int))
        times, points = [], []
        for i in tqdm(idx, unit=" frames", desc="reading"):
            t = time.perf_counter()
            frame = ds[int(i)]
            times.append(time.perf_counter() - t)
            points.append(len(frame))
    except SlamMovableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ms = 1e3 * np.asarray(times)
    result = {
        "path": str(args.path), "kind": ds.kind, "frames_in_dataset": len(ds), "frames_read": len(idx),
        "open_ms": round(open_ms, 2), "read_ms_mean": round(float(ms.mean()), 3),
        "read_ms_median": round(float(np.median(ms)), 3), "read_ms_max": round(float(ms.max()), 3),
        "points_mean": round(float(np.mean(points)), 1),
        "frames_per_s": round(float(len(ms) / (ms.sum() / 1e3)), 1),
        "mpoints_per_s": round(float(np.sum(points) / (ms.sum() / 1e3) / 1e6), 2),
    }
    for k, v in result.items():
        print(f"{k:>18}: {v}")
    if args.json is not None:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
