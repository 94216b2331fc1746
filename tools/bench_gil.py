#!/usr/bin/env python
"""Does a stage run beside a busy Python thread? The two probes behind docs/frontend.md "Processes"
(not a test; the figures are printed).

    .venv/bin/python tools/bench_gil.py [--data bench --sequence 03 --frames 20]

1. small_gicp: a pure-Python counting loop alone, then beside a thread running GICP (5 registrations
   of 20k points against 200k, one thread). Printed: the loop's speed beside it as a share of alone
   (about 1.0 if the registration gave the GIL back, about 0.5 or less if it holds it).
2. with ``--data``: the learned filter over ``--frames`` scans alone (ms a frame), then in a thread
   beside the same counting loop, and the loop's share of its speed.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def spin(seconds: float) -> int:
    """Count in pure Python for ``seconds`` (wall)."""
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        n += 1
    return n


def beside(work: Callable[[], None]) -> tuple[float, float, float]:
    """(work alone s, work beside the spinner s, the spinner's speed beside it / alone)."""
    t0 = time.perf_counter()
    work()
    alone = time.perf_counter() - t0
    rate_alone = spin(alone) / alone
    th = threading.Thread(target=work)
    t0 = time.perf_counter()
    th.start()
    n = spin(0.9 * alone)  # stop before the work would end alone: the spinner never runs by itself
    th.join()
    return alone, time.perf_counter() - t0, n / (0.9 * alone) / rate_alone


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path)
    ap.add_argument("--sequence", default="03")
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args(argv)

    import small_gicp

    rng = np.random.default_rng(0)
    target = rng.uniform(-50, 50, (200_000, 3))
    source = target[::10] + 0.05
    cloud, tree = small_gicp.PointCloud(target), small_gicp.KdTree(target, num_threads=1)
    small_gicp.estimate_covariances(cloud, tree, num_neighbors=10, num_threads=1)

    def register() -> None:
        for _ in range(5):
            src = small_gicp.PointCloud(source)
            small_gicp.estimate_covariances(src, num_neighbors=10, num_threads=1)
            small_gicp.align(cloud, src, tree, registration_type="GICP", num_threads=1, max_iterations=10)

    alone, _, share = beside(register)
    print(f"small_gicp GICP x5: {alone * 1e3:.0f} ms alone; a Python loop beside it runs at {share:.2f} "
          "of its speed alone")
    if args.data is None:
        return 0
    from slam_movable.config import default_config
    from slam_movable.io import open_dataset
    from slam_movable.segmentation.filter import MovableFilter

    filt = MovableFilter.from_config(default_config(), "learned")
    ds = open_dataset(args.data, sequence=args.sequence)
    frames = [ds[i] for i in range(0, 2 * args.frames, 2)]
    filt(frames[0])  # load and compile outside the timing

    def run() -> None:
        for f in frames:
            filt(f)

    alone, with_spin, share = beside(run)
    n = len(frames)
    print(f"learned filter: {alone / n * 1e3:.1f} ms a frame alone, {with_spin / n * 1e3:.1f} beside a "
          f"Python loop (which runs at {share:.2f} of its speed alone)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
