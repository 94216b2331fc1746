#!/usr/bin/env python
"""The whole localization loop with the learned filter vs KISS-ICP's odometry alone, on the same frames,
one after the other in one process (not a test; the figures are printed).

    .venv/bin/python tools/bench_pipeline.py --data bench --map-seq 01 --seq 03 \\
        --frames 100 [--reps 2] [--filter learned] [--json OUT]

1. a map is built from the first ``--map-frames`` frames of ``--map-seq`` (DGPS poses, the given
   filter) into a temporary file -- not timed;
2. per repetition: ``localize`` runs on the first ``--frames`` frames of ``--seq`` (reading, filter in
   its worker threads, features, odometry, matching, graph: the loop's wall clock from its first frame
   read to its last frame finished, fps; the whole call's fps, with the start-up -- building the
   front-end, compiling the nets, starting the children -- and their shutdown, is printed beside it:
   KISS-ICP's construction is not timed either), then KISS-ICP
   (default config) registers the same frames, already in memory (its reading is not timed: in its
   favour), fed as its own KITTI pipeline feeds it: the points without per-point times
   (``--kiss-times`` passes ours, so that it deskews);
3. printed: both fps, their ratio loop / KISS-ICP (target >= 1.0), the loop's per-stage ms per frame
   (wall clock; ``filter_cpu``: the CPU time of the filter's threads, the filter's own cost in the
   loop, where its wall clock also counts the time it waits for a core), the CPU per frame of the
   loop's process and of its children (the map-matching worker, and the filter when
   ``execution.processes.filter`` is on; both with their start-up) and ``uptime`` before each
   repetition.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from slam_movable.config import load_config  # noqa: E402
from slam_movable.io import FirstFrames, open_dataset  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402
from slam_movable.loops.localization import localize  # noqa: E402
from slam_movable.loops.mapping import build_map  # noqa: E402
from slam_movable.mapping.prior_map import PriorMap  # noqa: E402
from slam_movable.mapping.store import MapStore  # noqa: E402


def children_cpu_s() -> float:
    """CPU seconds (user + system) of this process's children that have exited (the loop's filter and
    matching processes, once the run closed them)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def kiss_fps(frames: list, period: float, with_times: bool = False) -> tuple[float, float]:
    """KISS-ICP (default config) over frames in memory: (fps, CPU ms per frame). Without ``with_times``
    it gets no per-point times, as its KITTI pipeline feeds it (and so does not deskew)."""
    from kiss_icp.config import load_config as kiss_load_config
    from kiss_icp.kiss_icp import KissICP

    kiss = KissICP(kiss_load_config(None))
    data = [(f.xyz.astype(np.float64), f.times.astype(np.float64) / period
             if with_times and f.times is not None else np.zeros(0)) for f in frames]
    c0, t0 = time.process_time(), time.perf_counter()
    for xyz, ts in data:
        kiss.register_frame(xyz, ts)
    wall = time.perf_counter() - t0
    return len(data) / wall, 1e3 * (time.process_time() - c0) / len(data)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--map-seq", default="01")
    ap.add_argument("--seq", default="03")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--map-frames", type=int, default=None, help="map frames (default: --frames)")
    ap.add_argument("--filter", default="learned", choices=["learned", "oracle", "none"])
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--config", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--kiss-times", action="store_true",
                    help="give KISS-ICP our per-point times (it then deskews; its KITTI pipeline does not)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    cfg = load_config(args.config)

    tmp = Path(tempfile.mkdtemp(prefix="bench_pipeline_"))
    map_path = tmp / "map.db"
    map_ds = FirstFrames(open_dataset(args.data, sequence=args.map_seq), args.map_frames or args.frames)
    with MapStore(map_path, create=True) as store:
        build_map(map_ds, store, cfg, args.filter, f"seq{args.map_seq}", show_progress=False)
    with MapStore(map_path) as store:
        prior = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    ds = FirstFrames(open_dataset(args.data, sequence=args.seq), args.frames)
    frames = [ds[i] for i in range(len(ds))]

    reps = []
    for rep in range(args.reps):
        up = os.popen("uptime").read().strip()
        c0, k0 = time.process_time(), children_cpu_s()
        res = localize(ds, prior, cfg, args.filter, show_progress=False)
        loop_cpu = 1e3 * (time.process_time() - c0) / len(res.records)
        child_cpu = 1e3 * (children_cpu_s() - k0) / len(res.records)  # the filter / matching children
        loop_fps = len(res.records) / res.loop_seconds  # the loop, as KISS-ICP's (no construction)
        run_fps = len(res.records) / res.seconds  # and the start-up (nets, children) and shutdown
        startup_s = res.seconds - res.loop_seconds
        k_fps, k_cpu = kiss_fps(frames, cfg.sensor.period_s, args.kiss_times)
        n = max(len(res.records), 1)
        stage = {k: v / n for k, v in res.stage_ms.items()}
        r = {"uptime": up, "loop_fps": loop_fps, "run_fps": run_fps,
             "startup_and_shutdown_s": startup_s, "loop_cpu_ms_per_frame": loop_cpu,
             "children_cpu_ms_per_frame": child_cpu, "kiss_fps": k_fps,
             "kiss_cpu_ms_per_frame": k_cpu, "ratio_loop_over_kiss": loop_fps / k_fps,
             "stage_ms_per_frame": stage}
        reps.append(r)
        print(f"rep {rep + 1}: {up}")
        print(f"  loop ({args.filter} filter) {loop_fps:6.2f} fps ({loop_cpu:.0f} + {child_cpu:.0f} ms "
              "CPU/frame in the loop's process + its children) | KISS-ICP "
              f"{k_fps:6.2f} fps ({k_cpu:.0f} ms CPU/frame) | ratio {loop_fps / k_fps:.2f}")
        print(f"  whole call {run_fps:6.2f} fps (start-up and shutdown {startup_s:.2f} s)")
        print("  stages ms/frame: " + ", ".join(f"{k} {v:.1f}" for k, v in stage.items()))
    ratios = [r["ratio_loop_over_kiss"] for r in reps]
    out = {"data": str(args.data), "map_seq": args.map_seq, "seq": args.seq, "frames": len(frames),
           "filter": args.filter, "kiss_per_point_times": args.kiss_times, "reps": reps,
           "ratio_range": [min(ratios), max(ratios)],
           "backend": cfg.segmentation.inference_backend, "int8_views": list(cfg.segmentation.inference_int8)}
    print(f"ratio loop / KISS-ICP: {min(ratios):.2f} - {max(ratios):.2f} (target >= 1.0)")
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
