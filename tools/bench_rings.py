#!/usr/bin/env python
"""Time the ring and point-time recovery (slam_movable/io/rings.py) on real scans, and say what it found.

    .venv/bin/python tools/bench_rings.py ../shared/real/kitti00-odometry/sequences/00/velodyne/*.bin \\
        [--repeat 5] [--json out.json]

Per scan: points, the laser turns found (or why none), and the median wall time over ``--repeat`` runs
(ms; the scan is read before the clock starts). The configured sensor (configs/sensor.yaml) is used.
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
from slam_movable.io.common import read_bin_scan  # noqa: E402
from slam_movable.io.rings import ScanOrganiser  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scans", type=Path, nargs="+", help="KITTI-style .bin scans")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    organiser = ScanOrganiser(load_config(args.config).sensor, compensated=False, dataset="")
    rows = []
    for path in args.scans:
        xyz = read_bin_scan(path)[:, :3]
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
        times = []
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            got = organiser.recover(xyz)
            times.append((time.perf_counter() - t0) * 1e3)
        rows.append({"scan": str(path), "points": len(xyz), "rings": got.describe(),
                     "ms": float(np.median(times))})
        print(f"{path}: {len(xyz)} points, rings {got.describe()}, {np.median(times):.1f} ms")
    ms = [r["ms"] for r in rows]
    print(f"{len(rows)} scans: median {np.median(ms):.1f} ms, max {np.max(ms):.1f} ms")
    if args.json:
        write_json(args.json, {"scans": rows, "median_ms": float(np.median(ms))})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
