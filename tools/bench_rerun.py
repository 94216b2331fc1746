#!/usr/bin/env python
"""What a Rerun recording costs the localization loop: the same run with and without ``--rerun``.

    .venv/bin/python tools/bench_rerun.py --data bench --map-sequence 01 --sequence 02 \\
        --frames 60 --filter learned --repeats 3 --work /tmp/bench_rerun

Builds (once, cached in ``--work``) the GT-Map of ``--map-sequence`` from its first ``--map-frames``
frames, then localizes the first ``--frames`` frames of ``--sequence`` alternately without a recorder
and with one writing ``--work/run.rrd``, ``--repeats`` times each. Prints the loop's fps of each run,
the median of each, the cost (1 - fps_on / fps_off, target <= 10 %), the process CPU time per frame
(all threads), the share of the wall time the loop spent in the recorder's hooks (the direct
cost, least sensitive to a shared machine), the recording's size, and checks
that both give the same trajectory. Frames are read inside the loop as in ``slam-movable localize``;
on a shared machine give the load (``uptime``) with the figures, and compare within one run only.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from slam_movable.config import load_config  # noqa: E402
from slam_movable.errors import SlamMovableError  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--map-sequence", default="01")
    ap.add_argument("--sequence", default="02")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--map-frames", type=int, default=None)
    ap.add_argument("--filter", default="learned", choices=["learned", "oracle", "none"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_rerun"))
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        return run(args)
    except SlamMovableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def run(args) -> int:
    from slam_movable.eval.batch import build_map_file, map_file
    from slam_movable.io import FirstFrames, open_dataset
    from slam_movable.loops.localization import localize
    from slam_movable.mapping.prior_map import PriorMap
    from slam_movable.mapping.store import MapStore
    from slam_movable.viz.recorder import recording

    cfg = load_config(args.config)
    path = map_file(args.work, args.map_sequence, args.filter, args.map_frames)
    build_map_file(args.data, args.map_sequence, args.filter, path, cfg, args.map_frames)
    with MapStore(path) as store:
        prior = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    rrd = args.work / "run.rrd"
    fps: dict[str, list[float]] = {"off": [], "on": []}
    cpu_ms: dict[str, list[float]] = {"off": [], "on": []}  # process CPU (all threads) per frame
    hook_pct: list[float] = []  # share of the loop's wall time spent in the recorder's hooks
    traj: dict[str, np.ndarray] = {}
    for r in range(args.repeats):
        for mode in ("off", "on") if r % 2 == 0 else ("on", "off"):
            ds = FirstFrames(open_dataset(args.data, sequence=args.sequence), args.frames)
            t0, c0 = time.perf_counter(), _cpu()
            with recording(rrd if mode == "on" else None, False, cfg, "bench") as rec:
                res = localize(ds, prior, cfg, args.filter, show_progress=False, recorder=rec)
            wall = time.perf_counter() - t0  # the recorder's flush and close included
            n = len(res.records)
            fps[mode].append(n / wall)
            cpu_ms[mode].append(1e3 * (_cpu() - c0) / n)
            if mode == "on":
                hook_pct.append(100.0 * rec.hook_s / wall)
            traj[mode] = res.online.positions
            print(f"repeat {r} recorder {mode:3s}: {fps[mode][-1]:.2f} fps ({wall:.1f} s for {n} frames), "
                  f"CPU {cpu_ms[mode][-1]:.0f} ms/frame"
                  + (f", recorder hooks {hook_pct[-1]:.1f} % of it" if mode == "on" else "")
                  + f"; load {os.getloadavg()[0]:.1f}", flush=True)
    off, on = float(np.median(fps["off"])), float(np.median(fps["on"]))
    c_off, c_on = float(np.median(cpu_ms["off"])), float(np.median(cpu_ms["on"]))
    out = {"frames": args.frames, "filter": args.filter, "sequence": args.sequence,
           "fps_off": fps["off"], "fps_on": fps["on"], "median_off": off, "median_on": on,
           "cost_pct": 100.0 * (1.0 - on / off), "cpu_ms_per_frame_off": cpu_ms["off"],
           "cpu_ms_per_frame_on": cpu_ms["on"], "cpu_cost_pct": 100.0 * (c_on / c_off - 1.0),
           "hook_pct": hook_pct, "rrd_mb": os.path.getsize(rrd) / 2 ** 20,
           "same_trajectory": bool(np.array_equal(traj["off"], traj["on"])),
           "load_avg": os.getloadavg()}
    print(f"median fps without recorder {off:.2f}, with {on:.2f}: cost {out['cost_pct']:.1f} % "
          f"(target <= 10 %); CPU per frame {c_off:.0f} -> {c_on:.0f} ms ({out['cpu_cost_pct']:+.1f} %); "
          f"recorder hooks {min(hook_pct):.1f}-{max(hook_pct):.1f} % of the wall time; "
          f"recording {out['rrd_mb']:.1f} MB; same trajectory: {out['same_trajectory']}; "
          f"load average {out['load_avg'][0]:.2f}")
    if args.json is not None:
        write_json(args.json, out)
    return 0


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


if __name__ == "__main__":
    sys.exit(main())
