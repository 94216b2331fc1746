#!/usr/bin/env python
"""Benchmark our LeGO-LOAM-style odometry against KISS-ICP on the very same frames, in the same run.

    .venv/bin/python tools/bench_odometry.py --data bench --sequence 03 --json out.json

For each method: KITTI-style relative translation error (% of the segment length) and rotation error
(deg/m) over the KITTI segment lengths 100..800 m that the sequence allows (shorter sequences use
eight lengths from 1/10 to 8/10 of the path), ATE (RMSE of positions after an SE(3) Umeyama
alignment, m), frames per second (wall clock, compute only, reading the files excluded), CPU ms per
frame (process time; KISS-ICP's summed over its threads), and the ratios ours / KISS-ICP.
Works on the simulator's output and on any KITTI odometry folder.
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

from slam_movable.config import load_config  # noqa: E402
from slam_movable.errors import SlamMovableError  # noqa: E402
from slam_movable.eval.odometry_metrics import ate, kitti_errors, path_distances, segment_lengths  # noqa: E402
from slam_movable.features.extractor import FeatureExtractor  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402
from slam_movable.odometry.odometry import Odometry  # noqa: E402
from slam_movable.types import Frame, invert  # noqa: E402


def thin_frame(frame: Frame, voxel: float, rng: np.random.Generator) -> Frame:
    """One point per ``voxel`` (the first in it), shuffled, without rings and per-point times."""
    ok = np.flatnonzero(np.isfinite(frame.xyz).all(axis=1))
    key = np.floor(frame.xyz[ok] / voxel).astype(np.int64)
    key -= key.min(axis=0)
    dims = key.max(axis=0) + 1
    _, first = np.unique((key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2], return_index=True)
    first = ok[first]
    keep = first[rng.permutation(len(first))]
    return Frame(frame.index, frame.stamp, frame.points[keep], gt_pose=frame.gt_pose, source=frame.source)


def metrics(est: np.ndarray, gt: np.ndarray, seconds: float, lengths: list[float]) -> dict:
    rte, rre = kitti_errors(est, gt, lengths)
    return {"rte_percent": rte, "rre_deg_per_m": rre, "ate_m": ate(est, gt),
            "fps": len(est) / seconds if seconds > 0 else float("nan"), "seconds": seconds,
            "frames": len(est)}


def open_frames(data: Path, sequence: str, cfg):
    from slam_movable.io import open_dataset

    return open_dataset(data, sequence=sequence, sensor=cfg.sensor)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="dataset root (sim output or KITTI odometry)")
    ap.add_argument("--sequence", default="00")
    ap.add_argument("--frames", type=int, default=None, help="only the first N frames")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--config", type=Path, default=None, help="user config overriding configs/")
    ap.add_argument("--no-kiss", action="store_true", help="run ours only")
    ap.add_argument("--kiss-no-deskew", action="store_true", help="KISS-ICP without its deskew")
    ap.add_argument("--no-ours", action="store_true", help="run KISS-ICP only")
    ap.add_argument("--kiss-times", action="store_true",
                    help="give KISS-ICP the per-point times recovered from the point order too (its KITTI "
                         "pipeline gives none)")
    ap.add_argument("--thin", type=float, default=None, metavar="VOXEL_M",
                    help="feed both methods the scans thinned to one point per VOXEL_M voxel, shuffled, "
                         "without rings and per-point times")
    ap.add_argument("--trajectories", type=Path, default=None, help="save est/gt poses (.npz) here")
    args = ap.parse_args(argv)

    try:
        cfg = load_config(args.config)
        ds = open_frames(args.data, args.sequence, cfg)
    except SlamMovableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    n = len(ds) if args.frames is None else min(args.frames, len(ds))

    extractor = FeatureExtractor(cfg)
    odom = Odometry(cfg)
    kiss = None
    if not args.no_kiss:
        from kiss_icp.config import load_config as kiss_load_config
        from kiss_icp.kiss_icp import KissICP

        kiss_cfg = kiss_load_config(None)
        if args.kiss_no_deskew:
            kiss_cfg.data.deskew = False
        kiss = KissICP(kiss_cfg)

    ours, theirs, gts = [], [], []
    t_ours = t_extract = t_kiss = 0.0
    cpu_ours = cpu_kiss = 0.0  # process CPU time: less sensitive than wall time to a shared machine
    period = cfg.sensor.period_s
    rng = np.random.default_rng(0)
    for i in tqdm(range(n), unit=" frames", desc=f"seq {args.sequence}"):
        frame = ds[i]
        if args.thin:
            frame = thin_frame(frame, args.thin, rng)
        if frame.gt_pose is None:
            print(f"error: {ds.path}: frame {i} has no ground-truth pose", file=sys.stderr)
            return 2
        gts.append(frame.gt_pose)
        if args.no_ours:
            ours.append(np.eye(4))
        c0 = time.process_time()
        if not args.no_ours:
            t0 = time.perf_counter()
            f = odom.deskew(frame)
            t1 = time.perf_counter()
            feats = extractor(f)
            t2 = time.perf_counter()
            odom.register(feats)
            t3 = time.perf_counter()
            cpu_ours += time.process_time() - c0
            t_ours += t3 - t0
            t_extract += t2 - t1
            ours.append(odom.pose.copy())
        if kiss is not None:
            xyz = frame.xyz.astype(np.float64)
            # KISS-ICP's own KITTI pipeline feeds no per-point times: only the simulator's own times
            # (or --kiss-times) go to it, never the ones our reader recovers from the point order
            ts = (frame.times.astype(np.float64) / period
                  if frame.times is not None and (ds.kind == "sim" or args.kiss_times) else np.zeros(0))
            c0 = time.process_time()
            t0 = time.perf_counter()
            kiss.register_frame(xyz, ts)
            t_kiss += time.perf_counter() - t0
            cpu_kiss += time.process_time() - c0
            theirs.append(kiss.last_pose.copy())

    gt = np.stack(gts)
    gt = invert(gt[0])[None] @ gt  # world = first sensor frame, as both odometries
    lengths = segment_lengths(gt)
    out = {"data": str(args.data), "sequence": args.sequence, "frames": n,
           "segment_lengths_m": [round(x, 3) for x in lengths],
           "path_length_m": float(path_distances(gt)[-1]),
           "ours": metrics(np.stack(ours), gt, t_ours, lengths)}
    out["ours"]["extraction_ms"] = 1000.0 * t_extract / max(n, 1)
    out["ours"].update(registration=odom.mode, switch_to_gicp=odom.switch, rescued_frames=odom.rescued)
    out["thin_voxel_m"] = args.thin
    out["ours"]["cpu_ms_per_frame"] = 1000.0 * cpu_ours / max(n, 1)
    if kiss is not None:
        out["kiss_icp"] = metrics(np.stack(theirs), gt, t_kiss, lengths)
        out["kiss_icp"]["cpu_ms_per_frame"] = 1000.0 * cpu_kiss / max(n, 1)  # summed over its threads
        out["ratio_ours_over_kiss"] = {k: out["ours"][k] / out["kiss_icp"][k]
                                       for k in ("rte_percent", "rre_deg_per_m", "ate_m", "fps")
                                       if out["kiss_icp"][k] not in (0.0,)}
    print(f"ours: {odom.mode} registration, switch {odom.switch}, {len(odom.rescued)} frames rescued by GICP")
    print(f"sequence {args.sequence}: {n} frames, {out['path_length_m']:.1f} m, segments "
          f"{', '.join(f'{x:.0f}' for x in lengths)} m")
    print(f"{'method':<10} {'RTE %':>8} {'RRE deg/m':>10} {'ATE m':>8} {'fps':>7} {'cpu ms/f':>9}")
    for name in ("ours", "kiss_icp"):
        if name in out:
            m = out[name]
            print(f"{name:<10} {m['rte_percent']:>8.3f} {m['rre_deg_per_m']:>10.5f} {m['ate_m']:>8.3f} "
                  f"{m['fps']:>7.1f} {m['cpu_ms_per_frame']:>9.1f}")
    if "ratio_ours_over_kiss" in out:
        r = out["ratio_ours_over_kiss"]
        print("ours/kiss  " + "  ".join(f"{k}={v:.2f}" for k, v in r.items()))
    if args.json:
        write_json(args.json, out)
    if args.trajectories:
        np.savez(args.trajectories, ours=np.stack(ours), gt=gt,
                 kiss=np.stack(theirs) if theirs else np.zeros((0, 4, 4)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
